"""Where a population chunk's time goes: its program cut after each stage, and its XLA kernels.

A chunk of ``studies/rear_population.toml`` (loop kernels on, one CPU, as a worker of
``neckjax population`` runs it) is timed as a sequence of programs, each one stage longer than
the last (members solved one after the other, ``lax.map``, in one compiled program each):

1. the solve without a peak grid (criteria would come from the 151 save times);
2. the solve with its dense output on the 20 µs peak grid (16385 samples);
3. + the joint angles and head position on the whole grid (``peak_windows.state_samples``);
4. + the estimated loads on the whole grid (``peak_windows.estimated_loads``);
5. + the candidate search (``peak_windows.candidates``);
6. the member's criteria as a population takes them (``peak_windows.criteria``: + the exact loads
   in the windows, NIC, IV-NIC, LIMFRAC).

Each row is the fastest of ``REPEATS`` alternating calls after a first. Then JAX's profiler
records one call of the last program, and the kernels that took most of it are listed with the
JAX operation they come from (from the optimized HLO's metadata): how the time divides between
the solve loop (one kernel) and the array operations around it.

    python benchmarks/bench_chunk_profile.py --out benchmarks/results/chunk_profile.md
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NECKJAX_LOOP_KERNELS", "1")  # before JAX starts: as `neckjax population`

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import write_results  # noqa: E402  (benchmarks/)

STUDY = HERE.parent / "studies" / "rear_population.toml"
REPEATS = 5
STAGES = (
    "solve, no peak grid",
    "solve with the peak grid",
    "+ states on the grid",
    "+ estimated loads",
    "+ candidates",
    "criteria (the population's program)",
)
#: kernels listed from the profile
TOP = 12


def _stage_programs(cfg):
    """One jitted chunk program per stage (module doc), in :data:`STAGES` order."""
    import jax
    import jax.numpy as jnp

    from neckjax.core import loop_kernels
    from neckjax.metrics import injury, peak_windows
    from neckjax.simulation.simulate import simulate

    run, t_end, n_save = cfg.run, float(cfg.model.t_end), int(cfg.model.n_save)
    total = lambda tree: sum(jnp.sum(x) for x in jax.tree_util.tree_leaves(tree))  # noqa: E731

    def member(stage):
        def one(p, pulse):
            r = simulate(p, pulse, config=run.replace(peak_dt=0.0) if stage == 0 else run,
                         t_end=t_end, n_save=n_save, throw=False)  # fmt: skip
            if stage <= 1:
                return total((r.head_x, r.fine_y))
            if stage == 2:
                return total(peak_windows.state_samples(r))
            est = peak_windows.estimated_loads(r)
            if stage == 3:
                return total(est)
            if stage == 4:
                c = peak_windows.candidates(*est, nij_intercepts=injury.NIJ_THESIS,
                                            nic_window=(0.0, 0.150),
                                            nic_directions=("rear", "front"))  # fmt: skip
                return jnp.sum(c).astype(float)
            return total(peak_windows.criteria(r, params=p, nic_directions=("rear", "front")))

        return one

    def program(stage):
        one = member(stage)

        def fn(params, pulses):
            with loop_kernels.kernel_trace(run.model):
                return jax.lax.map(lambda a: one(*a), (params, pulses))

        with loop_kernels.kernel_trace(run.model):
            return jax.jit(fn, compiler_options=loop_kernels.compiler_options())

    return [program(s) for s in range(len(STAGES))]


def _kernels(fn, params, pulses, n_members):
    """The :data:`TOP` kernels of one profiled call: (name, ms per member, calls, JAX op)."""
    import jax

    hlo = fn.lower(params, pulses).compile().as_text()
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            jax.block_until_ready(fn(params, pulses))
        trace = sorted(glob.glob(f"{tmp}/plugins/profile/*/perfetto_trace.json.gz"))[-1]
        with gzip.open(trace) as f:
            events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    dur, calls = collections.Counter(), collections.Counter()
    for e in events:
        # kernel spans only: not the Python frames ($...) or the executor's own spans
        if e.get("ph") == "X" and not e["name"].startswith(("$", "ThunkExecutor", "PjitFunction",
                                                             "CommonPjRt")):
            dur[e["name"]] += e["dur"]  # µs
            calls[e["name"]] += 1
    total = sum(dur.values())
    rows = []
    for name, us in dur.most_common(TOP):
        m = re.search(r"%" + re.escape(name) + r' = [^\n]*?op_name="([^"]+)"', hlo)
        op = m.group(1) if m else ""
        op = re.sub(r"^jit\(fn\)/(while/body/)?(closed_call/)?", "", op)
        rows.append((name, us / 1e3 / n_members, calls[name] // max(n_members, 1),
                     us / total, op[-90:]))  # fmt: skip
    return rows, total / 1e3 / n_members


def profile(chunk: int):
    import jax

    from neckjax.core import loop_kernels
    from neckjax.core.errors import lenient_errors
    from neckjax.studies import population as pop
    from neckjax.studies.population import batch, sampling

    cfg = pop.load_config(STUDY)
    members = sampling.sample(cfg)
    idx = batch.chunk_members(cfg, members)[chunk]
    nominal = batch.nominal_params(cfg)
    params = sampling.member_params(nominal, members, cfg, idx)
    pulses = sampling.member_pulses(members, cfg, idx)
    with lenient_errors():  # as the population traces its chunk program
        programs = _stage_programs(cfg)
        for fn in programs:
            jax.block_until_ready(fn(params, pulses))
        runs = [[] for _ in programs]
        for _ in range(REPEATS):  # alternating: the machine's load only ever adds time
            for k, fn in enumerate(programs):
                t = time.perf_counter()
                jax.block_until_ready(fn(params, pulses))
                runs[k].append(time.perf_counter() - t)
        times = [min(r) for r in runs]
        kernels, kernel_ms = _kernels(programs[-1], params, pulses, len(idx))
        steps = batch.ChunkRunner(cfg).run_chunk(members, idx)["num_steps"]
    return dict(chunk=chunk, members=len(idx), times=times, kernels=kernels,
                kernel_ms=kernel_ms, steps=int(steps.sum()), kernel=loop_kernels.active())


def report(res) -> str:
    import jax

    n = res["members"]
    lines = [
        "# Where a population chunk's time goes (`benchmarks/bench_chunk_profile.py`)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (this process pinned to one), jax "
        f"{jax.__version__} ({jax.default_backend()}); `studies/rear_population.toml` chunk "
        f"{res['chunk']} ({n} members, {res['steps']} solver steps in all; 1-DOF, rtol 1e-5, "
        f"20 µs peak grid of 16385 samples); loop kernels {'on' if res['kernel'] else 'off'}.",
        "",
        "## Stages", "",
        "Each program is the one before it and one more stage (the module doc); fastest of "
        f"{REPEATS} alternating calls.", "",
        "| program | chunk [s] | per member [ms] | stage adds [ms per member] |",
        "|---|---:|---:|---:|",
    ]  # fmt: skip
    prev = 0.0
    for name, t in zip(STAGES, res["times"]):
        per = t / n * 1e3
        lines.append(f"| {name} | {t:.3f} | {per:.1f} | {per - prev:+.1f} |")
        prev = per
    lines += [
        "", "## Kernels", "",
        f"One profiled call of the last program ({res['kernel_ms']:.1f} ms per member in "
        "kernels, profiler overhead included); the kernels that took most of it, with the JAX "
        "operation each comes from:", "",
        "| kernel | ms per member | calls per member | share | JAX operation |",
        "|---|---:|---:|---:|---|",
    ]  # fmt: skip
    for name, ms, calls, share, op in res["kernels"]:
        op = op.replace("|", "\\|")
        lines.append(f"| {name} | {ms:.2f} | {calls} | {share:.0%} | `{op}` |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk", type=int, default=0, help="chunk of the study (0: cheapest)")
    ap.add_argument("--out", type=Path, default=None, help="results file (default: stdout)")
    args = ap.parse_args(argv)
    from neckjax.core.threads import pin_to_one_cpu

    pin_to_one_cpu(0)  # as a population worker: one CPU, before JAX starts its backend
    write_results(report(profile(args.chunk)), args.out)


if __name__ == "__main__":
    main()
