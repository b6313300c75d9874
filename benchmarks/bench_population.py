"""Population throughput: chunked vmapped ``neckjax`` vs a serial scipy ``solve_ivp`` loop.

Both solve the same members of ``studies/rear_population.toml`` (scaled parameter sets, half-sine
pulses, 1-DOF, Camacho law, smooth stops): neckjax through ``neckjax.studies.population`` (one jitted
``vmap`` per chunk, compile excluded and reported separately), scipy with LSODA on the NumPy model
of ``benchmarks/numpy_model.py`` (the RHS a scipy user would write), one member after the other.
Reports simulations per second and the largest difference in peak head x between the two.

    python benchmarks/bench_population.py                 # 32 members, chunks of 16
    python benchmarks/bench_population.py --n 1000 --chunk 50 --scipy-n 20

With ``--study-dir DIR`` it also reports a finished ``neckjax population`` run directory (members,
status counts, P(NIC > 15) with its exact 95 % interval, and the wall time given by ``--study-wall``,
measured around the command by the caller; without it, the span from ``config.json`` to the last
chunk file). ``--compare-rtol 1e-5 1e-4`` solves ``--compare-n`` members at each looser rtol (atol
scaled in proportion) and reports the largest change of each criterion against the configured rtol.
Pin it like the study when the machine is shared (``nice -n 10 taskset -c 1 python ...``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=HERE.parent / "studies" / "rear_population.toml")
    ap.add_argument("--n", type=int, default=32, help="members simulated by neckjax")
    ap.add_argument("--chunk", type=int, default=16, help="members per vmapped chunk")
    ap.add_argument("--scipy-n", type=int, default=8, help="members simulated by the scipy loop")
    ap.add_argument("--t-end", type=float, help="override model.t_end [s]")
    ap.add_argument("--group-by", choices=("none", "delta_v", "cost"), help="override study.group_by")
    ap.add_argument("--solver", help="override solver.solver (a name simulate accepts)")
    ap.add_argument("--skip-throughput", action="store_true",
                    help="only the tolerance table and/or the study report")  # fmt: skip
    ap.add_argument("--out", type=Path, default=HERE / "results" / "population.md")
    ap.add_argument("--append", action="store_true", help="append to --out instead of replacing it")
    ap.add_argument("--study-dir", type=Path, help="a finished `neckjax population` run directory")
    ap.add_argument("--study-wall", type=float, help="wall time [s] of the command that ran it")
    ap.add_argument("--study-note", default="", help="how the study was run (pinning, machine load)")
    ap.add_argument("--compare-rtol", type=float, nargs="*", default=[], metavar="RTOL",
                    help="tolerances whose criteria are compared with a tight reference")  # fmt: skip
    ap.add_argument("--ref-rtol", type=float, default=1e-10, help="rtol of the tight reference")
    ap.add_argument("--compare-n", type=int, default=8, help="members for --compare-rtol")
    args = ap.parse_args(argv)

    from neckjax.studies import population as pop

    cfg = pop.load_config(args.config)
    model = {"t_end": args.t_end} if args.t_end else {}
    study = {"n": args.n, "chunk_size": args.chunk}
    if args.group_by:
        study["group_by"] = args.group_by
    solver = {"solver": args.solver} if args.solver else {}
    cfg = pop.override(cfg, str(args.config), study=study, model=model, solver=solver)
    lines = []
    if not args.skip_throughput:
        lines += _throughput(args, cfg)
    if args.compare_rtol:
        lines += ["", *_tolerance_study(cfg, args.compare_rtol, args.compare_n, args.ref_rtol,
                                        cfg.solver.solver)[0]]  # fmt: skip
    if args.study_dir:
        lines += ["", *_study_report(args.study_dir, args.study_wall, args.study_note)]
    text = "\n".join(lines).lstrip("\n") + "\n"
    print(text)
    from neckjax.core.atomic import write_text

    if args.append and args.out.exists():
        text = args.out.read_text() + "\n" + text
    write_text(args.out, text)
    return 0


def _throughput(args, cfg):
    import jax
    from scipy.integrate import solve_ivp

    from neckjax.studies import population as pop
    from numpy_model import NumpyNeck

    so, m = cfg["solver"], cfg["model"]
    members = pop.sample(cfg)
    runner = pop.ChunkRunner(cfg)
    chunks = pop.chunk_members(cfg, members)

    t0 = time.perf_counter()
    first = runner.run_chunk(members, chunks[0])
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = [first] + [runner.run_chunk(members, idx) for idx in chunks[1:]]
    t_rest = time.perf_counter() - t0
    if len(chunks) == 1:  # time a second pass of the only chunk (compiled now)
        t0 = time.perf_counter()
        runner.run_chunk(members, chunks[0])
        t_rest = time.perf_counter() - t0
        n_timed = len(chunks[0])
    else:
        n_timed = sum(len(c) for c in chunks[1:])
    jx_rate = n_timed / t_rest
    steps = np.concatenate([r["num_steps"] for r in res])
    status = np.concatenate([r["status"] for r in res])

    # neckjax peak head x per member (a separate small pass keeping the histories)
    from neckjax.simulation.simulate import simulate

    ns = min(args.scipy_n, args.n)
    params = pop.member_params(runner.nominal, members, cfg, np.arange(ns))
    pulses = pop.member_pulses(members, cfg, np.arange(ns))
    ts = np.linspace(0.0, m["t_end"], m["n_save"])
    sc_peak, jx_peak, sc_times = [], [], []
    for i in range(ns):
        p = jax.tree_util.tree_map(lambda x: x[i], params)
        pl = jax.tree_util.tree_map(lambda x: x[i], pulses)
        rhs = NumpyNeck(p, np.asarray(pl.t), np.asarray(pl.ax), np.asarray(pl.az), model=m["model"])
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0.0, m["t_end"]), rhs.y0(), method="LSODA", t_eval=ts,
                        rtol=so["rtol"], atol=so["atol"])  # fmt: skip
        sc_times.append(time.perf_counter() - t0)
        hx, _, _ = rhs.head(sol.y.T)
        sc_peak.append(hx.min())
        r = simulate(p, pl, t_end=m["t_end"], n_save=m["n_save"], rtol=so["rtol"], atol=so["atol"],
                     max_steps=so["max_steps"])  # fmt: skip
        jx_peak.append(float(r.head_x.min()))
    sc_rate = ns / sum(sc_times)
    dpeak = float(np.max(np.abs(np.array(sc_peak) - np.array(jx_peak))))

    lines = [
        "# Population throughput (`benchmarks/bench_population.py`)", "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs "
        f"(this process ran on {_usable_cpus()} of them: {_affinity()}), "
        f"jax {jax.__version__} ({jax.default_backend()}); config `{args.config.name}`, "
        f"t_end {m['t_end']} s, rtol {so['rtol']}, atol {so['atol']}, "
        f"chunks grouped by `{cfg['study']['group_by']}`.", "",
        "| solver | members timed | wall [s] | sims/s |", "|---|---|---|---|",
        f"| neckjax vmap, chunks of {args.chunk} (first chunk incl. compile: {t_first:.1f} s) | "
        f"{n_timed} | {t_rest:.2f} | {jx_rate:.3f} |",
        f"| scipy LSODA serial loop (NumPy RHS) | {ns} | {sum(sc_times):.2f} | {sc_rate:.3f} |", "",
        f"neckjax steps per member: median {np.median(steps):.0f}, max {steps.max()}; status: "
        + ", ".join(f"{s} {int((status == s).sum())}" for s in ("ok", "retried", "failed")) + ".",
        f"Largest |peak head x (neckjax) - peak head x (scipy)| over {ns} members: {dpeak * 1e3:.3f} mm.",
        "", "Target of issue 10: >= 50 simulations per second for the 1-DOF model on 2 cores.",
    ]  # fmt: skip
    return lines


def _usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def _affinity() -> str:
    if not hasattr(os, "sched_getaffinity"):
        return "affinity unknown"
    return "CPU " + ",".join(str(c) for c in sorted(os.sched_getaffinity(0))) + f", nice {os.nice(0)}"


def _tolerance_study(cfg, rtols, n, ref_rtol=1e-10, solver=None):
    """Criteria at each rtol (atol in the configured atol/rtol ratio) against a tight reference
    (``ref_rtol``) on n members spread over the population (every (N // n)-th member, not
    Δv-sorted), solved as one vmapped chunk of n. Returns the report lines and the largest rtol
    whose criteria are all within 1e-3 relative of the reference (None if none is)."""
    from neckjax.studies import population as pop

    ratio = cfg.solver.atol / cfg.solver.rtol
    members = pop.sample(cfg)
    idx = np.arange(n) * max(1, cfg.study.n // n)
    m = cfg.model
    params = pop.member_params(pop.nominal_params(cfg), members, cfg, idx)
    pulses = pop.member_pulses(members, cfg, idx)
    crits = ("NIC", "Nij", "Nkm", "IVNIC")

    def solve(rtol, max_steps):
        run = cfg.run.replace(rtol=float(rtol), atol=float(rtol * ratio), max_steps=int(max_steps),
                              **({} if solver is None else {"solver": solver}))
        fn = pop.compiled_chunk_fn(run, float(m.t_end), int(m.n_save))
        t0 = time.perf_counter()
        out = {k: np.array(v) for k, v in fn(params, pulses).items()}
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = {k: np.array(v) for k, v in fn(params, pulses).items()}
        return out, t_first, time.perf_counter() - t0

    runs = {}
    for rtol in sorted(rtols, reverse=True):  # loosest (cheapest) first
        runs[rtol] = solve(rtol, 2**17)
        print(f"rtol {rtol:g}: {runs[rtol][2]:.1f} s, steps max {runs[rtol][0]['num_steps'].max()}",
              file=sys.stderr, flush=True)  # fmt: skip
    ref, _, t_ref = solve(ref_rtol, 2**18)
    if np.any(ref["result"] != 0):
        raise RuntimeError(f"reference solve at rtol {ref_rtol:g} failed for some members")
    rows, best = [], None
    for rtol in sorted(rtols, reverse=True):
        out, t_first, dt = runs[rtol]
        ok = out["result"] == 0
        rel = {k: float(np.max(np.abs(out[k] - ref[k]) / np.abs(ref[k]))) if ok.all() else np.nan
               for k in crits}  # fmt: skip
        worst = max(rel.values())
        if ok.all() and worst <= 1e-3 and best is None:
            best = rtol
        rows.append(f"| {rtol:g} | {rtol * ratio:g} | {np.median(out['num_steps']):.0f} / "
                    f"{out['num_steps'].max()} | {dt:.2f} | {n / dt:.2f} | "
                    + " | ".join(f"{rel[k]:.1e}" for k in crits)
                    + f" | {int(ok.sum())}/{n} |")  # fmt: skip
    rng = {k: (float(np.min(ref[k])), float(np.max(ref[k]))) for k in crits}
    lines = [
        f"## Solver tolerance against the criteria ({n} members, one chunk)", "",
        f"Reference: rtol {ref_rtol:g}, atol {ref_rtol * ratio:g} "
        f"(steps median {np.median(ref['num_steps']):.0f}, max {ref['num_steps'].max()}; "
        f"{t_ref:.1f} s). Solver: {solver or 'simulate default'}. Criteria ranges at the reference: "
        + ", ".join(f"{k} {a:.3g}..{b:.3g}" for k, (a, b) in rng.items()) + ". "
        "Columns dX: largest |X - X_ref| / |X_ref| over the members; wall: second call "
        "(compiled).", "",
        "| rtol | atol | steps median / max | wall [s] | sims/s | dNIC | dNij | dNkm | dIVNIC | ok |",
        "|---|---|---|---|---|---|---|---|---|---|", *rows, "",
        f"Largest rtol with every criterion within 1e-3 relative of the reference: "
        f"{best:g}." if best is not None else "No rtol kept every criterion within 1e-3 relative.",
    ]  # fmt: skip
    return lines, best


def _study_report(run_dir: Path, wall, note):
    import json

    from scipy import stats

    from neckjax.studies import population as pop

    df = pop.load_results(run_dir)
    meta = json.loads((run_dir / "config.json").read_text())
    cfg = meta["config"]
    chunks = sorted((run_dir / "chunks").glob("chunk_*.parquet"))
    how = "measured around the command"
    if wall is None:
        wall = max(f.stat().st_mtime for f in chunks) - (run_dir / "config.json").stat().st_mtime
        how = "config.json to the last chunk file (excludes start-up and the final plots)"
    summ = pop.summarise(df)
    ok = df[df["status"] != "failed"]
    k, n = int((ok["NIC"] > 15.0).sum()), len(ok)
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    so = cfg["solver"]
    return [
        f"## Study `{cfg['study']['name']}` ({run_dir})", "",
        f"{summ['members']} members in {len(chunks)} chunks of {cfg['study']['chunk_size']} "
        f"(grouped by `{cfg['study']['group_by']}`), t_end {cfg['model']['t_end']} s, rtol {so['rtol']:g}, "
        f"atol {so['atol']:g}, solver {so.get('solver') or 'simulate default'}. {note}".rstrip(), "",
        "| wall [s] | sims/s | ok | retried | failed | P(NIC > 15) [95 % CI] | median NIC / Nij / Nkm |",
        "|---|---|---|---|---|---|---|",
        f"| {wall:.0f} ({how}) | {summ['members'] / wall:.2f} | {summ['n_ok']} | {summ['n_retried']} | "
        f"{summ['n_failed']} | {k}/{n} = {k / n:.3f} [{ci.low:.3f}, {ci.high:.3f}] | "
        f"{summ['NIC_median']:.1f} / {summ['Nij_median']:.2f} / {summ['Nkm_median']:.2f} |", "",
        f"Solver steps per member: median {ok['num_steps'].median():.0f}, max {ok['num_steps'].max()}; "
        f"P(Nij > 1) = {summ['P(Nij>1)']:.3f}, P(Nkm > 1) = {summ['P(Nkm>1)']:.3f}.", "",
        *_grouping_report(df, cfg),
    ]  # fmt: skip


def _grouping_report(df, cfg_dict):
    """How well each chunk grouping packs these members' measured step counts: a vmapped chunk
    runs as many steps as its slowest member, so its work is chunk_size x max(steps); efficiency =
    sum of the members' own steps / sum over chunks of that work (1 = no member waits)."""
    from scipy import stats

    from neckjax.studies import population as pop

    ok = df[df["status"] != "failed"]
    steps = ok["num_steps"].to_numpy(float)
    members = {"member": ok["member"].to_numpy(), "delta_v": ok["delta_v"].to_numpy(),
               "duration": ok["duration"].to_numpy(), "stature": ok["stature"].to_numpy(),
               "damping_factor": ok[[f"damping_factor_{j}" for j in range(8)]].to_numpy()}  # fmt: skip
    size = int(cfg_dict["study"]["chunk_size"])
    cfg = pop.override(cfg_dict, study={"n": len(ok)})
    rows = []
    for group in pop.GROUP_BY:
        chunks = pop.chunk_members(cfg.replace(study={"group_by": group}), members)
        work = sum(size * steps[c].max() for c in chunks)
        rows.append(f"| `{group}` | {steps.sum() / work:.3f} |")
    rho = {name: stats.spearmanr(x, steps).statistic for name, x in (
        ("Δv", members["delta_v"]), ("1/T", 1 / members["duration"]),
        ("π Δv / 2T", members["delta_v"] / members["duration"]),
        ("predicted_cost", pop.predicted_cost(members)), ("stature", ok["stature"].to_numpy()),
        ("mean stiffness factor", ok[[f"stiffness_factor_{j}" for j in range(8)]].mean(axis=1)),
        ("mean damping factor", ok[[f"damping_factor_{j}" for j in range(8)]].mean(axis=1)))}  # fmt: skip
    return [
        f"Chunk grouping against the measured steps of these {len(ok)} members (chunks of {size}; "
        "efficiency = sum of steps / sum over chunks of chunk size x slowest member's steps):", "",
        "| group_by | efficiency |", "|---|---|", *rows, "",
        "Spearman rank correlation of the steps with: "
        + ", ".join(f"{k} {v:.2f}" for k, v in rho.items()) + ".",
    ]  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
