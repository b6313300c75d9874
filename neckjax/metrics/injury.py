"""Neck injury criteria computed from a :class:`~neckjax.simulation.simulate.Response`: NIC, Nij, Nkm, IV-NIC.

Pure ``jax.numpy`` functions of the response arrays, so every criterion can be jitted, vmapped over a
batch of responses and differentiated with respect to the model parameters. Where a criterion takes a
maximum over time, ``temperature=None`` gives the exact maximum (its gradient flows through the
arg-max sample); a positive ``temperature`` gives the smooth log-sum-exp maximum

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
- IV-NIC: Panjabi M.M. et al. (2004/2005), "Evaluation of the intervertebral neck injury criterion
  using simulated rear impacts", J. Biomech. 38:1694-1701; thesis eq. (2.4) and §4.4. The default
  range table is the thesis Table 3.5 (maximum intervertebral angles from Ivancic et al. [48] and
  Panjabi et al. [49]), the same limits the thesis MBD model is constrained to, so IV-NIC = 1 means
  "reached the thesis limit".
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp

NIC_THRESHOLD = 15.0  # [m^2/s^2] Boström et al. (1996)
NIJ_THRESHOLD = 1.0
NKM_THRESHOLD = 1.0
OC_ROW = 7  # row of ``Response.points`` at the occipital condyles (C0-C1 IAR), used for C1

_DEG = math.pi / 180.0


class NijIntercepts(NamedTuple):
    """Critical intercepts (positive magnitudes) of an Nij-type criterion [N, N, N·m, N·m]."""

    tension: float  # [N]  Fz > 0   (Nkm: anterior shear, Fx > 0)
    compression: float  # [N]  Fz < 0   (Nkm: posterior shear, Fx < 0)
    flexion: float  # [N m] My > 0
    extension: float  # [N m] My < 0


def _intercept_table() -> dict[str, NijIntercepts]:
    """``data/nij_intercepts.csv`` (with citations; ``neckjax/_data`` in a wheel)."""
    import csv

    from neckjax.core.resources import shipped_dir

    d = shipped_dir("data")
    path = None if d is None else d / "nij_intercepts.csv"
    if path is None or not path.is_file():
        raise FileNotFoundError("data/nij_intercepts.csv not found (an installation without "
                                "neckjax/_data?)")
    rows = [ln for ln in path.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    return {r["name"]: NijIntercepts(float(r["tension_N"]), float(r["compression_N"]),
                                     float(r["flexion_Nm"]), float(r["extension_Nm"]))
            for r in csv.DictReader(rows)}


_TABLE = _intercept_table()
#: Intercepts used in the thesis (§6, after Eppinger et al. 1999): 4500 N, 310 / 125 N·m.
NIJ_THESIS = _TABLE["thesis"]
#: Hybrid III 50th percentile male, in-position, FMVSS No. 208 S6.6 (49 CFR 571.208, 2000 rule).
NIJ_HYBRID_III_50M = _TABLE["hybrid3-50m"]
#: Nkm intercepts, Schmitt et al. (2002): shear ±845 N, flexion 88.1 N·m, extension 47.5 N·m.
NKM_SCHMITT_2002 = _TABLE["nkm-schmitt2002"]

NIJ_INTERCEPTS = {"thesis": NIJ_THESIS, "hybrid3-50m": NIJ_HYBRID_III_50M}

#: Nij combinations in the order of :func:`quadrants`: (axial sign, moment sign).
NIJ_NAMES = ("NTE", "NTF", "NCE", "NCF")
#: Nkm combinations: flexion/extension x anterior/posterior shear.
NKM_NAMES = ("NEA", "NFA", "NEP", "NFP")

#: IV-NIC range table [rad], joint order C7-T1 ... C0-C1 (thesis Table 3.5, after Ivancic et al. and
#: Panjabi et al.; the thesis prints rows C0-C1 first).
IV_NIC_RANGE_FLEX = tuple(d * _DEG for d in (14.5, 11.4, 11.9, 9.9, 16.4, 11.4, 9.4, 14.6))
IV_NIC_RANGE_EXT = tuple(d * _DEG for d in (10.6, 12.9, 10.9, 11.9, 9.6, 6.6, 6.4, 27.7))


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


def _window_mask(t, window):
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
    return s * response.points_acc[..., OC_ROW, 0], s * response.points_vel[..., OC_ROW, 0]


def nic(response, *, window=(0.0, 0.150), direction: str = "rear", temperature: float | None = None):
    """NIC_max [m²/s²]: maximum of 0.2·a_rel + v_rel² over ``window`` [s] (default the first 150 ms).

    C1 is the occipital-condyle point (``points`` row 7), T1 the model base; horizontal = lab x.
    Compare with :data:`NIC_THRESHOLD` (15 m²/s²).
    """
    a_rel, v_rel = nic_relative(response, direction=direction)
    mask = _window_mask(response.t, window)
    return smooth_max(nic_series(a_rel, v_rel), temperature=temperature, where=mask)


# ---- Nij / Nkm -------------------------------------------------------------------------------
def quadrants(force, moment):
    """One-hot (n_t, 4) membership of each sample in (force>=0 & M<0, force>=0 & M>=0,
    force<0 & M<0, force<0 & M>=0), i.e. (NTE, NTF, NCE, NCF) for Nij with ``force = Fz``.

    Zero force counts as tension, zero moment as flexion, so each sample is in exactly one
    combination.
    """
    pos_f = jnp.asarray(force) >= 0.0
    pos_m = jnp.asarray(moment) >= 0.0
    return jnp.stack([pos_f & ~pos_m, pos_f & pos_m, ~pos_f & ~pos_m, ~pos_f & pos_m], axis=-1)


def normalised_load(force, moment, intercepts: NijIntercepts):
    """Per-sample |F|/F_int + |M|/M_int with the intercepts of the sample's own quadrant."""
    force, moment = jnp.asarray(force), jnp.asarray(moment)
    f_int = jnp.where(force >= 0.0, intercepts.tension, intercepts.compression)
    m_int = jnp.where(moment >= 0.0, intercepts.flexion, intercepts.extension)
    return jnp.abs(force) / f_int + jnp.abs(moment) / m_int


def _check_intercepts(intercepts) -> NijIntercepts:
    if isinstance(intercepts, str):
        try:
            return NIJ_INTERCEPTS[intercepts]
        except KeyError:
            raise ValueError(
                f"unknown intercept set {intercepts!r}; expected one of {sorted(NIJ_INTERCEPTS)}"
            ) from None
    intercepts = NijIntercepts(*intercepts)
    for name, v in intercepts._asdict().items():
        if not float(v) > 0:
            raise ValueError(f"intercept '{name}' must be > 0, got {v}")
    return intercepts


def _combined(force, moment, t, intercepts, names, window, temperature):
    intercepts = _check_intercepts(intercepts)
    value = normalised_load(force, moment, intercepts)
    member = quadrants(force, moment) & _window_mask(t, window)[..., None]
    out = {}
    for k, name in enumerate(names):
        peak = smooth_max(value, temperature=temperature, where=member[..., k])
        out[name] = jnp.maximum(peak, 0.0)  # 0 when the load never entered this quadrant
    out["max"] = jnp.maximum(
        smooth_max(value, temperature=temperature, where=_window_mask(t, window)), 0.0
    )
    return out


def nij(response, *, intercepts: NijIntercepts | str = NIJ_THESIS, window=None,
        temperature: float | None = None) -> dict:  # fmt: skip
    """Nij = Fz/F_int + My/M_int at the occipital condyles, per combination and overall.

    Returns ``{"NTE", "NTF", "NCE", "NCF", "max"}``: the peak over ``window`` [s] (default all
    samples) of the samples in each tension/compression x extension/flexion combination (0 if the
    load never entered it), and the overall maximum. ``intercepts``: a :class:`NijIntercepts`, or
    ``"thesis"`` (default, ±4500 N, 310/125 N·m) or ``"hybrid3-50m"`` (FMVSS 208).
    """
    return _combined(response.oc_fz, response.oc_my, response.t, intercepts, NIJ_NAMES, window,
                     temperature)  # fmt: skip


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
    return _combined(response.oc_fx, response.oc_my, response.t, intercepts, NKM_NAMES, window,
                     temperature)  # fmt: skip


# ---- IV-NIC ----------------------------------------------------------------------------------
def iv_nic(response, *, range_flex=IV_NIC_RANGE_FLEX, range_ext=IV_NIC_RANGE_EXT, window=None,
           temperature: float | None = None) -> dict:  # fmt: skip
    """IV-NIC per intervertebral level: peak rotation / physiological range (Panjabi et al.).

    ``range_flex``, ``range_ext`` [rad]: (8,) magnitudes, joint order C7-T1 ... C0-C1 (default thesis
    Table 3.5). Returns ``{"flexion": (8,), "extension": (8,), "level": (8,) = max of both,
    "max": scalar}`` (each >= 0; > 1 means the level exceeded its range).
    """
    rf, re = jnp.asarray(range_flex, float), jnp.asarray(range_ext, float)
    if rf.shape != (8,) or re.shape != (8,):
        raise ValueError(f"range tables must have shape (8,), got {rf.shape} and {re.shape}")
    if not isinstance(rf, jax.core.Tracer) and not isinstance(re, jax.core.Tracer):
        if not (np.all(np.asarray(rf) > 0) and np.all(np.asarray(re) > 0)):
            raise ValueError("physiological ranges must be > 0 rad")
    phi = response.phi  # (..., n_t, 8), + extension
    mask = _window_mask(response.t, window)[..., :, None]
    ext = smooth_max(phi / re, temperature=temperature, where=mask, axis=-2)
    flex = smooth_max(-phi / rf, temperature=temperature, where=mask, axis=-2)
    ext, flex = jnp.maximum(ext, 0.0), jnp.maximum(flex, 0.0)
    level = jnp.maximum(ext, flex)
    return {"flexion": flex, "extension": ext, "level": level, "max": jnp.max(level, axis=-1)}


# ---- all at once -----------------------------------------------------------------------------
def criteria(response, *, nij_intercepts: NijIntercepts | str = NIJ_THESIS,
             nic_window=(0.0, 0.150), nic_direction: str = "rear",
             temperature: float | None = None) -> dict:  # fmt: skip
    """Flat dict of scalar criteria: NIC, Nij (and its four combinations), Nkm (and its four),
    IV-NIC max and per level (``IVNIC_C7-T1`` ...). Vmappable over a batch of responses."""
    from neckjax.model.params import JOINT_NAMES

    out = {"NIC": nic(response, window=nic_window, direction=nic_direction, temperature=temperature)}
    n = nij(response, intercepts=nij_intercepts, temperature=temperature)
    out["Nij"] = n.pop("max")
    out.update(n)
    k = nkm(response, temperature=temperature)
    out["Nkm"] = k.pop("max")
    out.update(k)
    iv = iv_nic(response, temperature=temperature)
    out["IVNIC"] = iv["max"]
    for j, name in enumerate(JOINT_NAMES):
        out[f"IVNIC_{name}"] = iv["level"][..., j]
    return out
