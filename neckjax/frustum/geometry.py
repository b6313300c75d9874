"""Geometry and kinematics of the three-limb fold of a conical frustum (docs/frustum.md §2).

Pure functions, elementwise in ``theta1``; SI units (m, rad). Frame: ``r`` radial, ``z`` axial and
positive towards the platen; the small end is on top, so radii grow downwards along the generator.

Reference: Yang et al., Int. J. Crashworthiness 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462,
eqs 7.1-7.9; ``docs/frustum.md`` §2.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from neckjax.frustum.params import FrustumDesign

__all__ = [
    "K_ratio",
    "theta_final",
    "h0",
    "FoldGeometry",
    "fold_geometry",
    "Kinematics",
    "kinematics",
    "fold_crush",
    "R_bottom",
    "generator_length",
    "shell_volume",
    "foam_volume",
    "mass",
    "squash_load",
]


def K_ratio(alpha: jax.Array) -> jax.Array:
    """Limb-length ratio ``K = h1/h2 = (1 + sin α)/(1 - sin α)`` (eq 7.4) [-]; α [rad]."""
    s = jnp.sin(alpha)
    return (1.0 + s) / (1.0 - s)


def theta_final(alpha: jax.Array) -> jax.Array:
    """Rotation of limbs 1 and 3 at full collapse, ``θ_f = π/2 - α`` [rad]."""
    return 0.5 * jnp.pi - alpha


def h0(R: jax.Array, t0: jax.Array) -> jax.Array:
    """Normalising fold length ``h0 = sqrt(2 R t0)`` [m]; R, t0 [m]."""
    return jnp.sqrt(2.0 * R * t0)


class FoldGeometry(NamedTuple):
    """One fold: folding parameter, limb lengths [m], switch and neutral-point radii [m]."""

    m: jax.Array  # folding parameter (inward fraction of each limb) [-]
    h1: jax.Array  # length of limbs 1 and 3 [m]
    h2: jax.Array  # length of limb 2 [m]
    a1: jax.Array  # 1 for the first fold, 0 for later folds [-]
    R_b: jax.Array  # radius of neutral point b [m]
    R_d: jax.Array  # radius of neutral point d [m]
    R_f: jax.Array  # radius of neutral point f (= R_b of the next fold) [m]
    alpha: jax.Array  # taper angle [rad]


def fold_geometry(
    design: FrustumDesign, m: jax.Array, h2: jax.Array, a1: jax.Array, R_in: jax.Array
) -> FoldGeometry:
    """Neutral-point radii of a fold (eqs 7.1-7.3, with ``h1 = h3 = K h2``).

    ``R_b = R_in + a1 m h1 sin α`` (in fold 1 ``R_in = R_a = R_top``; in later folds ``R_in`` is
    the previous fold's ``R_f``), ``R_d = R_b + (1-m)(h1+h2) sin α``, ``R_f = R_b + (h1+h2) sin α``.

    Args:
        m: folding parameter [-]; h2: length of limb 2 [m] (the design variable h,
            docs/frustum.md §1);
        a1: first-fold switch (1 or 0) [-]; R_in: radius where the fold starts [m].
    """
    alpha = design.alpha
    sa = jnp.sin(alpha)
    h1 = K_ratio(alpha) * h2
    R_b = R_in + a1 * m * h1 * sa
    R_d = R_b + (1.0 - m) * (h1 + h2) * sa
    R_f = R_b + (h1 + h2) * sa
    return FoldGeometry(m, h1, h2, a1, R_b, R_d, R_f, alpha)


class Kinematics(NamedTuple):
    """Kinematic functions of ``θ1`` (docs/frustum.md §2.1); angles [rad], lengths [m]."""

    theta1: jax.Array
    theta2: jax.Array
    s1: jax.Array  # sin(θ1 + α)
    c1: jax.Array  # cos(θ1 + α)
    s2: jax.Array  # sin(θ2 - α)
    c2: jax.Array  # cos(θ2 - α)
    dtheta2: jax.Array  # θ2' = dθ2/dθ1 [-]
    dz_b: jax.Array  # drop of b relative to f, h1 C1 + h2 C2 [m]
    V: jax.Array  # d(dz_b)/dθ1 [m/rad]
    u: jax.Array  # crushing distance within the fold, (1 + a1 m) h1 C1 + h2 C2 [m]
    du: jax.Array  # du/dθ1 = a1 m h1 s1 + V [m/rad]


def kinematics(fold: FoldGeometry, theta1: jax.Array) -> Kinematics:
    """Kinematics of the fold at limb-1 rotation ``θ1 ∈ [0, π/2 - α]`` (docs/frustum.md §2.1, eqs
    7.6, 7.8).

    Compatibility (eq 7.6): ``sin(θ2 - α) = K sin(θ1 + α) - (K + 1) sin α``. The robust forms are
    used (no 0/0 and finite gradients at full collapse): with ``ε = θ_f - θ1``,
    ``c2 = sqrt(2K sin²(ε/2)(1 + S))``, ``θ2' = sqrt(2K) cos(ε/2)/sqrt(1 + S)``,
    ``θ2 = α + atan2(S, c2)``.
    """
    alpha, m, h1, h2, a1 = fold.alpha, fold.m, fold.h1, fold.h2, fold.a1
    K = K_ratio(alpha)
    sa, ca = jnp.sin(alpha), jnp.cos(alpha)
    eps = theta_final(alpha) - theta1
    s1 = jnp.sin(theta1 + alpha)
    c1 = jnp.sin(eps)  # = cos(θ1 + α)
    S = K * s1 - (K + 1.0) * sa
    half = jnp.sin(0.5 * eps)
    onepS = 1.0 + S  # >= 1 - sin α > 0
    c2 = jnp.sqrt(2.0 * K * onepS) * half  # half >= 0 on [0, θ_f]
    dtheta2 = jnp.sqrt(2.0 * K / onepS) * jnp.cos(0.5 * eps)
    theta2 = alpha + jnp.arctan2(S, c2)
    C1 = ca - c1
    C2 = ca - c2
    dz_b = h1 * C1 + h2 * C2
    V = h1 * s1 + h2 * S * dtheta2
    u = (1.0 + a1 * m) * h1 * C1 + h2 * C2
    du = a1 * m * h1 * s1 + V
    return Kinematics(theta1, theta2, s1, c1, S, c2, dtheta2, dz_b, V, u, du)


def fold_crush(fold: FoldGeometry) -> jax.Array:
    """Crush distance of one complete fold, ``Δu = [h2 + (1 + a1 m) h1] cos α`` [m]
    (docs/frustum.md §12)."""
    return (fold.h2 + (1.0 + fold.a1 * fold.m) * fold.h1) * jnp.cos(fold.alpha)


def R_bottom(design: FrustumDesign) -> jax.Array:
    """Mid-surface radius of the large end, ``R_top + L tan α`` [m]."""
    return design.R_top + design.L * jnp.tan(design.alpha)


def generator_length(design: FrustumDesign) -> jax.Array:
    """Length of the generator (slant height), ``L / cos α`` [m]."""
    return design.L / jnp.cos(design.alpha)


def shell_volume(design: FrustumDesign) -> jax.Array:
    """Shell material volume, ``π (R_top + R_bottom) t0 L / cos α`` (thin wall) [m³]."""
    return jnp.pi * (design.R_top + R_bottom(design)) * design.t0 * generator_length(design)


def foam_volume(design: FrustumDesign) -> jax.Array:
    """Foam core volume: truncated cone inside the wall's inner surface [m³].

    ``π L (a² + a b + b²)/3`` with ``a = R_top - t0/2``, ``b = R_bottom - t0/2``.
    """
    a = design.R_top - 0.5 * design.t0
    b = R_bottom(design) - 0.5 * design.t0
    return jnp.pi * design.L * (a * a + a * b + b * b) / 3.0


def mass(design: FrustumDesign) -> jax.Array:
    """Absorber mass, shell plus foam core [kg]."""
    return design.rho_shell * shell_volume(design) + design.rho_foam * foam_volume(design)


def squash_load(design: FrustumDesign, fold: FoldGeometry) -> jax.Array:
    """Squash load of a fold, ``2π R_b t0 r σ_y + σ_f π (R_b + R_f)²/4`` [N] (docs/frustum.md §10):
    the cap of the instantaneous force in plots and for the peak force."""
    return (
        2.0 * jnp.pi * fold.R_b * design.t0 * design.r * design.sigma_y
        + design.sigma_foam * 0.25 * jnp.pi * (fold.R_b + fold.R_f) ** 2
    )
