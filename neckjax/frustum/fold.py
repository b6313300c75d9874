"""One fold of the foam-filled frustum: energy rates, mean force, instantaneous force
(docs/frustum.md §3-§5).

The instantaneous force is ``F = (dW/dθ1)/(du/dθ1)`` (eqs 7.20, 7.23) with

* hinge bending ``W_b`` (eq 7.12 with ``(1-a1)``, closed form docs/frustum.md §3.1),
* circumferential (hoop) stretching/compression ``W_c`` (eq 7.14, closed form docs/frustum.md §3.2),
* foam crushing ``F_foam = σ_f π (R_b + R_f)²/4`` (eqs 7.15-7.17),
* shell penetration into the foam ``W_ind`` with the revised lengths ``L1*, L2*``
  (eqs 7.28-7.37, docs/frustum.md §3.4),
* shell-foam friction ``W_fr`` (eqs 7.38-7.44, docs/frustum.md §3.5).

The mean force of a fold (eq 7.24) integrates the rates in ``θ1`` (bounded integrand) with
Gauss-Legendre nodes; the shell part is closed form. Successive folds (and the fold optimisation
they call, :mod:`neckjax.frustum.optimize`) live in :mod:`neckjax.frustum.crush`, which re-exports
these names: the layers are fold <- optimize <- crush, without an import circle.

All functions are pure and work under ``jit``/``vmap``/``grad``. SI units: m, rad, N, Pa, J.

Reference: Yang et al., Int. J. Crashworthiness 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462;
``docs/frustum.md``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from neckjax.frustum.geometry import (
    FoldGeometry,
    fold_crush,
    fold_geometry,
    h0,
    kinematics,
    squash_load,
    theta_final,
)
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
]

#: the options used when none are given
DEFAULT_OPTIONS = CrushOptions()
#: floor of denominators that can vanish (a fold end, an empty weight sum), in their SI unit
TINY = 1e-12


@functools.lru_cache(maxsize=None)
def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return x, w


def _nodes(upper: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Gauss-Legendre nodes and weights on ``[0, upper]`` (broadcast over ``upper``)."""
    x, w = _gauss(n)
    upper = jnp.asarray(upper)[..., None]
    return 0.5 * upper * (x + 1.0), 0.5 * upper * w


def hinge_moment(design: FrustumDesign, opts: CrushOptions = DEFAULT_OPTIONS) -> jax.Array:
    """Fully plastic hinge moment per unit circumferential length ``M_p`` [N m/m]
    (docs/frustum.md §11.1, §12).

    ``"von_mises"``: ``σ_y t0²/(2√3)`` (default); ``"tresca"``: ``σ_y t0²/4``; ``"printed"``:
    ``π σ_y t0²/(2√3)`` (eq 7.13 as printed). ``hinge_r`` multiplies by ``2r/(1+r)``.
    """
    st2 = design.sigma_y * design.t0**2
    if opts.hinge == "von_mises":
        Mp = st2 / (2.0 * np.sqrt(3.0))
    elif opts.hinge == "tresca":
        Mp = 0.25 * st2
    else:
        Mp = np.pi * st2 / (2.0 * np.sqrt(3.0))
    if opts.hinge_r:
        Mp = Mp * 2.0 * design.r / (1.0 + design.r)
    return Mp


def _I0(R, s, a, b):
    """``∫_a^b (R + s L) dL``."""
    return R * (b - a) + 0.5 * s * (b * b - a * a)


def _I1(R, s, a, b):
    """``∫_a^b L (R + s L) dL``."""
    return 0.5 * R * (b * b - a * a) + s / 3.0 * (b**3 - a**3)


def _safe_ratio(num, den):
    """``num/den`` with ``0`` where ``den`` vanishes, finite gradients on both branches."""
    ok = jnp.abs(den) > TINY
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def _Q(design: FrustumDesign, fold: FoldGeometry) -> jax.Array:
    """Hoop factor ``Q = h1²[(1+a1) r m² + (1-m)²] + h1 h2[(1-m)² + r m²]`` [m²]
    (docs/frustum.md §3.2)."""
    m, h1, h2, a1, r = fold.m, fold.h1, fold.h2, fold.a1, design.r
    return h1**2 * ((1.0 + a1) * r * m**2 + (1.0 - m) ** 2) + h1 * h2 * ((1.0 - m) ** 2 + r * m**2)


class Rates(NamedTuple):
    """Rates w.r.t. θ1 at one instant of a fold: ``du`` [m/rad], work rates [J/rad]."""

    u: jax.Array  # crushing distance within the fold [m]
    du: jax.Array  # du/dθ1 [m/rad]
    bend: jax.Array  # dW_b/dθ1 [J/rad]
    hoop: jax.Array  # dW_c/dθ1 [J/rad]
    ind: jax.Array  # dW_ind/dθ1 [J/rad]
    fr: jax.Array  # dW_fr/dθ1 [J/rad]
    L1: jax.Array  # L1* [m]
    L2: jax.Array  # L2* [m]


def energy_rates(
    design: FrustumDesign, fold: FoldGeometry, theta1: jax.Array, opts: CrushOptions = DEFAULT_OPTIONS
) -> Rates:
    """Energy dissipation rates of a fold at ``θ1`` (elementwise), docs/frustum.md §3.1-§3.5.

    Hinge bending (eq 7.12): ``2π M_p [(1-a1) R_b + R_c + (R_c + R_e) θ2' + R_e + R_f]``.
    Hoop (eq 7.14): ``π σ_y t0 cos(θ1+α) Q``.
    Penetration (eq 7.36), signed, contact pressure ``p = σ_f``::

        2π p {I1(R_b,-s1; ℓ1, λ1) + s1 V I0(R_b,-s1; ℓ1, λ1) - θ2' I1(R_d, s2; -m h2, ℓ2)
              - m s2 V I0(R_d, s2; -m h2, ℓ2) + I1(R_f, -s1; 0, m h1)}

    Friction (eq 7.41): ``2π c_f p V [c1 I0(R_b,-s1; ℓ1, λ1) + m c2 I0(R_d, s2; -m h2, ℓ2)]``,
    with ``ℓ1 = -L1*``, ``ℓ2 = L2*`` (clipped to the region ``n·du >= 0`` if ``opts.clip``) and
    ``λ1 = m h1`` in fold 1 (in later folds only if ``opts.ab_sub``, else 0).
    """
    k = kinematics(fold, theta1)
    m, h1, h2, a1 = fold.m, fold.h1, fold.h2, fold.a1
    R_b, R_d, R_f = fold.R_b, fold.R_d, fold.R_f
    sa = jnp.sin(fold.alpha)

    Mp = hinge_moment(design, opts)
    R_c = R_b + (1.0 - m) * h1 * k.s1
    R_e = R_f - m * h1 * k.s1
    bend = 2.0 * jnp.pi * Mp * ((1.0 - a1) * R_b + R_c + (R_c + R_e) * k.dtheta2 + R_e + R_f)
    hoop = jnp.pi * design.sigma_y * design.t0 * k.c1 * _Q(design, fold)

    if opts.update_L:
        L1 = jnp.minimum(_safe_ratio(sa * k.dz_b, jnp.sin(theta1)), (1.0 - m) * h1)
        L2 = jnp.minimum(_safe_ratio(sa * m * k.dz_b, jnp.sin(k.theta2)), (1.0 - m) * h2)
    else:
        L1 = jnp.zeros_like(k.u)
        L2 = jnp.zeros_like(k.u)
    ab = 1.0 if opts.ab_sub else 0.0
    lam1 = m * h1 * (a1 + (1.0 - a1) * ab)
    lo1, hi2 = -L1, L2
    if opts.clip:  # keep only points moving into the foam: n·du/dθ1 >= 0 (linear in L)
        lo1 = jnp.minimum(jnp.maximum(lo1, -k.s1 * k.V), lam1)
        hi2 = jnp.maximum(jnp.minimum(hi2, -m * k.s2 * k.V / k.dtheta2), -m * h2)
    lo2 = -m * h2

    p = design.sigma_foam
    A1_0 = _I0(R_b, -k.s1, lo1, lam1)
    A2_0 = _I0(R_d, k.s2, lo2, hi2)
    ind = (
        2.0
        * jnp.pi
        * p
        * (
            _I1(R_b, -k.s1, lo1, lam1)
            + k.s1 * k.V * A1_0
            - k.dtheta2 * _I1(R_d, k.s2, lo2, hi2)
            - m * k.s2 * k.V * A2_0
            + _I1(R_f, -k.s1, 0.0, m * h1)
        )
    )
    fr = 2.0 * jnp.pi * design.c_f * p * k.V * (k.c1 * A1_0 + m * k.c2 * A2_0)
    return Rates(k.u, k.du, bend, hoop, ind, fr, L1, L2)


def shell_work(
    design: FrustumDesign, fold: FoldGeometry, theta1: jax.Array, opts: CrushOptions = DEFAULT_OPTIONS
) -> tuple[jax.Array, jax.Array]:
    """Closed-form bending and hoop work from 0 to ``θ1`` [J] (docs/frustum.md §3.1-§3.2, [R]).

    ``W_b = 2π M_p {[(2-a1) R_b + 2 R_f] θ1 + 2 R_d θ2 + (1-2m)(h1 C1 + h2 C2)}``,
    ``W_c = π σ_y t0 (sin(θ1+α) - sin α) Q``.
    """
    k = kinematics(fold, theta1)
    Mp = hinge_moment(design, opts)
    Wb = (
        2.0
        * jnp.pi
        * Mp
        * (
            ((2.0 - fold.a1) * fold.R_b + 2.0 * fold.R_f) * theta1
            + 2.0 * fold.R_d * k.theta2
            + (1.0 - 2.0 * fold.m) * k.dz_b
        )
    )
    Wc = jnp.pi * design.sigma_y * design.t0 * (k.s1 - jnp.sin(fold.alpha)) * _Q(design, fold)
    return Wb, Wc


class FoldForce(NamedTuple):
    """Mean forces of one complete fold [N], its works [J] and geometry [m]."""

    m: jax.Array
    h1: jax.Array
    h2: jax.Array
    a1: jax.Array
    R_in: jax.Array
    R_b: jax.Array
    R_d: jax.Array
    R_f: jax.Array
    h0: jax.Array  # sqrt(2 R_in t0), fold-length normaliser [m]
    N: jax.Array  # 2π R_in t0 r σ_y + π R_in² σ_f, force normaliser [N]
    du: jax.Array  # crush of the fold [m]
    W_bend: jax.Array
    W_hoop: jax.Array
    W_ind: jax.Array
    W_fr: jax.Array
    bend: jax.Array
    hoop: jax.Array
    shell: jax.Array
    ind: jax.Array
    fr: jax.Array
    inter: jax.Array
    foam: jax.Array
    total: jax.Array

    @property
    def cost(self) -> jax.Array:
        """``F̄_shell + F̄_inter`` [N], the quantity minimised over (m, h) (eqs 7.26-7.27)."""
        return self.shell + self.inter


def _interaction_work(design, fold, upper, opts):
    th, w = _nodes(upper, opts.n_gauss)
    rt = energy_rates(design, fold, th, opts)
    return jnp.sum(w * rt.ind, axis=-1), jnp.sum(w * rt.fr, axis=-1)


def fold_mean_force(
    design: FrustumDesign,
    m: jax.Array,
    h2: jax.Array,
    a1: jax.Array,
    R_in: jax.Array,
    opts: CrushOptions = DEFAULT_OPTIONS,
) -> FoldForce:
    """Mean crushing force of one complete fold and its components (eq 7.24).

    ``F̄ = (1/Δu) ∫_0^{θ_f} (dW_b + dW_c + dW_ind + dW_fr) dθ1 + F_foam`` with
    ``Δu = [h2 + (1 + a1 m) h1] cos α`` and ``θ_f = π/2 - α``.

    Args:
        design: the absorber. m: folding parameter [-]. h2: limb-2 length [m].
        a1: 1 for the first fold, 0 for later folds. R_in: radius where the fold starts [m]
            (``R_top`` in fold 1, the previous ``R_f`` afterwards).
    """
    m, h2, a1, R_in = (jnp.asarray(x, dtype=float) for x in (m, h2, a1, R_in))
    fold = fold_geometry(design, m, h2, a1, R_in)
    thf = theta_final(design.alpha)
    Wb, Wc = shell_work(design, fold, thf, opts)
    Wi, Wf = _interaction_work(design, fold, thf, opts)
    du = fold_crush(fold)
    foam = design.sigma_foam * 0.25 * jnp.pi * (fold.R_b + fold.R_f) ** 2
    bend, hoop, ind, fr = Wb / du, Wc / du, Wi / du, Wf / du
    N = 2.0 * jnp.pi * R_in * design.t0 * design.r * design.sigma_y + jnp.pi * R_in**2 * design.sigma_foam
    return FoldForce(
        m, fold.h1, h2, a1, R_in, fold.R_b, fold.R_d, fold.R_f, h0(R_in, design.t0), N, du,
        Wb, Wc, Wi, Wf, bend, hoop, bend + hoop, ind, fr, ind + fr, foam,
        bend + hoop + ind + fr + foam,
    )  # fmt: skip


class InstantForce(NamedTuple):
    """Instantaneous force contributions [N] at crushing distance ``u`` within a fold [m]."""

    u: jax.Array
    bend: jax.Array
    hoop: jax.Array
    shell: jax.Array
    ind: jax.Array
    fr: jax.Array
    inter: jax.Array
    foam: jax.Array
    total: jax.Array
    capped: jax.Array  # min(total, squash load) if opts.cap_force else total
    L1: jax.Array
    L2: jax.Array


def instantaneous_force(
    design: FrustumDesign, fold: FoldGeometry, theta1: jax.Array, opts: CrushOptions = DEFAULT_OPTIONS
) -> InstantForce:
    """Force contributions ``(dW_i/dθ1)/(du/dθ1)`` at ``θ1`` (eqs 7.20-7.23) [N].

    For later folds ``du/dθ1 → 0`` at ``θ1 = 0`` and the force is singular (``~u^{-1/2}``,
    integrable); ``capped`` limits the total to the squash load for plots and the peak force.
    """
    rt = energy_rates(design, fold, theta1, opts)
    bend, hoop, ind, fr = rt.bend / rt.du, rt.hoop / rt.du, rt.ind / rt.du, rt.fr / rt.du
    foam = design.sigma_foam * 0.25 * jnp.pi * (fold.R_b + fold.R_f) ** 2 * jnp.ones_like(rt.u)
    total = bend + hoop + ind + fr + foam
    capped = jnp.minimum(total, squash_load(design, fold)) if opts.cap_force else total
    return InstantForce(
        rt.u, bend, hoop, bend + hoop, ind, fr, ind + fr, foam, total, capped, rt.L1, rt.L2
    )


def _theta_at(fold: FoldGeometry, target: jax.Array, n_bisect: int = 60) -> jax.Array:
    """θ1 with ``u(θ1) = target`` (``u`` increases on ``[0, θ_f]``); differentiable.

    Bisection without gradients, then one Newton step carrying the implicit derivative
    ``dθ/dp = -(∂u/∂p)/(∂u/∂θ)``.
    """
    thf = theta_final(fold.alpha)
    f_sg = jax.tree_util.tree_map(jax.lax.stop_gradient, fold)
    tgt = jax.lax.stop_gradient(target)
    lo, hi = jnp.zeros_like(thf), jnp.ones_like(thf) * thf
    lo, hi = jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi)

    def body(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        below = kinematics(f_sg, mid).u < tgt
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, n_bisect, body, (lo, hi))
    th = jax.lax.stop_gradient(0.5 * (lo + hi))
    k = kinematics(fold, th)
    return th - _safe_ratio(k.u - target, k.du)


def fold_work_until(
    design: FrustumDesign, fold: FoldGeometry, crush: jax.Array, opts: CrushOptions = DEFAULT_OPTIONS
) -> jax.Array:
    """Total work [J] dissipated in a fold up to crushing distance ``crush`` within it [m].

    Includes the foam work ``F_foam · crush``. ``crush`` is clipped to ``[0, Δu]``.
    """
    du = fold_crush(fold)
    c = jnp.clip(crush, 0.0, du)
    th = jnp.clip(_theta_at(fold, c), 0.0, theta_final(fold.alpha))
    th = jnp.where(c >= du, theta_final(fold.alpha), jnp.where(c <= 0.0, 0.0, th))
    Wb, Wc = shell_work(design, fold, th, opts)
    Wi, Wf = _interaction_work(design, fold, th, opts)
    foam = design.sigma_foam * 0.25 * jnp.pi * (fold.R_b + fold.R_f) ** 2
    return Wb + Wc + Wi + Wf + foam * c
