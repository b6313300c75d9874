"""Checks of an identified population (:mod:`neckjax.fit.mixed_run`).

* :func:`coverage`: each subject simulated on their **own** T1 input with their **own** EBEs, on
  the 0-200 ms samples of the fit's observation grid, per channel, with SD(t) the half-width of
  the experiment's ±1 SD corridor:

  - ``fit_within_sd`` (the individual fit, issue 24's target): the fraction of the subject's
    measured samples within ±SD(t) of the model's prediction, |f_i(t) − y_i(t)| ≤ SD(t);
  - ``model_in_corridor``: the fraction of the model's samples inside the corridor
    (:meth:`~neckjax.experiments.corridor.Corridor.fraction_inside`, as
    :func:`neckjax.fit.validation.nbdl_subject_check` on its 2 ms grid);
  - ``measured_in_corridor``: the fraction of the measured curve inside the corridor. This is the
    baseline of both: the corridor mean taken as every subject's prediction has
    ``fit_within_sd`` = ``model_in_corridor`` = this (the volunteers reach 68-71 %);
* :func:`iso_mean`: ISO/TS 18571 of the population-mean parameters (b = 0) on the mean input;
* :func:`predictive_check`: n virtual subjects b ~ N(0, Ω) on the mean input; the point-wise
  5-95 % band of their responses, without (structural) and with the residual error N(0, σ_c²)
  (the AR(1) correlation does not change point-wise quantiles), and the fraction of the
  volunteers' measured samples inside each band.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["coverage", "iso_mean", "predictive_check"]


def _subject_phis(fit, ridx):
    Phi = np.tile(fit.beta, (fit.b.shape[0], 1))
    Phi[:, ridx] += fit.b
    return Phi


def coverage(sp, fit, ridx, *, window=(0.0, 0.2)) -> list[dict]:
    """Rows ``{subject, channel, fit_within_sd, model_in_corridor, measured_in_corridor}``
    (module docstring) on the observation grid (``[loss] dt``) inside ``window``, from the fit's
    own predictions at the EBEs on each subject's own input (no further solve)."""
    rows = []
    for i, sid in enumerate(sp.subjects):
        for c, tg in enumerate(sp.targets):
            sel = sp.data.channel == c
            exp = next(fe.experiment for fe in sp.problem.experiments
                       if fe.experiment.name == tg.experiment)
            cor = exp.channel(tg.channel).corridor
            k = (tg.t >= window[0]) & (tg.t <= window[1])
            f, y = fit.f[i, sel][k], sp.data.y[i, sel][k]
            ok = bool(np.all(np.isfinite(f)))
            lo, hi = cor.at(tg.t[k])
            inside = np.isfinite(lo)
            sd = 0.5 * (hi - lo)
            within = float(np.mean(np.abs(f - y)[inside] <= sd[inside])) if ok else math.nan
            rows.append({"subject": sid, "channel": sp.data.channels[c], "fit_within_sd": within,
                         "model_in_corridor": cor.fraction_inside(tg.t[k], f) if ok else math.nan,
                         "measured_in_corridor": cor.fraction_inside(tg.t[k], y)})
    return rows


def iso_mean(sp, beta) -> dict[str, float]:
    """ISO/TS 18571 per channel of the population-mean parameters on the mean input."""
    out = {}
    for exp, chans in sp.problem.iso_ratings(np.asarray(beta)).items():
        for c, v in chans.items():
            out[c if len(sp.problem.experiments) == 1 else f"{exp}:{c}"] = v
    return out


def predictive_check(sp, fit, vp, ridx, *, n=1000, seed=0, chunk=100, out=None, log=None) -> dict:
    """Band of ``n`` virtual subjects on the mean input (module docstring); plots ``vpc.png``
    into ``out`` (an :class:`~neckjax.core.atomic.Outputs`) if given."""
    from neckjax.fit.mixed import omega_cholesky

    prob = sp.problem
    chunk = min(chunk, n)  # a small check is not padded to a full chunk
    rng = np.random.default_rng(seed)
    L = np.asarray(omega_cholesky(vp, jnp.asarray(fit.theta)))
    b = rng.standard_normal((n, len(ridx))) @ L.T
    Phi = np.tile(fit.beta, (n, 1))
    Phi[:, ridx] += b
    mean_pulses = tuple(fe.experiment.pulse for fe in prob.experiments)
    f = jax.jit(jax.vmap(lambda z: sp.predict(z, mean_pulses)))
    ys = []
    for s in range(0, n, chunk):
        part = Phi[s:s + chunk]
        pad = chunk - part.shape[0]
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, axis=0)])
        ys.append(np.asarray(f(jnp.asarray(part)))[:chunk - pad])
        if log:
            log(f"mixed: predictive check {min(s + chunk, n)}/{n}")
    Y = np.concatenate(ys)
    failed = int(np.sum(~np.all(np.isfinite(Y), axis=1)))
    _, _, log_sigma, _ = vp.split(jnp.asarray(fit.theta))
    sig = np.exp(np.asarray(log_sigma))[sp.data.channel]
    Yr = Y + rng.standard_normal(Y.shape) * sig
    bands = {}
    for label, arr in (("structural", Y), ("with_residual", Yr)):
        bands[label] = (np.nanquantile(arr, 0.05, axis=0), np.nanquantile(arr, 0.95, axis=0))
    result = {"n": n, "failed": failed, "seed": seed, "input": "mean"}
    for label, (lo, hi) in bands.items():
        inside = (sp.data.y >= lo) & (sp.data.y <= hi)
        result[f"inside_band_{label}"] = {
            name: float(inside[:, sp.data.channel == c].mean())
            for c, name in enumerate(sp.data.channels)}
        result[f"inside_band_{label}_all"] = float(inside.mean())
    if out is not None:
        _plot(sp, Y, bands, out)
    return result


def _plot(sp, Y, bands, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    C = len(sp.data.channels)
    fig, axes = plt.subplots(1, C, figsize=(4.0 * C, 3.4), squeeze=False)
    for c, ax in enumerate(axes[0]):
        tg = sp.targets[c]
        sel = sp.data.channel == c
        s = tg.plot_scale
        t = tg.t * 1e3
        lo, hi = bands["with_residual"]
        ax.fill_between(t, lo[sel] * s, hi[sel] * s, color="C0", alpha=0.2,
                        label="5-95 % (with residual)")
        lo, hi = bands["structural"]
        ax.fill_between(t, lo[sel] * s, hi[sel] * s, color="C0", alpha=0.35,
                        label="5-95 % (between subjects)")
        ax.plot(t, np.nanmedian(Y[:, sel], axis=0) * s, color="C0", label="median")
        for i in range(sp.data.n):
            ax.plot(t, sp.data.y[i, sel] * s, color="k", lw=0.7, alpha=0.7,
                    label="volunteers" if i == 0 else None)
        ax.set_xlabel("t [ms]")
        ax.set_ylabel(f"{tg.channel} [{tg.plot_unit}]")
        ax.set_title(tg.channel, fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"predictive check: {Y.shape[0]} virtual subjects on the mean input", fontsize=10)
    fig.tight_layout()
    out.savefig(fig, "vpc.png", dpi=110)
    plt.close(fig)
