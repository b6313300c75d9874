"""``neckjax design CONFIG --out DIR``: design a frustum-absorber seat for the neck.

Reads a TOML configuration (format: :mod:`neckjax.design.config`; ``neckjax design`` without
CONFIG uses the shipped ``neckjax/design/default.toml``), evaluates the rigid seat and the start
design, runs the multistart optimisation and writes, atomically, to ``DIR``: ``summary.json``
(optimum, criteria rigid/start/optimum, constraints, gradients at the optimum, timings),
``history.csv`` (every evaluation of the optimiser), ``crush_curve.csv`` (F(u) of one absorber,
start and optimum), ``pulses.csv`` (vehicle and seat pulses, crush), ``neck.csv`` (head and
occipital-condyle histories, rigid/start/optimum) and PNG plots. No physics here.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from neckjax.cli.main import out_dir

    parser.add_argument("config", type=Path, nargs="?", help="TOML config (default: shipped default.toml)")
    parser.add_argument("--out", type=out_dir, help="output folder")
    parser.add_argument("--no-optimise", action="store_true", help="only evaluate the start design")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    from neckjax.simulation import config

    # the neck's run configuration: [neck] of CONFIG (or its params file's record), then these
    config.add_arguments(parser, defaults=config.FORMAT_DEFAULTS["design"])


from neckjax.cli.commands.frustum import rows_csv  # noqa: E402  (one CSV-of-rows writer)


def _csv(columns: dict) -> str:
    import numpy as np

    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols):
        w.writerow([f"{float(v):.10g}" if not isinstance(v, (bool, np.bool_)) else int(v) for v in row])
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from neckjax.core.version import __version__
    from neckjax.metrics import injury
    from neckjax.simulation import records
    from neckjax.core.atomic import savefig, write_json, write_text
    from neckjax.design.chain import CRITERIA, evaluate, evaluate_rigid
    from neckjax.design.config import DEFAULT_CONFIG, load_config
    from neckjax.design.optimize import (
        DESIGN_VARIABLES, DesignProblem, optimise, value_and_gradient,
    )  # fmt: skip

    if args.out is not None:
        from neckjax.core.atomic import check_out_dir

        check_out_dir(args.out)
    cfg = load_config(args.config if args.config is not None else DEFAULT_CONFIG)
    if args.out is None and not args.no_optimise:
        print("neckjax design: no --out given; results are printed only")
    t_start = time.perf_counter()
    o = cfg.options
    from neckjax.simulation import config

    flags = config.from_args(args)
    for k, v in flags.items():
        if getattr(o.run, k) != v:
            print(f"neckjax design: --{k.replace('_', '-')} {v} overrides {cfg.source} "
                  f"([neck] {k} = {getattr(o.run, k)!r})", file=sys.stderr)
    if flags:
        import dataclasses

        o = dataclasses.replace(o, run=o.run.replace(**flags))
    from neckjax.core import executables

    # each program is kept in the executable cache: a second `neckjax design` loads all three
    rigid = executables.call(evaluate_rigid, cfg.vehicle, cfg.params, cfg.seat_mass, o)
    ref = {c: float(rigid.criteria[c]) for c in CRITERIA}
    print(f"design ({cfg.source}): vehicle {cfg.vehicle_name}, seat {cfg.seat_mass:g} kg, "
          f"{cfg.n_absorbers} absorber(s)")  # fmt: skip
    print("  rigid seat: " + ", ".join(f"{c} = {v:.4g}" for c, v in ref.items()))

    def ev(d, n):
        return executables.call(evaluate, d, n, cfg.vehicle, cfg.params, cfg.seat_mass,
                                cfg.stroke_efficiency, cfg.k_bottom, o)  # fmt: skip

    n = jnp.asarray(float(cfg.n_absorbers))
    space = cfg.space()
    problem = DesignProblem(
        space, cfg.vehicle, cfg.params, jnp.asarray(cfg.seat_mass), n,
        jnp.asarray(cfg.stroke_available), jnp.asarray(cfg.mass_budget),
        jnp.asarray(cfg.stroke_efficiency), jnp.asarray(cfg.k_bottom), cfg.weights, ref,
        jnp.asarray(cfg.penalty), o,
    )  # fmt: skip
    z0 = space.z_of(cfg.start)
    # The optimiser's value-and-gradient program also returns each design's histories, so with
    # the optimiser on the start design is evaluated by it (one program to compile instead of
    # two) when its coordinates give back the configured design (a start on a bound is moved
    # inside it: then the plain evaluation is used)
    via_gradient = not args.no_optimise and _same_design(space.design(z0), cfg.start)
    if via_gradient:
        def start_evaluation():
            return value_and_gradient(z0, problem)[0].evaluation
    else:
        def start_evaluation():
            return ev(cfg.start, n)
    t0 = time.perf_counter()
    start = jax.block_until_ready(start_evaluation())
    eval_compile_s = time.perf_counter() - t0
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(start_evaluation())
        times.append(time.perf_counter() - t0)
    eval_s = float(np.median(times))
    what = "value and gradient" if via_gradient else "evaluation"
    print("  start design: " + ", ".join(f"{c} = {float(start.criteria[c]):.4g}" for c in CRITERIA)
          + f", u_max = {float(start.seat.u_max) * 1e3:.1f} mm; one {what} {eval_s:.3f} s "
          f"after compile ({eval_compile_s:.1f} s with compile)")  # fmt: skip

    if args.no_optimise:
        res = None
        best_design, best = cfg.start, start
    else:
        op = cfg.optimiser
        res = optimise(problem, n_start=op["n_start"], n_local=op["n_local"], steps=op["steps"],
                       learning_rate=op["learning_rate"], seed=op["seed"], z_start=z0,
                       log=lambda s: print("  " + s))  # fmt: skip
        best_design = res.design
        best = res.terms.evaluation  # the optimum's histories, from the same program
    # dJ/dx at the optimum (J = objective; = Σ w C/C_rigid where feasible), per design unit
    grads = res.gradient if res is not None else None
    total_s = time.perf_counter() - t_start

    def crit(e):
        return {c: float(e.criteria[c]) for c in CRITERIA}

    def cons(e):
        return dict(u_max=float(e.seat.u_max), usable_stroke=float(e.curve.stroke),
                    stroke_available=cfg.stroke_available, mass=float(e.mass),
                    mass_budget=cfg.mass_budget, bottomed=bool(e.seat.bottomed),
                    folds_reach_stroke=bool(e.curve.complete),
                    fold_minimisations_converged=bool(e.curve.converged),
                    neck_ode_ok=bool(e.response.ok))  # fmt: skip

    cb = crit(best)
    red = {c: 100.0 * (1.0 - cb[c] / ref[c]) for c in CRITERIA}
    eng = best_design.to_engineering()
    print("  optimum: " + ", ".join(f"{k} = {eng[k]:.4g}" for k in space.names)
          + " | " + ", ".join(f"{c} = {cb[c]:.4g} ({red[c]:.1f} % below rigid)" for c in CRITERIA))
    feasible = (res.feasible if res is not None else
                not bool(best.seat.bottomed) and float(best.seat.u_max) <= cfg.stroke_available
                and float(best.mass) <= cfg.mass_budget)  # fmt: skip
    summary = dict(
        source=cfg.source, config=cfg.raw, units="SI (m, s, N, kg, m^2/s^2 for NIC) unless named",
        vehicle=cfg.vehicle_name, seat_mass=cfg.seat_mass, n_absorbers=cfg.n_absorbers,
        design_units={k: u for k, (u, _) in DESIGN_VARIABLES.items()},
        start=dict(design=cfg.start.to_engineering(), criteria=crit(start), constraints=cons(start)),
        optimum=dict(design=eng, criteria=cb, constraints=cons(best), feasible=bool(feasible),
                     reduction_vs_rigid_percent=red, objective_gradient_per_design_unit=grads),
        rigid=dict(criteria=ref),
        timings=dict(
            evaluation_after_compile_s=eval_s, evaluation_with_compile_s=eval_compile_s,
            evaluation_program="value and gradient" if via_gradient else "evaluation",
            optimisation_wall_s=None if res is None else res.wall_s,
            optimisation_first_value_and_grad_s=None if res is None else res.compile_s,
            command_wall_s=total_s, note="wall times on the machine that ran the command",
        ),
        run=records.block(command="design", source=cfg.source, plane=cfg.params.plane,
                          config=o.run),
        optimiser=cfg.optimiser, multistart=None if res is None else res.starts,
        neckjax_version=__version__,
    )  # fmt: skip
    if args.out is None:
        return 0
    out = args.out
    write_json(out / "summary.json", summary)
    if res is not None:
        write_text(out / "history.csv", rows_csv(res.history))
    write_text(out / "crush_curve.csv", _csv(dict(
        u_start_m=start.curve.u_nodes, F_start_N=start.curve.force,
        u_opt_m=best.curve.u_nodes, F_opt_N=best.curve.force)))  # fmt: skip
    t = np.asarray(cfg.vehicle.t)
    keep = t <= float(cfg.vehicle.t_last) + 1e-12
    write_text(out / "pulses.csv", _csv(dict(
        t_s=t[keep], a_vehicle_m_s2=np.asarray(rigid.seat.a_seat)[keep],
        a_seat_start_m_s2=np.asarray(start.seat.a_seat)[keep],
        a_seat_opt_m_s2=np.asarray(best.seat.a_seat)[keep],
        crush_opt_m=np.asarray(best.seat.u)[keep], closing_speed_opt_m_s=np.asarray(best.seat.w)[keep])))  # fmt: skip
    cols = {"t_s": np.asarray(rigid.response.t)}
    for name, e in (("rigid", rigid), ("start", start), ("opt", best)):
        r = e.response
        a_rel, v_rel = injury.nic_relative(r)
        cols.update({f"head_x_{name}_m": r.head_x, f"head_rot_{name}_rad": r.head_rot,
                     f"NIC_{name}_m2_s2": injury.nic_series(a_rel, v_rel),
                     f"oc_fx_{name}_N": r.oc_fx, f"oc_fz_{name}_N": r.oc_fz,
                     f"oc_my_{name}_Nm": r.oc_my})  # fmt: skip
    write_text(out / "neck.csv", _csv(cols))
    if not args.no_plots:
        _plots(out, cfg, rigid, start, best, res, savefig)
    print(f"  wrote {out}")
    return 0


def _same_design(a, b, rtol: float = 1e-12) -> bool:
    """True when two ``FrustumDesign`` hold the same values to ``rtol`` (a round trip through the
    optimiser's coordinates changes the last bits only)."""
    import jax
    import numpy as np

    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=0.0)
                            for x, y in zip(la, lb))  # fmt: skip


def _plots(out, cfg, rigid, start, best, res, savefig):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from neckjax.metrics import injury

    t = np.asarray(cfg.vehicle.t)
    keep = t <= float(cfg.vehicle.t_last) + 1e-12
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(t[keep] * 1e3, np.asarray(rigid.seat.a_seat)[keep], "k", label="vehicle = rigid seat")
    ax[0].plot(t[keep] * 1e3, np.asarray(start.seat.a_seat)[keep], label="seat, start design")
    ax[0].plot(t[keep] * 1e3, np.asarray(best.seat.a_seat)[keep], label="seat, optimum")
    ax[0].set(xlabel="t [ms]", ylabel="a_x [m/s²]", xlim=(0, 200))
    ax[0].legend()
    for e, lab in ((start, "start"), (best, "optimum")):
        ax[1].plot(np.asarray(e.curve.u_nodes) * 1e3, cfg.n_absorbers * np.asarray(e.curve.force) / 1e3,
                   "o-", label=lab)  # fmt: skip
        ax[1].axvline(float(e.curve.stroke) * 1e3, ls=":", color=ax[1].lines[-1].get_color())
    ax[1].axvline(cfg.stroke_available * 1e3, color="k", ls="--", label="available stroke")
    ax[1].set(xlabel="crush u [mm]", ylabel="N·F(u) [kN]", xlim=(0, 220))
    ax[1].legend()
    fig.tight_layout()
    savefig(fig, out / "pulses_and_crush_curve.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
    for e, lab in ((rigid, "rigid"), (start, "start"), (best, "optimum")):
        r = e.response
        tt = np.asarray(r.t) * 1e3
        ax[0].plot(tt, np.degrees(np.asarray(r.head_rot)), label=lab)
        a_rel, v_rel = injury.nic_relative(r)
        ax[1].plot(tt, np.asarray(injury.nic_series(a_rel, v_rel)), label=lab)
        ax[2].plot(tt, np.asarray(r.oc_my), label=lab)
    ax[0].set(xlabel="t [ms]", ylabel="head rotation [deg] (+ ext.)")
    ax[1].set(xlabel="t [ms]", ylabel="NIC(t) [m²/s²]")
    ax[2].set(xlabel="t [ms]", ylabel="OC moment My [N·m]")
    ax[0].legend()
    fig.tight_layout()
    savefig(fig, out / "neck_overlays.png", dpi=110)
    plt.close(fig)

    if res is not None:
        fig, ax = plt.subplots(figsize=(5, 3.4))
        h = res.history
        for s in sorted({r["start"] for r in h}):
            rows = [r for r in h if r["start"] == s]
            ax.plot([r["step"] for r in rows], [r["NIC"] for r in rows], "o-", ms=3, label=f"start {s}")
        ax.set(xlabel="Adam step (0 = start)", ylabel="NIC [m²/s²]")
        ax.legend(fontsize=7)
        fig.tight_layout()
        savefig(fig, out / "convergence.png", dpi=110)
        plt.close(fig)
