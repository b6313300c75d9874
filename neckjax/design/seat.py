"""Seat/sled model: the vehicle pulse drives the seat + occupant mass through N crush absorbers
(``docs/design.md`` §3).

One translational DOF along the vehicle x axis. ``u = x_v - x_s >= 0`` is the crush of the
absorbers (the vehicle floor moving ahead of the seat in a rear impact), ``w = du/dt`` the closing
speed. The absorbers are rigid-plastic: they carry any force up to their crush force
``P_c(u) = N F(u)`` without deforming (the seat moves with the vehicle, ``a_s = a_v``) and crush at
``P_c`` otherwise; a one-way latch (no elastic rebound) keeps ``u`` from decreasing:

    crushing (w > 0):             m a_s = N F(u),       du/dt = w,   dw/dt = a_v - a_s
    stuck (w = 0, m a_v <= N F):  a_s = a_v,            w = 0.

This complementarity system (``w >= 0``, ``N F(u) - m a_s >= 0``, ``w (N F(u) - m a_s) = 0``) is
integrated on the vehicle pulse's own samples by Moreau-Jean time stepping (velocity projection),

    w_{k+1} = max(0, w_k + (a_v(t_k) - N F(u_k)/m) Δt_k),
    a_s(t_k) = a_v(t_k) - (w_{k+1} - w_k)/Δt_k,
    u_{k+1} = u_k + (w_k + w_{k+1}) Δt_k / 2,

which is exact in the stuck phase (``a_s(t_k) = a_v(t_k)`` to the last bit: the rigid-seat limit
reproduces the input pulse) and first order in ``Δt`` in the crushing phase. The discrete energy
balance ``Σ m a_s Δu = Σ m a_v Δu - m w_end²/2`` holds exactly; the work ``Σ m a_s Δu`` is the energy
absorbed by the crush, ``N W(u_max)`` of the crush model up to the time-step error.

With no absorber (``n_absorbers = 0``, the rigid seat) ``a_s = a_v`` exactly. The seat acceleration
is the T1 input of the neck model (the torso is taken as rigidly coupled to the seat; no seat-back
compliance is modelled). SI units: s, m, m/s, m/s², N, J, kg.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from neckjax.design.absorber import CrushCurve, curve_force
from neckjax.simulation.pulse import Pulse

__all__ = ["SeatResponse", "seat_response", "rigid_response", "seat_pulse"]


class SeatResponse(NamedTuple):
    """Seat motion on the vehicle pulse samples (leading axis = samples ``t``)."""

    t: jax.Array  # [s]
    a_vehicle: jax.Array  # vehicle (sled) acceleration a_v [m/s²]
    a_seat: jax.Array  # seat acceleration a_s = T1 input [m/s²]
    w: jax.Array  # closing speed du/dt = v_v - v_s [m/s]
    u: jax.Array  # absorber crush [m]
    force: jax.Array  # force transmitted to the seat m a_s [N] (all absorbers together)
    work_absorbed: jax.Array  # Σ m a_s Δu, cumulative [J]
    work_in: jax.Array  # Σ m a_v Δu, cumulative work of the vehicle's inertial load [J]
    u_max: jax.Array  # final (= maximum) crush [m]
    bottomed: jax.Array  # u_max > usable stroke s_u [bool]


def seat_response(
    t: jax.Array, a_v: jax.Array, curve: CrushCurve, n_absorbers: jax.Array, mass: jax.Array
) -> SeatResponse:
    """Integrate the seat model (module docstring) on the samples ``t`` [s] of ``a_v`` [m/s²].

    Args:
        curve: tabulated force of one absorber (:func:`neckjax.design.absorber.crush_curve`).
        n_absorbers: number N of absorbers in parallel (a real number: the force scales with it;
            must be > 0 -- use :func:`rigid_response` for the rigid seat).
        mass: seat + occupant mass m [kg].
    """
    t = jnp.asarray(t, float)
    a_v = jnp.asarray(a_v, float)
    dt = jnp.diff(t)
    dt = jnp.concatenate([dt, dt[-1:]])
    n, m = jnp.asarray(n_absorbers, float), jnp.asarray(mass, float)

    def step(carry, x):
        u, w = carry
        a, h = x
        p = n * curve_force(curve, u)
        w1 = jnp.maximum(w + (a - p / m) * h, 0.0)
        a_s = a - (w1 - w) / h
        u1 = u + 0.5 * (w + w1) * h
        return (u1, w1), (a_s, w, u, u1 - u)

    z = jnp.zeros((), float)
    (u_end, _), (a_s, w, u, du) = jax.lax.scan(step, (z, z), (a_v, dt))
    work_abs = jnp.cumsum(m * a_s * du)
    work_in = jnp.cumsum(m * a_v * du)
    return SeatResponse(t, a_v, a_s, w, u, m * a_s, work_abs, work_in, u_end, u_end > curve.stroke)


def rigid_response(t: jax.Array, a_v: jax.Array, mass: jax.Array) -> SeatResponse:
    """The rigid seat (no absorber): ``a_s = a_v`` exactly, no crush."""
    t = jnp.asarray(t, float)
    a_v = jnp.asarray(a_v, float)
    z = jnp.zeros_like(a_v)
    m = jnp.asarray(mass, float)
    return SeatResponse(t, a_v, a_v, z, z, m * a_v, z, z, z[0], jnp.asarray(False))


def seat_pulse(vehicle: Pulse, a_seat: jax.Array) -> Pulse:
    """The T1 pulse of the neck model: ``vehicle`` with its x acceleration replaced by ``a_seat``
    (on all of ``vehicle.t``, or on its first samples and then held, as the pulse pads).

    Traceable: ``a_seat`` may depend on the design (a plain field swap, no NumPy)."""
    n_pad = vehicle.t.shape[0] - a_seat.shape[0]
    full = jnp.concatenate([a_seat, jnp.full((n_pad,), a_seat[-1])]) if n_pad else a_seat
    return eqx.tree_at(lambda p: p.ax, vehicle, full)
