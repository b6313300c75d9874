"""Absorber design for the neck: minimise an injury objective over the frustum geometry.

Problem (``docs/design.md`` §5)::

    min_x  J(x) = Σ_c w_c C_c(x) / C_c(rigid)              c ∈ {NIC, Nij, Nkm}
    s.t.   u_max(x) <= s_avail          (seat travel available)
           N m_a(x) <= m_budget         (absorber mass budget)
           u_max(x) <= η L(x)           (no bottoming-out)
           lo <= x <= hi                (bounds)

with ``x`` a subset of (t0, alpha, R_top, L, sigma_foam) and ``N`` fixed per run (integers; the
gradient with respect to N is available from :func:`neckjax.design.chain.evaluate`). Bounds are
imposed by the bijection ``x = lo + (hi - lo) sigmoid(z)``; the constraints by the exterior
quadratic penalty ``μ Σ_i max(0, g_i)²`` of the relative violations
``g = (u_max/s_avail - 1, N m_a/m_budget - 1, u_max/(η L) - 1)``, plus ``10`` if the crush
model's folds do not reach the usable stroke or the neck ODE fails.

Multistart: ``n_start`` scrambled-Sobol' points are evaluated (value and gradient, one compiled
function), the best ``n_local`` run ``steps`` Adam steps (optax); the best *feasible* iterate of all
is the optimum. ``foam_density`` (Gibson-Ashby, :mod:`neckjax.frustum.design`) ties the foam
density to ``sigma_foam``.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from scipy.stats import qmc

from neckjax.design.chain import CRITERIA, ChainOptions, Evaluation, evaluate, evaluate_rigid
from neckjax.frustum.design import with_foam_strength
from neckjax.frustum.params import FrustumDesign
from neckjax.model.params import NeckParams
from neckjax.simulation.pulse import Pulse

__all__ = ["DESIGN_VARIABLES", "DesignSpace", "DesignProblem", "OptimisationResult", "optimise",
           "value_and_gradient"]

#: design variables: engineering unit and its factor to SI
DESIGN_VARIABLES: dict[str, tuple[str, float]] = {
    "t0": ("mm", 1e-3),
    "alpha": ("deg", math.pi / 180.0),
    "R_top": ("mm", 1e-3),
    "L": ("mm", 1e-3),
    "sigma_foam": ("MPa", 1e6),
}


class DesignSpace(eqx.Module):
    """Bounded design variables over a base design: ``x = lo + (hi - lo) sigmoid(z)`` (SI)."""

    base: FrustumDesign
    names: tuple[str, ...] = eqx.field(static=True)
    lo: jax.Array
    hi: jax.Array

    def design(self, z: jax.Array) -> FrustumDesign:
        """The design at unconstrained ``z`` (``sigma_foam`` also sets the foam density)."""
        x = self.lo + (self.hi - self.lo) * jax.nn.sigmoid(z)
        d = self.base
        for i, name in enumerate(self.names):
            if name == "sigma_foam":
                d = with_foam_strength(d, x[i])
            else:
                d = eqx.tree_at(lambda q, n=name: getattr(q, n), d, x[i])
        return d

    def values(self, z) -> dict[str, float]:
        """Variable values in engineering units (:data:`DESIGN_VARIABLES`)."""
        x = np.asarray(self.lo + (self.hi - self.lo) * jax.nn.sigmoid(jnp.asarray(z)))
        return {n: float(x[i]) / DESIGN_VARIABLES[n][1] for i, n in enumerate(self.names)}

    def z_of(self, design: FrustumDesign) -> jax.Array:
        """Unconstrained coordinates of ``design`` (clipped 1e-4 inside the bounds)."""
        x = np.array([float(getattr(design, n)) for n in self.names])
        p = np.clip((x - np.asarray(self.lo)) / np.asarray(self.hi - self.lo), 1e-4, 1 - 1e-4)
        return jnp.asarray(np.log(p) - np.log1p(-p))


class DesignProblem(eqx.Module):
    """Everything the objective needs (arrays are leaves, settings static)."""

    space: DesignSpace
    vehicle: Pulse
    params: NeckParams
    seat_mass: jax.Array  # [kg]
    n_absorbers: jax.Array  # [-]
    stroke_available: jax.Array  # [m]
    mass_budget: jax.Array  # [kg]
    stroke_efficiency: jax.Array  # [-]
    k_bottom: jax.Array  # [N/m]
    weights: dict  # {criterion: weight}
    reference: dict  # {criterion: rigid-seat value}
    penalty: jax.Array  # μ [-]
    options: ChainOptions = eqx.field(static=True)


class Terms(NamedTuple):
    objective: jax.Array
    injury: jax.Array  # Σ w_c C_c / C_c(rigid)
    criteria: dict
    u_max: jax.Array  # [m]
    mass: jax.Array  # [kg]
    violation: jax.Array  # (3,) relative violations g (stroke, mass, bottoming)
    valid: jax.Array  # folds reach the stroke and the neck ODE succeeded
    evaluation: Evaluation  # the design's histories (crush curve, seat, neck response)


def terms(z: jax.Array, problem: DesignProblem) -> Terms:
    """Objective and its parts at ``z`` (module docstring)."""
    pr = problem
    e = evaluate(
        pr.space.design(z), pr.n_absorbers, pr.vehicle, pr.params, pr.seat_mass,
        pr.stroke_efficiency, pr.k_bottom, pr.options,
    )  # fmt: skip
    inj = sum(pr.weights[c] * e.criteria[c] / pr.reference[c] for c in pr.weights)
    u = e.seat.u_max
    g = jnp.stack(
        [u / pr.stroke_available - 1.0, e.mass / pr.mass_budget - 1.0, u / e.curve.stroke - 1.0]
    )
    valid = e.curve.complete & e.response.ok
    pen = pr.penalty * jnp.sum(jnp.maximum(g, 0.0) ** 2) + jnp.where(valid, 0.0, 10.0)
    return Terms(inj + pen, inj, e.criteria, u, e.mass, g, valid, e)


class OptimisationResult(NamedTuple):
    z: np.ndarray  # optimum, unconstrained
    values: dict  # optimum design variables, engineering units
    design: FrustumDesign
    terms: Terms  # at the optimum (NumPy leaves)
    feasible: bool
    history: list  # one dict per evaluation: start, step, objective, NIC, ..., feasible
    starts: list  # the multistart points evaluated: values and objective
    gradient: dict  # dJ/dx at the optimum, per engineering unit of each variable
    wall_s: float  # optimisation wall time, compile included [s]
    compile_s: float  # the first value-and-gradient call [s] (its compile included, unless the
    # program was compiled or loaded before, as neckjax design does for the start design)


def terms_and_gradient(z: jax.Array, problem: DesignProblem):
    """``(terms(z), dJ/dz)``: the objective's parts and its gradient, in forward mode (one tangent
    per design variable, at most five; ``ChainOptions.derivatives = "forward"`` whatever the
    problem's options say): it compiles faster than the reverse-mode program and runs as fast
    (measured on the shipped design, CHANGELOG.md 2026-12-25)."""
    import dataclasses

    if problem.options.derivatives != "forward":
        problem = dataclasses.replace(
            problem, options=dataclasses.replace(problem.options, derivatives="forward"))

    def objective(x):
        t = terms(x, problem)
        return t.objective, t

    g, t = jax.jacfwd(objective, has_aux=True)(z)
    return t, g


def value_and_gradient(z: jax.Array, problem: DesignProblem):
    """:func:`terms_and_gradient` as one compiled program, kept in the executable cache
    (:mod:`neckjax.core.executables`), so a second run loads it. Traced with equinox's checks as
    NaN: a raising check is a host callback (the implicit adjoint's linear solves), which no
    executable file can hold; a failed check gives a NaN gradient, and :func:`optimise` stops the
    local search of that start."""
    from neckjax.core import executables
    from neckjax.core.errors import lenient_errors

    with lenient_errors():
        return executables.call(terms_and_gradient, z, problem)


def reference_criteria(vehicle, params, seat_mass, options: ChainOptions) -> dict[str, float]:
    """Criteria on the rigid seat (the normalisation of the objective)."""
    from neckjax.core import executables

    e = executables.call(evaluate_rigid, vehicle, params, seat_mass, options)
    return {c: float(e.criteria[c]) for c in CRITERIA}


def _feasible(t: Terms) -> bool:
    return bool(np.all(np.asarray(t.violation) <= 1e-9)) and bool(t.valid)


def optimise(
    problem: DesignProblem,
    *,
    n_start: int = 8,
    n_local: int = 2,
    steps: int = 25,
    learning_rate: float = 0.1,
    seed: int = 0,
    z_start: jax.Array | None = None,
    log=None,
) -> OptimisationResult:
    """Multistart Adam on the penalised objective (module docstring).

    Args:
        z_start: an extra start (e.g. the configured start design), evaluated with the Sobol' ones.
        log: optional ``callable(str)`` for progress lines.
    """
    t_wall = time.perf_counter()
    k = len(problem.space.names)

    vg = value_and_gradient

    hist: list[dict] = []
    best = {"z": None, "obj": np.inf, "terms": None, "g": None}
    least = {"z": None, "obj": np.inf, "terms": None, "g": None}  # least-penalised, any

    def record(start, step, z, t, g):
        feas = _feasible(t)
        row = dict(start=start, step=step, objective=float(t.objective), injury=float(t.injury),
                   **{c: float(t.criteria[c]) for c in CRITERIA}, u_max=float(t.u_max),
                   mass=float(t.mass), feasible=feas, **problem.space.values(z))  # fmt: skip
        hist.append(row)
        if feas and row["objective"] < best["obj"]:
            best.update(z=np.asarray(z), obj=row["objective"], terms=t, g=np.asarray(g))
        if row["objective"] < least["obj"]:
            least.update(z=np.asarray(z), obj=row["objective"], terms=t, g=np.asarray(g))
        return row

    with warnings.catch_warnings():  # balance needs 2^k points; any n_start is accepted
        warnings.simplefilter("ignore", UserWarning)
        u = qmc.Sobol(k, scramble=True, seed=seed).random(n_start)
    u = np.clip(u, 1e-3, 1 - 1e-3)
    Z = [jnp.asarray(np.log(u[i]) - np.log1p(-u[i])) for i in range(n_start)]
    if z_start is not None:
        Z = [jnp.asarray(z_start)] + Z
    starts, grads = [], []
    compile_s = None
    for i, z in enumerate(Z):
        t0 = time.perf_counter()
        t, g = vg(z, problem)
        jax.block_until_ready(g)
        if compile_s is None:
            compile_s = time.perf_counter() - t0
        row = record(i, 0, z, t, g)
        starts.append(dict(start=i, **problem.space.values(z), objective=row["objective"],
                           NIC=row["NIC"], u_max=row["u_max"], feasible=row["feasible"]))  # fmt: skip
        grads.append(g)
        if log:
            log(f"start {i}: J = {row['objective']:.4f}, NIC = {row['NIC']:.3f}, "
                f"u_max = {row['u_max'] * 1e3:.1f} mm, feasible = {row['feasible']}")  # fmt: skip
    order = np.argsort([s["objective"] for s in starts])[:n_local]
    opt = optax.adam(learning_rate)
    for i in order:
        z, g = Z[i], grads[i]
        state = opt.init(z)
        for step in range(1, steps + 1):
            if not np.all(np.isfinite(np.asarray(g))):
                if log:
                    log(f"  start {i} step {step - 1}: the gradient is not finite (a failed "
                        "solve of a fold's optimum); this start stops here")
                break
            upd, state = opt.update(g, state)
            z = optax.apply_updates(z, upd)
            t, g = vg(z, problem)
            row = record(int(i), step, z, t, g)
            if log and (step % 5 == 0 or step == steps):
                log(f"  start {i} step {step}: J = {row['objective']:.4f}, NIC = {row['NIC']:.3f}, "
                    f"u_max = {row['u_max'] * 1e3:.1f} mm, feasible = {row['feasible']}")  # fmt: skip
    feasible = best["z"] is not None
    if not feasible:  # report the least-penalised iterate
        best = least
    zb = jnp.asarray(best["z"])
    tb = jax.tree_util.tree_map(np.asarray, best["terms"])
    return OptimisationResult(
        np.asarray(zb), problem.space.values(zb), problem.space.design(zb), tb, feasible, hist,
        starts, gradient_per_unit(problem.space, best["z"], best["g"]),
        time.perf_counter() - t_wall, float(compile_s),
    )  # fmt: skip


def gradient_per_unit(space: DesignSpace, z, g_z) -> dict[str, float]:
    """``dJ/dx`` per engineering unit (``DESIGN_VARIABLES``) from ``dJ/dz`` (chain rule through
    ``x = lo + (hi - lo) sigmoid(z)``)."""
    sig = 1.0 / (1.0 + np.exp(-np.asarray(z, float)))
    dxdz = np.asarray(space.hi - space.lo) * sig * (1.0 - sig)
    return {n: float(np.asarray(g_z)[i] / dxdz[i] * DESIGN_VARIABLES[n][1])
            for i, n in enumerate(space.names)}  # fmt: skip
