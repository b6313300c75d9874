"""NumPy/SciPy implementation of the frustum fold model, the comparison for bench_frustum.py.

Same model and default options as ``neckjax.frustum`` (``docs/frustum.md``): von Mises
hinge, signed penetration work, consistent a-b segment, revised L1*, L2*, cost
``F̄_shell + F̄_inter``. Interaction work by adaptive ``scipy.integrate.quad``; (m, h2) by the
spec's procedure: a coarse grid then ``scipy.optimize.minimize`` (Nelder-Mead with bounds).
SI units. Written independently of the JAX code (plain scalar math), so agreement is a check.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad
from scipy.optimize import minimize


def _I0(R, s, a, b):
    return R * (b - a) + 0.5 * s * (b * b - a * a)


def _I1(R, s, a, b):
    return 0.5 * R * (b * b - a * a) + s / 3.0 * (b**3 - a**3)


def fold_mean_force(d: dict, m: float, h2: float, a1: float, R_in: float) -> dict:
    """Mean-force components [N] of one fold; ``d`` holds t0, alpha, sigma_y, sigma_foam, c_f, r."""
    t0, al, sy, sf, cf, r = (d[k] for k in ("t0", "alpha", "sigma_y", "sigma_foam", "c_f", "r"))
    sa, ca = math.sin(al), math.cos(al)
    K = (1 + sa) / (1 - sa)
    h1 = K * h2
    Rb = R_in + a1 * m * h1 * sa
    Rd = Rb + (1 - m) * (h1 + h2) * sa
    Rf = Rb + (h1 + h2) * sa
    thf = math.pi / 2 - al
    Mp = sy * t0**2 / (2 * math.sqrt(3))
    Q = h1**2 * ((1 + a1) * r * m**2 + (1 - m) ** 2) + h1 * h2 * ((1 - m) ** 2 + r * m**2)
    Wb = 2 * math.pi * Mp * (((2 - a1) * Rb + 2 * Rf) * thf + 2 * Rd * (math.pi / 2 + al) + (1 - 2 * m) * (h1 + h2) * ca)
    Wc = math.pi * sy * t0 * (1 - sa) * Q
    lam1 = m * h1 * a1

    def rates(th):
        s1, c1 = math.sin(th + al), math.cos(th + al)
        S = K * s1 - (K + 1) * sa
        eps = thf - th
        c2 = math.sqrt(2 * K * (1 + S)) * math.sin(eps / 2)
        t2p = math.sqrt(2 * K / (1 + S)) * math.cos(eps / 2)
        th2 = al + math.atan2(S, c2)
        dzb = h1 * (ca - c1) + h2 * (ca - c2)
        V = h1 * s1 + h2 * S * t2p
        st1, st2 = math.sin(th), math.sin(th2)
        L1 = min(sa * dzb / st1, (1 - m) * h1) if st1 > 1e-12 else 0.0
        L2 = min(sa * m * dzb / st2, (1 - m) * h2) if st2 > 1e-12 else 0.0
        A1 = _I0(Rb, -s1, -L1, lam1)
        A2 = _I0(Rd, S, -m * h2, L2)
        ind = 2 * math.pi * sf * (
            _I1(Rb, -s1, -L1, lam1) + s1 * V * A1 - t2p * _I1(Rd, S, -m * h2, L2)
            - m * S * V * A2 + _I1(Rf, -s1, 0.0, m * h1)
        )  # fmt: skip
        fr = 2 * math.pi * cf * sf * V * (c1 * A1 + m * c2 * A2)
        return ind, fr

    if sf > 0:
        Wi = quad(lambda t: rates(t)[0], 0.0, thf, limit=200, epsabs=1e-10, epsrel=1e-10)[0]
        Wf = quad(lambda t: rates(t)[1], 0.0, thf, limit=200, epsabs=1e-10, epsrel=1e-10)[0] if cf > 0 else 0.0
    else:
        Wi = Wf = 0.0
    du = (h2 + (1 + a1 * m) * h1) * ca
    foam = sf * math.pi * (Rb + Rf) ** 2 / 4
    return dict(bend=Wb / du, hoop=Wc / du, ind=Wi / du, fr=Wf / du, foam=foam,
                total=(Wb + Wc + Wi + Wf) / du + foam)  # fmt: skip


def optimal_fold(d: dict, a1: float = 1.0, R_in: float | None = None, grid=(10, 12)) -> dict:
    """Energy-favourable (m, h2) of one fold: coarse grid, then bounded Nelder-Mead."""
    R_in = d["R_top"] if R_in is None else R_in
    h0 = math.sqrt(2 * R_in * d["t0"])
    scale = 2 * math.pi * R_in * d["t0"] * d["r"] * d["sigma_y"]

    def cost(x):
        f = fold_mean_force(d, x[0], x[1] * h0, a1, R_in)
        return (f["total"] - f["foam"]) / scale

    best = min(
        ((cost((m, h)), m, h) for m in np.linspace(0.05, 0.95, grid[0]) for h in np.geomspace(0.3, 4.0, grid[1])),
    )  # fmt: skip
    res = minimize(cost, x0=[best[1], best[2]], method="Nelder-Mead", bounds=[(0.01, 0.99), (0.2, 6.0)],
                   options=dict(xatol=1e-9, fatol=1e-12, maxiter=2000))  # fmt: skip
    m, hr = res.x
    f = fold_mean_force(d, m, hr * h0, a1, R_in)
    return dict(m=m, h_over_h0=hr, h2=hr * h0, cost=f["total"] - f["foam"], nfev=res.nfev + grid[0] * grid[1], **f)
