"""Crushing force of the foam-filled frustum: one fold and successive folds (docs/frustum.md §3-§6).

The instantaneous force is ``F = (dW/dθ1)/(du/dθ1)`` (eqs 7.20, 7.23) with

* hinge bending ``W_b`` (eq 7.12 with ``(1-a1)``, closed form docs/frustum.md §3.1),
* circumferential (hoop) stretching/compression ``W_c`` (eq 7.14, closed form docs/frustum.md §3.2),
* foam crushing ``F_foam = σ_f π (R_b + R_f)²/4`` (eqs 7.15-7.17),
* shell penetration into the foam ``W_ind`` with the revised lengths ``L1*, L2*``
  (eqs 7.28-7.37, docs/frustum.md §3.4),
* shell-foam friction ``W_fr`` (eqs 7.38-7.44, docs/frustum.md §3.5).

The mean force of a fold (eq 7.24) integrates the rates in ``θ1`` (bounded integrand) with
Gauss-Legendre nodes; the shell part is closed form (one fold: :mod:`neckjax.frustum.fold`,
re-exported here). Successive folds update the radii fold to fold
(``b^(i+1) = f^(i)``) and re-optimise (m, h) in each fold until the stroke is used
(docs/frustum.md §6).

All functions are pure and work under ``jit``/``vmap``/``grad``. SI units: m, rad, N, Pa, J.

Reference: Yang et al., Int. J. Crashworthiness 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462;
``docs/frustum.md``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neckjax.frustum.fold import (  # the one-fold layer, re-exported
    DEFAULT_OPTIONS,
    TINY,
    FoldForce,
    InstantForce,
    Rates,
    energy_rates,
    fold_mean_force,
    fold_work_until,
    hinge_moment,
    instantaneous_force,
    shell_work,
)
from neckjax.frustum.geometry import FoldGeometry, theta_final
from neckjax.frustum.optimize import optimal_fold
from neckjax.frustum.params import CrushOptions, FrustumDesign

__all__ = [
    "hinge_moment",
    "Rates",
    "energy_rates",
    "shell_work",
    "FoldForce",
    "fold_mean_force",
    "InstantForce",
    "instantaneous_force",
    "fold_work_until",
    "History",
    "crush_history",
    "history_curve",
    "work_at",
    "cylinder_mean_force",
    "cylinder_optimum",
]


class History(NamedTuple):
    """Successive folds (leading axis ``max_folds``); entries with ``active == False`` are unused."""

    fold: FoldForce  # per-fold mean forces, works and geometry
    u0: jax.Array  # crushing distance where each fold starts [m]
    active: jax.Array  # fold belongs to the crush of the stroke (bool)
    converged: jax.Array  # the (m, h) minimisation of the fold succeeded (bool)
    running_mean: jax.Array  # Σ F̄_i Δu_i / Σ Δu_i over active folds up to i [N]
    stroke: jax.Array  # the stroke the folds fill, L [m]

    @property
    def n_folds(self) -> jax.Array:
        return jnp.sum(self.active, axis=-1)

    @property
    def complete(self) -> jax.Array:
        """``True`` if the ``max_folds`` folds reach the stroke (else raise ``max_folds``)."""
        end = self.u0 + self.fold.du
        return jnp.max(end, axis=-1) >= self.stroke


def crush_history(design: FrustumDesign, opts: CrushOptions = DEFAULT_OPTIONS) -> History:
    """Successive folds until the stroke ``L`` is used (docs/frustum.md §6).

    Fold 1 starts at ``R_top`` with ``a1 = 1``; fold ``i+1`` starts at ``R_f`` of fold ``i``
    (``b^(i+1) = f^(i)``) with ``a1 = 0``. In each fold (m, h) minimise ``F̄_shell + F̄_inter``
    (``opts.reoptimise``, default) or keep the fold-1 optimum. A fold is *active* if it starts
    before ``L`` (``last_fold="full"``) or ends before ``L`` (``"drop"``).
    """
    stroke = design.L
    first = None if opts.reoptimise else optimal_fold(design, 1.0, design.R_top, opts)

    def step(carry, i):
        u0, R_in = carry
        a1 = jnp.where(i == 0, 1.0, 0.0)
        # one traced minimisation per fold (a1 is data, not a branch): keeps the program small
        opt = optimal_fold(design, a1, R_in, opts) if opts.reoptimise else first
        m, h2, ok = opt.m, opt.h2, opt.converged
        ff = fold_mean_force(design, m, h2, a1, R_in, opts)
        if opts.last_fold == "full":
            active = u0 < stroke
        else:
            active = u0 + ff.du <= stroke
        return (u0 + ff.du, ff.R_f), (ff, u0, active, ok)

    init = (jnp.zeros_like(stroke), jnp.asarray(design.R_top, dtype=float))
    _, (ff, u0, active, ok) = jax.lax.scan(step, init, jnp.arange(opts.max_folds))
    w = jnp.where(active, ff.du, 0.0)
    running = jnp.cumsum(w * ff.total) / jnp.maximum(jnp.cumsum(w), TINY)
    return History(ff, u0, active, ok, running, stroke)


def _fold_of(design: FrustumDesign, history: History) -> FoldGeometry:
    f = history.fold
    alpha = jnp.broadcast_to(design.alpha, f.m.shape)
    return FoldGeometry(f.m, f.h1, f.h2, f.a1, f.R_b, f.R_d, f.R_f, alpha)


def history_curve(
    design: FrustumDesign, history: History, opts: CrushOptions = DEFAULT_OPTIONS, n: int = 200
) -> tuple[jax.Array, InstantForce]:
    """Instantaneous force over every fold of ``history`` at ``n`` points of θ1 per fold.

    Returns ``(u_global, force)`` with arrays of shape ``(max_folds, n)``; ``u_global`` is the
    crushing distance from the first contact [m]. Points are uniform in θ1 on ``(0, θ_f]``.
    """
    thf = theta_final(design.alpha)
    th = thf * (jnp.arange(1, n + 1) / n)
    fold = _fold_of(design, history)
    force = jax.vmap(lambda f: instantaneous_force(design, f, th, opts))(fold)
    return history.u0[:, None] + force.u, force


def work_at(
    design: FrustumDesign, history: History, crush: jax.Array, opts: CrushOptions = DEFAULT_OPTIONS
) -> jax.Array:
    """Total energy absorbed from first contact to crushing distance ``crush`` [J].

    Continuous in ``crush`` and in the design: completed folds count fully, the fold in progress
    partially (``u(θ*) = crush - u0``). Folds not reached contribute 0.
    """
    fold = _fold_of(design, history)
    local = crush - history.u0
    return jnp.sum(jax.vmap(lambda f, c: fold_work_until(design, f, c, opts))(fold, local))


def cylinder_mean_force(
    R: jax.Array, t: jax.Array, sigma: jax.Array, m: jax.Array, h: jax.Array, first: bool = False
) -> jax.Array:
    """Closed-form mean force of the empty cylinder (α = 0, r = 1, von Mises hinge) [N]
    (docs/frustum.md §7).

    Later fold: ``3π² R M_p/h + 2π(1-2m) M_p + π σ t h [m² + (1-m)²]``; first fold:
    ``{2π M_p[5πR/2 + 2(1-2m)h] + π σ t h² [3m² + 2(1-m)²]}/((2+m) h)``, ``M_p = σ t²/(2√3)``.
    """
    Mp = sigma * t**2 / (2.0 * np.sqrt(3.0))
    if first:
        num = 2 * jnp.pi * Mp * (2.5 * jnp.pi * R + 2 * (1 - 2 * m) * h) + jnp.pi * sigma * t * h**2 * (
            3 * m**2 + 2 * (1 - m) ** 2
        )
        return num / ((2.0 + m) * h)
    return (
        3 * jnp.pi**2 * R * Mp / h
        + 2 * jnp.pi * (1 - 2 * m) * Mp
        + jnp.pi * sigma * t * h * (m**2 + (1 - m) ** 2)
    )


def cylinder_optimum(R: float, t: float, sigma: float) -> tuple[float, float, float]:
    """Optimum ``(m*, h*, F̄*)`` of the later-fold cylinder closed form (docs/frustum.md §7), by
    fixed-point iteration of ``m* = 1/2 + M_p/(σ t h)``, ``h*² = 3π R M_p/(σ t [m² + (1-m)²])``. SI
    units."""
    Mp = sigma * t**2 / (2.0 * np.sqrt(3.0))
    m, h = 0.5, np.sqrt(3 * np.pi * R * Mp / (sigma * t * 0.5))
    for _ in range(200):
        m = 0.5 + Mp / (sigma * t * h)
        h = np.sqrt(3 * np.pi * R * Mp / (sigma * t * (m**2 + (1 - m) ** 2)))
    return float(m), float(h), float(cylinder_mean_force(R, t, sigma, m, h))
