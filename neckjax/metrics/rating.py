"""Objective rating of a model curve against a reference curve: ISO/TS 18571 (2014).

:func:`iso18571` is the exact metric (NumPy): curves are resampled to the standard's 10 kHz on the
evaluation interval, then four scores in [0, 1] are combined,

    R = 0.4 Z + 0.2 E_p + 0.2 E_M + 0.2 E_S

* **corridor** Z: inner/outer corridors of half-width a0·max|ref| and b0·max|ref| (a0 = 0.05,
  b0 = 0.5) around the reference; point score 1 inside the inner, 0 outside the outer,
  ((δo − |d|)/(δo − δi))^kz between (kz = 2); Z is the mean over points.
* **phase** E_p: the comparison curve is shifted against the reference by up to ε_p·N samples
  (ε_p = 0.2, i.e. the standard's "minimum overlap" 0.8); the shift n maximising the Pearson
  correlation (left shifts first; ties keep the smaller shift) gives E_p = ((ε_p N − |n|)/(ε_p N))^kp,
  kp = 1.
* **magnitude** E_M: dynamic time warping (Sakoe-Chiba band of 10 % of N, squared-difference cost)
  aligns the phase-shifted curves; ε_mag = ‖c_w − r_w‖₁ / ‖r_w‖₁, E_M = ((ε_M* − ε_mag)/ε_M*)^km,
  ε_M* = 0.5, km = 1.
* **slope** E_S: central-difference derivatives of the shifted curves, smoothed by a 9-point moving
  average (1, 3, 5, 7 points at the ends); ε_slope = ‖c' − r'‖₁ / ‖r'‖₁, E_S = (2 − ε_slope)/2,
  clipped to [0, 1].

It reproduces the TU Graz reference implementation (PyPI ``objective-rating-metrics``, class
``ISO18571``) step by step, including its DTW tie-breaking; ``tests/fixtures/iso18571_reference.json``
holds its scores for a set of signal pairs and the tests require agreement to 1e-3.

:func:`soft_iso18571` is a differentiable JAX surrogate meant as a training loss (smooth corridor
score, soft phase shift by a softmax over the correlation of all shifts, soft-DTW magnitude,
smooth-L1 slope). It is not the standard; it ranks model variants like the exact score.

References: ISO/TS 18571:2014 Road vehicles — Objective rating metric for non-ambiguous signals.
Barbat S. et al. (2013) Objective rating metric for dynamic systems, ESV paper 13-0376.
Cuturi M. & Blondel M. (2017) Soft-DTW, ICML, arXiv:1703.01541.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["ISO18571Params", "Rating", "iso18571", "iso18571_arrays", "soft_iso18571",
           "resample_pair"]

#: ISO/TS 18571 sampling rate for the evaluation [Hz].
ISO_RATE = 10_000.0


@dataclasses.dataclass(frozen=True)
class ISO18571Params:
    """The standard's default parameters (ISO/TS 18571:2014, Table 2)."""

    a0: float = 0.05  #: relative half-width of the inner corridor
    b0: float = 0.5  #: relative half-width of the outer corridor
    kz: float = 2.0  #: corridor score exponent
    kp: float = 1.0  #: phase score exponent
    km: float = 1.0  #: magnitude score exponent
    eps_p: float = 0.2  #: maximum allowed shift as a fraction of N (= 1 - minimum overlap 0.8)
    eps_m: float = 0.5  #: magnitude error giving score 0
    eps_s: float = 2.0  #: slope error giving score 0
    dtw_window: float = 0.1  #: Sakoe-Chiba band as a fraction of N
    weights: tuple[float, float, float, float] = (0.4, 0.2, 0.2, 0.2)  #: Z, E_p, E_M, E_S


@dataclasses.dataclass(frozen=True)
class Rating:
    """ISO/TS 18571 scores in [0, 1]; ``shift`` is the phase shift in samples (10 kHz)."""

    total: float
    corridor: float
    phase: float
    magnitude: float
    slope: float
    shift: int = 0

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


# ---- exact metric -------------------------------------------------------------------------------
def resample_pair(t_ref, y_ref, t_cmp, y_cmp, *, t_window=None, rate: float = ISO_RATE):
    """Both curves linearly resampled onto one grid at ``rate`` [Hz] over ``t_window`` [s].

    The default window is the overlap of the two time ranges.
    """
    t_ref, y_ref = np.asarray(t_ref, float), np.asarray(y_ref, float)
    t_cmp, y_cmp = np.asarray(t_cmp, float), np.asarray(y_cmp, float)
    for name, t, y in (("reference", t_ref, y_ref), ("comparison", t_cmp, y_cmp)):
        if t.ndim != 1 or t.shape != y.shape or t.size < 2:
            raise ValueError(f"{name}: t and y must be 1-D arrays of the same length >= 2")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
            raise ValueError(f"{name} curve contains NaN or infinite values")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{name}: t must be strictly increasing")
    if t_window is None:
        t0, t1 = max(t_ref[0], t_cmp[0]), min(t_ref[-1], t_cmp[-1])
    else:
        t0, t1 = map(float, t_window)
    if t1 <= t0:
        raise ValueError(f"empty evaluation interval [{t0}, {t1}] s")
    dt = 1.0 / rate
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    grid = t0 + dt * np.arange(n)
    return grid, np.interp(grid, t_ref, y_ref), np.interp(grid, t_cmp, y_cmp)


def iso18571(t_ref, y_ref, t_cmp, y_cmp, *, t_window=None,
             params: ISO18571Params = ISO18571Params()) -> Rating:
    """ISO/TS 18571 rating of comparison ``(t_cmp, y_cmp)`` against reference ``(t_ref, y_ref)``.

    Times in [s] (any consistent unit of y). Both curves are resampled to 10 kHz over
    ``t_window`` (default: the overlap of both time ranges) before rating.
    """
    _, r, c = resample_pair(t_ref, y_ref, t_cmp, y_cmp, t_window=t_window)
    return iso18571_arrays(r, c, params=params)


def iso18571_arrays(ref, cmp, *, params: ISO18571Params = ISO18571Params()) -> Rating:
    """ISO/TS 18571 rating of two curves already sampled on the same uniform grid."""
    r = np.asarray(ref, float)
    c = np.asarray(cmp, float)
    if r.ndim != 1 or r.shape != c.shape:
        raise ValueError(f"curves must be 1-D of equal length, got {r.shape} and {c.shape}")
    if r.size < 20:
        raise ValueError(f"ISO/TS 18571 needs at least 20 samples, got {r.size}")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(c))):
        raise ValueError("curves contain NaN or infinite values")
    if np.ptp(r) == 0:
        raise ValueError("the reference curve is constant: ISO/TS 18571 is undefined for it")
    p = params
    z = _corridor(r, c, p)
    n_shift, r_s, c_s = _phase_shift(r, c, p)
    ep = _phase_score(n_shift, r.size, p)
    em = _magnitude(r_s, c_s, p)
    es = _slope(r_s, c_s, p)
    w = p.weights
    total = w[0] * z + w[1] * ep + w[2] * em + w[3] * es
    return Rating(float(total), float(z), float(ep), float(em), float(es), int(n_shift))


def _corridor(r, c, p):
    t_norm = np.max(np.abs(r))
    inner, outer = p.a0 * t_norm, p.b0 * t_norm
    d = np.abs(r - c)
    with np.errstate(invalid="ignore"):
        ci = ((outer - d) / (outer - inner)) ** p.kz
    ci[d < inner] = 1.0
    ci[d > outer] = 0.0
    return float(np.sum(ci) / d.size)


def _corr(a, b):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.corrcoef(a, b)[0][-1]


def _phase_shift(r, c, p):
    """Shift of ``c`` maximising the correlation with ``r``; returns (n, r_shifted, c_shifted)."""
    max_shift = round(p.eps_p, 2)
    window = int(np.floor(c.size * max_shift) + 1)
    best = _corr(r, c)
    if not np.isfinite(best):
        best = -np.inf  # a constant comparison curve: any finite correlation wins
    n_best, r_s, c_s = 0, r, c
    for k in range(1, window):
        left = _corr(r[:-k], c[k:])  # comparison shifted left first (ISO: prefer rho_L)
        if left > best:
            best, n_best, r_s, c_s = left, k, r[:-k], c[k:]
        right = _corr(r[k:], c[:-k])
        if right > best:
            best, n_best, r_s, c_s = right, k, r[k:], c[:-k]
    return n_best, r_s.copy(), c_s.copy()


def _phase_score(n, size, p):
    thr = size * round(p.eps_p, 2)
    if n == 0:
        return 1.0
    if abs(n) >= thr:
        return 0.0
    return float(((thr - abs(n)) / thr) ** p.kp)


def _dtw_path(x, y, band: int):
    """DTW of x (rows) against y (columns), squared cost, band |i - j| <= band.

    Recursion D[i, j] = X[i, j] + min(D[i-1, j], D[i, j-1], D[i-1, j-1]) computed by anti-diagonals;
    the path is traced back from the end preferring (i-1, j), then (i, j-1), then (i-1, j-1) on ties
    (the order of the reference implementation's step pattern).
    """
    n, m = x.size, y.size
    inf = np.inf
    # D padded with one row/column of inf at index 0
    D = np.full((n + 1, m + 1), inf)
    for k in range(0, n + m - 1):  # anti-diagonal i + j = k
        i = np.arange(max(0, k - m + 1), min(n - 1, k) + 1)
        j = k - i
        keep = np.abs(i - j) <= band
        i, j = i[keep], j[keep]
        if i.size == 0:
            continue
        cost = (x[i] - y[j]) ** 2
        if k == 0:
            D[1, 1] = cost[0]
            continue
        prev = np.minimum(np.minimum(D[i, j + 1], D[i + 1, j]), D[i, j])
        D[i + 1, j + 1] = prev + cost
    if not np.isfinite(D[n, m]):
        raise ValueError("DTW band too narrow for the curve lengths")
    i, j = n - 1, m - 1
    path = [(i, j)]
    while not (i == 0 and j == 0):
        cands = (D[i, j + 1], D[i + 1, j], D[i, j])  # (i-1, j), (i, j-1), (i-1, j-1)
        s = int(np.argmin(cands))
        if cands[s] == inf:
            break
        if s == 0:
            i -= 1
        elif s == 1:
            j -= 1
        else:
            i, j = i - 1, j - 1
        path.append((i, j))
    path = np.asarray(path[::-1])
    return path[:, 0], path[:, 1]


def _magnitude(r_s, c_s, p):
    n = c_s.size
    band = int(np.ceil(p.dtw_window * n)) - 1
    ic, ir = _dtw_path(c_s, r_s, band)
    cw, rw = c_s[ic], r_s[ir]
    denom = np.sum(np.abs(rw))
    e = np.sum(np.abs(cw - rw)) / denom if denom > 0 else np.inf
    if e == 0:
        return 1.0
    if e > p.eps_m:
        return 0.0
    return float(((p.eps_m - e) / p.eps_m) ** p.km)


def _smoothed_derivative(y):
    d0 = np.gradient(y, 1.0 / ISO_RATE)
    d = np.zeros_like(d0)
    for idx, nr in enumerate((1, 3, 5, 7)):
        d[idx] = np.sum(d0[0:nr]) / nr
        d[-idx - 1] = np.sum(d0[-nr:]) / nr
    d[4:-4] = np.convolve(d0, np.ones(9) / 9, mode="valid")
    return d


def _slope(r_s, c_s, p):
    dc, dr = _smoothed_derivative(c_s), _smoothed_derivative(r_s)
    denom = np.sum(np.abs(dr))
    e = np.sum(np.abs(dc - dr)) / denom if denom > 0 else np.inf
    if e <= 0:
        return 1.0
    if e >= p.eps_s:
        return 0.0
    return float((p.eps_s - e) / p.eps_s)


# ---- differentiable surrogate ---------------------------------------------------------------------
def soft_iso18571(ref, cmp, *, params: ISO18571Params = ISO18571Params(), gamma_dtw: float = 0.01,
                  tau_phase: float = 1e-4, smooth: float = 1e-3, max_shift: int | None = None,
                  components: bool = False):
    """Differentiable surrogate of ISO/TS 18571 (JAX), for use in a training loss.

    ``ref`` and ``cmp`` are 1-D arrays on the same uniform grid (decimate to ~1 kHz for speed; the
    score changes little). Differences from the exact metric:

    * corridor: the point score uses a smooth |d| and a smooth clip of the ramp to [0, 1];
    * phase: the shift is the softmax(ρ(n)/τ)-weighted mean |n| over all shifts
      |n| ≤ ε_p N (ρ = Pearson correlation of the overlapping parts); the shifted curves are not
      cut (magnitude and slope use the unshifted curves);
    * magnitude: soft-DTW (Cuturi & Blondel 2017) with |·| cost and smoothing ``gamma_dtw`` (in
      units of max|ref|), divided by ‖ref‖₁; no band;
    * slope: the same smoothed derivatives, smooth L1.

    Returns the total (``components=True``: a dict with the four scores too), a JAX scalar.
    """
    out = _soft_core(ref, cmp, params, float(gamma_dtw), float(tau_phase), float(smooth),
                     None if max_shift is None else int(max_shift))
    return out if components else out["total"]


def _soft_core_impl(ref, cmp, params, gamma_dtw, tau_phase, smooth, max_shift):
    import jax
    import jax.numpy as jnp

    r = jnp.asarray(ref)
    c = jnp.asarray(cmp)
    n = r.shape[0]
    p = params
    scale = jnp.max(jnp.abs(r))
    eps = smooth * scale

    def sabs(v):
        return jnp.sqrt(v**2 + eps**2) - eps

    def clip01(u):
        # piecewise-linear clip: exact inside (0, 1), where the gradient matters
        return jnp.clip(u, 0.0, 1.0)

    # corridor
    d = sabs(r - c)
    inner, outer = p.a0 * scale, p.b0 * scale
    z = jnp.mean(clip01((outer - d) / (outer - inner)) ** p.kz)

    # phase: correlation for every shift via masks (shapes stay static)
    m = int(np.floor(n * round(p.eps_p, 2))) if max_shift is None else int(max_shift)
    shifts = np.arange(-m, m + 1)
    rho = jax.vmap(lambda s: _corr_dynamic(r, c, s))(jnp.asarray(shifts))
    wts = jax.nn.softmax(rho / tau_phase)
    n_soft = jnp.sum(wts * (jnp.sqrt(jnp.asarray(shifts, float) ** 2 + 0.25) - 0.5))
    thr = n * round(p.eps_p, 2)
    ep = clip01((thr - n_soft) / thr) ** p.kp

    # magnitude: soft-DTW with L1 cost
    sd = _soft_dtw(c / scale, r / scale, gamma_dtw)
    e_mag = jnp.maximum(sd, 0.0) * scale / jnp.sum(jnp.abs(r))
    em = clip01((p.eps_m - e_mag) / p.eps_m) ** p.km

    # slope
    dc, dr = _smoothed_derivative_jax(c), _smoothed_derivative_jax(r)
    e_s = jnp.sum(sabs(dc - dr) + 0.0) / jnp.sum(jnp.abs(dr))
    es = clip01((p.eps_s - e_s) / p.eps_s)

    w = p.weights
    total = w[0] * z + w[1] * ep + w[2] * em + w[3] * es
    return {"total": total, "corridor": z, "phase": ep, "magnitude": em, "slope": es}


def _soft_core(ref, cmp, params, gamma_dtw, tau_phase, smooth, max_shift):
    global _SOFT_JIT
    if _SOFT_JIT is None:
        import jax

        _SOFT_JIT = jax.jit(_soft_core_impl, static_argnums=(2, 3, 4, 5, 6))
    return _SOFT_JIT(ref, cmp, params, gamma_dtw, tau_phase, smooth, max_shift)


_SOFT_JIT = None


def _corr_dynamic(r, c, s):
    import jax.numpy as jnp

    n = r.shape[0]
    j = jnp.arange(n) + s
    w = ((j >= 0) & (j < n)).astype(r.dtype)
    cj = c[jnp.clip(j, 0, n - 1)]
    nw = jnp.sum(w)
    mr = jnp.sum(w * r) / nw
    mc = jnp.sum(w * cj) / nw
    cov = jnp.sum(w * (r - mr) * (cj - mc))
    vr = jnp.sum(w * (r - mr) ** 2)
    vc = jnp.sum(w * (cj - mc) ** 2)
    return cov / jnp.sqrt(vr * vc + 1e-30)


def _soft_dtw(x, y, gamma):
    """Soft-DTW value with |x_i - y_j| cost, by anti-diagonals (lax.scan), O(n·m) memory-free."""
    import jax
    import jax.numpy as jnp

    n, m = x.shape[0], y.shape[0]
    big = 1e10

    def softmin3(a, b, c):
        s = jnp.stack([a, b, c])
        return -gamma * jax.nn.logsumexp(-s / gamma, axis=0)

    # R over anti-diagonals, indexed by i (row); diag k holds cells (i, k - i)
    i = jnp.arange(n)

    def step(carry, k):
        prev2, prev1 = carry  # diagonals k-2 and k-1, arrays of length n indexed by i
        j = k - i
        valid = (j >= 0) & (j < m)
        cost = jnp.abs(x - y[jnp.clip(j, 0, m - 1)])
        up = jnp.concatenate([jnp.full((1,), big), prev1[:-1]])  # (i-1, j)
        left = prev1  # (i, j-1)
        diag = jnp.concatenate([jnp.full((1,), big), prev2[:-1]])  # (i-1, j-1)
        r = cost + softmin3(up, left, diag)
        r = jnp.where((k == 0) & (i == 0), cost, r)
        r = jnp.where(valid, r, big)
        return (prev1, r), None

    init = (jnp.full((n,), big), jnp.full((n,), big))
    (_, last), _ = jax.lax.scan(step, init, jnp.arange(n + m - 1))
    return last[n - 1]


def _smoothed_derivative_jax(y):
    import jax.numpy as jnp

    d0 = jnp.gradient(y) * ISO_RATE
    mid = jnp.convolve(d0, jnp.ones(9) / 9, mode="valid")
    head = jnp.stack([jnp.sum(d0[0:nr]) / nr for nr in (1, 3, 5, 7)])
    tail = jnp.stack([jnp.sum(d0[-nr:]) / nr for nr in (7, 5, 3, 1)])
    return jnp.concatenate([head, mid, tail])
