"""Non-linear mixed-effects estimation: FOCE by the Lindstrom-Bates alternating algorithm.

Model (subject i = 1..n, observation k = 1..m, p parameters on the fit's optimiser scale z,
:mod:`neckjax.fit.parameters`)::

    φ_i = β + E b_i,     b_i ~ N(0, Ω)                  (E selects the q random-effect entries)
    y_ik = f_k(φ_i; x_i) + ε_ik,   ε_i ~ N(0, Σ_R)      (x_i: the subject's own input)

A random effect on a ``log`` parameter is log-normal (``v_i = v_pop · exp(b_i)``), on a ``none``
parameter (angles) normal. Ω is diagonal (``log ω_j``) or full (``log ω_j`` and a Cholesky factor of
the correlation with unit-norm rows). Σ_R: per channel c an SD σ_c, and optionally (``ar1``) a
lag-1 correlation ρ between neighbouring samples of the same curve (R_kl = ρ^|k-l|): the
responses are smooth curves, and treating their residuals as independent would overstate the
information. ``A`` below is the whitening (A Σ_R Aᵀ = I, lower bidiagonal).

The marginal likelihood ∫ p(y_i | b) p(b) db is approximated by Laplace's method with the
Gauss-Newton Hessian (FOCE; with an additive error model FOCE-I is the same):

    −2 log L ≈ Σ_i [ |A(y_i − f_i(φ̂_i))|² + b̂_iᵀΩ⁻¹b̂_i + log det(I + LᵀZ̃_iᵀZ̃_iL)
                     − 2 log|det A| + m log 2π ] + |r_prior(β)|²                        (OFV)

with b̂_i the conditional modes (EBEs), Z̃_i = A ∂f/∂b at b̂_i and Ω = LLᵀ (Wolfinger 1993).
Estimation alternates (Lindstrom & Bates 1990; Pinheiro & Bates 2000, ch. 7, R ``nlme``):

1. **PNLS**: for fixed (Ω, Σ_R) minimise Σ_i |A(y_i − f_i)|² + |L⁻¹b_i|² + |r_prior|² over β and all
   b_i together: Levenberg-Marquardt on the stacked residuals; one Jacobian costs one vmapped
   forward-mode solve of all subjects (``jac_fn``), no second derivatives of the ODE;
2. **LME**: linearise f at the PNLS optimum (X_i = ∂f/∂φ, pseudo-data w_i = y_i − f_i + X_i φ̂_i)
   and maximise the linear mixed-model likelihood of w_i ~ N(X_i β, Z_iΩZ_iᵀ + Σ_R) over
   (Ω, σ, ρ) with β profiled out (GLS), by L-BFGS on the JAX gradient (q×q Woodbury algebra).

At convergence the LME objective equals the OFV above. Standard errors: fixed effects from the GLS
covariance (ΣX̃ᵀṼ⁻¹X̃ + PᵀP)⁻¹; variance parameters from the Hessian of the profiled LME objective
(Cov = 2H⁻¹). Shrinkage of random effect j: 1 − SD_i(b̂_ij)/ω_j.

References: Lindstrom M.J., Bates D.M. (1990) Biometrics 46:673-687; Wolfinger R. (1993)
Biometrika 80:791-795; Pinheiro J.C., Bates D.M. (2000) Mixed-effects models in S and S-PLUS,
Springer; Savic R.M., Karlsson M.O. (2009) AAPS J 11:558 (shrinkage).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["MixedData", "MixedFit", "VarParams", "fit_mixed", "lme_objective", "laplace_ofv",
           "whiten", "omega_cholesky"]

LOG2PI = math.log(2.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class MixedData:
    """Observations of n subjects on a common layout of m points."""

    y: np.ndarray  #: (n, m) observed values [SI]
    channel: np.ndarray  #: (m,) channel index of each point
    first: np.ndarray  #: (m,) True at the first point of each curve (the AR(1) restarts)
    channels: tuple[str, ...]  #: channel names

    @property
    def n(self) -> int:
        return self.y.shape[0]


jax.tree_util.register_pytree_node(  # arrays as leaves: one compiled function serves every data set
    MixedData, lambda d: ((d.y, d.channel, d.first), d.channels),
    lambda channels, leaves: MixedData(*leaves, channels))


@dataclasses.dataclass(frozen=True)
class VarParams:
    """Layout of the variance-parameter vector θ = [log ω (q), corr (q(q−1)/2 if full),
    log σ (C), atanh ρ (1 if ar1)]."""

    q: int
    n_channels: int
    full: bool = False
    ar1: bool = True

    @property
    def n_corr(self) -> int:
        return self.q * (self.q - 1) // 2 if self.full else 0

    @property
    def size(self) -> int:
        return self.q + self.n_corr + self.n_channels + int(self.ar1)

    def split(self, theta):
        q, nc, C = self.q, self.n_corr, self.n_channels
        log_omega = theta[:q]
        corr = theta[q:q + nc]
        log_sigma = theta[q + nc:q + nc + C]
        rho = jnp.tanh(theta[q + nc + C]) if self.ar1 else jnp.asarray(0.0)
        return log_omega, corr, log_sigma, rho

    def labels(self, re_labels, channels) -> list[str]:
        out = [f"log_omega:{r}" for r in re_labels]
        out += [f"corr:{re_labels[i]}:{re_labels[j]}" for i in range(self.q) for j in range(i)
                ][:self.n_corr]
        out += [f"log_sigma:{c}" for c in channels]
        return out + (["atanh_rho"] if self.ar1 else [])


def omega_cholesky(vp: VarParams, theta):
    """Lower Cholesky factor L of Ω = LLᵀ: diag(ω) times the correlation factor (rows of unit
    norm built from the unconstrained lower entries)."""
    log_omega, corr, _, _ = vp.split(theta)
    q = vp.q
    if vp.full and q > 1:
        K = jnp.eye(q)
        rows, cols = np.tril_indices(q, -1)
        K = K.at[rows, cols].set(corr)
        K = K / jnp.linalg.norm(K, axis=1, keepdims=True)
    else:
        K = jnp.eye(q)
    return jnp.exp(log_omega)[:, None] * K


def whiten(vp: VarParams, data: MixedData, theta, e):
    """A·e for e of shape (m,) or (m, k): AR(1)-whitened and SD-normalised residuals, and
    log|det A| (module docstring)."""
    _, _, log_sigma, rho = vp.split(theta)
    ch = jnp.asarray(data.channel)
    first = jnp.asarray(data.first)
    sig = jnp.exp(log_sigma)[ch]
    scale = jnp.where(first, 1.0, jnp.sqrt(1.0 - rho ** 2))
    prev = jnp.concatenate([jnp.zeros_like(e[:1]), e[:-1]], axis=0)
    keep = jnp.where(first, 0.0, rho)
    extra = (slice(None),) + (None,) * (e.ndim - 1)
    out = (e - keep[extra] * prev) / (sig * scale)[extra]
    logdet = -jnp.sum(jnp.log(sig * scale))
    return out, logdet


def _subject_terms(vp, data, theta, L, X, w, ridx):
    """Per subject: (Gram X̃ᵀṼ⁻¹X̃, X̃ᵀṼ⁻¹w̃, w̃ᵀṼ⁻¹w̃, log det M) with Ṽ = I + Z̃ΩZ̃ᵀ."""
    Xt, logdetA = whiten(vp, data, theta, X)
    wt, _ = whiten(vp, data, theta, w)
    ZL = Xt[:, ridx] @ L  # (m, q)
    M = jnp.eye(L.shape[0]) + ZL.T @ ZL
    cM = jnp.linalg.cholesky(M)

    def vinv_prod(a, b):  # aᵀ Ṽ⁻¹ b = aᵀb − (ZLᵀa)ᵀ M⁻¹ (ZLᵀb)
        ua = jax.scipy.linalg.cho_solve((cM, True), ZL.T @ b)
        return a.T @ b - (ZL.T @ a).T @ ua

    G = vinv_prod(Xt, Xt)
    g = vinv_prod(Xt, wt)
    s = vinv_prod(wt, wt)
    logdetM = 2.0 * jnp.sum(jnp.log(jnp.diagonal(cM)))
    return G, g, s, logdetM, logdetA


def lme_objective(vp: VarParams, data: MixedData, ridx, theta, X, w, P, d):
    """−2 log L of the linearised model, β profiled by GLS; returns (value, β̂, GLS covariance).

    ``X`` (n, m, p): ∂f/∂φ at the linearisation point; ``w`` (n, m): pseudo-data; ``P``, ``d``:
    the linearised prior rows (minimise |Pβ − d|²)."""
    L = omega_cholesky(vp, theta)
    G, g, s, ldM, ldA = jax.vmap(lambda Xi, wi: _subject_terms(vp, data, theta, L, Xi, wi, ridx))(
        X, w)
    Gs = jnp.sum(G, axis=0) + P.T @ P
    # a ridge of 1e-9 of the mean information: a parameter the data do not see at all (e.g. a
    # joint limit never reached, no prior) gets a huge SE instead of a failed factorisation
    Gs = Gs + 1e-9 * jnp.mean(jnp.diagonal(Gs)) * jnp.eye(Gs.shape[0])
    gs = jnp.sum(g, axis=0) + P.T @ d
    cG = jnp.linalg.cholesky(Gs)
    beta = jax.scipy.linalg.cho_solve((cG, True), gs)
    Q = jnp.sum(s) - 2.0 * beta @ jnp.sum(g, axis=0) + beta @ jnp.sum(G, axis=0) @ beta \
        + jnp.sum((P @ beta - d) ** 2)
    n, m = w.shape
    value = jnp.sum(ldM - 2.0 * ldA) + Q + n * m * LOG2PI
    cov = jax.scipy.linalg.cho_solve((cG, True), jnp.eye(Gs.shape[0]))
    return value, beta, cov


def laplace_ofv(vp, data, ridx, theta, f, J, b, prior_r):
    """The FOCE objective (module docstring) at EBEs ``b`` (n, q) with predictions ``f`` (n, m)
    and Jacobians ``J`` (n, m, p) there; ``prior_r``: prior residuals at β."""
    L = omega_cholesky(vp, theta)

    def one(fi, Ji, yi, bi):
        r, ldA = whiten(vp, data, theta, yi - fi)
        Zt, _ = whiten(vp, data, theta, Ji[:, ridx])
        ZL = Zt @ L
        M = jnp.eye(L.shape[0]) + ZL.T @ ZL
        u = jax.scipy.linalg.solve_triangular(L, bi, lower=True)
        return r @ r + u @ u + jnp.linalg.slogdet(M)[1] - 2.0 * ldA

    terms = jax.vmap(one)(f, J, jnp.asarray(data.y), b)
    n, m = f.shape
    return jnp.sum(terms) + n * m * LOG2PI + jnp.sum(prior_r ** 2)


@dataclasses.dataclass
class MixedFit:
    beta: np.ndarray  #: (p,) fixed effects (z scale)
    b: np.ndarray  #: (n, q) EBEs (z scale)
    theta: np.ndarray  #: variance parameters (VarParams layout)
    ofv: float  #: FOCE −2 log L
    cov_beta: np.ndarray  #: (p, p)
    cov_theta: np.ndarray  #: (len θ, len θ); NaN where the Hessian is singular
    f: np.ndarray  #: (n, m) predictions at the EBEs
    J: np.ndarray  #: (n, m, p)
    history: list  #: per outer iteration: dict(ofv, lme, theta)
    converged: bool
    jacobians: int  #: jac_fn calls
    forward_solves: int = 0  #: fwd_fn calls (LM trial points)


def _no_prior(beta):
    return jnp.zeros((0,))


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _pnls_system(vp, ridx, prior, data, theta, f, J, beta, b):
    """PNLS residuals and their Jacobian w.r.t. [β, b_1..b_n] (module docstring, step 1)."""
    n, m, p = J.shape
    q = len(ridx)
    ridx = np.asarray(ridx)
    L = omega_cholesky(vp, theta)
    wr = jax.vmap(lambda fi, yi: whiten(vp, data, theta, yi - fi)[0])(f, data.y)
    wJ = jax.vmap(lambda Ji: whiten(vp, data, theta, -Ji)[0])(J)  # (n, m, p)
    u = jax.vmap(lambda bi: jax.scipy.linalg.solve_triangular(L, bi, lower=True))(b)
    Linv = jax.scipy.linalg.solve_triangular(L, jnp.eye(q), lower=True)
    rs = jnp.concatenate([wr.reshape(-1), u.reshape(-1), prior(beta)])
    top = jnp.zeros((n * m, p + n * q))
    top = top.at[:, :p].set(wJ.reshape(n * m, p))
    mid = jnp.zeros((n * q, p + n * q))
    for i in range(n):
        top = top.at[i * m:(i + 1) * m, p + i * q:p + (i + 1) * q].set(wJ[i][:, ridx])
        mid = mid.at[i * q:(i + 1) * q, p + i * q:p + (i + 1) * q].set(Linv)
    Pj = jax.jacfwd(prior)(beta).reshape(-1, p)
    bot = jnp.concatenate([Pj, jnp.zeros((Pj.shape[0], n * q))], axis=1)
    return rs, jnp.concatenate([top, mid, bot], axis=0)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _lme_jit(vp, ridx, data, theta, X, w, P, d):
    return lme_objective(vp, data, np.asarray(ridx), theta, X, w, P, d)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _lme_vg_jit(vp, ridx, data, theta, X, w, P, d):
    return jax.value_and_grad(
        lambda th: lme_objective(vp, data, np.asarray(ridx), th, X, w, P, d)[0])(theta)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _ofv_jit(vp, ridx, data, theta, f, J, b, prior_r):
    return laplace_ofv(vp, data, np.asarray(ridx), theta, f, J, b, prior_r)


def _predicted_decrease(H, g, step):
    """Decrease of the cost r·r that the Gauss-Newton model (H = JᵀJ, g = Jᵀr) predicts for
    ``step``."""
    return -float(2.0 * g @ step + step @ H @ step)


def _solve_lm(H, g, lam):
    D = np.diag(np.maximum(np.diag(H), 1e-12))
    return -np.linalg.solve(H + lam * D + 1e-12 * np.eye(H.shape[0]), g)


def fit_mixed(jac_fn: Callable, data: MixedData, ridx, beta0, *, prior: Callable | None = None,
              full: bool = False, ar1: bool = True, omega0: float = 0.1, theta0=None,
              fixed_theta=(), max_outer: int = 8, pnls_steps: int = 3, tol: float = 1e-2,
              ofv_tol: float = 0.05, fwd_fn: Callable | None = None, b0=None,
              pnls_rtol: float = 1e-6, log=None, verbose: bool = False) -> MixedFit:
    """FOCE fit (module docstring).

    ``jac_fn(Phi)`` → ``(J, f)``: for Phi (n, p) the Jacobians (n, m, p) and predictions (n, m),
    one batched call; non-finite values mark a failed solve (the LM step is rejected). ``fwd_fn(Phi)``
    → f (optional, the same predictions without derivatives): LM trial points are then forward
    solves only, and a Jacobian is computed only where a step is accepted. ``ridx``: indices of the
    random-effect entries of φ. ``prior(β)`` → prior residuals (jax). ``fixed_theta``: indices of θ
    held at ``theta0`` (e.g. ω → 0 to reproduce a pooled fit). ``b0``: start EBEs (n, q), e.g. of a
    previous fit (default 0). A PNLS stage ends after ``pnls_steps`` accepted LM steps or when a
    step lowers its cost by less than the fraction ``pnls_rtol``. Converged when an outer
    iteration changes the OFV by less than ``ofv_tol`` and θ by less than ``tol`` and its PNLS
    stage did not stall (no trial lowering the cost although the undamped Gauss-Newton model
    predicts a decrease of at least the fraction ``pnls_rtol``: failed solves, e.g.). The LM damping
    λ follows Nielsen's gain-ratio rule; ``verbose`` logs every trial point."""
    from scipy.optimize import minimize

    ridx = np.asarray(ridx, int)
    n, m = data.y.shape
    p, q = len(beta0), len(ridx)
    vp = VarParams(q, len(data.channels), full, ar1)
    prior = prior or _no_prior
    prior_j = jax.jit(jax.jacfwd(prior))
    prior_f = jax.jit(prior)
    E = np.zeros((p, q))
    E[ridx, np.arange(q)] = 1.0
    beta = np.asarray(beta0, float).copy()
    b = np.zeros((n, q)) if b0 is None else np.asarray(b0, float).reshape(n, q).copy()
    counter = {"jac": 0, "fwd": 0}

    def evaluate(beta, b):
        counter["jac"] += 1
        J, f = jac_fn(jnp.asarray(beta[None, :] + b @ E.T))
        return np.asarray(J), np.asarray(f)

    def forward(beta, b):
        counter["fwd"] += 1
        return np.asarray(fwd_fn(jnp.asarray(beta[None, :] + b @ E.T)))

    J, f = evaluate(beta, b)
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(J))):
        raise RuntimeError("mixed fit: the model fails at the start values")
    if theta0 is None:
        sd = [np.std((data.y - f)[:, data.channel == c]) for c in range(len(data.channels))]
        theta = np.concatenate([np.full(q, math.log(omega0)), np.zeros(vp.n_corr),
                                np.log(np.maximum(sd, 1e-12)), [0.5] if ar1 else []])
    else:
        theta = np.asarray(theta0, float).copy()
    free = np.setdiff1d(np.arange(vp.size), np.asarray(fixed_theta, int))

    stacked = functools.partial(_pnls_system, vp, tuple(int(k) for k in ridx), prior, data)
    rt = tuple(int(k) for k in ridx)
    lme = functools.partial(_lme_jit, vp, rt, data)
    lme_vg = functools.partial(_lme_vg_jit, vp, rt, data)
    ofv_fn = functools.partial(_ofv_jit, vp, rt, data)

    def linearised(beta, b, f, J):
        phi = beta[None, :] + b @ E.T
        w = data.y - f + np.einsum("imp,ip->im", J, phi)
        P = np.asarray(prior_j(jnp.asarray(beta))).reshape(-1, p)
        d = P @ beta - np.asarray(prior_f(jnp.asarray(beta)))
        return jnp.asarray(J), jnp.asarray(w), jnp.asarray(P), jnp.asarray(d)

    history, lam, nu, converged = [], 1e-2, 2.0, False
    ofv_old = None
    for outer in range(max_outer):
        # 1. PNLS (Levenberg-Marquardt over [β, b])
        r, Jr = (np.asarray(a) for a in stacked(theta, f, J, beta, b))
        cost = float(r @ r)
        valid = (beta, b, f, J)  # the last accepted point with its own (finite) Jacobian
        n_accepted, stalled = 0, False
        for _ in range(pnls_steps):
            H, g = Jr.T @ Jr, Jr.T @ r
            accepted = False
            for _try in range(6):
                step = _solve_lm(H, g, lam)
                pred = _predicted_decrease(H, g, step)
                beta_t, b_t = beta + step[:p], b + step[p:].reshape(n, q)
                if fwd_fn is not None:  # trial: a forward solve; the residuals need no Jacobian
                    f_t = forward(beta_t, b_t)
                    J_t = J
                else:
                    J_t, f_t = evaluate(beta_t, b_t)
                cost_t = math.inf
                if np.all(np.isfinite(f_t)) and np.all(np.isfinite(J_t)):
                    r_t = np.asarray(stacked(theta, f_t, J_t, beta_t, b_t)[0])
                    cost_t = float(r_t @ r_t)
                gain = (cost - cost_t) / pred if pred > 0 else -1.0
                if log and verbose:
                    log(f"mixed:   LM trial: cost {cost:.6g} -> {cost_t:.6g} (model {cost - pred:.6g},"
                        f" gain ratio {gain:.3g}), lambda {lam:.3g}")
                if cost_t < cost:
                    fresh = True
                    if fwd_fn is not None:  # accepted: now the Jacobian there
                        J_new, fj = evaluate(beta_t, b_t)
                        fresh = bool(np.all(np.isfinite(J_new)))
                        if fresh:
                            J_t = J_new
                        elif log:  # keep the last Jacobian for the next step's model
                            bad = ~np.isfinite(J_new)
                            log(f"mixed:   Jacobian not finite at the accepted point ({int(bad.sum())}"
                                f" entries; subjects {np.flatnonzero(bad.any(axis=(1, 2))).tolist()},"
                                f" parameters {np.flatnonzero(bad.any(axis=(0, 1))).tolist()}, its f"
                                f" finite: {bool(np.all(np.isfinite(fj)))}): the last one is reused")
                    if fresh:
                        valid = (beta_t, b_t, f_t, J_t)
                    r_t, Jr_t = (np.asarray(a) for a in stacked(theta, f_t, J_t, beta_t, b_t))
                    rel = (cost - cost_t) / max(cost, 1e-300)
                    beta, b, f, J, r, Jr, cost = beta_t, b_t, f_t, J_t, r_t, Jr_t, cost_t
                    # Nielsen (1999): shrink λ by up to 3 when the model predicts the decrease well
                    lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3), 1e-9)
                    nu = 2.0
                    accepted = True
                    n_accepted += 1
                    break
                lam *= nu
                nu *= 2.0
            if not accepted:
                # no trial lowered the cost: at a stationary point the model predicts no decrease
                # either; if it predicted one, the trials failed (non-finite solves) or the model
                # is wrong there, and the PNLS did not reach its optimum
                # the undamped step: the most the model predicts
                gn_pred = _predicted_decrease(H, g, _solve_lm(H, g, 0.0))
                stalled = gn_pred > pnls_rtol * max(cost, 1e-300)
                if stalled and log:
                    log(f"mixed:   PNLS stalled: no trial lowered the cost {cost:.6g} although "
                        f"the Gauss-Newton model predicts a decrease of {gn_pred:.3g}")
                break
            if rel < pnls_rtol:
                break
        if valid[0] is not beta:  # ended on a point without its own Jacobian: back to the last one
            beta, b, f, J = valid
            r, Jr = (np.asarray(a) for a in stacked(theta, f, J, beta, b))
            cost = float(r @ r)
            if log:
                log(f"mixed:   PNLS ends at the last point with a Jacobian (cost {cost:.6g})")
        # 2. LME step on the linearisation at the PNLS optimum
        args = linearised(beta, b, f, J)

        def fun(x):
            th = theta.copy()
            th[free] = x
            v, gr = lme_vg(jnp.asarray(th), *args)
            return float(v), np.asarray(gr)[free]

        theta_new = theta.copy()
        if free.size and np.isfinite(fun(theta[free])[0]):
            res = minimize(fun, theta[free], jac=True, method="L-BFGS-B",
                           bounds=[(-12.0, 5.0) if k < q else (-8.0, 8.0) for k in free],
                           options={"maxiter": 200})
            theta_new[free] = res.x
            lme_value = float(res.fun)
        else:
            lme_value = fun(theta[free])[0]
            if log and not np.isfinite(lme_value):
                log("mixed: the linearised likelihood is not finite here; variances kept")
        dtheta = float(np.max(np.abs(theta_new - theta))) if free.size else 0.0
        theta = theta_new
        ofv = float(ofv_fn(jnp.asarray(theta), jnp.asarray(f), jnp.asarray(J), jnp.asarray(b),
                           prior_f(jnp.asarray(beta))))
        history.append({"outer": outer, "ofv": ofv, "lme": lme_value, "pnls_cost": cost,
                        "max_dtheta": dtheta, "jacobians": counter["jac"],
                        "forward_solves": counter["fwd"], "pnls_accepted": n_accepted,
                        "pnls_stalled": stalled})
        if log:
            log(f"mixed: outer {outer}: OFV {ofv:.6g} (LME {lme_value:.6g}), "
                f"max |Δθ| {dtheta:.3g}, {counter['jac']} Jacobians, {counter['fwd']} forward "
                "solves")
        # a stalled PNLS leaves β and the EBEs where they were, so a steady OFV and θ would
        # say nothing about the optimum: not converged
        if ofv_old is not None and abs(ofv_old - ofv) < ofv_tol and dtheta < tol and not stalled:
            converged = True
            break
        ofv_old = ofv
    args = linearised(beta, b, f, J)
    _, _, cov_beta = lme(jnp.asarray(theta), *args)
    Hfull = np.asarray(jax.hessian(lambda th: lme(th, *args)[0])(jnp.asarray(theta)))
    cov_theta = _covariance(Hfull, free, vp.size)
    return MixedFit(beta, b, theta, ofv, np.asarray(cov_beta), cov_theta, f, J, history,
                    converged, counter["jac"], counter["fwd"])


def _covariance(H, free, size, rel=1e-9):
    """2 H⁻¹ on the free entries (H: Hessian of −2 log L). Directions with eigenvalue ≤ ``rel``
    λ_max (or negative, e.g. an estimate on a search bound) are not determined: entries with more
    than 10 % of their weight on them get NaN."""
    cov = np.full((size, size), np.nan)
    if not free.size or not np.all(np.isfinite(H[np.ix_(free, free)])):
        return cov
    Hf = 0.5 * (H[np.ix_(free, free)] + H[np.ix_(free, free)].T)
    lam, V = np.linalg.eigh(Hf)
    good = lam > rel * max(float(np.max(np.abs(lam))), 1e-300)
    C = 2.0 * (V[:, good] / lam[good]) @ V[:, good].T
    bad_weight = np.sum(V[:, ~good] ** 2, axis=1)
    C[bad_weight > 0.1, :] = np.nan
    C[:, bad_weight > 0.1] = np.nan
    cov[np.ix_(free, free)] = C
    return cov


def shrinkage(fit: MixedFit, vp: VarParams) -> np.ndarray:
    """1 − SD_i(b̂_ij) / ω_j per random effect (0: the data determine each subject's value; near
    1: the EBEs collapse to the population value)."""
    omega = np.exp(np.asarray(vp.split(jnp.asarray(fit.theta))[0]))
    sd = np.std(fit.b, axis=0, ddof=1) if fit.b.shape[0] > 1 else np.zeros(vp.q)
    return 1.0 - sd / omega
