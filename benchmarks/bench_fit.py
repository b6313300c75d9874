"""Cost of a fit: neckjax (optimistix LM, forward-mode Jacobians through diffrax) against what a
scipy user would write (``scipy.optimize.least_squares`` with finite-difference Jacobians on the
NumPy right-hand side of ``numpy_model.py`` integrated by ``solve_ivp``/LSODA) and against
``least_squares`` with CasADi CVODES and forward sensitivities (the exact Jacobian of the
discretised solution; ``casadi_model.py``, generated C with gcc -O2 when a compiler is present),
same problem, same data, same solver tolerances, same start. The CasADi row needs
``pip install neckjax[bench]`` and is skipped with a message without casadi.

Problem: ``fits/synthetic_recovery.toml`` (32 km/h rear input without T1 rotation, which the NumPy
model lacks; 2 free parameters; truth A_ext x1.5, c_rot x0.7; 2 % noise). Reported: wall time
(neckjax with and without the one-off compile; CasADi's build/compile separately), ODE solves,
Jacobian evaluations, solves per second, the final loss and the fitted values.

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
from neckjax.fit.optimize import OptimizerSettings, Stepper  # noqa: E402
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


def casadi_residuals(problem):
    """r(v) and J(v) = dr/dv of the same problem on CasADi CVODES; v = the scale factors.

    r uses a plain CVODES solve, J one solve with forward sensitivities for the p factors (exact
    chain rule through the head kinematics). Counts plain and sensitivity solves.
    """
    from casadi_model import CasadiNeck

    fe = problem.experiments[0]
    pulse = fe.experiment.pulse
    o = problem.options
    pmap = problem.pmap
    for g in pmap.groups:
        if not (g.scale and g.size == 1 and len(g.joints) == 8 and g.name not in ("head_mass", "mass")):
            raise ValueError(f"bench_fit CasADi row: parameter {g.labels()} must be a shared factor on all joints")
    z0 = pmap.z0()
    nominal = pmap.params(jnp.asarray(z0))  # the start: nominal values x start factors
    v_start = np.asarray(pmap.flat_values(jnp.asarray(z0)))
    d = pulse.samples()
    t0 = time.perf_counter()
    cm = CasadiNeck(nominal, d["t"], d["ax"], d["az"], ts=np.asarray(fe.ts), kinks=np.asarray(pulse.kinks),
                    model=o["model"], law=o["law"], limits=o["limits"], free=[g.name for g in pmap.groups],
                    rtol=o["rtol"], atol=o["atol"])
    cm.sens_function()
    build = time.perf_counter() - t0
    count = {"solves": 0, "sens_solves": 0}

    def series(Y):
        hx, hz, rot = cm.head(Y)
        return {"head_x": hx, "head_z": hz, "head_rot": rot}

    def prior(v):
        z = jnp.log(jnp.asarray(v))
        r = np.asarray(pmap.prior_residuals(z))
        if r.size == 0:
            return r, np.zeros((0, v.size))
        jz = np.asarray(jax.jacfwd(pmap.prior_residuals)(z))
        return r, jz / np.asarray(v)[None, :]  # dz/dv = 1/v (log transform, no bounds)

    def fun(v):
        count["solves"] += 1
        s_ = series(cm.simulate(np.asarray(v) / v_start))
        parts = [np.sqrt(t.weight) * (s_[t.response][t.idx] - t.mean) / t.scale for t in fe.targets]
        parts.append(prior(np.asarray(v))[0])
        return np.concatenate(parts)

    def jac(v):
        count["sens_solves"] += 1
        Y, J = cm.simulate_sens(np.asarray(v) / v_start)
        dx, dz, drot = cm.head_sens(Y, J)
        ds = {"head_x": dx, "head_z": dz, "head_rot": drot}
        parts = [np.sqrt(t.weight) * ds[t.response][t.idx] / t.scale[:, None] for t in fe.targets]
        parts.append(prior(np.asarray(v))[1])
        return np.concatenate(parts) / v_start[None, :]

    return fun, jac, count, build, cm.compiled


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "results" / "fit.md")
    ap.add_argument("--max-steps", type=int, default=20)
    ap.add_argument("--only-casadi", action="store_true",
                    help="check the CasADi fitter alone (no neckjax / FD rows; prints, writes nothing)")
    args = ap.parse_args(argv)

    cfg = load_config(HERE.parent / "fits" / "synthetic_recovery.toml")
    problem, _ = build_problem(cfg)
    z0 = problem.pmap.z0()
    s = OptimizerSettings(method="lm", max_steps=args.max_steps, rtol=cfg["optimizer"]["rtol"],
                          atol=cfg["optimizer"]["atol"])

    if args.only_casadi:
        v0 = np.asarray(problem.pmap.flat_values(jnp.asarray(z0)))
        cfun, cjac, ccount, cbuild, ccompiled = casadi_residuals(problem)
        r_sp = scipy_residuals(problem)[0](np.log(v0))
        print(f"build {cbuild:.1f} s (compiled {ccompiled}); residuals vs NumPy/LSODA "
              f"{np.max(np.abs(cfun(v0) - r_sp)):.2e}")
        J = cjac(v0)
        h = 1e-3
        fd = np.stack([(cfun(v0 + h * e) - cfun(v0 - h * e)) / (2 * h) for e in np.eye(v0.size)], 1)
        print("J vs central FD (rel.):", np.max(np.abs(J - fd)) / np.max(np.abs(fd)))
        t0 = time.perf_counter()
        ls = least_squares(cfun, v0, jac=cjac, method="trf", xtol=1e-8, ftol=1e-8, gtol=1e-8,
                           max_nfev=200, bounds=(1e-3, np.inf))
        print(f"fit {time.perf_counter() - t0:.2f} s, {ccount}, loss {0.5 * np.sum(ls.fun**2):.4f}, "
              f"x {ls.x}, {ls.message}")
        return

    # neckjax: the first run includes compilation; the second reuses the compiled step
    stepper = Stepper(problem, s)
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

    # scipy least_squares + CasADi CVODES with forward sensitivities (exact Jacobian)
    cas = None
    try:
        import casadi  # noqa: F401
    except ImportError:
        cas_note = "CasADi row skipped: casadi is not installed (pip install 'neckjax[bench]')."
    else:
        cfun, cjac, ccount, cbuild, ccompiled = casadi_residuals(problem)
        cfun(v0)  # untimed: first call (loads the compiled code)
        cjac(v0)
        agree_c = float(np.max(np.abs(cfun(v0) - r_sp)))
        ccount.update(solves=0, sens_solves=0)
        t0 = time.perf_counter()
        ls = least_squares(cfun, v0, jac=cjac, method="trf", xtol=1e-8, ftol=1e-8, gtol=1e-8,
                           max_nfev=200, bounds=(1e-3, np.inf))
        t_c = time.perf_counter() - t0
        cas = (t_c, ccount["solves"], ccount["sens_solves"], 0.5 * float(np.sum(ls.fun ** 2)),
               np.asarray(ls.x), ls.nfev, ls.message, cbuild, ccompiled, agree_c)
        cas_note = (f"CasADi: residuals at the start agree with the NumPy/LSODA ones to {agree_c:.2e} "
                    f"(SD units); integrator build {'+ C generation + gcc -O2 ' if ccompiled else '(SX VM) '}"
                    f"{cbuild:.1f} s, not in the wall time; {ls.nfev} residual evaluations, {ls.njev} "
                    f"Jacobians ({ls.message}). 'ODE solves' counts plain solves + sensitivity solves.")

    lines = [
        "# Fit cost: neckjax LM vs scipy least_squares (`benchmarks/bench_fit.py`)", "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs (shared: other jobs running, load "
        f"{os.getloadavg()[0]:.1f} at the end), jax {jax.__version__} "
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
    ]
    if cas is not None:
        t_c, ns_c, nsens_c, lo_c, v_c = cas[:5]
        lines.append(
            f"| scipy least_squares (trf, exact J) + CasADi CVODES {'(C)' if cas[8] else '(SX VM)'} "
            f"+ fwd sens. | {t_c:.2f} | {ns_c} + {nsens_c} sens. | {nsens_c} | {(ns_c + nsens_c) / t_c:.2f} | "
            f"{lo_c:.4f} | " + " | ".join(f"{x:.4f}" for x in v_c) + " |")
    lines += [
        "",
        f"Ratio (scipy FD / neckjax compiled): {t_sp / t_warm:.2f}x; including neckjax's compile: "
        f"{t_sp / t_first:.2f}x."
        + (f" CasADi + sensitivities / neckjax compiled: {cas[0] / t_warm:.3f} (neckjax takes "
           f"{t_warm / cas[0]:.1f}x the wall time)." if cas is not None else "")
        + f" A neckjax Jacobian is one forward solve carrying {p} tangents; a "
        f"finite-difference Jacobian is {p} extra solves; a CVODES Jacobian is one solve with {p} "
        f"sensitivity systems. neckjax steps: {warm.steps} "
        f"({warm.message}); scipy: "
        + "; ".join(f"{lab}: {nf} residual evaluations ({msg})" for lab, _, _, _, _, _, nf, msg
                    in scipy_rows) + ".",
        cas_note,
        "scipy fits the factors (start 1, bounds > 0); its default finite-difference step is √eps"
        " relative (~1.5e-8), where the adaptive solver's noise can spoil the differences; the"
        " ratio uses the tuned `diff_step = 1e-3` (last FD row).",
        "Truth: A_ext x1.5, c_rot x0.7.",
    ]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, args.out)
    print(text)


if __name__ == "__main__":
    main()
