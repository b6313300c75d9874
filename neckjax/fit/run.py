"""Run a fit end to end and write its outputs (``neckjax fit CONFIG --out DIR``).

Outputs in ``DIR`` (each written atomically):

``params.json``         the fitted parameter set (``neckjax simulate --params``)
``parameters.csv``      free entries: nominal, fitted, SE (AR(1)-corrected and iid), 95 % interval
``values.csv``          every changed field per joint: thesis value vs fitted value, with units
``history.csv``         loss per optimiser step and start; ``starts.csv``: one row per start
``rating.csv``          ISO/TS 18571 per channel before/after (static fits: RMS error [deg])
``uncertainty.json``    covariance analysis (:mod:`neckjax.fit.uncertainty`), ``correlation.png``
``overlay_*.png``       corridors, subjects, thesis and fitted responses (static: moment-angle)
``profile_*.csv/png``   profile likelihoods (``--profile NAME`` or ``[uncertainty] profile``)
``summary.json``        metadata: config hash, versions, seeds, wall time, simulation counts
``report.md``           the same, readable
``checkpoint.json``     finished starts, the current start's history and optimiser state; a rerun
                        resumes from it exactly (and ``summary.json``/``report.md`` say so)

``summary.json`` lists every file the run wrote (``manifest``, checkpoint excepted); a rerun into the
same folder removes the files an earlier fit listed there and did not write again (e.g. the plots
of a profile no longer asked for).
"""

from __future__ import annotations

import csv
import io
import math
import platform
import time

import jax.numpy as jnp
import numpy as np

from neckjax.core.atomic import savefig, write_json, write_text

__all__ = ["run_fit"]


def _csv(path, header, rows):
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([f"{x:.10g}" if isinstance(x, float) else x for x in r])
    write_text(path, buf.getvalue())


def _versions():
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("neckjax", "jax", "jaxlib", "diffrax", "equinox", "optimistix", "optax", "numpy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def run_fit(cfg, out_dir, *, profile=(), progress=True, log=print, max_steps=None,
            n_starts=None) -> dict:
    """Fit ``cfg`` (a :class:`~neckjax.fit.config.FitConfig`) and write the outputs to ``out_dir``.

    ``profile`` adds parameter names to profile; ``max_steps``/``n_starts`` override the config
    (the override is part of the run's fingerprint, so a checkpoint of another setting is refused).
    """
    from neckjax.fit.config import build_problem
    from neckjax.fit.optimize import OptimizerSettings, best_of, run_multistart, start_points
    from neckjax.fit.uncertainty import analyse
    from neckjax.fit.uncertainty import profile as profile_fn
    from neckjax.model.params import save_params

    from neckjax.core.atomic import Outputs, check_out_dir

    t_start = time.perf_counter()
    folder = check_out_dir(out_dir)
    o = dict(cfg["optimizer"])
    if max_steps is not None:
        o["max_steps"] = int(max_steps)
    ms = dict(cfg["multistart"])
    if n_starts is not None:
        ms["n"] = int(n_starts)
    profiles = list(dict.fromkeys(list(cfg["uncertainty"]["profile"]) + list(profile or ())))
    problem, info = build_problem(cfg)
    pmap = problem.pmap
    for name in profiles:
        if name not in pmap.labels:
            raise ValueError(f"--profile {name!r}: not a free parameter; one of {pmap.labels}")
    settings = OptimizerSettings(**o)
    fingerprint = f"{cfg.hash}:{settings.max_steps}:{ms['n']}"
    starts = start_points(pmap, ms["n"], sampler=ms["sampler"], seed=ms["seed"],
                          spread=ms["spread"])
    log(f"fit {cfg.name}: {pmap.size} free parameters, {problem.n_data} data points, "
        f"{len(starts)} start(s), {settings.method}")
    folder.mkdir(parents=True, exist_ok=True)
    out = Outputs(folder, "fit")  # every ``out / name`` below is listed in summary.json's manifest
    results = run_multistart(problem, starts, settings, checkpoint=folder / "checkpoint.json",
                             fingerprint=fingerprint, progress=progress, log=log)
    best = best_of(results)
    z_hat = np.asarray(best.z)
    z0 = pmap.z0()
    t_opt = time.perf_counter() - t_start

    t_unc = time.perf_counter()
    unc = None
    if cfg["uncertainty"]["enabled"]:
        unc = analyse(problem, z_hat)
    prof = []
    for name in profiles:
        if unc is None:
            unc = analyse(problem, z_hat)
        k = pmap.labels.index(name)
        row = unc["parameters"][k]
        prof.append(profile_fn(problem, z_hat, name, se_z=row["se_z"],
                               s2_eff=unc["s2"] * unc["variance_inflation"],
                               points=cfg["uncertainty"]["profile_points"],
                               span=cfg["uncertainty"]["profile_span"], log=log))

    t_unc = time.perf_counter() - t_unc
    fitted = pmap.compiled("params")(jnp.asarray(z_hat))
    save_params(fitted, out / "params.json", run=_run_block(cfg, fitted))
    desc = pmap.describe(z_hat)
    rows = []
    for i, d in enumerate(desc):
        u = unc["parameters"][i] if unc else {}
        rows.append([d["name"], d["unit"], d["nominal"], d["value"], u.get("se", math.nan),
                     u.get("se_iid", math.nan), *(u.get("ci95") or [math.nan, math.nan]),
                     d["at_bound"]])
    _csv(out / "parameters.csv", ["name", "unit", "nominal", "fitted", "se", "se_iid",
                                  "ci95_low", "ci95_high", "at_bound"], rows)
    _write_values(out / "values.csv", pmap.nominal, fitted)
    hist = [[r.start, i, h] for r in results for i, h in enumerate(r.history)]
    _csv(out / "history.csv", ["start", "step", "loss"], hist)
    _csv(out / "starts.csv", ["start", "loss0", "loss", "steps", "converged", "criterion",
                              "message", "grad_norm_scaled", "wall_s"]
         + [f"z:{lab}" for lab in pmap.labels],
         [[r.start, r.loss0, r.loss, r.steps, r.converged, r.criterion, r.message, r.grad_norm,
           r.wall_s, *r.z] for r in results])

    # before / after
    if problem.kind == "dynamic":
        resp0, resp1 = problem.responses(z0), problem.responses(z_hat)
        before, after = problem.iso_ratings(z0, resp0), problem.iso_ratings(z_hat, resp1)
        rating_rows = [[e, c, before[e][c], after[e][c]] for e in after for c in after[e]]
        _csv(out / "rating.csv", ["experiment", "channel", "iso18571_before", "iso18571_after"],
             rating_rows)
        _plot_dynamic(problem, resp0, resp1, out)
        rating_label = "ISO/TS 18571"
    else:
        rating_rows = _static_rms(problem, z0, z_hat)
        _csv(out / "rating.csv", ["experiment", "channel", "rms_deg_before", "rms_deg_after"],
             rating_rows)
        _plot_static(problem, z0, z_hat, out)
        rating_label = "RMS error [deg]"
    if unc is not None:
        write_json(out / "uncertainty.json", unc)
        _plot_correlation(unc, out / "correlation.png")
    for pr in prof:
        safe = _safe(pr["name"])
        _csv(out / f"profile_{safe}.csv", ["z", "value", "loss", "delta_chi2"],
             [[r["z"], r["value"], r["loss"], r["delta_chi2"]] for r in pr["points"]])
        _plot_profile(pr, out / f"profile_{safe}.png")

    subjects = None
    if cfg["validation"]["nbdl_subjects"]:
        from neckjax.fit.validation import nbdl_subject_check

        # on the report responses' program where the fit has the NBDL experiment (no compile of
        # its own: ~5 s of a cold default fit)
        fe = next((fe for fe in getattr(problem, "experiments", ())
                   if fe.experiment.name == "nbdl15g" and fe.experiment.window[1] >= 0.2), None)
        sim = None if fe is None else (
            lambda p, pulse: problem.report_response(p, fe, pulse=pulse))
        subjects = []
        for label, p in (("thesis", pmap.nominal), ("fitted", fitted)):
            for row in nbdl_subject_check(p, simulate=sim, **cfg.run.simulate_kwargs()):
                subjects.append({"params": label, **row})
        _csv(out / "subjects.csv", ["params", "subject", "channel", "fraction_inside", "ok"],
             [[r["params"], r["subject"], r["channel"], r["fraction_inside"], r["ok"]]
              for r in subjects])

    losses = np.array([r.loss for r in results])
    spread = {}
    if len(results) > 1:
        Z = np.array([np.asarray(pmap.compiled("flat_values")(jnp.asarray(r.z))) for r in results])
        good = losses <= losses.min() * 1.01 + 1e-12
        spread = {"loss_min": float(losses.min()), "loss_median": float(np.median(losses)),
                  "loss_max": float(losses.max()),
                  "starts_within_1pct_of_best": int(good.sum()),
                  "value_range_of_those": {lab: [float(Z[good, i].min()), float(Z[good, i].max())]
                                           for i, lab in enumerate(pmap.labels)}}
    n_sims = sum(r.evaluations for r in results)
    n_jac = sum(r.jacobians for r in results)
    fexps = getattr(problem, "experiments", [])
    n_exp = sum(len(fe.subjects) or 1 for fe in fexps) or 1  # solves per evaluation
    subject_inputs = {fe.experiment.name: list(fe.subjects) for fe in fexps if fe.subjects}
    summary = {
        "fit": cfg.name, "config": cfg.source, "config_hash": cfg.hash, "kind": problem.kind,
        "method": settings.method, "max_steps": settings.max_steps, "starts": len(results),
        "seed": ms["seed"], "sampler": ms["sampler"], "n_data": problem.n_data,
        "parameters": desc, "loss_nominal": results[0].loss0, "loss_best": best.loss,
        "best_start": best.start, "converged": best.converged, "message": best.message,
        "criterion": best.criterion, "grad_norm_scaled": best.grad_norm,
        "at_bound": [d["name"] for d in desc if d["at_bound"]],
        "multistart": spread, "rating": {"metric": rating_label, "rows": rating_rows},
        "subject_inputs": subject_inputs,
        "uncertainty": None if unc is None else {
            k: unc[k] for k in ("s2", "lag1_autocorrelation", "variance_inflation",
                                "poorly_determined", "strongly_correlated", "poor_directions")},
        "profiles": [{k: p[k] for k in ("name", "interval95", "open_below", "open_above")}
                     for p in prof],
        "counts": {"loss_or_residual_evaluations": n_sims, "jacobian_or_gradient_evaluations": n_jac,
                   "experiments": n_exp,
                   "ode_solves": (n_sims + n_jac) * n_exp if problem.kind == "dynamic" else 0},
        "wall_s": {"optimisation": t_opt, "uncertainty_and_profiles": t_unc,
                   "total": time.perf_counter() - t_start},
        "versions": _versions(),
        "resumed": [f"start {r.start}: " + r.message.split("; ", 1)[1] for r in results
                    if "; resumed at" in r.message or "; RESTARTED at" in r.message],
    }
    if subjects is not None:
        summary["nbdl_subjects"] = {
            label: {ch: float(np.nanmean([r["fraction_inside"] for r in subjects
                                          if r["params"] == label and r["channel"] == ch]))
                    for ch in dict.fromkeys(r["channel"] for r in subjects)}
            for label in ("thesis", "fitted")}
    if info.get("truth"):
        truth_vals = []
        for d in desc:
            truth_vals.append(_truth_value(cfg, d["name"]))
        summary["truth"] = truth_vals
    summary["run"] = _run_block(cfg, fitted)
    write_text(out / "report.md", _report_md(summary, unc, prof))
    for name in out.finish(summary, "summary.json"):
        log(f"removed {folder / name} (written by an earlier fit, not by this one)")
    log(f"best loss {results[0].loss0:.5g} -> {best.loss:.5g}; outputs in {out}")
    return summary


def _truth_value(cfg, label):
    name = label.split("[")[0]
    for e in cfg["experiments"]:
        if e["name"] == "synthetic" and name in e.get("truth", {}):
            return float(e["truth"][name])
    return 1.0


def _safe(name):
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name).strip("_")


def _write_values(path, nominal, fitted):
    from neckjax.model.params import JOINT_NAMES, RANGES

    rows = []
    for field, (_, _, unit) in RANGES.items():
        a, b = np.atleast_1d(np.asarray(getattr(nominal, field))), np.atleast_1d(
            np.asarray(getattr(fitted, field)))
        for j in range(a.size):
            if not np.isclose(a[j], b[j], rtol=1e-12, atol=0):
                rows.append([field, JOINT_NAMES[j] if a.size > 1 else "", unit, float(a[j]),
                             float(b[j]), float(b[j] / a[j]) if a[j] != 0 else math.nan])
    _csv(path, ["field", "joint", "unit", "thesis", "fitted", "ratio"], rows)


def _static_rms(problem, z0, z_hat):
    rows = []
    for z_label, z in (("before", z0), ("after", z_hat)):
        params = problem.pmap.compiled("params")(jnp.asarray(z))
        for i, c in enumerate(problem.curves):
            err = np.asarray(problem.model_angle(params, c, jnp.asarray(c.moment))) - c.angle
            rms = float(np.sqrt(np.mean(err ** 2)) * 180 / math.pi)
            if z_label == "before":
                rows.append(["nightingale2007", f"{c.level} {c.branch}", rms, math.nan])
            else:
                rows[i][3] = rms
    return rows


def _plot_dynamic(problem, before, after, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from neckjax.experiments.corridor import plot_vs_corridor

    for k, fe in enumerate(problem.experiments):
        chans = list(dict.fromkeys(t.channel for t in fe.targets))
        fig, axes = plt.subplots(1, len(chans), figsize=(4.2 * len(chans), 3.4), squeeze=False)
        for ax, name in zip(axes[0], chans):
            ch = fe.experiment.channel(name)
            models = []
            for label, r in (("thesis", before[k]), ("fitted", after[k])):
                t, y = ch.model_curve(r)
                models.append((label, t, y))
            plot_vs_corridor(ax, ch.corridor, models, subjects=list(ch.subjects) or None,
                             title=ch.label, ylabel=f"{name} [{ch.plot_unit}]",
                             scale=ch.plot_scale)
        fig.suptitle(fe.experiment.title, fontsize=9 if len(chans) == 1 else 11)
        fig.tight_layout()
        savefig(fig, out / f"overlay_{_safe(fe.experiment.name)}.png", dpi=110)
        plt.close(fig)


def _plot_static(problem, z0, z_hat, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(problem.curves)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.2), squeeze=False)
    for ax, c in zip(axes[0], problem.curves):
        Mg = np.linspace(0.0, float(c.moment.max()), 100)
        ax.errorbar(c.moment, np.rad2deg(c.angle), yerr=np.rad2deg(c.scale), fmt="o", color="k",
                    ms=3, label="Nightingale 2007 (avg ± half corridor)")
        for label, z, style in (("thesis", z0, "--"), ("fitted", z_hat, "-")):
            p = problem.pmap.compiled("params")(jnp.asarray(z))
            ax.plot(Mg, np.rad2deg(np.asarray(problem.model_angle(p, c, jnp.asarray(Mg)))), style,
                    label=label)
        ax.set_title(f"{c.level} {c.branch}")
        ax.set_xlabel("moment [N m]")
        ax.set_ylabel("rotation [deg]")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    savefig(fig, out / "overlay_moment_angle.png", dpi=110)
    plt.close(fig)


def _plot_correlation(unc, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    C = np.asarray(unc["correlation"])
    labels = unc["labels"]
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * len(labels), 0.6 + 0.5 * len(labels)))
    im = ax.imshow(C, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    for i in range(len(labels)):
        for j in range(len(labels)):
            ax.text(j, i, f"{C[i, j]:.2f}", ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title("parameter correlation at the optimum")
    fig.tight_layout()
    savefig(fig, path, dpi=110)
    plt.close(fig)


def _plot_profile(pr, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = [r["value"] for r in pr["points"]]
    d = [r["delta_chi2"] for r in pr["points"]]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.plot(v, d, "o-")
    ax.axhline(pr["threshold"], color="r", ls="--", label="95 % (Δχ² = 3.84)")
    ax.set_xlabel(pr["name"])
    ax.set_ylabel("Δχ²")
    ax.legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, path, dpi=110)
    plt.close(fig)


def _report_md(s, unc, prof) -> str:
    L = [f"# Fit `{s['fit']}`", "",
         f"config `{s['config']}` (hash `{s['config_hash']}`), {s['method']}, {s['starts']} "
         f"start(s), {s['n_data']} data points; loss {s['loss_nominal']:.5g} (thesis) → "
         f"{s['loss_best']:.5g} ({s['message']}); wall time {s['wall_s']['total']:.1f} s; "
         f"{s['counts']['loss_or_residual_evaluations']} loss evaluations, "
         f"{s['counts']['jacobian_or_gradient_evaluations']} Jacobian/gradient evaluations.", "",
         "Stopping: " + (f"converged, criterion `{s.get('criterion')}`" if s["converged"] else
                         "**not converged**" + (" (step limit hit)" if s.get("criterion") ==
                                                "max_steps" else ""))
         + f"; scaled gradient norm at the optimum {s.get('grad_norm_scaled', math.nan):.3g}.",
         ""]
    for name, ids in (s.get("subject_inputs") or {}).items():
        L += [f"Residuals of `{name}`: each of the {len(ids)} subjects' own T1 inputs against the "
              f"corridor, weight 1/{len(ids)} each (subjects {', '.join(ids)}); the ISO ratings "
              "below are on the mean input.", ""]
    if s.get("at_bound"):
        L += ["**At a bound** (within 1 % of the transformed range): "
              + ", ".join(s["at_bound"]) + ".", ""]
    L += ["| parameter | unit | thesis | fitted | SE | 95 % interval | bound |",
          "|---|---|---:|---:|---:|---|---|"]
    for i, d in enumerate(s["parameters"]):
        u = unc["parameters"][i] if unc else {}
        ci = u.get("ci95")
        L.append(f"| {d['name']} | {d['unit']} | {d['nominal']:.4g} | {d['value']:.4g} | "
                 f"{u.get('se', math.nan):.3g} | "
                 + (f"[{ci[0]:.4g}, {ci[1]:.4g}]" if ci else "") + f" | {d['at_bound']} |")
    L += ["", f"{s['rating']['metric']} per channel:", "", "| experiment | channel | before | after |",
          "|---|---|---:|---:|"]
    for e, c, b, a in s["rating"]["rows"]:
        L.append(f"| {e} | {c} | {b:.3f} | {a:.3f} |")
    if unc:
        L += ["", f"Residual variance s² = {unc['s2']:.3g}; lag-1 autocorrelation "
              f"{unc['lag1_autocorrelation']:.2f} (variance inflation {unc['variance_inflation']:.1f}"
              " applied to the SEs)."]
        if unc["poorly_determined"]:
            L.append(f"Poorly determined (SE in z > {unc['threshold_sd_z']}): "
                     + ", ".join(unc["poorly_determined"]) + ".")
        for a, b, r in unc["strongly_correlated"]:
            L.append(f"Strongly correlated: {a} and {b} (r = {r:.3f}).")
        for d in unc["poor_directions"]:
            L.append("Undetermined direction (sd_z "
                     + (f"{d['sd_z']:.3g}" if math.isfinite(d["sd_z"]) else "inf") + "): "
                     + ", ".join(f"{k} {v:+.2f}" for k, v in d["loadings"].items()))
    if s.get("nbdl_subjects"):
        L += ["", "Each NBDL volunteer's own T1 input, mean fraction of the 0-200 ms samples inside "
              "the ±1 SD corridor (7 subjects):", "", "| parameters | "
              + " | ".join(s["nbdl_subjects"]["fitted"]) + " |",
              "|---|" + "---:|" * len(s["nbdl_subjects"]["fitted"])]
        for label, d in s["nbdl_subjects"].items():
            L.append(f"| {label} | " + " | ".join(f"{v:.2f}" for v in d.values()) + " |")
    for p in prof:
        iv = p["interval95"]
        L.append(f"Profile {p['name']}: 95 % interval "
                 + (f"[{iv[0]:.4g}, {iv[1]:.4g}]" if iv else "empty")
                 + (" (open below)" if p["open_below"] else "")
                 + (" (open above)" if p["open_above"] else ""))
    if s.get("resumed"):
        L += ["", "Resumed from `checkpoint.json` (the history and the starting loss above are those "
              "of the whole run): " + "; ".join(s["resumed"]) + "."]
    if s.get("multistart"):
        m = s["multistart"]
        L += ["", f"Multistart: loss min {m['loss_min']:.5g}, median {m['loss_median']:.5g}, max "
              f"{m['loss_max']:.5g}; {m['starts_within_1pct_of_best']} start(s) within 1 % of the best."]
    return "\n".join(L) + "\n"


def _run_block(cfg, params) -> dict:
    """The run configuration the fitted set belongs to (``params.json`` "run",
    :mod:`neckjax.simulation.records`): every :class:`~neckjax.simulation.config.RunConfig` field."""
    from neckjax.simulation import records

    return records.block(command="fit", source=str(cfg.source), plane=params.plane, config=cfg.run)
