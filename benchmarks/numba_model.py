"""The head-neck equations with a numba-compiled right-hand side, for scipy ``solve_ivp``: a peer.

Exactly the equations of ``numpy_model.py`` (docs/model.md §2, the Camacho / thesis laws of §2.3,
the smooth stops of §4, plus the gated stop damping ``c_lim`` of ``neckjax.model.stiffness``), same
state y = (θ (8), [l (8)], θ̇ (8), [l̇ (8)]) in SI units and the same linear interpolation of the
pulse samples (``np.interp``), written as explicit loops and ``@numba.njit``-compiled (``nopython``,
no fastmath, so the arithmetic is IEEE as in NumPy). The object is a drop-in for
:class:`numpy_model.NumpyNeck` (``y0``, ``head``, ``nfev``); the parameters travel as arguments, so
a new parameter set does not recompile.

numba is imported lazily (``pip install neckjax[bench]``); this module imports without it.
"""

from __future__ import annotations

import math

import numpy as np

N = 8
DEG = math.pi / 180.0
_KERNEL = {}


def _kernel():
    """Compile (once per process) and return the njit RHS kernel."""
    if "rhs" in _KERNEL:
        return _KERNEL["rhs"]
    try:
        import numba
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("numba is not installed (pip install 'neckjax[bench]' or pip install numba)") from err

    @numba.njit(cache=False)
    def pen(x, d):
        if x <= 0.0:
            return 0.0
        if x <= d:
            u = x / d
            return d * (u**3 - 0.5 * u**4)
        return x - 0.5 * d

    @numba.njit(cache=False)
    def gate(x, d):
        u = min(max(x / d, 0.0), 1.0)
        return u * u * (3.0 - 2.0 * u)

    @numba.njit(cache=False)
    def rhs(t, y, vec, sc, mukj, tp, axp, azp, two_dof, camacho, smooth):
        # vec rows: l0, theta0, mu, inertia, A_f, B_f, A_e, B_e, c, k_e, c_e, lim_f, lim_e
        # sc: k_lim, delta_lim, c_lim
        n = 2 * N if two_dof else N
        out = np.empty(2 * n)
        for i in range(n):
            out[i] = y[n + i]
        ax = np.interp(t, tp, axp)
        az = np.interp(t, tp, azp)
        th = y[:N]
        thd = y[n : n + N]
        s = np.sin(th)
        c = np.cos(th)
        l = vec[0].copy()
        ld = np.zeros(N)
        if two_dof:
            l = y[N : 2 * N].copy()
            ld = y[n + N : n + 2 * N].copy()
        # joint moments (T^T tau)
        tau = np.empty(N)
        prev, prevd = 0.0, 0.0
        for i in range(N):
            dth = th[i] - vec[1, i]
            phi = dth - prev
            phid = thd[i] - prevd
            prev, prevd = dth, thd[i]
            if phi >= 0.0:
                a, b = vec[6, i], vec[7, i]
            else:
                a, b = vec[4, i], vec[5, i]
            u = b * abs(phi) / DEG
            sg = 1.0 if phi > 0.0 else (-1.0 if phi < 0.0 else 0.0)
            if camacho:
                m = sg * a * math.expm1(u)
            else:
                m = sg * a * u * math.exp(u)
            if smooth:
                oe = phi - vec[12, i]
                of = -phi - vec[11, i]
                m += sc[0] * (pen(oe, sc[1]) - pen(of, sc[1]))
                m += sc[2] * (gate(oe, sc[1]) + gate(of, sc[1])) * phid
            tau[i] = m + vec[8, i] * phid
        A = np.empty((n, n))
        r = np.empty(n)
        for k in range(N):
            ht_w, ht_c, hl_w, hl_c = 0.0, 0.0, 0.0, 0.0
            for j in range(N):
                C = c[k] * c[j] + s[k] * s[j]  # cos(th_k - th_j)
                S = s[k] * c[j] - c[k] * s[j]  # sin(th_k - th_j)
                mu = mukj[k, j]
                w2 = thd[j] * thd[j]
                A[k, j] = mu * l[k] * l[j] * C
                ht_w += mu * S * l[j] * w2
                if two_dof:
                    cor = 2.0 * thd[j] * ld[j]
                    A[k, N + j] = -mu * l[k] * S
                    A[N + j, k] = -mu * l[k] * S
                    A[N + k, N + j] = mu * C
                    ht_c += mu * C * cor
                    hl_w += mu * C * l[j] * w2
                    hl_c += mu * S * cor
            A[k, k] += vec[3, k]
            f_int = tau[k] - (tau[k + 1] if k + 1 < N else 0.0)
            r[k] = vec[2, k] * l[k] * (ax * c[k] + az * s[k]) - l[k] * (ht_w + ht_c) - f_int
            if two_dof:
                q_l = vec[2, k] * (ax * s[k] - az * c[k])
                r[N + k] = q_l - (hl_c - hl_w) - vec[9, k] * (l[k] - vec[0, k]) - vec[10, k] * ld[k]
        qdd = np.linalg.solve(A, r)
        for i in range(n):
            out[n + i] = qdd[i]
        return out

    _KERNEL["rhs"] = rhs
    return rhs


class NumbaNeck:
    """dy/dt for ``scipy.integrate.solve_ivp`` with a numba-compiled kernel (see module docstring).

    ``params``: anything with the ``NeckParams`` field names; ``t``/``ax``/``az``: pulse samples.
    """

    def __init__(self, params, t, ax, az=None, *, model="1dof", law="camacho", limits="smooth"):
        if model not in ("1dof", "2dof") or law not in ("camacho", "thesis"):
            raise ValueError(f"model={model!r}, law={law!r}")
        if limits not in ("none", "smooth"):
            raise ValueError(f"limits={limits!r} (the numba model has 'none' and 'smooth')")
        g = lambda name: np.asarray(getattr(params, name), dtype=float)  # noqa: E731
        self.model, self.law, self.limits = model, law, limits
        self.l0, self.theta0 = g("length"), g("theta0")
        mu = np.cumsum(g("mass")[::-1])[::-1]
        idx = np.arange(N)
        self._mukj = np.ascontiguousarray(mu[np.maximum.outer(idx, idx)])
        self._vec = np.ascontiguousarray(np.stack([
            self.l0, self.theta0, mu, g("inertia"), g("A_flex"), g("B_flex"), g("A_ext"),
            g("B_ext"), g("c_rot"), g("k_axial"), g("c_axial"), g("lim_flex"), g("lim_ext"),
        ]))  # fmt: skip
        self._sc = np.array([float(g("k_lim")), float(g("delta_lim")), float(g("c_lim"))])
        self._t = np.ascontiguousarray(t, dtype=float)
        self._ax = np.ascontiguousarray(ax, dtype=float)
        self._az = np.zeros_like(self._t) if az is None else np.ascontiguousarray(az, dtype=float)
        self.n = N if model == "1dof" else 2 * N
        self._flags = (model == "2dof", law == "camacho", limits == "smooth")
        self._rhs = _kernel()
        self.nfev = 0

    def y0(self):
        q0 = self.theta0 if self.model == "1dof" else np.concatenate([self.theta0, self.l0])
        return np.concatenate([q0, np.zeros(self.n)])

    def __call__(self, t, y):
        self.nfev += 1
        return self._rhs(float(t), y, self._vec, self._sc, self._mukj, self._t, self._ax, self._az, *self._flags)

    def head(self, Y):
        """Head CG relative to T1 (x forward, z up) for states Y (n_t, 2n), minus its initial value."""
        th = Y[:, :N]
        l = self.l0 if self.model == "1dof" else Y[:, N : 2 * N]
        x = -np.sum(l * np.sin(th), axis=1)
        z = np.sum(l * np.cos(th), axis=1)
        rot = th[:, N - 1] - self.theta0[N - 1]
        return x - x[0], z - z[0], rot
