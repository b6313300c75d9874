"""A cheap closed-form nonlinear model for the mixed-effects tests (no ODE: milliseconds per fit).

Subject i with input amplitude u_i, parameters z = [log a, log k, c]:
    channel 0: a u (1 − exp(−k t)) + c        channel 1: a k u exp(−k t)
on 0 < t ≤ 1 (``m_per`` points each); random effects on log a and log k.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from neckjax.fit.mixed import MixedData

TRUE_BETA = np.array([np.log(2.0), np.log(3.0), 0.1])
TRUE_OMEGA = np.array([0.2, 0.15])
TRUE_SIGMA = np.array([0.03, 0.1])
RIDX = (0, 1)


def predict(z, u, t):
    a, k, c = jnp.exp(z[0]), jnp.exp(z[1]), z[2]
    return jnp.concatenate([a * u * (1 - jnp.exp(-k * t)) + c, a * k * u * jnp.exp(-k * t)])


def layout(m_per):
    t = np.linspace(1.0 / m_per, 1.0, m_per)
    channel = np.repeat([0, 1], m_per)
    first = np.zeros(2 * m_per, bool)
    first[[0, m_per]] = True
    return t, channel, first


def simulate(seed, n=12, m_per=20, beta=TRUE_BETA, omega=TRUE_OMEGA, sigma=TRUE_SIGMA):
    """(data, inputs u, true b) for n virtual subjects with iid residuals."""
    rng = np.random.default_rng(seed)
    t, channel, first = layout(m_per)
    u = rng.uniform(0.8, 1.2, n)
    b = rng.standard_normal((n, 2)) * omega
    phi = np.tile(beta, (n, 1))
    phi[:, list(RIDX)] += b
    f = np.stack([np.asarray(predict(jnp.asarray(phi[i]), u[i], t)) for i in range(n)])
    y = f + rng.standard_normal(f.shape) * sigma[channel]
    return MixedData(y, channel, first, ("c0", "c1")), u, b


def jac_fn(u, m_per=20):
    t = jnp.asarray(layout(m_per)[0])

    def one(z, ui):
        return jax.jacfwd(lambda x: (predict(x, ui, t), predict(x, ui, t)), has_aux=True)(z)

    f = jax.jit(jax.vmap(one))
    return lambda Phi: f(Phi, jnp.asarray(u))


def fwd_fn(u, m_per=20):
    """The predictions of :func:`jac_fn` without derivatives (LM trial points)."""
    t = jnp.asarray(layout(m_per)[0])
    f = jax.jit(jax.vmap(lambda z, ui: predict(z, ui, t)))
    return lambda Phi: f(Phi, jnp.asarray(u))
