"""Tabulated crush curve of a frustum absorber, for the seat model (``docs/design.md`` §2).

The crush model (:mod:`neckjax.frustum`) gives successive folds with start ``u0_i``, crush
``Δu_i`` and mean force ``F̄_i`` (eq 7.24), and the energy absorbed up to any crushing distance,
``W(u)`` [J] (exact fold works, the fold in progress integrated to ``u``). The seat model needs a
force ``F(u)``; two tabulations, both linear between their nodes and held beyond the ends:

* ``"mean"`` (default): ``F̄_i`` at the fold centres ``u0_i + Δu_i/2``. Over each fold the work is
  ``F̄_i Δu_i`` up to the curvature of the ``F̄_i`` trend.
* ``"cells"``: cell averages ``F_j = (W(u_{j+1}) - W(u_j))/Δu`` on ``n_cells`` equal cells of
  ``[0, L]`` at the cell centres (fold-resolved). The crush model's instantaneous force is singular
  (integrable, ``~u^{-1/2}``) where each later fold starts: the cell average is finite, its height
  depends on the cell size, its energy does not. That spike is an artefact of the kinematic
  mechanism (zero-thickness hinges, rigid-plastic shell), hence the fold mean as default.

Both are differentiable in the design through the implicit (m, h) optimum of every fold.

Bottoming-out [A]: the crush model flattens the walls completely (docs/frustum.md §12); a real tube
densifies after an *effective* stroke ``s_u = η L`` (docs/frustum.md §8: an effective-crush factor
of about 0.7-0.75 reconciles the energy models with empirical fits). Beyond ``s_u`` the absorber
acts as a stiff linear contact, ``F(u) = F(s_u) + k_b (u - s_u)``.

SI units: m, N, J, kg.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from neckjax.frustum.crush import crush_history, work_at
from neckjax.frustum.geometry import mass as _frustum_mass
from neckjax.frustum.params import CrushOptions, FrustumDesign

__all__ = ["CrushCurve", "crush_curve", "curve_force", "curve_work", "ABSORBER_OPTIONS"]

#: crush-model options for the absorber: 20 folds reach 0.75 L for t0 >= 0.5 mm, R_top >= 12 mm,
#: L <= 200 mm (``CrushCurve.complete`` says when not)
ABSORBER_OPTIONS = CrushOptions(max_folds=20, n_gauss=32, grid=(8, 10))


class CrushCurve(NamedTuple):
    """Force-displacement curve of **one** absorber on a grid (arrays; batched under vmap)."""

    u_edges: jax.Array  # (n+1,) cell edges [m]
    work: jax.Array  # (n+1,) W(u_edges), energy absorbed from first contact [J]
    u_nodes: jax.Array  # (n,) cell centres [m]
    force: jax.Array  # (n,) cell-average force [N]
    stroke: jax.Array  # usable stroke s_u = η L [m]
    k_bottom: jax.Array  # densification (bottoming-out) stiffness [N/m]
    mass: jax.Array  # absorber mass (shell + foam) [kg]
    complete: jax.Array  # the crush model's folds reach the usable stroke (else raise max_folds)
    converged: jax.Array  # every active fold's (m, h) minimisation converged [bool]


def crush_curve(
    design: FrustumDesign,
    *,
    force_model: str = "mean",
    n_cells: int = 160,
    stroke_efficiency: float | jax.Array = 0.75,
    k_bottom: float | jax.Array = 2.0e7,
    opts: CrushOptions = ABSORBER_OPTIONS,
) -> CrushCurve:
    """Tabulate ``F(u)`` of one absorber over its length (see the module docstring).

    Args:
        design: the frustum (SI).
        force_model: ``"mean"`` (default): the mean force of every fold, ``F̄_i`` (eq 7.24), at the
            fold's centre ``u0_i + Δu_i/2``, linear in between; ``"cells"``: cell averages of the
            crush model's work over ``n_cells`` cells of ``[0, L]`` (fold-resolved, with the
            fold-start spikes). Static.
        n_cells: cells over ``[0, L]`` for ``"cells"`` (static).
        stroke_efficiency: η, usable stroke ``s_u = η L`` before bottoming-out [-].
        k_bottom: stiffness of the bottomed-out absorber ``k_b`` [N/m].
    """
    history = crush_history(design, opts)
    if force_model == "mean":
        ff = history.fold
        edges = jnp.concatenate([history.u0[:1] * 0.0, history.u0 + ff.du])
        work = jnp.concatenate([edges[:1] * 0.0, jnp.cumsum(ff.total * ff.du)])
        nodes, force = history.u0 + 0.5 * ff.du, ff.total
    elif force_model == "cells":
        edges = design.L * jnp.linspace(0.0, 1.0, n_cells + 1)
        work = jax.vmap(lambda u: work_at(design, history, u, opts))(edges)
        nodes, force = 0.5 * (edges[1:] + edges[:-1]), jnp.diff(work) / (edges[1] - edges[0])
    else:
        raise ValueError(f"force_model must be 'mean' or 'cells', got {force_model!r}")
    converged = jnp.all(jnp.where(history.active, history.converged, True))
    stroke = jnp.asarray(stroke_efficiency, float) * design.L
    complete = jnp.max(history.u0 + history.fold.du) >= stroke
    return CrushCurve(
        edges, work, nodes, force, stroke, jnp.asarray(k_bottom, float),
        _frustum_mass(design), complete, converged,
    )  # fmt: skip


def curve_force(curve: CrushCurve, u: jax.Array) -> jax.Array:
    """``F(u)`` [N] of one absorber at crush ``u`` [m]: linear between cell centres (held at the
    ends) up to ``s_u``, then ``F(s_u) + k_b (u - s_u)`` (bottoming-out)."""
    s = curve.stroke
    f_u = jnp.interp(jnp.minimum(u, s), curve.u_nodes, curve.force)
    f_s = jnp.interp(s, curve.u_nodes, curve.force)
    return jnp.where(u <= s, f_u, f_s + curve.k_bottom * (u - s))


def curve_work(curve: CrushCurve, u: jax.Array) -> jax.Array:
    """Crush model energy ``W(u)`` [J] (linear between the tabulated edges), for energy checks."""
    return jnp.interp(u, curve.u_edges, curve.work)

