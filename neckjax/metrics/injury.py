"""Neck injury criteria computed from a :class:`~neckjax.simulation.simulate.Response`: NIC, Nij, Nkm, IV-NIC.

Pure ``jax.numpy`` functions of the response arrays, so every criterion can be jitted, vmapped over a
batch of responses and differentiated with respect to the model parameters.

**Where the peaks come from.** A :class:`~neckjax.simulation.simulate.Response` of ``simulate``
carries its peak grid (the solver's dense output sampled every <= 0.1 ms, independent of
``n_save``); :func:`criteria` and each criterion evaluate there (:func:`peak_source`) and refine
the sampled maximum with the parabola through it and its two neighbours (:func:`peak_max`), so
the values do not depend on the save grid (``tests/test_peak_grid.py``: 151 vs 12001 saved
samples). Arrays without a peak grid (measured data, hand-built stand-ins) use their samples as
given. ``temperature=None`` gives that (refined) maximum, whose gradient flows through the
arg-max sample and its neighbours; a positive ``temperature`` gives the smooth log-sum-exp maximum

    smax_T(x) = T · log Σ_i exp(x_i / T),   max(x) <= smax_T(x) <= max(x) + T · log(n),

which spreads the gradient over the samples near the peak (useful for optimisation, where the
arg-max jumping between samples makes the hard maximum only piecewise smooth).

Sign conventions (see ``Response``): ``points*`` are relative to T1 in non-rotating lab axes with
x forward; the occipital-condyle loads ``oc_fx``, ``oc_fz``, ``oc_my`` are those the head exerts on
the neck in head axes, Fz > 0 tension, My > 0 flexion (SAE J211).

References:

- NIC: Boström O. et al. (1996), "A new neck injury criterion candidate for rear-end collisions
  taking into account shear forces and head extension", Proc. IRCOBI, 123-136; thesis eq. (2.1),
  threshold 15 m²/s².
- Nij: Eppinger R. et al. (1999), "Development of improved injury criteria for the assessment of
  advanced automotive restraint systems - II", NHTSA; thesis eq. (2.2) and §6 (intercepts
  Fint = ±4500 N, Mint = 310 N·m flexion / 125 N·m extension). Hybrid III 50th male intercepts of
  FMVSS No. 208 S6.6 (49 CFR 571.208; NHTSA final rule, 65 FR 30680, 2000): 6806 N tension,
  6160 N compression, 310 N·m flexion, 135 N·m extension.
- Nkm: Schmitt K.-U., Muser M.H., Walz F.H., Niederer P.F. (2002), "Nkm - a proposal for a neck
  protection criterion for low-speed rear-end impacts", Traffic Injury Prevention 3(2):117-126,
  doi:10.1080/15389580212001; thesis eq. (2.3) and §6 (845 N shear, 88.1 / 47.5 N·m).
- IV-NIC: Panjabi M.M., Wang J.-L., Delson N. (1999), "Neck injury criterion based on
  intervertebral motions and its evaluation using an in vitro rear impact model", Proc. IRCOBI,
  179-190; Panjabi M.M., Ito S., Ivancic P.C., Rubin W. (2005), "Evaluation of the intervertebral
  neck injury criterion using simulated rear impacts", J. Biomech. 38:1694-1701; thesis eq. (2.4),
  §4.4. IV-NIC = peak intervertebral rotation / the intact level's physiological range of motion.
  The ranges are ``data/iv_nic_ranges.csv``: sagittal, Panjabi et al. (2001) Spine 26:2692-2700,
  rotation at 1.0 N·m (C7-T1, not tested there, repeats C6-C7); frontal, the thesis Table 4.4
  lateral ranges (the thesis' own physiological ranges). The model's rotational limits (thesis
  Table 3.5, much wider in the sagittal plane) are not physiological: :func:`limit_fraction`
  reports the fraction of them reached, a model-state diagnostic that is not IV-NIC.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

from neckjax.metrics.thresholds import (  # noqa: F401  (re-exported: injury.NIJ_THESIS, ...)
    IV_NIC_DEFAULT_SET, IV_NIC_RANGE_EXT, IV_NIC_RANGE_FLEX, IV_NIC_RANGES, NIJ_HYBRID_III_50M,
    NIJ_INTERCEPTS, NIJ_NAMES, NIJ_THESIS, NKM_NAMES, NKM_SCHMITT_2002, NijIntercepts,
    check_intercepts, iv_nic_ranges,
)  # fmt: skip

NIC_THRESHOLD = 15.0  # [m^2/s^2] Boström et al. (1996)
NIJ_THRESHOLD = 1.0
NKM_THRESHOLD = 1.0
OC_ROW = 7  # row of ``Response.points`` at the occipital condyles (C0-C1 IAR), used for C1

# ---- maxima ---------------------------------------------------------------------------------
def smooth_max(x, *, temperature: float | None = None, where=None, axis: int = -1):
    """Maximum of ``x`` along ``axis`` over the samples selected by ``where``.

    ``temperature=None``: the exact maximum. ``temperature=T > 0``: ``T·logsumexp(x/T)``, an upper
    bound within ``T·log(n)`` of the maximum, smooth in ``x``. With no selected sample the result is
    ``-inf``.
    """
    x = jnp.asarray(x)
    if temperature is None:
        return jnp.max(x, axis=axis, where=where, initial=-jnp.inf)
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0 or None, got {temperature}")
    # Masked entries get -inf (exp -> 0); the where-double keeps their gradient exactly zero.
    xs = x if where is None else jnp.where(where, x, 0.0)
    z = xs / temperature if where is None else jnp.where(where, xs / temperature, -jnp.inf)
    return temperature * logsumexp(z, axis=axis)


def peak_max(x, *, where=None, axis: int = -1, refine: bool = True,
             temperature: float | None = None):
    """Maximum of the sampled series ``x`` along ``axis`` (time) over the samples in ``where``.

    ``refine=True``: the vertex of the parabola through the arg-max sample and its two neighbours
    (when both are selected and the three are concave), the maximum of the series between its
    samples to O(h³) for a smooth peak; ``refine=False``: the largest sample. With ``temperature``,
    :func:`smooth_max` instead. No selected sample: ``-inf``.
    """
    if temperature is not None:
        return smooth_max(x, temperature=temperature, where=where, axis=axis)
    x = jnp.asarray(x)
    w = jnp.ones(x.shape, bool) if where is None else jnp.broadcast_to(where, x.shape)
    x, w = jnp.moveaxis(x, axis, -1), jnp.moveaxis(w, axis, -1)
    exact = jnp.max(x, axis=-1, where=w, initial=-jnp.inf)
    n = x.shape[-1]
    if not refine or n < 3:
        return exact
    i = jnp.argmax(jnp.where(w, x, -jnp.inf), axis=-1)[..., None]

    def at(k):
        k = jnp.clip(k, 0, n - 1)
        return jnp.take_along_axis(x, k, -1)[..., 0], jnp.take_along_axis(w, k, -1)[..., 0]

    (ym, wm), (y0, _), (yp, wp) = at(i - 1), at(i), at(i + 1)
    curv = ym - 2.0 * y0 + yp
    ok = (i[..., 0] > 0) & (i[..., 0] < n - 1) & wm & wp & (curv < 0.0) & jnp.isfinite(exact)
    p = 0.5 * (ym - yp) / jnp.where(ok, curv, -1.0)  # vertex offset in samples, |p| <= 1/2
    return jnp.where(ok, y0 - 0.25 * (ym - yp) * p, exact)


def peak_source(response):
    """(the response to take peaks from, refine): its peak grid (``Response.fine()``, refined
    maxima) when it has one, else the response itself with its samples as given."""
    if getattr(response, "fine_t", None) is not None and callable(getattr(response, "fine", None)):
        response = response.fine()
    return response, bool(getattr(response, "dense_grid", False))


def window_mask(t, window):
    """True at the times ``t`` [s] inside ``window`` = (start, end) [s], everywhere for None."""
    if window is None:
        return jnp.ones(jnp.shape(t), dtype=bool)
    lo, hi = window
    if not hi > lo:
        raise ValueError(f"window must be (t_start, t_end) with t_end > t_start, got {window}")
    return (t >= lo) & (t <= hi)


# ---- NIC -----------------------------------------------------------------------------------
def nic_series(a_rel, v_rel):
    """NIC(t) = 0.2·a_rel(t) + v_rel(t)² [m²/s²] from relative acceleration [m/s²] and velocity [m/s]."""
    return 0.2 * jnp.asarray(a_rel) + jnp.asarray(v_rel) ** 2


def nic_relative(response, *, direction: str = "rear"):
    """(a_rel, v_rel) [m/s², m/s]: horizontal T1-minus-C1 motion (Boström's sign) for a rear impact.

    Boström et al. define a_rel = a_x(T1) - a_x(C1) with x forward, positive when the torso is pushed
    forward ahead of the head (rear impact). ``Response.points_acc`` holds C1 minus T1, so the rear
    sign is its negative; ``direction="front"`` flips it (head moving forward relative to T1).
    """
    if direction not in ("rear", "front"):
        raise ValueError(f"direction must be 'rear' or 'front', got {direction!r}")
    s = -1.0 if direction == "rear" else 1.0
    acc = getattr(response, "oc_acc", None)  # peak_windows.LoadSamples: that row alone
    if acc is None:
        acc, vel = response.points_acc[..., OC_ROW, :], response.points_vel[..., OC_ROW, :]
    else:
        vel = response.oc_vel
    return s * acc[..., 0], s * vel[..., 0]


def nic(response, *, window=(0.0, 0.150), direction: str = "rear", temperature: float | None = None):
    """NIC_max [m²/s²]: maximum of 0.2·a_rel + v_rel² over ``window`` [s] (default the first 150 ms).

    C1 is the occipital-condyle point (``points`` row 7), T1 the model base; horizontal = lab x.
    Compare with :data:`NIC_THRESHOLD` (15 m²/s²).
    """
    response, refine = peak_source(response)
    a_rel, v_rel = nic_relative(response, direction=direction)
    mask = window_mask(response.t, window)
    series = nic_series(a_rel, v_rel)
    peak = peak_max(series, temperature=temperature, where=mask, refine=refine)
    if refine and temperature is None and window is not None:  # a peak at the window's edge
        for edge in window:
            at = jnp.vectorize(lambda t, y, e=edge: jnp.interp(e, t, y, left=-jnp.inf,
                                                               right=-jnp.inf),
                               signature="(n),(n)->()")  # fmt: skip
            peak = jnp.maximum(peak, at(response.t, series))
    return peak


# ---- Nij / Nkm -------------------------------------------------------------------------------
#: (force >= 0, moment >= 0) of each combination, in the order of :func:`quadrants`
QUADRANT_SIGNS = ((True, False), (True, True), (False, False), (False, True))


def quadrants(force, moment):
    """One-hot (n_t, 4) membership of each sample in (force>=0 & M<0, force>=0 & M>=0,
    force<0 & M<0, force<0 & M>=0), i.e. (NTE, NTF, NCE, NCF) for Nij with ``force = Fz``.

    Zero force counts as tension, zero moment as flexion, so each sample is in exactly one
    combination.
    """
    pos_f = jnp.asarray(force) >= 0.0
    pos_m = jnp.asarray(moment) >= 0.0
    return jnp.stack([(pos_f if f else ~pos_f) & (pos_m if m else ~pos_m)
                      for f, m in QUADRANT_SIGNS], axis=-1)  # fmt: skip


def normalised_load(force, moment, intercepts: NijIntercepts):
    """Per-sample |F|/F_int + |M|/M_int with the intercepts of the sample's own quadrant."""
    force, moment = jnp.asarray(force), jnp.asarray(moment)
    f_int = jnp.where(force >= 0.0, intercepts.tension, intercepts.compression)
    m_int = jnp.where(moment >= 0.0, intercepts.flexion, intercepts.extension)
    return jnp.abs(force) / f_int + jnp.abs(moment) / m_int


def _combined(response, fields, intercepts, names, window, temperature):
    response, refine = peak_source(response)
    force, moment = (getattr(response, f) for f in fields)
    intercepts = check_intercepts(intercepts)
    value = normalised_load(force, moment, intercepts)
    inside = window_mask(response.t, window)
    member = quadrants(force, moment) & inside[..., None]
    edge = _quadrant_edges(force, moment, inside, intercepts) if refine and temperature is None \
        else None  # fmt: skip
    out = {}
    for k, name in enumerate(names):
        peak = peak_max(value, temperature=temperature, where=member[..., k], refine=refine)
        if edge is not None:
            peak = jnp.maximum(peak, edge[k])
        # 0 when the load never entered this quadrant; the where (a select) keeps the -inf's
        # NaN tangent out of forward-mode derivatives
        seen = jnp.isfinite(peak)
        out[name] = jnp.maximum(jnp.where(seen, peak, 0.0), 0.0)
    if temperature is None:  # the largest of the four, each refined within its own quadrant
        out["max"] = functools.reduce(jnp.maximum, (out[n] for n in names))
    else:
        out["max"] = jnp.maximum(smooth_max(value, temperature=temperature, where=inside), 0.0)
    return out


def _quadrant_edges(force, moment, inside, intercepts: NijIntercepts):
    """Largest value of each combination (order of :func:`quadrants`) where the linear interpolant
    between two selected samples crosses into or out of it (F = 0 or M = 0): a peak on a quadrant
    boundary, which the samples on one side only approach to O(h). -inf where none."""
    return [jnp.max(v, axis=-1, initial=-jnp.inf)
            for v in quadrant_edge_values(force, moment, inside, intercepts)]


def quadrant_edge_values(force, moment, inside, intercepts: NijIntercepts):
    """Per pair of neighbouring samples (n_t - 1 along the last axis), the value of each
    combination (order of :func:`quadrants`) where their linear interpolant crosses F = 0 or
    M = 0 into or out of it; -inf where it does not (:func:`_quadrant_edges` takes the maxima)."""
    f0, f1, m0, m1 = force[..., :-1], force[..., 1:], moment[..., :-1], moment[..., 1:]
    pair = inside[..., :-1] & inside[..., 1:]
    ninf = jnp.full(f0.shape, -jnp.inf)

    def crossing(a0, a1):
        cross = pair & ((a0 >= 0.0) != (a1 >= 0.0))
        s = jnp.where(cross, a0 / jnp.where(cross, a0 - a1, 1.0), 0.0)
        return cross, f0 + s * (f1 - f0), m0 + s * (m1 - m0)

    cf, _, mb = crossing(f0, f1)  # on F = 0: the moment term only, either force side
    cm, fb, _ = crossing(m0, m1)  # on M = 0: the force term only, either moment side
    m_int = jnp.where(mb >= 0.0, intercepts.flexion, intercepts.extension)
    f_int = jnp.where(fb >= 0.0, intercepts.tension, intercepts.compression)
    on_f = jnp.where(cf, jnp.abs(mb) / m_int, ninf)
    on_m = jnp.where(cm, jnp.abs(fb) / f_int, ninf)
    out = []
    for pos_f, pos_m in QUADRANT_SIGNS:
        a = jnp.where((mb >= 0.0) == pos_m, on_f, ninf)
        b = jnp.where((fb >= 0.0) == pos_f, on_m, ninf)
        out.append(jnp.maximum(a, b))
    return out


def nij(response, *, intercepts: NijIntercepts | str = NIJ_THESIS, window=None,
        temperature: float | None = None) -> dict:  # fmt: skip
    """Nij = Fz/F_int + My/M_int at the occipital condyles, per combination and overall.

    Returns ``{"NTE", "NTF", "NCE", "NCF", "max"}``: the peak over ``window`` [s] (default all
    samples) of the samples in each tension/compression x extension/flexion combination (0 if the
    load never entered it), and the overall maximum. ``intercepts``: a :class:`NijIntercepts`, or
    ``"thesis"`` (default, ±4500 N, 310/125 N·m) or ``"hybrid3-50m"`` (FMVSS 208).
    """
    return _combined(response, ("oc_fz", "oc_my"), intercepts, NIJ_NAMES, window, temperature)


def nkm(response, *, intercepts: NijIntercepts = NKM_SCHMITT_2002, window=None,
        temperature: float | None = None) -> dict:  # fmt: skip
    """Nkm = Fx/F_int + My/M_int (Schmitt et al. 2002) at the occipital condyles.

    Returns ``{"NEA", "NFA", "NEP", "NFP", "max"}`` (extension/flexion x anterior/posterior shear;
    anterior = ``oc_fx > 0``, the head pushing the neck forward in head axes; ``tension`` of the
    intercepts is the anterior and ``compression`` the posterior shear intercept).

    In a rear impact the neck drives the lagging head forward, so the head's load on the neck points
    posteriorly (``oc_fx < 0``) and the dominant combination is labelled NEP here. Dummy load cells
    report the load on the head (opposite sign), where the same state is "anterior"/positive shear:
    compare labels with that in mind. With Schmitt's equal shear intercepts (845 N) the values and
    the maximum do not depend on this choice.
    """
    return _combined(response, ("oc_fx", "oc_my"), intercepts, NKM_NAMES, window, temperature)


# ---- IV-NIC and the fraction of the rotational limits -------------------------------------------
def _angle_ratio(response, neg, pos, window, temperature, what: str, peaks=None) -> dict:
    """Peak phi / pos (phi > 0) and -phi / neg (phi < 0) per joint, (8,) magnitudes [rad].
    ``peaks``: :func:`_phi_peaks` of the response, when already taken (exact maxima only)."""
    rf, re = jnp.asarray(neg, float), jnp.asarray(pos, float)
    if rf.shape[-1:] != (8,) or re.shape[-1:] != (8,):
        raise ValueError(f"{what} tables must have shape (8,), got {rf.shape} and {re.shape}")
    if not isinstance(rf, jax.core.Tracer) and not isinstance(re, jax.core.Tracer):
        if not (np.all(np.asarray(rf) > 0) and np.all(np.asarray(re) > 0)):
            raise ValueError(f"{what} must be > 0 rad")
    if temperature is None:  # the ranges are positive constants: peak(phi / r) = peak(phi) / r
        hi, lo = _phi_peaks(response, window) if peaks is None else peaks
        ext, flex = hi / re, lo / rf
    else:
        response, refine = peak_source(response)
        phi = response.phi  # (..., n_t, 8), + extension
        mask = window_mask(response.t, window)[..., :, None]
        rf, re = rf[..., None, :], re[..., None, :]
        ext = peak_max(phi / re, temperature=temperature, where=mask, axis=-2, refine=refine)
        flex = peak_max(-phi / rf, temperature=temperature, where=mask, axis=-2, refine=refine)
    ext, flex = jnp.maximum(ext, 0.0), jnp.maximum(flex, 0.0)
    level = jnp.maximum(ext, flex)
    return {"flexion": flex, "extension": ext, "level": level, "max": jnp.max(level, axis=-1)}


def _phi_peaks(response, window=None):
    """(largest phi, largest -phi) per joint (..., 8) [rad] over ``window``, refined on a peak grid."""
    response, refine = peak_source(response)
    phi = response.phi  # (..., n_t, 8), + extension
    mask = window_mask(response.t, window)[..., :, None]
    both = jnp.concatenate([phi, -phi], axis=-1)  # one reduction for both signs
    top = peak_max(both, where=mask, axis=-2, refine=refine)
    return top[..., :8], top[..., 8:]


def iv_nic(response, *, range_flex=None, range_ext=None, plane: str = "sagittal",
           ranges: str | None = None, window=None, temperature: float | None = None) -> dict:
    """IV-NIC per intervertebral level: peak rotation / physiological range (Panjabi et al. 1999).

    The ranges [rad] are ``range_flex`` (phi < 0) and ``range_ext`` (phi > 0), (8,) magnitudes in
    joint order C7-T1 ... C0-C1, or else the set ``ranges`` of :data:`IV_NIC_RANGES` for ``plane``
    (default: sagittal Panjabi et al. 2001 at 1.0 N·m, frontal thesis Table 4.4). Returns
    ``{"flexion": (8,), "extension": (8,), "level": (8,) = max of both, "max": scalar}`` (each >= 0;
    > 1: the level rotated beyond its physiological range).
    """
    flex0, ext0 = iv_nic_ranges(plane, ranges)
    rf = flex0 if range_flex is None else range_flex
    re = ext0 if range_ext is None else range_ext
    return _angle_ratio(response, rf, re, window, temperature, "physiological ranges")


def limit_fraction(response, lim_flex, lim_ext, *, window=None,
                   temperature: float | None = None) -> dict:  # fmt: skip
    """Fraction of the model's rotational limits reached per joint (a model-state diagnostic, not
    IV-NIC): peak phi / ``lim_ext`` and -phi / ``lim_flex`` [rad, (8,)], e.g. ``params.lim_flex``.
    ~1 when a joint reaches its stop; the smooth stop lets it penetrate a little beyond. Same
    dictionary as :func:`iv_nic`."""
    return _angle_ratio(response, lim_flex, lim_ext, window, temperature, "rotational limits")


# ---- all at once -----------------------------------------------------------------------------
def criteria(response, *, params=None, nij_intercepts: NijIntercepts | str = NIJ_THESIS,
             nic_window=(0.0, 0.150), nic_direction: str = "rear",
             temperature: float | None = None) -> dict:  # fmt: skip
    """Flat dict of scalar criteria: NIC, Nij (and its four combinations), Nkm (and its four),
    IV-NIC max and per level (``IVNIC_C7-T1`` ...), all from the response's peak grid.

    With ``params`` (the :class:`~neckjax.model.params.NeckParams` of the run) IV-NIC uses the
    ranges of ``params.plane`` and the dict also has the diagnostic ``LIMFRAC`` (largest fraction
    of the rotational limits ``params.lim_flex/lim_ext`` reached) and ``LIMFRAC_<joint>``; without
    it, sagittal ranges and no LIMFRAC. Vmappable over a batch of responses (and params).
    The union of :func:`load_criteria` and :func:`angle_criteria`.
    """
    src, _ = peak_source(response)  # evaluated once, shared by every criterion below
    out = load_criteria(src, nij_intercepts=nij_intercepts, nic_window=nic_window,
                        nic_direction=nic_direction, temperature=temperature)
    out.update(angle_criteria(src, params=params, temperature=temperature))
    return out


def load_criteria(response, *, nij_intercepts: NijIntercepts | str = NIJ_THESIS,
                  nic_window=(0.0, 0.150), nic_direction: str = "rear",
                  temperature: float | None = None) -> dict:  # fmt: skip
    """The criteria of :func:`criteria` that need the accelerations and loads: NIC, Nij and Nkm
    (with their combinations). Every value is a maximum over the samples (refined on a peak
    grid), so those of disjoint sample sets combine by ``max`` (:mod:`neckjax.metrics.peak_windows`)."""
    src, _ = peak_source(response)
    out = {"NIC": nic(src, window=nic_window, direction=nic_direction, temperature=temperature)}
    n = nij(src, intercepts=nij_intercepts, temperature=temperature)
    out["Nij"] = n.pop("max")
    out.update(n)
    k = nkm(src, temperature=temperature)
    out["Nkm"] = k.pop("max")
    out.update(k)
    return out


def angle_criteria(response, *, params=None, temperature: float | None = None) -> dict:
    """The criteria of :func:`criteria` from the joint angles alone: IV-NIC (max and per level)
    and, with ``params``, LIMFRAC (max and per joint)."""
    from neckjax.model.params import JOINT_NAMES

    src, _ = peak_source(response)
    plane = "sagittal" if params is None else params.plane
    peaks = _phi_peaks(src) if temperature is None else None  # shared by both
    flex0, ext0 = iv_nic_ranges(plane)
    iv = _angle_ratio(src, flex0, ext0, None, temperature, "physiological ranges", peaks)
    out = {"IVNIC": iv["max"]}
    for j, name in enumerate(JOINT_NAMES):
        out[f"IVNIC_{name}"] = iv["level"][..., j]
    if params is not None:
        lf = _angle_ratio(src, params.lim_flex, params.lim_ext, None, temperature,
                          "rotational limits", peaks)  # fmt: skip
        out["LIMFRAC"] = lf["max"]
        for j, name in enumerate(JOINT_NAMES):
            out[f"LIMFRAC_{name}"] = lf["level"][..., j]
    return out
