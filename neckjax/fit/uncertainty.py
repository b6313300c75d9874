"""Uncertainty and identifiability at the optimum: Gauss-Newton covariance and profile likelihoods.

With the data residuals r_d(z) (SD-normalised, n points), prior residuals r_p(z) and the Jacobians
J_d, J_p at the optimum ẑ (optimiser space):

* residual variance s² = Σ r_d² / (n − p) (1 if the corridor SDs were exactly the noise);
* serial correlation: the residuals are time series, so neighbouring points are not independent.
  The pooled lag-1 autocorrelation ρ of r_d (per channel) gives the AR(1) variance inflation
  c = (1 + ρ) / (1 − ρ) (ρ clipped to [0, 0.98]); ``se`` uses s²·c, ``se_iid`` uses s²;
* Fisher information F = J_dᵀJ_d / (s² c) + J_pᵀJ_p, covariance C = F⁻¹ (pseudo-inverse on the
  eigen-directions with λ < 1e-12 λ_max, which are reported as undetermined);
* standard errors in z, delta-method errors of the factor or value v, 95 % intervals
  transform(ẑ ± 1.96 SE) (respecting bounds), the correlation matrix, and the eigen-directions of
  F whose standard deviation 1/√λ exceeds ``poor`` (0.5 in z: for log parameters a factor ~1.6):
  combinations of parameters that these data do not determine;
* profile likelihood of a parameter: fix it on a grid around ẑ, re-optimise the others (LM),
  Δχ² = 2 (L − L̂) / (s² c); the 95 % profile interval is where Δχ² < 3.84.

References: Bates & Watts (1988) Nonlinear regression analysis and its applications, ch. 2 and 6;
Raue et al. (2009) Bioinformatics 25:1923 (profile likelihood identifiability).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["analyse", "profile"]

Z95 = 1.959963984540054
CHI2_95 = 3.841458820694124


def _lag1(problem, r_d) -> float:
    """Pooled lag-1 autocorrelation of the data residuals over the channels (or curves)."""
    sizes = ([t.idx.size for t in problem.targets] if hasattr(problem, "targets")
             else [c.moment.size for c in problem.curves])
    num = den = 0.0
    k = 0
    for n in sizes:
        x = r_d[k:k + n] - np.mean(r_d[k:k + n])
        num += float(np.sum(x[1:] * x[:-1]))
        den += float(np.sum(x * x))
        k += n
    return num / den if den > 0 else 0.0


def analyse(problem, z, *, poor: float = 0.5) -> dict:
    """Covariance, standard errors, correlations and identifiability at ``z`` (module docstring)."""
    pmap = problem.pmap
    z = jnp.asarray(z, float)
    from neckjax.fit.objective import lenient

    f = problem._data_residuals
    J_d, r_d = lenient(jax.jit(jax.jacfwd(lambda x: (f(x), f(x)), has_aux=True)))(z)
    J_d, r_d = np.asarray(J_d), np.asarray(r_d)
    J_p = (np.asarray(pmap.compiled("prior_jacobian")(z)) if pmap.n_prior
           else np.zeros((0, z.size)))
    n, p = r_d.size, z.size
    s2 = float(np.sum(r_d ** 2) / max(n - p, 1))
    rho = min(max(_lag1(problem, r_d), 0.0), 0.98)
    infl = (1 + rho) / (1 - rho)

    def cov(scale):
        F = J_d.T @ J_d / scale + J_p.T @ J_p
        lam, V = np.linalg.eigh(F)
        keep = lam > 1e-12 * max(float(lam.max()), 1e-300)
        C = (V[:, keep] / lam[keep]) @ V[:, keep].T
        return F, C, lam, V, keep

    F, C, lam, V, keep = cov(s2 * infl)
    _, C_iid, _, _, _ = cov(s2)
    se_z = np.sqrt(np.clip(np.diag(C), 0, None))
    se_z_iid = np.sqrt(np.clip(np.diag(C_iid), 0, None))
    undetermined_dirs = ~keep
    # an entry loading on an undetermined direction has an unbounded error
    for j in np.flatnonzero(undetermined_dirs):
        se_z = np.where(np.abs(V[:, j]) > 1e-3, np.inf, se_z)
        se_z_iid = np.where(np.abs(V[:, j]) > 1e-3, np.inf, se_z_iid)
    dv = pmap.value_jacobian(z)
    v = np.asarray(pmap.compiled("flat_values")(z))
    d = np.sqrt(np.clip(np.diag(C), 1e-300, None))
    corr = C / np.outer(d, d)
    labels = pmap.labels
    rows = []
    for i, lab in enumerate(labels):
        lo_hi = []
        for sgn in (-1, 1):
            zi = np.asarray(z).copy()
            zi[i] = zi[i] + sgn * Z95 * se_z[i] if np.isfinite(se_z[i]) else np.nan
            lo_hi.append(float(np.asarray(pmap.compiled("flat_values")(jnp.asarray(zi)))[i])
                         if np.isfinite(zi[i]) else (-np.inf if sgn < 0 else np.inf))
        rows.append({"name": lab, "value": float(v[i]), "se": float(abs(dv[i]) * se_z[i]),
                     "se_iid": float(abs(dv[i]) * se_z_iid[i]), "se_z": float(se_z[i]),
                     "ci95": sorted(lo_hi)})
    directions = []
    order = np.argsort(lam)
    for j in order:
        sd = math.inf if lam[j] <= 0 or not keep[j] else 1.0 / math.sqrt(lam[j])
        if sd > poor:
            vec = V[:, j]
            top = np.argsort(-np.abs(vec))[:3]
            directions.append({
                "sd_z": sd, "eigenvalue": float(lam[j]),
                "loadings": {labels[k]: float(vec[k]) for k in top if abs(vec[k]) > 0.1}})
    poorly = [labels[i] for i in range(p) if not (se_z[i] <= poor)]
    strongly_correlated = [(labels[i], labels[k], float(corr[i, k])) for i in range(p)
                           for k in range(i + 1, p) if abs(corr[i, k]) > 0.95]
    return {
        "n_data": n, "n_parameters": p, "s2": s2, "lag1_autocorrelation": rho,
        "variance_inflation": infl, "parameters": rows, "correlation": corr.tolist(),
        "labels": labels, "fisher_eigenvalues": lam.tolist(), "poor_directions": directions,
        "poorly_determined": poorly, "strongly_correlated": strongly_correlated,
        "threshold_sd_z": poor,
    }


def _crossings(rows):
    """[low, high] where Δχ² crosses 3.84, linearly interpolated between grid points."""
    v = np.array([r["value"] for r in rows])
    d = np.array([r["delta_chi2"] for r in rows])
    i0 = int(np.argmin(d))
    if d[i0] >= CHI2_95:
        return None
    lo, hi = v[0], v[-1]
    for i in range(i0, 0, -1):
        if d[i - 1] >= CHI2_95:
            lo = v[i] + (CHI2_95 - d[i]) * (v[i - 1] - v[i]) / (d[i - 1] - d[i])
            break
    for i in range(i0, len(v) - 1):
        if d[i + 1] >= CHI2_95:
            hi = v[i] + (CHI2_95 - d[i]) * (v[i + 1] - v[i]) / (d[i + 1] - d[i])
            break
    return [float(lo), float(hi)]


class _Profiled:
    """The problem with entry ``k`` fixed to ``args`` (the profiled value in z)."""

    least_squares = True

    def __init__(self, problem, k):
        self.problem, self.k = problem, k

    def _full(self, y, zk):
        return jnp.concatenate([y[:self.k], jnp.atleast_1d(zk), y[self.k:]])

    def residuals(self, y, zk):
        return self.problem.residuals(self._full(y, zk))

    def loss_fn(self, y, zk):
        return 0.5 * jnp.sum(self.residuals(y, zk) ** 2)


def profile(problem, z_hat, name: str, *, se_z: float, s2_eff: float, points: int = 7,
            span: float = 3.0, settings=None, log=None) -> dict:
    """Profile likelihood of parameter ``name`` (see the module docstring)."""
    from neckjax.fit.optimize import OptimizerSettings, Stepper

    labels = problem.pmap.labels
    k = labels.index(name)
    z_hat = np.asarray(z_hat, float)
    step = se_z if np.isfinite(se_z) and se_z > 0 else 0.5
    step = min(step, 2.0)
    grid = z_hat[k] + np.linspace(-span, span, points) * step
    settings = settings or OptimizerSettings(method="lm", max_steps=15)
    stepper = Stepper(_Profiled(problem, k), settings)
    from neckjax.fit.objective import lenient

    loss_hat = float(0.5 * np.sum(np.asarray(lenient(jax.jit(problem.residuals))(
        jnp.asarray(z_hat))) ** 2))
    rest0 = np.delete(z_hat, k)
    rows = []
    for zk in grid:
        res = stepper.run(0, rest0, args=jnp.asarray(zk))
        full = np.insert(np.asarray(res.z), k, zk)
        val = float(np.asarray(problem.pmap.compiled("flat_values")(jnp.asarray(full)))[k])
        d = 2.0 * (res.loss - loss_hat) / s2_eff
        rows.append({"z": float(zk), "value": val, "loss": res.loss, "delta_chi2": d})
        if log:
            log(f"profile {name}: value {val:.4g}  delta chi2 {d:.3g}")
    return {"name": name, "points": rows, "threshold": CHI2_95,
            "interval95": _crossings(rows),
            "open_below": bool(rows[0]["delta_chi2"] < CHI2_95),
            "open_above": bool(rows[-1]["delta_chi2"] < CHI2_95)}
