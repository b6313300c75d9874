"""Injury criteria from a response's peak grid, with the exact loads evaluated only around peaks.

The accelerations and occipital-condyle loads at one time need the dynamics, a mass-matrix solve:
on the peak grid of a 300 ms run (16385 samples, :mod:`neckjax.simulation.simulate`) evaluating
them for :func:`neckjax.metrics.injury.criteria` took most of a population member's time
(``benchmarks/results/peak_windows.md``). Every criterion is a maximum over the samples, so here:

1. an **estimate** of the loads on the whole grid, with the accelerations taken from 4th-order
   central differences of the dense solution's rates (:meth:`~neckjax.model.dynamics.HeadNeck.loads_given_accelerations`,
   no mass matrix; O(h⁴) from the exact ones, largest where a rotational stop rings), gives the
   **candidates**: the ``per_series`` largest local maxima of each load series (NIC in each
   direction inside its window; Nij and Nkm overall and in each of their four combinations) and
   each combination's largest quadrant-boundary crossing
   (:func:`~neckjax.metrics.injury.quadrant_edge_values`). Where the 2nd-order estimate's force
   differs from it by more than the force's distance from zero, the sample counts for both sides
   (a quadrant entered for a sample or two during a stop contact is not missed);
2. around each candidate the exact loads are evaluated on ``2·half + 1`` peak-grid samples (a
   **window**);
3. each load criterion is its refined maximum (parabola, quadrant and window edges, as in
   :mod:`neckjax.metrics.injury`) over the windows.

A value equals the whole-grid value (:func:`~neckjax.metrics.injury.load_criteria` of
``Response.fine()``) when the whole grid's arg-max sample lies inside a window; it can differ only
where the estimate ranks two near-equal local maxima of one series the other way, or misses a
quadrant the exact loads enter for a sample or two. ``tests/test_peak_windows.py`` and
``benchmarks/bench_peak_windows.py`` compare both on the catalogue's cases and on population
members. The angle criteria (IV-NIC, LIMFRAC) and the head's rotation and x position relative to
T1 need the states only: they come from the whole grid (:func:`state_samples`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from neckjax.metrics import injury
from neckjax.model.dynamics import accelerations_from_rates, n_coords

#: local maxima of each load series whose exact loads are evaluated around them
PER_SERIES = 3
#: peak-grid samples either side of a candidate in its window
HALF = 4
#: samples per block of the estimated loads (:func:`estimated_loads`)
_BLOCK = 2048


class LoadSamples(eqx.Module):
    """The outputs the load criteria read, at some peak-grid times (leading axes: windows)."""

    t: jax.Array  # [s]
    oc_acc: jax.Array  # (..., 2) [m/s^2] occipital condyles (Response.points_acc row OC_ROW)
    oc_vel: jax.Array  # (..., 2) [m/s] relative to T1, lab axes (what NIC reads)
    oc_fx: jax.Array  # [N]
    oc_fz: jax.Array  # [N]
    oc_my: jax.Array  # [N m]
    dense_grid: bool = eqx.field(static=True, default=True)  # True: maxima refined between samples


class StateSamples(eqx.Module):
    """What the states alone give on the whole peak grid (no dynamics evaluated)."""

    t: jax.Array  # (n_f,) [s]
    phi: jax.Array  # (n_f, 8) [rad]
    head_rot_t1: jax.Array  # (n_f,) [rad] Σ φ
    head_x_t1: jax.Array  # (n_f,) [m] head x in T1 axes, relative to the first sample
    dense_grid: bool = eqx.field(static=True, default=True)


def state_samples(response) -> StateSamples:
    """Joint angles and head position relative to T1 on the whole peak grid of ``response``."""
    kin = jax.vmap(response.field.relative_kinematics)(response.fine_y)
    head = kin["head_t1"]
    return StateSamples(t=response.fine_t, phi=kin["phi"], head_rot_t1=kin["phi"].sum(-1),
                        head_x_t1=head[:, 0] - head[0, 0])  # fmt: skip


def _load_fields(out) -> dict:
    """The fields of :class:`LoadSamples` (all but ``t``) from an outputs dictionary ``out``."""
    return dict(oc_acc=out["points_acc"][..., injury.OC_ROW, :],
                oc_vel=out["points_vel"][..., injury.OC_ROW, :],
                oc_fx=out["oc_fx"], oc_fz=out["oc_fz"], oc_my=out["oc_my"])  # fmt: skip


def _load_samples(t, out) -> LoadSamples:
    """The :class:`LoadSamples` of an outputs dictionary ``out`` at times ``t``."""
    return LoadSamples(t=t, **_load_fields(out))


def load_samples(field, t, y) -> LoadSamples:
    """The exact :class:`LoadSamples` of the states ``y`` (n, n_y) at times ``t`` (n,)."""
    return _load_samples(t, jax.vmap(field.outputs)(t, y))


def _rate_derivatives(v, h):
    """(4th-order, 2nd-order) central differences of ``v`` (n, m) on a uniform grid of spacing
    ``h``; the 4th-order one falls back to the 2nd order beside the ends, and both are one-sided
    (2nd order) at them."""
    ends = ((-3.0 * v[:1] + 4.0 * v[1:2] - v[2:3]) / (2.0 * h),
            (3.0 * v[-1:] - 4.0 * v[-2:-1] + v[-3:-2]) / (2.0 * h))  # fmt: skip
    d2 = (v[2:] - v[:-2]) / (2.0 * h)  # samples 1 .. n-2
    d4 = (v[:-4] - 8.0 * v[1:-3] + 8.0 * v[3:-1] - v[4:]) / (12.0 * h)  # samples 2 .. n-3
    second = jnp.concatenate([ends[0], d2, ends[1]])
    fourth = jnp.concatenate([ends[0], d2[:1], d4, d2[-1:], ends[1]])
    return fourth, second


def estimated_loads(response) -> tuple[LoadSamples, LoadSamples]:
    """The loads on the whole peak grid of ``response`` with the accelerations estimated from
    the rates by central differences (step 1 of the module doc): (4th order, 2nd order). The
    first ranks the candidates; their difference bounds its error where a force changes sign
    (:func:`candidates`). Not the exact loads: use them to find where to evaluate those."""
    field, t, y = response.field, response.fine_t, response.fine_y
    n = n_coords(field.model)
    fourth, second = _rate_derivatives(y[:, n : 2 * n], t[1] - t[0])  # the peak grid is uniform

    # both estimates of a sample from one evaluation of its kinematics and joint moments, in a
    # loop over blocks of samples: as plain array operations, XLA:CPU fused the whole load
    # computation into each of the ~20 series of the candidates and evaluated it again in each
    # (a loop's results are kept in memory; benchmarks/results/chunk_profile.md)
    qdd = accelerations_from_rates(jnp.stack([fourth, second], axis=1), field.model)

    def at(args):  # one sample: leaves (2, ...)
        return _load_fields(field.loads_given_accelerations(*args))

    both = jax.lax.map(at, (t, y, qdd), batch_size=_BLOCK)  # leaves (n_f, 2, ...)
    return tuple(LoadSamples(t=t, **{k: v[:, i] for k, v in both.items()}) for i in (0, 1))


def _local_maxima(x, k: int) -> list:
    """Indices of the ``k`` largest local maxima of ``x`` (n,) (-inf: not selected); index 0 where
    there are fewer. Argmax and select only (no sort, no scatter: the loop stays one kernel)."""
    ninf = jnp.full((1,), -jnp.inf, x.dtype)
    left, right = jnp.concatenate([ninf, x[:-1]]), jnp.concatenate([x[1:], ninf])
    score = jnp.where((x >= left) & (x >= right), x, -jnp.inf)
    where = jnp.arange(x.shape[0])
    found = []
    for _ in range(k):
        i = jnp.argmax(score)
        found.append(i)
        score = jnp.where(where == i, -jnp.inf, score)
    return found


def candidates(loads: LoadSamples, rough: LoadSamples | None = None, *, nij_intercepts,
               nic_window, nic_directions, per_series: int = PER_SERIES):
    """Sample indices (W,) of the candidate peaks of the estimated ``loads``: step 1 of the module
    doc. ``rough``: a less accurate estimate (:func:`estimated_loads`); where the forces of the
    two differ by more than a force's distance from zero, the sample counts for the combinations
    on both sides of it, so that a quadrant the loads enter for a sample or two is not missed."""
    found = []
    inside = injury.window_mask(loads.t, nic_window)
    for d in nic_directions:
        a_rel, v_rel = injury.nic_relative(loads, direction=d)
        found += _local_maxima(jnp.where(inside, injury.nic_series(a_rel, v_rel), -jnp.inf),
                               per_series)  # fmt: skip
    everywhere = jnp.ones(loads.t.shape, bool)
    for field, intercepts in (("oc_fz", injury.check_intercepts(nij_intercepts)),
                              ("oc_fx", injury.NKM_SCHMITT_2002)):  # fmt: skip
        force, moment = getattr(loads, field), loads.oc_my  # the moment needs no acceleration
        slack = 0.0 if rough is None else jnp.abs(force - getattr(rough, field))
        found += _local_maxima(injury.normalised_load(force, moment, intercepts), per_series)
        for pos_f, pos_m in injury.QUADRANT_SIGNS:
            side = (force >= -slack) if pos_f else (force < slack)
            member = side & ((moment >= 0.0) == pos_m)
            value = (jnp.abs(force) / (intercepts.tension if pos_f else intercepts.compression)
                     + jnp.abs(moment) / (intercepts.flexion if pos_m else intercepts.extension))
            found += _local_maxima(jnp.where(member, value, -jnp.inf), per_series)
        for edge in injury.quadrant_edge_values(force, moment, everywhere, intercepts):
            found.append(jnp.argmax(edge))  # pair (i, i + 1): both inside the window at i
    return jnp.stack(found)


def criteria(response, *, params=None, nij_intercepts=injury.NIJ_THESIS,
             nic_window=(0.0, 0.150), nic_directions=("rear",), per_series: int = PER_SERIES,
             half: int = HALF, states: StateSamples | None = None) -> dict:  # fmt: skip
    """:func:`neckjax.metrics.injury.criteria` of one simulated ``response`` (with its peak grid),
    the exact loads evaluated only in the windows of the module doc.

    ``nic_directions``: NIC is computed for the first (key ``NIC``) and each further one
    (``NIC_<direction>``). ``states``: :func:`state_samples` of the response, when the caller
    has it already. Without a peak grid, or one of fewer than ``2·half + 1`` samples, the whole
    grid is used (:func:`~neckjax.metrics.injury.criteria`). One response: ``vmap`` it for a
    batch.
    """
    first, *others = nic_directions
    n_f = 0 if getattr(response, "fine_t", None) is None else response.fine_t.shape[-1]
    if n_f < 2 * half + 1:
        src, _ = injury.peak_source(response)
        out = injury.criteria(src, params=params, nij_intercepts=nij_intercepts,
                              nic_window=nic_window, nic_direction=first)  # fmt: skip
        for d in others:
            out[f"NIC_{d}"] = injury.nic(src, window=nic_window, direction=d)
        return out
    field, t, y = response.field, response.fine_t, response.fine_y
    centres = candidates(*estimated_loads(response), nij_intercepts=nij_intercepts,
                         nic_window=nic_window, nic_directions=nic_directions,
                         per_series=per_series)  # fmt: skip
    start = jnp.clip(centres - half, 0, n_f - 1 - 2 * half)
    idx = start[:, None] + jnp.arange(2 * half + 1)  # (W, 2 half + 1) peak-grid samples
    flat = load_samples(field, t[idx.ravel()], y[idx.ravel()])
    windows = jax.tree_util.tree_map(lambda a: a.reshape(idx.shape + a.shape[1:]), flat)

    def largest(value):  # the largest over the windows of each criterion
        return jax.tree_util.tree_map(lambda a: jnp.max(a, axis=0), value)

    out = largest(injury.load_criteria(windows, nij_intercepts=nij_intercepts,
                                       nic_window=nic_window, nic_direction=first))  # fmt: skip
    for d in others:
        out[f"NIC_{d}"] = largest(injury.nic(windows, window=nic_window, direction=d))
    states = state_samples(response) if states is None else states
    out.update(injury.angle_criteria(states, params=params))
    return out
