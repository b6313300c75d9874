"""End to end: vehicle pulse -> absorber crush curve -> seat -> T1 pulse -> neck -> NIC, Nij, Nkm.

Every step is a pure JAX function of the absorber design (``FrustumDesign`` leaves and the number of
absorbers ``N``), so ``jax.grad`` of a criterion flows through the neck ODE (diffrax, recursive
checkpointing), the seat time stepping (``lax.scan``), the tabulated ``F(u)`` and the crush model's
implicit (m, h) optimum of every fold (optimistix ``ImplicitAdjoint``). Equations:
``docs/design.md``. SI units.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from neckjax.metrics import injury
from neckjax.design.absorber import ABSORBER_OPTIONS, CrushCurve, crush_curve
from neckjax.design.seat import SeatResponse, rigid_response, seat_pulse, seat_response
from neckjax.frustum.params import CrushOptions, FrustumDesign
from neckjax.model.params import NeckParams
from neckjax.simulation.config import FORMAT_DEFAULTS, RunConfig
from neckjax.simulation.pulse import Pulse
from neckjax.simulation.simulate import Response, simulate

__all__ = ["ChainOptions", "Evaluation", "evaluate", "evaluate_rigid", "neck_criteria", "CRITERIA"]

#: criteria reported by :func:`evaluate` (NIC [m²/s²], Nij [-], Nkm [-])
CRITERIA = ("NIC", "Nij", "Nkm")
_RUN = FORMAT_DEFAULTS["design"]  #: the neck's run configuration unless told otherwise
#: ChainOptions.derivatives: reverse mode (the default) or forward mode through the neck solve
DERIVATIVES = ("reverse", "forward")


class ChainOptions(eqx.Module):
    """Static settings of the end-to-end evaluation (changing one recompiles).

    Attributes:
        force_model, n_cells, opts: crush curve (:func:`neckjax.design.absorber.crush_curve`).
        run: the neck's :class:`~neckjax.simulation.config.RunConfig` (model, law, limits,
            gravity, muscles, solver, tolerances, ``max_steps``, ``peak_dt``); default
            ``FORMAT_DEFAULTS["design"]`` (rtol 1e-4, atol 1e-6, else the RunConfig defaults).
            Its fields may also be given as keywords (``ChainOptions(rtol=1e-8)``), which replace
            those of ``run``.
        t_end: end of the neck simulation [s]; all criteria are taken over ``[0, t_end]``
            (NIC over ``nic_window`` within it).
        n_save: saved samples of the neck response over ``[0, t_end]``.
        nic_window: NIC window [s] (Boström: the first 150 ms).
        temperature: ``None`` = exact maxima over time; ``T > 0``: smooth log-sum-exp maxima
            (``neckjax.metrics.injury.smooth_max``), an upper bound within ``T log n``.
        derivatives: how the neck solve is differentiated: ``"reverse"`` (``jax.grad`` /
            ``jacrev``; the discrete adjoint on the forward pass's stored steps,
            :mod:`neckjax.solvers.stored_steps`) or ``"forward"`` (``jax.jvp`` / ``jacfwd``;
            diffrax's ``ForwardMode``). The optimiser uses ``"forward"``
            (:func:`neckjax.design.optimize.terms_and_gradient`).
    """

    force_model: str = eqx.field(static=True)
    n_cells: int = eqx.field(static=True)
    opts: CrushOptions = eqx.field(static=True)
    t_end: float = eqx.field(static=True)
    n_save: int = eqx.field(static=True)
    nic_window: tuple[float, float] = eqx.field(static=True)
    temperature: float | None = eqx.field(static=True)
    run: RunConfig = eqx.field(static=True)
    derivatives: str = eqx.field(static=True)

    def __init__(self, *, force_model: str = "mean", n_cells: int = 160,
                 opts: CrushOptions = ABSORBER_OPTIONS, t_end: float = 0.15, n_save: int = 301,
                 nic_window: tuple[float, float] = (0.0, 0.150), temperature: float | None = None,
                 run: RunConfig | None = None, derivatives: str = "reverse", **run_fields):
        self.force_model, self.n_cells, self.opts = force_model, n_cells, opts
        self.t_end, self.n_save, self.nic_window = t_end, n_save, tuple(nic_window)
        self.temperature = temperature
        if derivatives not in DERIVATIVES:
            raise ValueError(f"ChainOptions.derivatives must be one of {DERIVATIVES}, got "
                             f"{derivatives!r}")
        self.derivatives = derivatives
        # one place for the run options: a RunConfig (validated), its keywords replacing fields
        self.run = (_RUN if run is None else run).replace(**run_fields)


_DEFAULT = ChainOptions()


class Evaluation(NamedTuple):
    """One design's criteria and the histories that lead to them."""

    criteria: dict  # {"NIC", "Nij", "Nkm"}
    seat: SeatResponse
    curve: CrushCurve | None  # None for the rigid seat
    response: Response
    mass: jax.Array  # N x absorber mass [kg]


def neck_criteria(params: NeckParams, vehicle: Pulse, seat: SeatResponse, o: ChainOptions):
    """Neck response to the seat acceleration (the T1 pulse) and its NIC, Nij, Nkm maxima."""
    pulse = seat_pulse(vehicle, seat.a_seat)
    adjoint = None  # simulate's default: reverse mode on the stored steps
    if o.derivatives == "forward":
        import diffrax

        adjoint = diffrax.ForwardMode()
    resp = simulate(params, pulse, config=o.run, t_end=o.t_end, n_save=o.n_save, throw=False,
                    adjoint=adjoint)
    t = o.temperature
    crit = {
        "NIC": injury.nic(resp, window=o.nic_window, temperature=t),
        "Nij": injury.nij(resp, temperature=t)["max"],
        "Nkm": injury.nkm(resp, temperature=t)["max"],
    }
    return crit, resp


def evaluate(
    design: FrustumDesign,
    n_absorbers: jax.Array,
    vehicle: Pulse,
    params: NeckParams,
    seat_mass: jax.Array,
    stroke_efficiency: jax.Array = 0.75,
    k_bottom: jax.Array = 2.0e7,
    options: ChainOptions = _DEFAULT,
) -> Evaluation:
    """Criteria of the neck on a seat held by ``n_absorbers`` copies of ``design``.

    Args:
        design: one absorber (SI; leaves may be batched under ``jax.vmap``).
        n_absorbers: N > 0 absorbers in parallel (real: the force scales with it) [-].
        vehicle: vehicle (sled) x acceleration as a :class:`~neckjax.simulation.pulse.Pulse` [m/s²].
        params: neck parameters. seat_mass: seat + occupant mass m [kg].
        stroke_efficiency: η, usable stroke ``η L`` [-]. k_bottom: bottoming stiffness [N/m].
    """
    curve = crush_curve(
        design, force_model=options.force_model, n_cells=options.n_cells,
        stroke_efficiency=stroke_efficiency, k_bottom=k_bottom, opts=options.opts,
    )  # fmt: skip
    # on all samples, the padding beyond the last real one included (the pulse holds its value)
    seat = seat_response(vehicle.t, vehicle.ax, curve, n_absorbers, seat_mass)
    crit, resp = neck_criteria(params, vehicle, seat, options)
    return Evaluation(crit, seat, curve, resp, jnp.asarray(n_absorbers, float) * curve.mass)


def evaluate_rigid(
    vehicle: Pulse, params: NeckParams, seat_mass: jax.Array, options: ChainOptions = _DEFAULT
) -> Evaluation:
    """The rigid seat (no absorber): the T1 pulse is the vehicle pulse."""
    seat = rigid_response(vehicle.t, vehicle.ax, seat_mass)
    crit, resp = neck_criteria(params, vehicle, seat, options)
    return Evaluation(crit, seat, None, resp, jnp.zeros(()))

