"""Joint constitutive laws: Camacho moment-angle law, the thesis "k(φ)·φ" law, rotational limits.

Pure functions of the joint angle φ [rad] (+ extension) and rate φ̇ [rad/s]; each moment comes with
its closed-form potential (used for the energy balance) so that ``M = dV/dφ`` holds exactly.

Camacho et al. (1997), J. Biomech. Eng. 119:432 give ``φ = ln(M/A + 1)/B`` (φ in degrees, flexion
positive). With ψ = -φ in degrees and u = b|φ°|, (a, b) the extension magnitudes for φ ≥ 0 and the
flexion magnitudes for φ < 0:

* ``camacho`` (the true law):  M = sgn(φ) a (e^u - 1),      V = a/(b s) (e^u - 1 - u)
* ``thesis`` (appendix "D q"):  M = sgn(φ) a u e^u,          V = a/(b s) ((u - 1) e^u + 1)

with s = 180/π deg/rad. The thesis' eq 3.9 / App. D give the second (tangent stiffness × angle,
docs/model.md §3, D4/D11); it overestimates the moment by u e^u/(e^u - 1) and is kept to reproduce
the thesis.

Exponentials are capped at u = 80 with a C¹ linear continuation so that trial Newton steps never
produce inf; physically the cap never binds (e^80 A ≈ 1e33 N·m).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

DEG_PER_RAD = 180.0 / math.pi
U_CAP = 80.0
LAWS = ("camacho", "thesis")
LIMITS = ("none", "smooth", "stop")


def _exp_capped(u):
    uc = jnp.minimum(u, U_CAP)
    return jnp.exp(uc) * (1.0 + jnp.maximum(u - U_CAP, 0.0))


def _branch(phi, params):
    ext = phi >= 0.0
    a = jnp.where(ext, params.A_ext, params.A_flex)
    b = jnp.where(ext, params.B_ext, params.B_flex)
    return a, b


def elastic_moment(phi, params, law: str):
    """Elastic joint moment [N·m] (+ extension) at joint angles ``phi`` [rad]."""
    a, b = _branch(phi, params)
    u = b * jnp.abs(phi) * DEG_PER_RAD
    e = _exp_capped(u)
    sgn = jnp.sign(phi)
    if law == "camacho":
        return sgn * a * (e - 1.0)
    if law == "thesis":
        return sgn * a * u * e
    raise ValueError(f"unknown stiffness law {law!r}; expected one of {LAWS}")


def elastic_potential(phi, params, law: str):
    """Strain energy [J] of each joint, ``∫_0^φ M dφ``."""
    a, b = _branch(phi, params)
    u = b * jnp.abs(phi) * DEG_PER_RAD
    e = _exp_capped(u)
    scale = a / (b * DEG_PER_RAD)
    if law == "camacho":
        return scale * (e - 1.0 - u)
    if law == "thesis":
        return scale * ((u - 1.0) * e + 1.0)
    raise ValueError(f"unknown stiffness law {law!r}; expected one of {LAWS}")


# ---- rotational limits (docs/model.md §4) -------------------------------------------------------
def _penalty(x, delta):
    """One-sided C² ramp P(x): 0 for x ≤ 0, δ(u³ - u⁴/2) on (0, δ], x - δ/2 beyond; u = x/δ."""
    u = jnp.clip(x / delta, 0.0, 1.0)
    return jnp.where(x > delta, x - 0.5 * delta, delta * (u**3 - 0.5 * u**4))


def _penalty_integral(x, delta):
    """∫_0^x P."""
    u = jnp.clip(x / delta, 0.0, 1.0)
    far = 0.15 * delta**2 + 0.5 * (x**2 - delta**2) - 0.5 * delta * (x - delta)
    return jnp.where(x > delta, far, delta**2 * (0.25 * u**4 - 0.1 * u**5))


def _gate(x, delta):
    """smoothstep(x/δ) = 3u² - 2u³, the slope P'(x)."""
    u = jnp.clip(x / delta, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def limit_moment(phi, phi_dot, params, limits: str):
    """Stop moment [N·m] (+ extension) beyond the extension/flexion limits."""
    over_e = phi - params.lim_ext
    over_f = -phi - params.lim_flex
    if limits == "none":
        return jnp.zeros_like(phi)
    if limits == "smooth":
        d = params.delta_lim
        m = params.k_lim * (_penalty(over_e, d) - _penalty(over_f, d))
        return m + params.c_lim * (_gate(over_e, d) + _gate(over_f, d)) * phi_dot
    if limits == "stop":
        return params.k_lim * (jnp.maximum(over_e, 0.0) - jnp.maximum(over_f, 0.0))
    raise ValueError(f"unknown limits {limits!r}; expected one of {LIMITS}")


def limit_potential(phi, params, limits: str):
    over_e = phi - params.lim_ext
    over_f = -phi - params.lim_flex
    if limits == "none":
        return jnp.zeros_like(phi)
    if limits == "smooth":
        d = params.delta_lim
        return params.k_lim * (_penalty_integral(over_e, d) + _penalty_integral(over_f, d))
    if limits == "stop":
        return 0.5 * params.k_lim * (jnp.maximum(over_e, 0.0) ** 2 + jnp.maximum(over_f, 0.0) ** 2)
    raise ValueError(f"unknown limits {limits!r}; expected one of {LIMITS}")


def limit_damping(phi, params, limits: str):
    """Gated stop damping coefficient [N·m·s/rad] per joint (non-zero only for smooth stops)."""
    if limits != "smooth":
        return jnp.zeros_like(phi)
    d = params.delta_lim
    return params.c_lim * (_gate(phi - params.lim_ext, d) + _gate(-phi - params.lim_flex, d))
