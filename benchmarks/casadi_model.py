"""The head-neck equations in CasADi SX, integrated by SUNDIALS CVODES (BDF + Newton): a peer.

Exactly the equations of ``numpy_model.py`` (docs/model.md §2, the Camacho / thesis laws of §2.3,
the smooth stops of §4, the gated stop damping ``c_lim`` of ``neckjax.model.stiffness``), same
state y = (θ (8), [l (8)], θ̇ (8), [l̇ (8)]) in SI units (l in m, unscaled, as the NumPy model), so
that (rtol, atol) mean the same as for scipy. No T1 rotation.

* Pulse: the T1 acceleration samples interpolated linearly (``casadi.interpolant(..., "linear")``,
  the same interpolation as ``np.interp`` / ``neckjax.simulation.pulse.Pulse.accel``), held outside the samples.
* Kinks: the integration is restarted at the pulse's known kinks inside (t0, t_end) (one CVODES
  integrator per segment, chained), as neckjax steps onto them (``jump_ts``).
* Code: with a C compiler (``$CC``, ``gcc`` or ``cc`` on the PATH) the integrator's functions (RHS,
  Jacobian, sensitivity RHS) are generated as C and compiled with ``-O2`` (CasADi ``jit`` with the
  ``shell`` compiler); without one, CasADi's SX virtual machine evaluates them.
* Sensitivities: ``free`` names ``NeckParams`` fields that become symbolic scale factors p (1 =
  nominal); :meth:`CasadiNeck.sens_function` returns the states and ∂y/∂p at the save times, from
  CasADi's forward-mode derivative of the integrator (CVODES forward sensitivities, one direction
  per parameter), i.e. an exact Jacobian of the discretised solution for a fit.

casadi is imported lazily (``pip install neckjax[bench]``); this module imports without it.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

N = 8
DEG = math.pi / 180.0

_FIELDS = (
    "length", "theta0", "mass", "inertia", "A_flex", "B_flex", "A_ext", "B_ext", "c_rot",
    "k_axial", "c_axial", "lim_flex", "lim_ext", "k_lim", "delta_lim", "c_lim",
)  # fmt: skip


def c_compiler() -> str | None:
    """The C compiler CasADi's JIT would use (``$CC``, else ``gcc``/``cc`` on the PATH), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return cand
    return None


_JIT_DIR = None  # per-process scratch folder: CasADi writes its jit_tmp*.c / .o / .so into the CWD


def _jit_dir() -> str:
    global _JIT_DIR
    if _JIT_DIR is None:
        _JIT_DIR = tempfile.mkdtemp(prefix="neckjax-casadi-jit-")
        atexit.register(shutil.rmtree, _JIT_DIR, True)
    return _JIT_DIR


def _cache_dir() -> str:
    """Object cache of the compiler wrapper: ``$NECKJAX_CASADI_JIT_CACHE`` (kept across runs) or
    a folder of this process's scratch folder (compiled once per process)."""
    path = os.environ.get("NECKJAX_CASADI_JIT_CACHE") or os.path.join(_jit_dir(), "cache")
    os.makedirs(path, exist_ok=True)
    return path


@contextlib.contextmanager
def _in_jit_dir():
    """CasADi compiles at construction (and when deriving the sensitivity integrator) in the CWD."""
    old = os.getcwd()
    os.chdir(_jit_dir())
    try:
        yield
    finally:
        os.chdir(old)


def jit_options(cc: str) -> dict:
    """CasADi options: generated C compiled by ``cc -O2`` (identical code compiled once per process)."""
    wrapper = Path(__file__).resolve().parent / "_cc_cache.py"
    cmd = f"{sys.executable} {wrapper} {_cache_dir()} {cc}"
    return dict(jit=True, compiler="shell", jit_options={"compiler": cmd, "flags": ["-O2"], "verbose": False, "cleanup": False})


def _ca():
    try:
        import casadi
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("casadi is not installed (pip install 'neckjax[bench]' or pip install casadi)") from err
    return casadi


class CasadiNeck:
    """CVODES solves of the head-neck model for one pulse and save grid.

    ``params``: anything with the ``NeckParams`` field names; ``t``/``ax``/``az``: the pulse samples
    [s], [m/s²]; ``ts``: save times [s] (``ts[0]`` is the initial time); ``kinks``: times [s] to
    restart at; ``free``: field names that get a scale factor (default none); ``compiled``: None =
    C code if a compiler exists, True/False to force.
    """

    def __init__(
        self, params, t, ax, az=None, *, ts, kinks=(), model="1dof", law="camacho",
        limits="smooth", free=(), compiled=None, rtol=1e-6, atol=1e-8, ldl=True,
    ):  # fmt: skip
        ca = _ca()
        if model not in ("1dof", "2dof") or law not in ("camacho", "thesis"):
            raise ValueError(f"model={model!r}, law={law!r}")
        if limits not in ("none", "smooth"):
            raise ValueError(f"limits={limits!r} (the CasADi model has 'none' and 'smooth')")
        for name in free:
            if name not in _FIELDS or name in ("mass", "length"):
                raise ValueError(f"free parameter {name!r}: expected one of {_FIELDS[2:]} except mass")
        self.model, self.law, self.limits, self.free = model, law, limits, tuple(free)
        self.ldl = bool(ldl)
        self.nom = {k: np.asarray(getattr(params, k), dtype=float) for k in _FIELDS}
        self.n = N if model == "1dof" else 2 * N
        self.ts = np.asarray(ts, dtype=float)
        cc = c_compiler()
        self.compiled = (cc is not None) if compiled is None else bool(compiled)
        if self.compiled and cc is None:
            raise RuntimeError("compiled=True but no C compiler found ($CC, gcc, cc)")
        self.cc = cc

        t_s = np.asarray(t, float)
        self._ax = ca.interpolant("ax", "linear", [t_s], np.asarray(ax, float))
        self._az = None if az is None or not np.any(np.asarray(az)) else ca.interpolant(
            "az", "linear", [t_s], np.asarray(az, float)
        )
        self._t_lo, self._t_hi = float(t_s[0]), float(t_s[-1])

        ts_sym = ca.SX.sym("t")
        y = ca.SX.sym("y", 2 * self.n)
        p = ca.SX.sym("p", len(self.free))
        self.dae = {"t": ts_sym, "x": y, "p": p, "ode": self._rhs(ca, ts_sym, y, p)}
        opts = {"reltol": float(rtol), "abstol": float(atol), "max_num_steps": 100_000}
        # a fixed file name for the generated C: identical code for every tolerance / segment, so
        # the compiler wrapper (_cc_cache.py) compiles it once per process
        opts.update(jit_temp_suffix=False, jit_name="neckjax_casadi", jit_cleanup=False)
        if self.compiled:
            opts.update(jit_options(cc))
        self.opts = opts

        # segments between the kinks inside (t0, t_end]; save points t_i with lo < t_i <= hi
        t0, t1 = float(self.ts[0]), float(self.ts[-1])
        cuts = sorted(float(k) for k in np.asarray(kinks, float) if t0 < k < t1)
        bounds = [t0, *cuts, t1]
        self._segments = []
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            sel = np.nonzero((self.ts > lo) & (self.ts <= hi))[0]
            grid = list(self.ts[sel])
            extra = not grid or grid[-1] < hi
            if extra:
                grid.append(hi)
            with _in_jit_dir():  # the same name for all: identical generated C, compiled once
                F = ca.integrator("cvodes", "cvodes", self.dae, lo, grid, opts)
            self._segments.append((F, sel, extra))
        self._sim = self._sens = None

    # -- the equations ------------------------------------------------------------------------
    def _value(self, ca, p, name):
        v = self.nom[name]
        if name in self.free:
            return ca.DM(v) * p[self.free.index(name)] if v.ndim else v * p[self.free.index(name)]
        return ca.DM(v) if v.ndim else float(v)

    def _accel(self, ca, t):
        # interpolant: linear inside the samples; hold the end values outside (as np.interp)
        tc = ca.fmin(ca.fmax(t, self._t_lo), self._t_hi)
        ax = self._ax(tc)
        az = 0.0 if self._az is None else self._az(tc)
        return ax, az

    def _rhs(self, ca, t, y, p):
        v = lambda name: self._value(ca, p, name)  # noqa: E731
        n = self.n
        q, qd = y[:n], y[n:]
        th, thd = q[:N], qd[:N]
        s, c = ca.sin(th), ca.cos(th)
        C = ca.mtimes(c, c.T) + ca.mtimes(s, s.T)  # cos(th_k - th_j)
        S = ca.mtimes(s, c.T) - ca.mtimes(c, s.T)  # sin(th_k - th_j)
        ax, az = self._accel(ca, t)
        m = self.nom["mass"]
        mu_np = np.cumsum(m[::-1])[::-1]
        idx = np.arange(N)
        mu, mukj = ca.DM(mu_np), ca.DM(mu_np[np.maximum.outer(idx, idx)])

        dth = th - ca.DM(self.nom["theta0"])
        phi = ca.vertcat(dth[0], dth[1:] - dth[:-1])
        phid = ca.vertcat(thd[0], thd[1:] - thd[:-1])
        tau = self._moment(ca, phi, phid, v) + v("c_rot") * phid
        f_int = tau - ca.vertcat(tau[1:], 0.0)  # T^T tau

        if self.model == "1dof":
            l = ca.DM(self.nom["length"])
            A = mukj * ca.mtimes(l, l.T) * C + ca.diag(v("inertia"))
            h = l * ca.mtimes(mukj * S * ca.repmat(l.T, N, 1), thd**2)
            Q = mu * l * (ax * c + az * s)
            rhs = Q - h - f_int
        else:
            l, ld = q[N:], qd[N:]
            a_tt = mukj * ca.mtimes(l, l.T) * C + ca.diag(v("inertia"))
            a_tl = -mukj * ca.repmat(l, 1, N) * S
            A = ca.vertcat(ca.horzcat(a_tt, a_tl), ca.horzcat(a_tl.T, mukj * C))
            w2, cor = thd**2, 2.0 * thd * ld
            lrow = ca.repmat(l.T, N, 1)
            h_t = l * ca.mtimes(mukj * S * lrow, w2) + l * ca.mtimes(mukj * C, cor)
            h_l = -ca.mtimes(mukj * C * lrow, w2) + ca.mtimes(mukj * S, cor)
            Q_t = mu * l * (ax * c + az * s)
            Q_l = mu * (ax * s - az * c)
            l0 = ca.DM(self.nom["length"])
            rhs = ca.vertcat(Q_t - h_t - f_int, Q_l - h_l - v("k_axial") * (l - l0) - v("c_axial") * ld)
        qdd = _ldl_solve(ca, A, rhs) if self.ldl else ca.solve(A, rhs)
        return ca.vertcat(qd, qdd)

    def _moment(self, ca, phi, phid, v):
        ext = phi >= 0.0
        a = ca.if_else(ext, v("A_ext") * ca.DM.ones(N), v("A_flex") * ca.DM.ones(N))
        b = ca.if_else(ext, v("B_ext") * ca.DM.ones(N), v("B_flex") * ca.DM.ones(N))
        u = b * ca.fabs(phi) / DEG
        if self.law == "camacho":
            M = ca.sign(phi) * a * ca.expm1(u)
        else:
            M = ca.sign(phi) * a * u * ca.exp(u)
        if self.limits == "smooth":
            d, k = v("delta_lim"), v("k_lim")
            over_e, over_f = phi - v("lim_ext"), -phi - v("lim_flex")
            M = M + k * (_pen(ca, over_e, d) - _pen(ca, over_f, d))
            c_lim = v("c_lim")
            if not (isinstance(c_lim, float) and c_lim == 0.0):
                M = M + c_lim * (_gate(ca, over_e, d) + _gate(ca, over_f, d)) * phid
        return M

    # -- solving ------------------------------------------------------------------------------
    def y0(self):
        l0, th0 = self.nom["length"], self.nom["theta0"]
        q0 = th0 if self.model == "1dof" else np.concatenate([th0, l0])
        return np.concatenate([q0, np.zeros(self.n)])

    def _chain(self, ca, p):
        """MX graph: states (2n, n_ts) at the save times, integrators chained across the kinks."""
        x = ca.MX(ca.DM(self.y0()))
        cols = [None] * len(self.ts)
        cols[0] = x
        for F, sel, extra in self._segments:
            xf = F(x0=x, p=p)["xf"]
            for j, i in enumerate(sel):
                cols[i] = xf[:, j]
            x = xf[:, -1]
        return ca.horzcat(*cols)

    def sim_function(self):
        """CasADi Function p -> Y (2n × n_ts): the states at the save times."""
        if self._sim is None:
            ca = _ca()
            p = ca.MX.sym("p", len(self.free))
            self._sim = ca.Function("sim", [p], [self._chain(ca, p)])
        return self._sim

    def sens_function(self):
        """CasADi Function p -> (Y, dvec(Y)/dp): states and forward sensitivities (column-major)."""
        if self._sens is None:
            ca = _ca()
            p = ca.MX.sym("p", len(self.free))
            Y = self._chain(ca, p)
            with _in_jit_dir():  # builds (and compiles) the forward-sensitivity integrators
                self._sens = ca.Function("sens", [p], [Y, ca.jacobian(ca.vec(Y), p)])
        return self._sens

    def simulate(self, p=None):
        """States (n_ts, 2n) at the save times for scale factors ``p`` (default all 1).

        The segment integrators are called one after the other (numerically, so that
        :meth:`stats` has their counters); ``sim_function`` is the same chain as one MX Function.
        """
        p = np.ones(len(self.free)) if p is None else np.asarray(p, float)
        Y = np.empty((len(self.ts), 2 * self.n))
        x = self.y0()
        Y[0] = x
        for F, sel, _ in self._segments:
            xf = np.asarray(F(x0=x, p=p)["xf"])
            Y[sel] = xf[:, : len(sel)].T
            x = xf[:, -1]
        return Y

    def simulate_sens(self, p=None):
        """(states (n_ts, 2n), sensitivities (n_ts, 2n, n_p)) for scale factors ``p``."""
        p = np.ones(len(self.free)) if p is None else np.asarray(p, float)
        Y, J = self.sens_function()(p)
        n_ts, n_y = len(self.ts), 2 * self.n
        J = np.asarray(J).reshape(n_ts, n_y, len(self.free))  # vec(Y) stacks the columns (times)
        return np.asarray(Y).T, J

    def stats(self):
        """CVODES counters of the last plain solve, summed over the segments ({} before one)."""
        tot = {}
        for F, _, _ in self._segments:
            try:
                st = F.stats()
            except RuntimeError:  # not evaluated numerically (only called inside the MX graph)
                return {}
            for k, val in st.items():
                if isinstance(val, (int, float)) and not isinstance(val, bool):
                    tot[k] = tot.get(k, 0) + val
        return tot

    # -- outputs (as NumpyNeck.head) ----------------------------------------------------------
    def head(self, Y):
        """Head CG relative to T1 (x forward, z up) for states Y (n_t, 2n), minus its initial value."""
        th = Y[:, :N]
        l = self.nom["length"] if self.model == "1dof" else Y[:, N : 2 * N]
        x = -np.sum(l * np.sin(th), axis=1)
        z = np.sum(l * np.cos(th), axis=1)
        rot = th[:, N - 1] - self.nom["theta0"][N - 1]
        return x - x[0], z - z[0], rot

    def head_sens(self, Y, J):
        """∂(head_x, head_z, head_rot)/∂p, each (n_t, n_p), from states Y and sensitivities J."""
        th = Y[:, :N]
        dth = J[:, :N, :]
        if self.model == "1dof":
            l, dl = self.nom["length"], np.zeros_like(dth)
        else:
            l, dl = Y[:, N : 2 * N], J[:, N : 2 * N, :]
        s, c = np.sin(th), np.cos(th)
        dx = -np.einsum("tj,tjp->tp", l * c, dth) - np.einsum("tj,tjp->tp", s, dl)
        dz = -np.einsum("tj,tjp->tp", l * s, dth) + np.einsum("tj,tjp->tp", c, dl)
        drot = dth[:, N - 1, :]
        return dx - dx[0], dz - dz[0], drot


def _ldl_solve(ca, A, b):
    """x = A⁻¹ b for a symmetric positive definite SX matrix by unpivoted LDLᵀ (no square roots).

    The mass matrix is SPD, so no pivoting is needed; the expression (and the generated C of the
    RHS and its Jacobian) is ~3x smaller than CasADi's symbolic QR (``casadi.solve``).
    """
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j] = d
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v = v - L[i][k] * L[j][k] * D[k]
            L[i][j] = v / d
    y = [None] * n
    for i in range(n):  # L y = b
        v = b[i]
        for k in range(i):
            v = v - L[i][k] * y[k]
        y[i] = v
    x = [None] * n
    for i in reversed(range(n)):  # D Lᵀ x = y
        v = y[i] / D[i]
        for k in range(i + 1, n):
            v = v - L[k][i] * x[k]
        x[i] = v
    return ca.vertcat(*x)


def _pen(ca, x, d):
    """One-sided C² penalty P(x) of docs/model.md §4 (zero for x <= 0)."""
    u = ca.fmin(ca.fmax(x / d, 0.0), 1.0)
    return ca.if_else(x <= 0.0, 0.0 * x, ca.if_else(x <= d, d * (u**3 - 0.5 * u**4), x - 0.5 * d))


def _gate(ca, x, d):
    """smoothstep(x/δ) = 3u² - 2u³ (neckjax.model.stiffness._gate)."""
    u = ca.fmin(ca.fmax(x / d, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)
