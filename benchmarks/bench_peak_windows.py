"""Population criteria with the exact loads around their peaks only, against the whole peak grid.

``neckjax.metrics.peak_windows``: a population chunk evaluates the exact loads (a mass-matrix
solve per sample) in windows around the candidate peaks of a finite-difference estimate, instead
of at all 16385 samples of the 20 µs peak grid. This script measures, on the members of
``studies/rear_population.toml`` with loop kernels on (as ``neckjax population`` runs them):

1. **chunk time**: chunks 0, 10 and 19 (cost-sorted: cheapest, middle, dearest), the whole grid
   (``injury.criteria`` of ``Response.fine()``) against the windows, the same compiled solve, the
   fastest of 5 alternating calls after a first;
2. **agreement**: every member of the study (``--members``; default all 1000), the largest
   relative difference of each criterion between the two (relative to max(|value|, 1e-3));
3. **end to end**: ``neckjax population studies/rear_population.toml --out DIR`` twice in child
   processes, the first with an empty compilation cache, the second reusing it.

    python benchmarks/bench_peak_windows.py --out benchmarks/results/peak_windows.md
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NECKJAX_LOOP_KERNELS", "1")  # before JAX starts: as `neckjax population`

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import write_results  # noqa: E402  (benchmarks/)

STUDY = HERE.parent / "studies" / "rear_population.toml"
TIMED_CHUNKS = (0, 10, 19)
#: timed calls of each program per timed chunk, alternating; the fastest is kept (the machine's
#: load only ever adds time)
REPEATS = 5


def _programs(cfg):
    """Compiled chunk functions (params, pulses) -> criteria: {"whole grid", "windows"}."""
    import jax

    from neckjax.core import loop_kernels
    from neckjax.metrics import injury, peak_windows
    from neckjax.simulation.simulate import simulate

    run, t_end, n_save = cfg.run, float(cfg.model.t_end), int(cfg.model.n_save)

    def member(method):
        def one(p, pulse):
            r = simulate(p, pulse, config=run, t_end=t_end, n_save=n_save, throw=False)
            if method == "windows":
                return peak_windows.criteria(r, params=p, nic_directions=("rear", "front"))
            src, _ = injury.peak_source(r)
            out = injury.criteria(src, params=p)
            out["NIC_front"] = injury.nic(src, direction="front")
            return out
        return one

    def program(method):
        one = member(method)

        def fn(params, pulses):
            with loop_kernels.kernel_trace(run.model):
                if loop_kernels.in_graph():
                    return jax.lax.map(lambda a: one(*a), (params, pulses))
                return jax.vmap(one)(params, pulses)

        with loop_kernels.kernel_trace(run.model):
            return jax.jit(fn, compiler_options=loop_kernels.compiler_options())

    return {m: program(m) for m in ("whole grid", "windows")}


def chunk_study(n_members: int):
    import jax

    from neckjax.core import loop_kernels
    from neckjax.studies import population as pop
    from neckjax.studies.population import batch, sampling

    cfg = pop.load_config(STUDY)
    members = sampling.sample(cfg)
    chunks = batch.chunk_members(cfg, members)
    runner = batch.ChunkRunner(cfg)
    programs = _programs(cfg)
    timed, diffs, counted = [], {}, 0
    for k, idx in enumerate(chunks):
        if counted >= n_members and k not in TIMED_CHUNKS:
            continue
        params = sampling.member_params(runner.nominal, members, cfg, idx)
        pulses = sampling.member_pulses(members, cfg, idx)
        res, times = {}, {name: [] for name in programs}
        for name, fn in programs.items():
            with loop_kernels.kernel_trace(cfg.run.model):
                out = jax.block_until_ready(fn(params, pulses))
            res[name] = {key: np.asarray(v) for key, v in out.items()}
        for _ in range(REPEATS if k in TIMED_CHUNKS else 0):  # the two alternate
            for name, fn in programs.items():
                t = time.perf_counter()
                jax.block_until_ready(fn(params, pulses))
                times[name].append(time.perf_counter() - t)
        times = {name: min(runs) for name, runs in times.items() if runs}
        if k in TIMED_CHUNKS:
            timed.append((k, len(idx), times["whole grid"], times["windows"]))
        if counted < n_members:
            counted += len(idx)
            for key, a in res["whole grid"].items():
                b = res["windows"][key]
                d = np.abs(a - b) / np.maximum(np.abs(a), 1e-3)
                worst, n_diff = diffs.get(key, (0.0, 0))
                diffs[key] = (max(worst, float(d.max())), n_diff + int((d > 1e-9).sum()))
    return timed, diffs, counted, loop_kernels.active()


def end_to_end():
    """Wall time of the shipped population command, cold then warm (child processes)."""
    import pandas as pd

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NECKJAX_COMPILE_CACHE": str(Path(tmp) / "cache"), "MPLBACKEND": "Agg"}
        env.pop("NECKJAX_LOOP_KERNELS", None)  # the command's own default
        for run in ("first (empty compilation cache)", "second (the cache of the first)"):
            out = Path(tmp) / "out"
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "neckjax", "population", str(STUDY), "--out",
                            str(out)], env=env, check=True, capture_output=True, text=True,
                           cwd=HERE.parent)  # fmt: skip
            wall = time.perf_counter() - t
            df = pd.read_parquet(out / "results.parquet")
            ok = df[df["status"] != "failed"]
            rows.append((run, wall, len(df), len(ok), float((ok["NIC"] > 15.0).mean())))
    return rows


def report(timed, diffs, counted, kernel, e2e) -> str:
    import jax

    from neckjax.metrics import peak_windows

    lines = [
        "# Population criteria around their peaks (`benchmarks/bench_peak_windows.py`)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"({jax.default_backend()}); `studies/rear_population.toml` (1-DOF, rtol 1e-5, 20 µs peak "
        f"grid of 16385 samples); loop kernels {'on' if kernel else 'off'}; windows of "
        f"{2 * peak_windows.HALF + 1} samples around {peak_windows.PER_SERIES} candidates per "
        "load series.", "",
        "## Chunk time", "",
        "| chunk | members | whole grid [s] | windows [s] | × faster |",
        "|---|---:|---:|---:|---:|",
    ]  # fmt: skip
    for k, n, a, b in timed:
        lines.append(f"| {k} | {n} | {a:.2f} | {b:.2f} | {a / b:.2f} |")
    lines += [
        "", "## Agreement", "",
        f"Over {counted} members: the largest difference of each criterion between the two, "
        "relative to max(|whole grid|, 1e-3), and the members where it exceeds 1e-9. Criteria "
        "not listed agree to round-off (< 1e-12) on every member.", "",
        "| criterion | largest difference | members > 1e-9 |", "|---|---:|---:|",
    ]  # fmt: skip
    listed = sorted(((d, k, n) for k, (d, n) in diffs.items() if d >= 1e-12), reverse=True)
    for d, k, n in listed:
        lines.append(f"| {k} | {d:.1e} | {n} |")
    if not listed:
        lines.append("| (none) | – | – |")
    lines += [
        "", "## End to end", "",
        "`neckjax population studies/rear_population.toml --out DIR` (its default backend and "
        "loop kernels), wall time around the child process:", "",
        "| run | wall [s] | sims/s end to end | members | ok | P(NIC > 15) |",
        "|---|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    for run, wall, n, ok, p in e2e:
        lines.append(f"| {run} | {wall:.1f} | {n / wall:.1f} | {n} | {ok} | {p:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=1000, help="members compared (whole chunks)")
    ap.add_argument("--skip-end-to-end", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="results file (default: stdout)")
    args = ap.parse_args(argv)
    timed, diffs, counted, kernel = chunk_study(args.members)
    e2e = [] if args.skip_end_to_end else end_to_end()
    write_results(report(timed, diffs, counted, kernel, e2e), args.out)


if __name__ == "__main__":
    main()
