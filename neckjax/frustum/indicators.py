"""Crashworthiness indicators from a force-displacement response (thesis §2.7.2).

* total energy absorbed ``TEA(d) = ∫_0^d F dx`` [J] (eq 2.5),
* specific energy absorption ``SEA = TEA / m_a`` [J/kg] (eq 2.6),
* mean crushing force ``F_m = TEA(d)/d`` [N] (eq 2.7),
* peak force ``F_max`` [N], crush force efficiency ``CFE = F_m / F_max`` [-],
* stroke efficiency ``S_e = d_max / L`` [-].

:func:`curve_indicators` works on any sampled curve (trapezoidal rule). :func:`frustum_indicators`
uses the crush model's exact fold works (no sampling error) and its capped instantaneous force for
the peak (the model force is singular where each later fold starts, docs/frustum.md §2.1/§10, so the
peak is the squash load ``2π R_b t0 r σ_y + σ_f π(R_b+R_f)²/4`` of the largest fold reached).

With full flattening and no wall thickness (docs/frustum.md §12) the model has no densification:
``d_max`` is the crush of the folds that are *complete* within the length ``L`` (the remaining
length is too short for another full fold).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from neckjax.frustum.crush import History, crush_history, history_curve, work_at
from neckjax.frustum.geometry import mass as _mass
from neckjax.frustum.params import CrushOptions, FrustumDesign

__all__ = ["Indicators", "curve_indicators", "frustum_indicators"]

_DEFAULT = CrushOptions()


class Indicators(NamedTuple):
    TEA: jax.Array  # total energy absorbed up to the crush distance [J]
    SEA: jax.Array  # specific energy absorption [J/kg]
    mass: jax.Array  # absorber mass [kg]
    F_mean: jax.Array  # mean crushing force [N]
    F_peak: jax.Array  # peak force [N]
    CFE: jax.Array  # crush force efficiency F_mean/F_peak [-]
    SE: jax.Array  # stroke efficiency d_max/L [-]
    crush: jax.Array  # crush distance d the indicators refer to [m]
    d_max: jax.Array  # usable stroke [m]


def curve_indicators(
    u: jax.Array, F: jax.Array, mass: jax.Array, length: jax.Array, d_max: jax.Array | None = None
) -> Indicators:
    """Indicators of a sampled curve ``F(u)`` (``u`` increasing, from 0) [m], [N].

    Args:
        mass: absorber mass [kg]. length: initial absorber length L [m].
        d_max: usable stroke [m]; defaults to the last ``u``.
    """
    u = jnp.asarray(u, dtype=float)
    F = jnp.asarray(F, dtype=float)
    tea = jnp.sum(0.5 * (F[1:] + F[:-1]) * jnp.diff(u))
    d = u[-1] - u[0]
    fm = tea / d
    fp = jnp.max(F)
    dm = d if d_max is None else jnp.asarray(d_max, dtype=float)
    return Indicators(tea, tea / mass, jnp.asarray(mass, dtype=float), fm, fp, fm / fp, dm / length, d, dm)


def frustum_indicators(
    design: FrustumDesign,
    opts: CrushOptions = _DEFAULT,
    history: History | None = None,
    crush: jax.Array | None = None,
    n_curve: int = 64,
) -> Indicators:
    """Indicators of the crush model over ``[0, crush]`` (default ``crush = L``).

    ``TEA`` is exact (closed-form shell work plus Gauss quadrature of the interaction work, the
    fold in progress integrated up to ``crush``); the peak is the maximum of the capped
    instantaneous force (``opts.cap_force``) over the folds started before ``crush``.
    """
    if history is None:
        history = crush_history(design, opts)
    d = design.L if crush is None else jnp.asarray(crush, dtype=float)
    tea = work_at(design, history, d, opts)
    u, f = history_curve(design, history, opts, n=n_curve)
    started = (history.u0 < d)[:, None]
    peak = jnp.max(jnp.where(started & (u <= jnp.maximum(d, u[:, :1])), f.capped, 0.0))
    end = history.u0 + history.fold.du
    d_max = jnp.max(jnp.where(end <= design.L, end, 0.0))
    ma = _mass(design)
    fm = tea / d
    return Indicators(tea, tea / ma, ma, fm, peak, fm / peak, d_max / design.L, d, d_max)
