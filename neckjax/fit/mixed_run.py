"""Run a mixed-effects fit and write the identified population (``neckjax fit MIXED.toml --out DIR``).

Outputs in ``DIR`` (each written atomically):

``population.json``  the identified population: fixed effects (population values with SEs and 95 %
                     intervals, bound flags), random effects (SDs with SEs, correlations, the
                     distribution of each), residual SDs and AR(1) correlation, EBEs and shrinkage,
                     identifiability flags and dropped random effects, per-volunteer coverage, the
                     ISO/TS 18571 ratings of the population mean, the predictive-check summary and
                     ``draws``: population parameters drawn from their approximate posterior
                     (``neckjax population`` with ``[population] from = ".../population.json"``)
``params.json``      the population-mean parameter set (``neckjax simulate --params``)
``ebes.csv``         per subject and random effect: the EBE (z units) and the parameter value
``coverage.csv``     per subject and channel: fraction of samples inside the ±1 SD corridor, the
                     subject on their own input with their own EBEs, and their measured curve
``vpc.png``          the predictive 5-95 % band of ``vpc_subjects`` virtual subjects on the mean
                     input, against the volunteers' curves; ``history.csv``: OFV per iteration
``report.md``        the same, readable; ``summary.json``: metadata, counts and wall times
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from neckjax.core.atomic import Outputs, check_out_dir

__all__ = ["run_mixed", "supported"]

Z95 = 1.959963984540054
#: a fixed effect with SE above this in z (a factor e³ ≈ 20 for log parameters) is "undetermined":
#: reported so, and held at its estimate in the posterior draws
SE_Z_UNDETERMINED = 3.0


def supported(fit, labels, shrink, *, omega_min, rse_max, shrinkage_max) -> list[dict]:
    """Identifiability of each random effect: ω, SE(log ω), shrinkage and a reason it is not
    supported ("" if it is): ω below ``omega_min`` (z units), SE(log ω) above ``rse_max`` or
    undetermined, or the EBEs' shrinkage ``shrink[j]`` above ``shrinkage_max`` (the subjects'
    data do not tell their values apart, however large ω comes out)."""
    out = []
    for j, lab in enumerate(labels):
        omega = math.exp(float(fit.theta[j]))
        se = math.sqrt(fit.cov_theta[j, j]) if np.isfinite(fit.cov_theta[j, j]) else math.nan
        sh = float(shrink[j])
        why = ""
        if omega < omega_min:
            why = f"omega {omega:.3g} < omega_min {omega_min:g}: no between-subject variation seen"
        elif not np.isfinite(se):
            why = "SE(log omega) undetermined (singular information)"
        elif se > rse_max:
            why = f"SE(log omega) {se:.3g} > rse_max {rse_max:g}"
        elif not sh <= shrinkage_max:
            why = (f"shrinkage {sh:.2f} > shrinkage_max {shrinkage_max:g}: the subjects' data do "
                   "not determine their own values")
        out.append({"name": lab, "omega": omega, "se_log_omega": se, "shrinkage": sh,
                    "reason": why})
    return out


def _fit(sp, cfg, ridx, beta0, log, *, b0=None, theta0=None):
    from neckjax.fit.mixed import fit_mixed

    m = cfg.mixed
    return fit_mixed(sp.jac_fn, sp.data, ridx, beta0, prior=sp.prior,
                     full=m["covariance"] == "full", ar1=m["residual"] == "ar1",
                     omega0=m["omega0"], max_outer=m["max_outer"], pnls_steps=m["pnls_steps"],
                     ofv_tol=m["ofv_tol"], tol=m["theta_tol"], pnls_rtol=m["pnls_rtol"],
                     fwd_fn=sp.fwd_fn, b0=b0, theta0=theta0, log=log, verbose=True)


def _warm_start(fit, vp, keep):
    """EBEs and variance parameters of ``fit`` restricted to the kept random effects (indices
    ``keep`` into its q): the refit after a drop starts where the last fit ended."""
    if vp.full:
        return fit.b[:, keep], None  # the correlation factor does not restrict entry-wise
    q = vp.q
    theta = np.concatenate([fit.theta[keep], fit.theta[q:]])
    return fit.b[:, keep], theta


def run_mixed(cfg, out_dir, *, log=print) -> dict:
    """Fit the mixed config ``cfg`` (:func:`neckjax.fit.mixed_problem.load_mixed`) into ``out_dir``."""
    from neckjax.fit.mixed import VarParams, shrinkage
    from neckjax.fit.mixed_problem import SubjectProblem

    t0 = time.perf_counter()
    folder = check_out_dir(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    out = Outputs(folder, "fit")
    sp = SubjectProblem(cfg)
    labels = sp.labels
    random = list(cfg.mixed["random"])
    log(f"mixed fit {cfg.name}: {len(labels)} fixed effects, random effects on {random}, "
        f"{sp.n_subjects} subjects x {sp.data.y.shape[1]} points")
    beta0 = np.asarray(sp.pmap.z0(), float)
    fit = _fit(sp, cfg, [labels.index(r) for r in random], beta0, log)
    stages = [fit]  # the first fit and each refit after a drop
    dropped = []
    while True:
        vp = VarParams(len(random), len(sp.data.channels), cfg.mixed["covariance"] == "full",
                       cfg.mixed["residual"] == "ar1")
        flags = supported(fit, random, shrinkage(fit, vp), omega_min=cfg.mixed["omega_min"],
                          rse_max=cfg.mixed["rse_max"], shrinkage_max=cfg.mixed["shrinkage_max"])
        bad = [f for f in flags if f["reason"]]
        if not (cfg.mixed["drop_unsupported"] and bad and len(bad) < len(random)):
            break
        for f in bad:
            log(f"mixed: random effect {f['name']} not supported ({f['reason']}): refit without it")
            dropped.append(f)
        keep = [j for j, r in enumerate(random) if r not in {f["name"] for f in bad}]
        b0, theta0 = _warm_start(fit, vp, keep)
        random = [random[j] for j in keep]
        fit = _fit(sp, cfg, [labels.index(r) for r in random], fit.beta, log, b0=b0,
                   theta0=theta0)
        stages.append(fit)
    t_fit = time.perf_counter() - t0
    ridx = [labels.index(r) for r in random]
    pop = _population(sp, cfg, fit, vp, ridx, random, flags, dropped, shrinkage(fit, vp))
    t1 = time.perf_counter()
    from neckjax.fit.mixed_checks import coverage, iso_mean, predictive_check

    cov_rows = coverage(sp, fit, ridx)
    pop["coverage"] = _coverage_summary(cov_rows)
    pop["iso18571_population_mean"] = iso_mean(sp, fit.beta)
    vpc = predictive_check(sp, fit, vp, ridx, n=cfg.mixed["vpc_subjects"], seed=cfg.mixed["seed"],
                           out=out, log=log)
    pop["predictive_check"] = vpc
    t_checks = time.perf_counter() - t1
    out.write_json("population.json", pop)
    from neckjax.model.params import save_params
    from neckjax.simulation import records

    mean = sp.pmap.compiled("params")(jnp.asarray(fit.beta))
    save_params(mean, out / "params.json", run=records.block(
        command="fit", source=str(cfg.source), plane=mean.plane, config=cfg.fit.run))
    _csv(out, "ebes.csv", ["subject", "random_effect", "eta", "value"],
         [[s, r["name"], r["eta"], r["value"]] for s, rows in pop["ebes"].items() for r in rows])
    cov_cols = ["subject", "channel", "fit_within_sd", "model_in_corridor", "measured_in_corridor"]
    _csv(out, "coverage.csv", cov_cols, [[r[c] for c in cov_cols] for r in cov_rows])
    hist_cols = ["outer", "ofv", "lme", "pnls_cost", "max_dtheta", "jacobians", "forward_solves",
                 "pnls_accepted", "pnls_stalled"]
    _csv(out, "history.csv", ["stage"] + hist_cols,
         [[k] + [h[c] for c in hist_cols] for k, st in enumerate(stages) for h in st.history])
    n_jac = sum(st.jacobians for st in stages)
    n_fwd = sum(st.forward_solves for st in stages)
    summary = {"fit": cfg.name, "config": cfg.source, "config_hash": cfg.hash, "kind": "mixed",
               "method": "FOCE (Lindstrom-Bates: PNLS + LME), Laplace OFV",
               "ofv": fit.ofv, "converged": fit.converged,
               "iterations": sum(len(st.history) for st in stages),
               "counts": {"jacobians": n_jac, "forward_solves": n_fwd, "stages": len(stages),
                          "subjects": sp.n_subjects, "ode_solves": (n_jac + n_fwd) * sp.n_subjects},
               "wall_s": {"fit": t_fit, "checks": t_checks, "total": time.perf_counter() - t0},
               "at_bound": [p["name"] for p in pop["fixed_effects"] if p["at_bound"]],
               "undetermined": [p["name"] for p in pop["fixed_effects"] if not p["determined"]],
               "dropped_random_effects": [d["name"] for d in dropped],
               "coverage": pop["coverage"], "iso18571_population_mean":
                   pop["iso18571_population_mean"], "predictive_check": vpc}
    out.write_text("report.md", _report(pop, summary))
    out.finish(summary, "summary.json")
    log(f"mixed fit: OFV {fit.ofv:.6g}; outputs in {folder}")
    return summary


def _csv(out, name, header, rows):
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([f"{x:.10g}" if isinstance(x, float) else x for x in r])
    out.write_text(name, buf.getvalue())


def serial_inflation(sp, fit, vp) -> tuple[float, float]:
    """(ρ, c): pooled lag-1 autocorrelation of the normalised residuals at the EBEs (per subject
    and channel curve) and the AR(1) variance inflation c = (1 + ρ)/(1 − ρ), ρ clipped to
    [0, 0.98] (as :mod:`neckjax.fit.uncertainty`); with ``residual = "iid"`` the SEs of the fixed
    effects and residual SDs are multiplied by √c (``se``; ``se_iid`` without)."""
    _, _, log_sigma, _ = vp.split(jnp.asarray(fit.theta))
    e = (sp.data.y - fit.f) / np.exp(np.asarray(log_sigma))[sp.data.channel]
    num = den = 0.0
    for c in range(len(sp.data.channels)):
        x = e[:, sp.data.channel == c]
        x = x - x.mean(axis=1, keepdims=True)
        num += float(np.sum(x[:, 1:] * x[:, :-1]))
        den += float(np.sum(x * x))
    rho = num / den if den > 0 else 0.0
    r = min(max(rho, 0.0), 0.98)
    return rho, (1.0 + r) / (1.0 - r) if not vp.ar1 else 1.0


def _population(sp, cfg, fit, vp, ridx, random, flags, dropped, shrink) -> dict:
    """The population file's content (see the module docstring)."""
    pmap = sp.pmap
    rho_res, infl = serial_inflation(sp, fit, vp)
    se_iid = np.sqrt(np.maximum(np.diag(fit.cov_beta), 0.0))
    se_z = se_iid * math.sqrt(infl)
    desc = pmap.describe(fit.beta)
    groups = [g for g in pmap.groups for _ in g.labels()]
    entries = [lab for g in pmap.groups for lab in g.labels()]
    fixed = []
    for k, (d, g) in enumerate(zip(desc, groups)):
        values = pmap.compiled("flat_values")
        lo, hi = (np.asarray(values(jnp.asarray(fit.beta + s * Z95 * se_z[k]
                                                * np.eye(len(desc))[k])))[k]
                  for s in (-1.0, 1.0))
        dv = float(pmap.value_jacobian(fit.beta)[k])
        fixed.append({"name": entries[k], "field": g.name, "joints": list(g.joints),
                      "scale": g.scale, "transform": g.transform, "unit": d["unit"],
                      "nominal": d["nominal"], "value": d["value"], "z": float(fit.beta[k]),
                      "se_z": float(se_z[k]), "se": abs(dv) * float(se_z[k]),
                      "se_iid": abs(dv) * float(se_iid[k]),
                      "ci95": sorted([float(lo), float(hi)]), "at_bound": d["at_bound"],
                      "determined": bool(se_z[k] < SE_Z_UNDETERMINED),
                      "bounds": list(g.bounds) if g.bounds else None,
                      "random_effect": entries[k] in random})
    q = len(ridx)
    L = np.asarray(_chol(vp, fit.theta))
    Om = L @ L.T
    sd = np.sqrt(np.diag(Om))
    corr = Om / np.outer(sd, sd)
    re = []
    for j, lab in enumerate(random):
        g = groups[ridx[j]]
        se = flags[j]["se_log_omega"]
        re.append({"name": lab, "distribution": "lognormal" if g.transform == "log" else "normal",
                   "omega": float(sd[j]), "se_omega": float(sd[j] * se) if np.isfinite(se) else None,
                   "ci95": [float(sd[j] * math.exp(-Z95 * se)), float(sd[j] * math.exp(Z95 * se))]
                   if np.isfinite(se) else None,
                   "shrinkage": float(shrink[j]), "supported": not flags[j]["reason"],
                   "flag": flags[j]["reason"]})
    _, _, log_sigma, rho = vp.split(jnp.asarray(fit.theta))
    nsd = np.sqrt(np.maximum(np.diag(fit.cov_theta), 0.0))
    residual = []
    for c, name in enumerate(sp.data.channels):
        k = q + vp.n_corr + c
        tg = sp.targets[c]
        residual.append({"channel": name, "sigma": float(np.exp(log_sigma[c])),
                         "se": float(np.exp(log_sigma[c]) * nsd[k] * math.sqrt(infl)),
                         "unit": tg.unit})
    ebes = {}
    for i, sid in enumerate(sp.subjects):
        phi = fit.beta.copy()
        phi[ridx] += fit.b[i]
        vals = np.asarray(pmap.compiled("flat_values")(jnp.asarray(phi)))
        ebes[sid] = [{"name": lab, "eta": float(fit.b[i, j]), "value": float(vals[ridx[j]])}
                     for j, lab in enumerate(random)]
    return {"format": "neckjax-population-1", "fit": cfg.name, "config": cfg.source,
            "config_hash": cfg.hash, "method": "FOCE (Lindstrom-Bates), Laplace approximation",
            "ofv": fit.ofv, "converged": fit.converged, "subjects": list(sp.subjects),
            "nominal": cfg.fit["model"]["params"], "run": dataclasses.asdict(cfg.fit.run),
            "fixed_effects": fixed, "random_effects": re,
            "correlation": corr.tolist(), "residual": residual,
            "residual_ar1_rho": float(rho) if vp.ar1 else None,
            "residual_lag1_autocorrelation": rho_res, "se_inflation": infl,
            "dropped_random_effects": dropped, "ebes": ebes,
            "draws": _draws(pmap, fit, vp, random, ridx, cfg.mixed["posterior_draws"],
                            cfg.mixed["seed"], infl)}


def _chol(vp, theta):
    from neckjax.fit.mixed import omega_cholesky

    return omega_cholesky(vp, jnp.asarray(theta))


def _draws(pmap, fit, vp, random, ridx, n, seed, inflation=1.0) -> list[dict]:
    """Population parameters (fixed-effect values, Ω) drawn from N(estimate, covariance): the
    identification uncertainty, for the population study. Variance parameters without an SE are
    held at their estimate."""
    rng = np.random.default_rng(seed)
    p, q = fit.beta.size, len(ridx)
    Cb = 0.5 * (fit.cov_beta + fit.cov_beta.T) * inflation
    Cb = np.where(np.isfinite(Cb), Cb, 0.0)
    loose = ~(np.sqrt(np.maximum(np.diag(Cb), 0.0)) < SE_Z_UNDETERMINED)
    Cb[loose, :] = 0.0  # undetermined entries: held at the estimate
    Cb[:, loose] = 0.0
    Ct = np.where(np.isfinite(fit.cov_theta), fit.cov_theta, 0.0)
    Ct = 0.5 * (Ct + Ct.T)
    out = []
    for _ in range(n):
        beta = rng.multivariate_normal(fit.beta, Cb, method="eigh")
        theta = rng.multivariate_normal(fit.theta, Ct, method="eigh")
        vals = np.asarray(pmap.compiled("flat_values")(jnp.asarray(beta)))
        L = np.asarray(_chol(vp, theta))
        out.append({"fixed": [float(v) for v in vals], "omega_cholesky": L.tolist()})
    return out


def _coverage_summary(rows) -> dict:
    """Per channel: mean and minimum over the subjects of each coverage fraction
    (:func:`neckjax.fit.mixed_checks.coverage`); NaN where a subject's solve failed."""
    out = {}
    for c in dict.fromkeys(r["channel"] for r in rows):
        d = {}
        for key in ("fit_within_sd", "model_in_corridor", "measured_in_corridor"):
            v = np.array([r[key] for r in rows if r["channel"] == c], float)
            d[f"{key}_mean"] = float(np.mean(v))
            d[f"{key}_min"] = float(np.min(v))
        out[c] = d
    return out


def _report(pop, s) -> str:
    lines = [f"# Mixed-effects fit {s['fit']}", "", f"Config `{s['config']}` (hash {s['config_hash']}); "
             f"{s['method']}; OFV (-2 log L) {s['ofv']:.6g}; converged: {s['converged']} after "
             f"{s['iterations']} iterations, {s['counts']['jacobians']} batched Jacobians; wall "
             f"{s['wall_s']['total']:.0f} s.", "", "## Fixed effects (population values)", "",
             "| parameter | unit | nominal | value | SE | 95 % interval | at bound |",
             "|---|---|---:|---:|---:|---|---|"]
    for p in pop["fixed_effects"]:
        lines.append(f"| {p['name']} | {p['unit']} | {p['nominal']:.4g} | {p['value']:.4g} | "
                     f"{p['se']:.3g} | [{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}] | "
                     f"{p['at_bound'] or ''} |")
    lines += ["", "## Random effects (between-subject SDs, z units)", "",
              "| parameter | distribution | omega | SE | shrinkage | supported |",
              "|---|---|---:|---:|---:|---|"]
    for r in pop["random_effects"]:
        se = "" if r["se_omega"] is None else f"{r['se_omega']:.3g}"
        lines.append(f"| {r['name']} | {r['distribution']} | {r['omega']:.3g} | {se} | "
                     f"{r['shrinkage']:.2f} | {'yes' if r['supported'] else 'NO: ' + r['flag']} |")
    for d in pop["dropped_random_effects"]:
        lines.append(f"| {d['name']} | dropped | {d['omega']:.3g} | | | NO: {d['reason']} |")
    lines += ["", "## Residual error", "", "| channel | SD | SE | unit |", "|---|---:|---:|---|"]
    for r in pop["residual"]:
        lines.append(f"| {r['channel']} | {r['sigma']:.4g} | {r['se']:.2g} | {r['unit']} |")
    if pop["residual_ar1_rho"] is not None:
        lines.append(f"\nLag-1 residual correlation rho = {pop['residual_ar1_rho']:.3f}.")
    else:
        lines.append(f"\nResiduals iid in the likelihood; their lag-1 autocorrelation "
                     f"{pop['residual_lag1_autocorrelation']:.3f} inflates the SEs of the fixed "
                     f"effects and residual SDs by {math.sqrt(pop['se_inflation']):.2f} (se_iid "
                     "in population.json without).")
    lines += ["", "## Checks", "", "Each volunteer on their own input with their own EBEs, "
              "mean and minimum over the volunteers. *Individual fit*: fraction of the measured "
              "samples within +-1 corridor SD of the model (|y_model - y_measured| <= SD(t)). "
              "*Model in corridor*: fraction of the model's samples inside the +-1 SD corridor. "
              "Baseline of both: the measured curves inside the corridor (the corridor mean as "
              "every volunteer's prediction).", "",
              "| channel | individual fit (mean, min) | model in corridor (mean, min) | "
              "baseline: measured in corridor (mean, min) | ISO/TS 18571 population mean |",
              "|---|---:|---:|---:|---:|"]
    for c, v in pop["coverage"].items():
        iso = pop["iso18571_population_mean"].get(c, math.nan)
        lines.append(" | ".join([f"| {c}"] + [
            f"{v[k + '_mean']:.2f}, {v[k + '_min']:.2f}"
            for k in ("fit_within_sd", "model_in_corridor", "measured_in_corridor")])
            + f" | {iso:.3f} |")
    vpc = pop["predictive_check"]
    lines += ["", f"Predictive check: {vpc['n']} virtual subjects on the mean input; fraction of "
              "the volunteers' samples inside the 5-95 % band: "
              + ", ".join(f"{c} {v:.2f}" for c, v in vpc["inside_band_with_residual"].items())
              + " (with residual error); "
              + ", ".join(f"{c} {v:.2f}" for c, v in vpc["inside_band_structural"].items())
              + " (between-subject variation only).", ""]
    if s["at_bound"]:
        lines.append(f"**On a bound**: {', '.join(s['at_bound'])}.")
    if s["undetermined"]:
        lines.append(f"**Not determined by the data** (SE > {SE_Z_UNDETERMINED:g} in z; held at "
                     f"the estimate in the draws): {', '.join(s['undetermined'])}.")
    return "\n".join(lines) + "\n"
