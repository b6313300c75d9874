"""Minimisation of the mean crushing force over the folding parameter m and fold length h.

``(m*, h2*) = argmin_{m, h2} F̄_shell(m, h2) + F̄_inter(m, h2)`` (eqs 7.25-7.27; ``F̄_foam`` only if
``CrushOptions.include_foam_in_opt``, docs/frustum.md §12). The bounds ``m ∈ m_bounds`` and
``h2/h0 ∈ h_bounds`` are imposed by smooth bijections, ``m = m_lo + (m_hi - m_lo) σ(q1)`` and
``log(h2/h0) = log h_lo + (log h_hi - log h_lo) σ(q2)``; BFGS (:class:`optimistix.BFGS`) starts
from the best point of a coarse grid (docs/frustum.md §5: ``m ∈ [0.05, 0.95]``, ``h2/h0 ∈ [0.3,
4]``).

The optimum is differentiated implicitly (:class:`optimistix.ImplicitAdjoint`, i.e. the implicit
function theorem on ``∇_q cost = 0``), so ``dF̄*/d(t0, α, R, σ_y, σ_f, c_f)`` and
``d(m*, h2*)/d(design)`` come from ``jax.grad``/``jax.jacfwd``.

Reference: Yang et al., Int. J. Crashworthiness 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from neckjax.frustum.fold import FoldForce, fold_mean_force
from neckjax.frustum.geometry import h0 as _h0
from neckjax.frustum.params import CrushOptions, FrustumDesign

__all__ = [
    "OptimalFold",
    "optimal_fold",
    "grid_optimum",
    "optimise_designs",
    "optimum_sensitivities",
    "SENSITIVITY_FIELDS",
    "MProfile",
    "profile_over_m",
]

_DEFAULT = CrushOptions()

#: design fields for which :func:`optimum_sensitivities` reports dF̄*/d(field)
SENSITIVITY_FIELDS = ("t0", "alpha", "R_top", "sigma_y", "sigma_foam", "c_f")


class OptimalFold(NamedTuple):
    """Energy-favourable fold: ``m*`` [-], ``h2*`` [m], ``h2*/h0`` [-] and its forces."""

    m: jax.Array
    h2: jax.Array
    h_over_h0: jax.Array
    force: FoldForce
    converged: jax.Array  # BFGS reported success (bool)
    steps: jax.Array  # BFGS iterations


def _mh(q, R_in, t0, opts: CrushOptions):
    mlo, mhi = opts.m_bounds
    lhlo, lhhi = np.log(opts.h_bounds[0]), np.log(opts.h_bounds[1])
    m = mlo + (mhi - mlo) * jax.nn.sigmoid(q[0])
    hr = jnp.exp(lhlo + (lhhi - lhlo) * jax.nn.sigmoid(q[1]))
    return m, hr * _h0(R_in, t0), hr


def _q(m, hr, opts: CrushOptions):
    mlo, mhi = opts.m_bounds
    lhlo, lhhi = np.log(opts.h_bounds[0]), np.log(opts.h_bounds[1])
    pm = (m - mlo) / (mhi - mlo)
    ph = (jnp.log(hr) - lhlo) / (lhhi - lhlo)
    return jnp.stack([jnp.log(pm) - jnp.log1p(-pm), jnp.log(ph) - jnp.log1p(-ph)])


def _cost_mh(design, m, h2, a1, R_in, opts):
    ff = fold_mean_force(design, m, h2, a1, R_in, opts)
    c = ff.cost + (ff.foam if opts.include_foam_in_opt else 0.0)
    # normalise by the shell part of N, so that the cost is O(1) for every design
    return c / (2.0 * jnp.pi * R_in * design.t0 * design.r * design.sigma_y)


def _grid_axes(n_m: int, n_h: int, m_range=(0.05, 0.95), h_range=(0.3, 4.0)):
    return np.linspace(*m_range, n_m), np.geomspace(*h_range, n_h)


def grid_optimum(
    design: FrustumDesign,
    a1: float | jax.Array,
    R_in: jax.Array,
    opts: CrushOptions = _DEFAULT,
    n_m: int = 10,
    n_h: int = 12,
    m_range: tuple[float, float] = (0.05, 0.95),
    h_range: tuple[float, float] = (0.3, 4.0),
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Best point ``(m, h2/h0, cost)`` of a dense ``n_m × n_h`` grid (reference and start point).

    ``cost`` is ``F̄_shell + F̄_inter`` normalised by ``2π R_in t0 r σ_y`` [-].
    """
    ms, hs = _grid_axes(n_m, n_h, m_range, h_range)
    M, H = (jnp.asarray(x.ravel()) for x in np.meshgrid(ms, hs, indexing="ij"))
    hscale = _h0(R_in, design.t0)
    cost = jax.vmap(lambda m, hr: _cost_mh(design, m, hr * hscale, a1, R_in, opts))(M, H)
    i = jnp.argmin(jnp.where(jnp.isfinite(cost), cost, jnp.inf))
    return M[i], H[i], cost[i]


def optimal_fold(
    design: FrustumDesign,
    a1: float | jax.Array,
    R_in: jax.Array,
    opts: CrushOptions = _DEFAULT,
) -> OptimalFold:
    """Energy-favourable ``(m*, h2*)`` of one fold by bounded BFGS (optimistix), implicit adjoint.

    Args:
        design: the absorber. a1: 1 for the first fold, 0 for later folds.
        R_in: radius where the fold starts [m] (``design.R_top`` for fold 1).
    """
    a1 = jnp.asarray(a1, dtype=float)
    R_in = jnp.asarray(R_in, dtype=float)
    m0, hr0, _ = grid_optimum(
        jax.lax.stop_gradient(design), jax.lax.stop_gradient(a1), jax.lax.stop_gradient(R_in),
        opts, *opts.grid,
    )  # fmt: skip
    q0 = jax.lax.stop_gradient(_q(m0, hr0, opts))

    def fn(q, args):
        d, a, R = args
        m, h2, _ = _mh(q, R, d.t0, opts)
        return _cost_mh(d, m, h2, a, R, opts)

    sol = optx.minimise(
        fn,
        optx.BFGS(rtol=opts.rtol, atol=opts.atol),
        q0,
        args=(design, a1, R_in),
        max_steps=opts.max_steps,
        throw=False,
        adjoint=optx.ImplicitAdjoint(),
    )
    m, h2, hr = _mh(sol.value, R_in, design.t0, opts)
    ff = fold_mean_force(design, m, h2, a1, R_in, opts)
    ok = sol.result == optx.RESULTS.successful
    return OptimalFold(m, h2, hr, ff, ok, sol.stats["num_steps"])


@eqx.filter_jit
def _batched(designs: FrustumDesign, a1: jax.Array, opts: CrushOptions, chunk: int) -> OptimalFold:
    def one(d):
        return optimal_fold(d, a1, d.R_top, opts)

    n = designs.t0.shape[0]
    if n <= chunk:
        return jax.vmap(one)(designs)
    return jax.lax.map(one, designs, batch_size=chunk)


def optimise_designs(
    designs: FrustumDesign, a1: float = 1.0, opts: CrushOptions = _DEFAULT, chunk: int = 128
) -> OptimalFold:
    """:func:`optimal_fold` of the first (``a1=1``) or a generic (``a1=0``) fold starting at
    ``R_top``, vmapped over a batch of designs (leaves of shape ``(n,)``), jit-compiled.

    Large batches are vmapped in chunks of ``chunk`` designs (``jax.lax.map(batch_size=...)``):
    a vmapped BFGS loop runs until its slowest member converges, so smaller groups finish sooner.
    """
    return _batched(designs, jnp.asarray(a1, dtype=float), opts, chunk)


def optimum_sensitivities(
    design: FrustumDesign,
    a1: float = 1.0,
    opts: CrushOptions = _DEFAULT,
    quantity: str = "cost",
) -> dict[str, jax.Array]:
    """``d Q*/d field`` for ``field`` in :data:`SENSITIVITY_FIELDS`, through the implicit adjoint.

    ``quantity``: ``"cost"`` = ``F̄_shell + F̄_inter`` at the optimum [N], ``"total"`` = the fold's
    full mean force [N], ``"m"`` = ``m*`` [-], ``"h2"`` = ``h2*`` [m]. Units of the result:
    [quantity unit per field unit], e.g. N/m for ``t0``, N/rad for ``alpha``, N/Pa for ``sigma_y``.
    """

    def q(d):
        opt = optimal_fold(d, a1, d.R_top, opts)
        return {
            "cost": opt.force.cost,
            "total": opt.force.total,
            "m": opt.m,
            "h2": opt.h2,
        }[quantity]

    g = jax.grad(q)(design)
    return {f: getattr(g, f) for f in SENSITIVITY_FIELDS}


class MProfile(NamedTuple):
    """Energy-favourable fold length at fixed m (thesis Fig. 7.8): arrays over the m values."""

    m: jax.Array  # [-]
    h2: jax.Array  # h2*(m) [m]
    h_over_h0: jax.Array  # h2*(m)/h0 [-]
    force: FoldForce  # forces at (m, h2*(m)) [N]


def profile_over_m(
    design: FrustumDesign,
    ms: jax.Array,
    a1: float | jax.Array = 1.0,
    opts: CrushOptions = _DEFAULT,
) -> MProfile:
    """Minimise ``F̄_shell + F̄_inter`` over ``h2`` alone at each ``m`` in ``ms`` (vmapped;
    BFGS on the bounded ``log(h2/h0)`` from the best of 24 grid points)."""
    a1 = jnp.asarray(a1, dtype=float)
    R_in = jnp.asarray(design.R_top, dtype=float)
    lhlo, lhhi = np.log(opts.h_bounds[0]), np.log(opts.h_bounds[1])
    hs = jnp.asarray(np.geomspace(0.3, 4.0, 24))
    hscale = _h0(R_in, design.t0)

    def one(m):
        c = jax.vmap(lambda hr: _cost_mh(design, m, hr * hscale, a1, R_in, opts))(hs)
        hr0 = hs[jnp.argmin(c)]
        ph = (jnp.log(hr0) - lhlo) / (lhhi - lhlo)
        z0 = jnp.log(ph) - jnp.log1p(-ph)

        def fn(z, args):
            d, mm = args
            hr = jnp.exp(lhlo + (lhhi - lhlo) * jax.nn.sigmoid(z))
            return _cost_mh(d, mm, hr * _h0(R_in, d.t0), a1, R_in, opts)

        sol = optx.minimise(
            fn, optx.BFGS(rtol=opts.rtol, atol=opts.atol), jax.lax.stop_gradient(z0),
            args=(design, m), max_steps=opts.max_steps, throw=False,
        )  # fmt: skip
        hr = jnp.exp(lhlo + (lhhi - lhlo) * jax.nn.sigmoid(sol.value))
        ff = fold_mean_force(design, m, hr * hscale, a1, R_in, opts)
        return hr * hscale, hr, ff

    h2, hr, ff = jax.vmap(one)(jnp.asarray(ms, dtype=float))
    return MProfile(jnp.asarray(ms, dtype=float), h2, hr, ff)
