"""Plain NumPy implementation of the head-neck equations: the RHS a scipy user would write.

The closed-form equations of docs/model.md §2 (O(N²) matrices, ``np.linalg.solve``), the Camacho /
thesis laws of §2.3 and the smooth stops of §4, with the measured T1 acceleration interpolated
linearly from the pulse samples. No T1 rotation (the benchmark case has none) and no JAX: this is the
baseline that ``benchmarks/bench_simulate.py`` times against ``neckjax.simulate``.

State y = (theta (8), [l (8)], theta_dot (8), [l_dot (8)]) in SI units (angles from +z, + posterior).
"""

from __future__ import annotations

import math

import numpy as np

N = 8
DEG = math.pi / 180.0


class NumpyNeck:
    """dy/dt for ``scipy.integrate.solve_ivp``.

    ``params`` is anything with the ``NeckParams`` field names (arrays are copied to NumPy);
    ``t``/``ax``/``az`` are the pulse samples [s], [m/s²] (x forward, z up).
    """

    def __init__(self, params, t, ax, az=None, *, model="1dof", law="camacho", limits="smooth"):
        if model not in ("1dof", "2dof") or law not in ("camacho", "thesis"):
            raise ValueError(f"model={model!r}, law={law!r}")
        if limits not in ("none", "smooth"):
            raise ValueError(f"limits={limits!r} (the NumPy model has 'none' and 'smooth')")
        g = lambda name: np.asarray(getattr(params, name), dtype=float)  # noqa: E731
        self.model, self.law, self.limits = model, law, limits
        self.l0, self.theta0 = g("length"), g("theta0")
        self.m, self.inertia = g("mass"), g("inertia")
        self.A_f, self.B_f, self.A_e, self.B_e = g("A_flex"), g("B_flex"), g("A_ext"), g("B_ext")
        self.c, self.ke, self.ce = g("c_rot"), g("k_axial"), g("c_axial")
        self.lim_f, self.lim_e = g("lim_flex"), g("lim_ext")
        self.k_lim, self.delta = float(g("k_lim")), float(g("delta_lim"))
        idx = np.arange(N)
        self.mu = np.cumsum(self.m[::-1])[::-1]  # tail masses
        self.mu_kj = self.mu[np.maximum.outer(idx, idx)]
        self.t, self.ax = np.asarray(t, float), np.asarray(ax, float)
        self.az = np.zeros_like(self.t) if az is None else np.asarray(az, float)
        self.n = N if model == "1dof" else 2 * N
        self.nfev = 0

    def y0(self):
        q0 = self.theta0 if self.model == "1dof" else np.concatenate([self.theta0, self.l0])
        return np.concatenate([q0, np.zeros(self.n)])

    # -- constitutive law + stops, per joint, + extension ---------------------------------------
    def joint_moment(self, phi):
        ext = phi >= 0.0
        a = np.where(ext, self.A_e, self.A_f)
        b = np.where(ext, self.B_e, self.B_f)
        u = b * np.abs(phi) / DEG
        if self.law == "camacho":
            M = np.sign(phi) * a * np.expm1(u)
        else:
            M = np.sign(phi) * a * u * np.exp(u)
        if self.limits == "smooth":
            M = M + self.k_lim * (_pen(phi - self.lim_e, self.delta) - _pen(-phi - self.lim_f, self.delta))
        return M

    def __call__(self, t, y):
        self.nfev += 1
        n = self.n
        q, qd = y[:n], y[n:]
        th, thd = q[:N], qd[:N]
        s, c = np.sin(th), np.cos(th)
        C = np.outer(c, c) + np.outer(s, s)  # cos(th_k - th_j)
        S = np.outer(s, c) - np.outer(c, s)  # sin(th_k - th_j)
        ax = np.interp(t, self.t, self.ax)
        az = np.interp(t, self.t, self.az)
        mu, mukj = self.mu, self.mu_kj

        phi = np.diff(th - self.theta0, prepend=0.0)
        phid = np.diff(thd, prepend=0.0)
        tau = self.joint_moment(phi) + self.c * phid
        f_int = tau - np.append(tau[1:], 0.0)  # T^T tau

        if self.model == "1dof":
            l = self.l0
            A = mukj * np.outer(l, l) * C + np.diag(self.inertia)
            h = l * ((mukj * S * l) @ thd**2)
            Q = mu * l * (ax * c + az * s)
            rhs = Q - h - f_int
        else:
            l, ld = q[N:], qd[N:]
            A = np.empty((n, n))
            A[:N, :N] = mukj * np.outer(l, l) * C + np.diag(self.inertia)
            A[:N, N:] = -mukj * l[:, None] * S
            A[N:, :N] = A[:N, N:].T
            A[N:, N:] = mukj * C
            w2, cor = thd**2, 2.0 * thd * ld
            h_t = l * ((mukj * S * l) @ w2) + l * ((mukj * C) @ cor)
            h_l = -(mukj * C * l) @ w2 + (mukj * S) @ cor
            Q_t = mu * l * (ax * c + az * s)
            Q_l = mu * (ax * s - az * c)
            rhs = np.concatenate(
                [Q_t - h_t - f_int, Q_l - h_l - self.ke * (l - self.l0) - self.ce * ld]
            )
        qdd = np.linalg.solve(A, rhs)
        return np.concatenate([qd, qdd])

    # -- outputs ----------------------------------------------------------------------------------
    def head(self, Y):
        """Head CG relative to T1 (x forward, z up) for states Y (n_t, 2n), minus its initial value."""
        th = Y[:, :N]
        l = self.l0 if self.model == "1dof" else Y[:, N : 2 * N]
        x = -np.sum(l * np.sin(th), axis=1)
        z = np.sum(l * np.cos(th), axis=1)
        rot = th[:, N - 1] - self.theta0[N - 1]
        return x - x[0], z - z[0], rot


def _pen(x, d):
    """One-sided C² penalty P(x) of docs/model.md §4 (zero for x <= 0)."""
    u = np.clip(x / d, 0.0, 1.0)
    return np.where(x <= 0.0, 0.0, np.where(x <= d, d * (u**3 - 0.5 * u**4), x - 0.5 * d))
