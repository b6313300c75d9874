"""Cost of a fit: neckjax (optimistix LM, forward-mode Jacobians through diffrax) against what a
scipy user would write (``scipy.optimize.least_squares`` with finite-difference Jacobians on the
NumPy right-hand side of ``numpy_model.py`` integrated by ``solve_ivp``/LSODA), same problem, same
data, same solver tolerances, same start.

Problem: ``fits/synthetic_recovery.toml`` (32 km/h rear input without T1 rotation, which the NumPy
model lacks; 2 free parameters; truth A_ext x1.5, c_rot x0.7; 2 % noise). Reported: wall time
(neckjax with and without the one-off compile), ODE solves, Jacobian evaluations, solves per second,
the final loss and the fitted values of both.

    python benchmarks/bench_fit.py [--out benchmarks/results/fit.md]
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
sys.path.insert(0, str(HERE.parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from neckjax.fit.config import load_config  # noqa: E402
from neckjax.fit.config import build_problem  # noqa: E402
from neckjax.fit.optimize import OptimizerSettings, _Stepper  # noqa: E402
from numpy_model import NumpyNeck  # noqa: E402


def scipy_residuals(problem):
    """r(z) of the same problem with the NumPy RHS and LSODA; counts ODE solves."""
    fe = problem.experiments[0]
    pulse = fe.experiment.pulse
    o = problem.options
    count = {"solves": 0}

    def fun(z):
        params = problem.pmap.params(jnp.asarray(z))
        rhs = NumpyNeck(params, np.asarray(pulse.t), np.asarray(pulse.ax), np.asarray(pulse.az),
                        model=o["model"], law=o["law"], limits=o["limits"])
        sol = solve_ivp(rhs, (0.0, fe.ts[-1]), rhs.y0(), method="LSODA", t_eval=fe.ts,
                        rtol=o["rtol"], atol=o["atol"])
        count["solves"] += 1
        if not sol.success:
            return np.full(problem.n_data + problem.pmap.n_prior, 1e3)
        hx, hz, rot = rhs.head(sol.y.T)
        series = {"head_x": hx, "head_z": hz, "head_rot": rot}
        parts = [np.sqrt(t.weight) * (series[t.response][t.idx] - t.mean) / t.scale
                 for t in fe.targets]
        parts.append(np.asarray(problem.pmap.prior_residuals(jnp.asarray(z))))
        return np.concatenate(parts)

    return fun, count


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "results" / "fit.md")
    ap.add_argument("--max-steps", type=int, default=20)
    args = ap.parse_args(argv)

    cfg = load_config(HERE.parent / "fits" / "synthetic_recovery.toml")
    problem, _ = build_problem(cfg)
    z0 = problem.pmap.z0()
    s = OptimizerSettings(method="lm", max_steps=args.max_steps, rtol=cfg["optimizer"]["rtol"],
                          atol=cfg["optimizer"]["atol"])

    # neckjax: the first run includes compilation; the second reuses the compiled step
    stepper = _Stepper(problem, s)
    t0 = time.perf_counter()
    first = stepper.run(0, z0)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm = stepper.run(0, z0)
    t_warm = time.perf_counter() - t0
    nj_solves = warm.evaluations + warm.jacobians  # loss evaluations + one batched solve per Jacobian
    p = problem.pmap.size

    fun, count = scipy_residuals(problem)
    r_nj = np.asarray(jax.jit(problem.residuals)(jnp.asarray(z0)))
    r_sp = fun(z0)
    agree = float(np.max(np.abs(r_nj - r_sp)))
    scipy_rows = []
    # a scipy user fits the factors themselves (start 1, bounded > 0): finite differences with a
    # relative step; in log space the start z = 0 would make scipy's relative step collapse to eps
    v0 = np.asarray(problem.pmap.flat_values(jnp.asarray(z0)))

    def fun_v(v):
        return fun(np.log(v))

    for label, kw in (("default step", {}), ("diff_step 1e-3", {"diff_step": 1e-3})):
        count["solves"] = 0
        t0 = time.perf_counter()
        ls = least_squares(fun_v, v0, jac="2-point", method="trf", xtol=1e-8, ftol=1e-8,
                           gtol=1e-8, max_nfev=200, bounds=(1e-3, np.inf), **kw)
        t_sp = time.perf_counter() - t0
        v_sp = np.asarray(ls.x)
        scipy_rows.append((label, t_sp, count["solves"], ls.njev, 0.5 * float(np.sum(ls.fun ** 2)),
                           v_sp, ls.nfev, ls.message))
    v_nj = np.asarray(problem.pmap.flat_values(jnp.asarray(warm.z)))
    t_sp = scipy_rows[-1][1]

    lines = [
        "# Fit cost: neckjax LM vs scipy least_squares (`benchmarks/bench_fit.py`)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"({jax.default_backend()}); problem `fits/synthetic_recovery.toml` ({problem.n_data} "
        f"residuals, {p} parameters, rtol {problem.options['rtol']:g}, atol "
        f"{problem.options['atol']:g}); start = thesis values.", "",
        f"Residuals of the two implementations at the start agree to {agree:.2e} (SD units).", "",
        "| fitter | wall [s] | ODE solves | Jacobians | solves/s | final loss | "
        + " | ".join(problem.pmap.labels) + " |",
        "|---|---:|---:|---:|---:|---:|" + "---:|" * p,
        f"| neckjax LM, first run (incl. compile) | {t_first:.1f} | {first.evaluations + first.jacobians} | "
        f"{first.jacobians} | {(first.evaluations + first.jacobians) / t_first:.2f} | "
        f"{first.loss:.4f} | " + " | ".join(f"{x:.4f}" for x in np.asarray(
            problem.pmap.flat_values(jnp.asarray(first.z)))) + " |",
        f"| neckjax LM, compiled | {t_warm:.1f} | {nj_solves} | {warm.jacobians} | "
        f"{nj_solves / t_warm:.2f} | {warm.loss:.4f} | " + " | ".join(f"{x:.4f}" for x in v_nj) + " |",
        *[f"| scipy least_squares (trf, 2-point FD, {lab}) + LSODA | {t:.1f} | {ns} | {nj} | "
          f"{ns / t:.2f} | {lo:.4f} | " + " | ".join(f"{x:.4f}" for x in v) + " |"
          for lab, t, ns, nj, lo, v, _, _ in scipy_rows],
        "",
        f"Ratio (scipy / neckjax compiled): {t_sp / t_warm:.2f}x; including neckjax's compile: "
        f"{t_sp / t_first:.2f}x. A neckjax Jacobian is one forward solve carrying {p} tangents; a "
        f"finite-difference Jacobian is {p} extra solves. neckjax steps: {warm.steps} "
        f"({warm.message}); scipy: "
        + "; ".join(f"{lab}: {nf} residual evaluations ({msg})" for lab, _, _, _, _, _, nf, msg
                    in scipy_rows) + ".",
        "scipy fits the factors (start 1, bounds > 0); its default finite-difference step is √eps"
        " relative (~1.5e-8), where the adaptive solver's noise can spoil the differences; the"
        " ratio uses the tuned `diff_step = 1e-3` (last row).",
        "Truth: A_ext x1.5, c_rot x0.7.",
    ]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
