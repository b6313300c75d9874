"""Independent reference implementation of the planar head-neck model (test-suite only).

Written from ``docs/model.md`` without looking at ``neckjax.model.dynamics``; the only things
taken from neckjax are parameter *values* (``NeckParams`` leaves) and the pulse samples.

Equations of motion
-------------------
They are derived here with sympy straight from the Lagrangian, for the 1-DOF model
(q = theta_1..theta_8, rest lengths fixed) and the 2-DOF model (q = (theta, l)):

* Frame: translates with T1 and does not rotate. T1 rotates by a prescribed beta(t); the generalized
  coordinates theta_i are link angles *relative to T1*, so the absolute link angles in that frame are
  Theta_i = theta_i + beta(t) (measured from +z, positive toward -x).
* Mass points m_i at the distal end of link i: r_i = sum_{j<=i} l_j (-sin Theta_j, cos Theta_j).
* Kinetic energy T = 1/2 sum m_i |dr_i/dt|^2 + 1/2 sum I_i dTheta_i/dt^2, where d/dt includes the
  explicit beta(t) dependence (d/dt = sum dq/dt d/dq + dbeta/dt d/dbeta).
* Potential V = sum_i W_i(phi_i) [+ 1/2 sum k_e (l - l0)^2] with phi = T(theta - theta0) (independent of
  beta) and W_i the integral of the joint law (docs/model.md §2.3 plus the §4 penalty); the
  rotational part is applied as (d phi/d q)^T M(phi), which is exactly dV/dq.
* Rayleigh R = 1/2 sum c_r dphi/dt^2 [+ 1/2 sum c_e dl/dt^2].
* Generalized forces of the inertial field g = -(a_x, a_z [+ g0]) (measured T1 acceleration in the
  non-rotating axes): Q_k = sum_i m_i g . d r_i / d q_k.

Lagrange: d/dt dT/dqdot - dT/dq + dV/dq + dR/dqdot = Q, i.e. M(q, beta) qddot = F(q, qdot, beta, ...).
sympy returns M = d^2T/dqdot^2 and the remainder; both are compiled to C (common subexpressions
eliminated; lambdified to NumPy without a C compiler) and cached per process. The state is
integrated with scipy's Radau, on a right-hand side that is one C function: the derived M, F, Q,
the joint law and stops as sympy Piecewise expressions, and a Gaussian elimination for qdd
(:func:`compiled_rhs`; the NumPy right-hand side, :meth:`Reference.rhs_numpy`, is ~1 ms a call and
is checked equal to it).

Energy bookkeeping (used as a self-check): with E = T + V,
    dE/dt = Q . dTheta/dt - 2 R - M1_total * dbeta/dt,
where dTheta/dt = (dtheta/dt + dbeta/dt, dl/dt) and M1_total is the total moment (law + stop + damping)
in the C7-T1 joint: the prescribed T1 rotation does work through that joint. The reference integrates
the dissipated energy and the input work as two extra quadrature states.
"""

from __future__ import annotations

import bisect
import ctypes
import functools
import hashlib
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from dataclasses import dataclass
from typing import Callable

import numpy as np
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

N = 8
DEG = math.pi / 180.0
G0 = 9.80665


# --------------------------------------------------------------------------------------------
# sympy derivation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Derived:
    model: str
    nq: int
    mfq: Callable  # (q, qd, B, acc, P) -> (M (nq, nq), F = Q - h - dR/dqd - dV_axial/dq, Q)
    kinetic: Callable  # (q, qd, B, P) -> float
    head: Callable  # (q, b, P) -> (x, z) head CG, non-rotating axes, relative to T1
    points: Callable  # (q, b, P) -> (2, N) mass points
    gen_force: Callable  # (q, b, acc, P) -> (nq,) Q alone
    jphi: np.ndarray  # (N, nq) = d phi / d q (constant)
    backend: str  # "c" (compiled with the system C compiler) or "numpy" (lambdify)
    seconds: float  # derivation + lambdify time
    sym: dict  # the sympy symbols and expressions (q, qd, B, acc, P, M, F, Q, phi)


def _sym_vec(name, n=N):
    return list(sp.symbols(f"{name}0:{n}"))


@functools.lru_cache(maxsize=None)
def derive(model: str) -> Derived:
    """Derive and lambdify the equations of motion of ``model`` ('1dof' or '2dof')."""
    if model not in ("1dof", "2dof"):
        raise ValueError(model)
    t_start = time.perf_counter()
    two = model == "2dof"
    th, thd = _sym_vec("th"), _sym_vec("thd")
    lv, lvd = _sym_vec("lv"), _sym_vec("lvd")  # variable lengths (2-DOF)
    b, bd, bdd = sp.symbols("b bd bdd")
    ax, az = sp.symbols("ax az")
    m, inert, l0, th0 = _sym_vec("m"), _sym_vec("I"), _sym_vec("l0"), _sym_vec("th0_")
    c, ce, ke = _sym_vec("c"), _sym_vec("ce"), _sym_vec("ke")

    L = lv if two else l0  # link lengths appearing in the kinematics
    q = th + (lv if two else [])
    qd = thd + (lvd if two else [])
    nq = len(q)

    Th = [th[i] + b for i in range(N)]
    xs, zs = [], []
    xa = za = sp.Integer(0)
    for i in range(N):
        xa = xa - L[i] * sp.sin(Th[i])
        za = za + L[i] * sp.cos(Th[i])
        xs.append(xa)
        zs.append(za)

    def ddt_pos(f):  # time derivative of a function of (q, b)
        return sum(sp.diff(f, a) * ad for a, ad in zip(q, qd)) + sp.diff(f, b) * bd

    half = sp.Rational(1, 2)
    T = sp.Integer(0)
    for i in range(N):
        T += half * m[i] * (ddt_pos(xs[i]) ** 2 + ddt_pos(zs[i]) ** 2)
        T += half * inert[i] * (thd[i] + bd) ** 2

    # Lagrange: d/dt dT/dqd_k - dT/dq_k (qdd part -> mass matrix)
    p = [sp.diff(T, v) for v in qd]
    Mmat = sp.Matrix([[sp.diff(pk, v) for v in qd] for pk in p])
    h = []
    for k, pk in enumerate(p):
        hk = (
            sum(sp.diff(pk, a) * ad for a, ad in zip(q, qd))
            + sp.diff(pk, b) * bd
            + sp.diff(pk, bd) * bdd
            - sp.diff(T, q[k])
        )
        h.append(hk)

    # joint angles, Rayleigh, axial potential
    phi = [(th[i] - (th[i - 1] if i else 0)) - (th0[i] - (th0[i - 1] if i else 0)) for i in range(N)]
    phid = [sum(sp.diff(f, a) * ad for a, ad in zip(q, qd)) for f in phi]
    R = sum(half * c[i] * phid[i] ** 2 for i in range(N))
    V_ax = sp.Integer(0)
    if two:
        R += sum(half * ce[i] * lvd[i] ** 2 for i in range(N))
        V_ax = sum(half * ke[i] * (lv[i] - l0[i]) ** 2 for i in range(N))
    dR = [sp.diff(R, v) for v in qd]
    dV = [sp.diff(V_ax, a) for a in q]

    # virtual work of the inertial field g = -(ax, az)
    Q = [sum(m[i] * (-ax * sp.diff(xs[i], a) - az * sp.diff(zs[i], a)) for i in range(N)) for a in q]
    F = [Q[k] - h[k] - dR[k] - dV[k] for k in range(nq)]

    jphi = np.array([[float(sp.diff(f, a)) for a in q] for f in phi])

    P_args = [m, inert, l0, th0, c, ce, ke]
    sym = dict(q=q, qd=qd, B=[b, bd, bdd], acc=[ax, az], P=sum(P_args, []), M=list(Mmat), F=F, Q=Q,
               phi=phi)  # fmt: skip
    mods = [{"sin": math.sin, "cos": math.cos}, "numpy"]
    f_kin = sp.lambdify([q, qd, [b, bd, bdd], P_args], T, modules=mods, cse=True)
    f_head = sp.lambdify([q, b, P_args], [xs[-1], zs[-1]], modules=mods, cse=True)
    f_pts = sp.lambdify([q, b, P_args], [xs, zs], modules=mods, cse=True)
    f_Q = sp.lambdify([q, b, [ax, az], P_args], sp.Matrix(Q), modules=mods, cse=True)

    # the hot path: M, F and Q in one compiled C function (NumPy lambdify if no C compiler)
    groups = [("q", q), ("qd", qd), ("B", [b, bd, bdd]), ("acc", [ax, az]), ("P", sum(P_args, []))]
    outputs = list(Mmat) + F + Q
    hot = _compile_c(groups, outputs, f"neckjax_ref_{model}")
    if hot is None:
        f_mfq = sp.lambdify([q, qd, [b, bd, bdd], [ax, az], P_args], outputs, modules=mods, cse=True)

        def mfq(qq, qqd, B, acc, P):
            out = np.asarray(f_mfq(qq, qqd, B, acc, P), dtype=float)
            return out[: nq * nq].reshape(nq, nq), out[nq * nq : nq * nq + nq], out[nq * nq + nq :]

        backend = "numpy"
    else:

        def mfq(qq, qqd, B, acc, P):
            if not isinstance(P, np.ndarray):
                P = np.concatenate([np.asarray(v, float) for v in P])
            out = hot(qq, qqd, B, acc, P)
            return out[: nq * nq].reshape(nq, nq), out[nq * nq : nq * nq + nq], out[nq * nq + nq :]

        backend = "c"

    return Derived(
        model=model,
        nq=nq,
        mfq=mfq,
        kinetic=lambda qq, qqd, B, P: float(f_kin(qq, qqd, B, P)),
        head=lambda qq, bb, P: tuple(float(v) for v in f_head(qq, bb, P)),
        points=lambda qq, bb, P: np.asarray(f_pts(qq, bb, P), dtype=float),
        gen_force=lambda qq, bb, acc, P: np.asarray(f_Q(qq, bb, acc, P), dtype=float).ravel(),
        jphi=jphi,
        backend=backend,
        seconds=time.perf_counter() - t_start,
        sym=sym,
    )


def _compile_c(groups, outputs, name, epilogue="", n_out=None):
    """C code for ``outputs`` (common subexpressions eliminated), compiled and loaded with ctypes.

    ``epilogue``: C statements run after ``out`` is filled (they may rewrite it); ``n_out``: the
    length of ``out`` if not ``len(outputs)``. Returns ``f(*arrays) -> ndarray`` or None when no C
    compiler works (or NECKJAX_REF_NUMPY=1). The shared object is cached by the hash of its source
    under the temp directory.
    """
    if os.environ.get("NECKJAX_REF_NUMPY") == "1":
        return None
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return None
    repl, red = sp.cse(outputs, symbols=sp.numbered_symbols("x_"), order="none")
    lines = []
    for gname, syms in groups:
        for k, sym in enumerate(syms):
            lines.append(f"  const double {sym.name} = {gname}[{k}];")
    for sym, expr in repl:
        lines.append(f"  const double {sym.name} = {sp.ccode(expr)};")
    for k, expr in enumerate(red):
        lines.append(f"  out[{k}] = {sp.ccode(expr)};")
    args = ", ".join(f"const double *{g}" for g, _ in groups)
    src = (f"#include <math.h>\nvoid {name}({args}, double *out) {{\n" + "\n".join(lines) + "\n"
           + epilogue + "}\n")  # fmt: skip
    key = hashlib.sha1(src.encode()).hexdigest()[:16]
    cache = Path(tempfile.gettempdir()) / f"neckjax-ref-{os.getuid() if hasattr(os, 'getuid') else 0}"
    cache.mkdir(parents=True, exist_ok=True)
    so = cache / f"{name}_{key}.so"
    if not so.exists():
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            c_file = Path(tmp) / f"{name}.c"
            c_file.write_text(src)
            tmp_so = Path(tmp) / so.name
            res = subprocess.run(
                [cc, "-O1", "-shared", "-fPIC", "-o", str(tmp_so), str(c_file), "-lm"],
                capture_output=True, text=True,
            )  # fmt: skip
            if res.returncode != 0:
                return None
            os.replace(tmp_so, so)
    lib = ctypes.CDLL(str(so))
    fn = getattr(lib, name)
    dp = ctypes.POINTER(ctypes.c_double)
    fn.argtypes = [dp] * (len(groups) + 1)
    fn.restype = None
    n_out = len(outputs) if n_out is None else n_out

    def call(*arrays):
        bufs = [np.ascontiguousarray(a, dtype=float) for a in arrays]
        out = np.empty(n_out)
        fn(*[b_.ctypes.data_as(dp) for b_ in bufs], out.ctypes.data_as(dp))
        return out

    return call


# --------------------------------------------------------------------------------------------
# constitutive laws (docs/model.md §2.3), smooth and linear stops (docs/model.md §4), NumPy
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RefParams:
    length: np.ndarray
    theta0: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    A_flex: np.ndarray
    B_flex: np.ndarray
    A_ext: np.ndarray
    B_ext: np.ndarray
    c_rot: np.ndarray
    k_axial: np.ndarray
    c_axial: np.ndarray
    lim_flex: np.ndarray
    lim_ext: np.ndarray
    k_lim: float
    delta_lim: float

    @classmethod
    def from_neckjax(cls, p) -> "RefParams":
        """Take the parameter values (only the values) of a ``neckjax.model.params.NeckParams``."""
        kw = {}
        for name in cls.__dataclass_fields__:
            v = np.asarray(getattr(p, name), dtype=float)
            kw[name] = float(v) if v.ndim == 0 else v.copy()
        c_lim = float(np.asarray(getattr(p, "c_lim", 0.0)))
        if c_lim != 0.0:
            raise ValueError("the reference model has no gated stop damping (c_lim must be 0)")
        return cls(**kw)

    def sym_args(self):
        """Values in the order of the lambdified parameter argument list."""
        return [
            list(self.mass), list(self.inertia), list(self.length), list(self.theta0),
            list(self.c_rot), list(self.c_axial), list(self.k_axial),
        ]  # fmt: skip


def _branch(phi, p: RefParams):
    ext = phi >= 0.0
    a = np.where(ext, p.A_ext, p.A_flex)
    b = np.where(ext, p.B_ext, p.B_flex)
    return a, b


def law_moment(phi, p: RefParams, law: str):
    """Restoring moment M(phi) [N m], + for extension (docs/model.md §2.3)."""
    a, b = _branch(phi, p)
    u = b * np.abs(phi) / DEG
    if law == "camacho":
        mag = a * np.expm1(u)
    elif law == "thesis":
        mag = a * u * np.exp(u)
    else:
        raise ValueError(law)
    return np.sign(phi) * mag


def law_energy(phi, p: RefParams, law: str):
    """W(phi) = integral_0^phi M, closed form [J]."""
    a, b = _branch(phi, p)
    kap = b / DEG
    x = np.abs(phi)
    if law == "camacho":
        return a * (np.expm1(kap * x) / kap - x)
    return a * (x * np.exp(kap * x) - np.expm1(kap * x) / kap)


def _pen(x, d):
    u = np.clip(x / d, 0.0, 1.0)
    return np.where(x <= 0.0, 0.0, np.where(x <= d, d * (u**3 - 0.5 * u**4), x - 0.5 * d))


def _pen_int(x, d):
    u = np.clip(x / d, 0.0, 1.0)
    inner = d * d * (0.25 * u**4 - 0.1 * u**5)
    outer = d * d * 0.15 + 0.5 * (x * x - d * d) - 0.5 * d * (x - d)
    return np.where(x <= 0.0, 0.0, np.where(x <= d, inner, outer))


def limit_moment(phi, p: RefParams, limits: str):
    if limits == "none":
        return np.zeros_like(phi)
    if limits == "stop":  # docs/model.md §4 (thesis variant): linear spring k_lim past the limit
        return p.k_lim * (np.maximum(phi - p.lim_ext, 0.0) - np.maximum(-phi - p.lim_flex, 0.0))
    if limits != "smooth":
        raise ValueError(limits)
    d = p.delta_lim
    return p.k_lim * (_pen(phi - p.lim_ext, d) - _pen(-phi - p.lim_flex, d))


def limit_energy(phi, p: RefParams, limits: str):
    if limits == "none":
        return np.zeros_like(phi)
    if limits == "stop":
        return 0.5 * p.k_lim * (np.maximum(phi - p.lim_ext, 0.0) ** 2
                                + np.maximum(-phi - p.lim_flex, 0.0) ** 2)
    d = p.delta_lim
    return p.k_lim * (_pen_int(phi - p.lim_ext, d) + _pen_int(-phi - p.lim_flex, d))


def _sym_law(phi, a_f, b_f, a_e, b_e, deg, law: str):
    """law_moment as a sympy expression (the same branches and formula)."""
    from sympy.codegen.cfunctions import expm1

    u_e, u_f = b_e * phi / deg, -b_f * phi / deg
    if law == "camacho":
        ext, flex = a_e * expm1(u_e), -a_f * expm1(u_f)
    elif law == "thesis":
        ext, flex = a_e * u_e * sp.exp(u_e), -a_f * u_f * sp.exp(u_f)
    else:
        raise ValueError(law)
    return sp.Piecewise((ext, phi >= 0), (flex, True))


def _sym_pen(x, d):
    """_pen as a sympy expression."""
    u = x / d
    return sp.Piecewise((0, x <= 0), (d * (u**3 - u**4 / 2), x <= d), (x - d / 2, True))


def _sym_limit(phi, l_f, l_e, k, d, limits: str):
    """limit_moment as a sympy expression."""
    if limits == "none":
        return sp.Integer(0)
    if limits == "stop":
        return k * (sp.Piecewise((phi - l_e, phi > l_e), (0, True))
                    - sp.Piecewise((-phi - l_f, -phi > l_f), (0, True)))  # fmt: skip
    if limits != "smooth":
        raise ValueError(limits)
    return k * (_sym_pen(phi - l_e, d) - _sym_pen(-phi - l_f, d))


_GAUSS_C = """  {{ /* qdd: M x = F by Gaussian elimination with partial pivoting, written over F */
    double a[{n}][{n1}];
    int i, j, k;
    for (i = 0; i < {n}; i++) {{
      for (j = 0; j < {n}; j++) a[i][j] = out[i * {n} + j];
      a[i][{n}] = out[{n} * {n} + i];
    }}
    for (k = 0; k < {n}; k++) {{
      int p = k;
      for (i = k + 1; i < {n}; i++) if (fabs(a[i][k]) > fabs(a[p][k])) p = i;
      if (p != k) for (j = k; j <= {n}; j++) {{ double t = a[k][j]; a[k][j] = a[p][j]; a[p][j] = t; }}
      for (i = k + 1; i < {n}; i++) {{
        double f = a[i][k] / a[k][k];
        for (j = k; j <= {n}; j++) a[i][j] -= f * a[k][j];
      }}
    }}
    for (i = {n} - 1; i >= 0; i--) {{
      double s = a[i][{n}];
      for (j = i + 1; j < {n}; j++) s -= a[i][j] * out[{n} * {n} + j];
      out[{n} * {n} + i] = s / a[i][i];
    }}
  }}
"""


@functools.lru_cache(maxsize=None)
def compiled_rhs(model: str, law: str, limits: str):
    """The whole right-hand side of M qdd = F in one C function, or None without a C compiler.

    The derived M, F and Q (:func:`derive`), the joint law and stop moments (the formulas of
    :func:`law_moment` and :func:`limit_moment` as sympy ``Piecewise``) subtracted as
    (dphi/dq)^T M(phi), and the solve for qdd. ``f(q, qd, B, acc, P, L)`` with
    ``L = (A_flex, B_flex, A_ext, B_ext, lim_flex, lim_ext) (8 each), k_lim, delta_lim, DEG`` returns
    ``[M (nq*nq), qdd (nq), Q (nq), joint moments (8)]``. It replaces the NumPy right-hand side
    (:meth:`Reference.rhs_numpy`, ~1 ms a call) in the integration; a test checks the two agree.
    """
    d = derive(model)
    if d.backend != "c":
        return None
    s, nq = d.sym, d.nq
    a_f, b_f, a_e, b_e, l_f, l_e = (_sym_vec(n) for n in ("Af", "Bf", "Ae", "Be", "lf", "le"))
    k, dl, deg = sp.symbols("klim dlim deg")
    mj = [_sym_law(s["phi"][i], a_f[i], b_f[i], a_e[i], b_e[i], deg, law)
          + _sym_limit(s["phi"][i], l_f[i], l_e[i], k, dl, limits) for i in range(N)]  # fmt: skip
    f = [s["F"][c] - sum(float(d.jphi[i, c]) * mj[i] for i in range(N) if d.jphi[i, c] != 0.0)
         for c in range(nq)]  # fmt: skip
    groups = [("q", s["q"]), ("qd", s["qd"]), ("B", s["B"]), ("acc", s["acc"]), ("P", s["P"]),
              ("L", a_f + b_f + a_e + b_e + l_f + l_e + [k, dl, deg])]  # fmt: skip
    return _compile_c(groups, s["M"] + f + s["Q"] + mj, f"neckjax_ref_rhs_{model}_{law}_{limits}",
                      epilogue=_GAUSS_C.format(n=nq, n1=nq + 1))  # fmt: skip


# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RefInput:
    """T1 motion as NumPy callables (built from the pulse samples, no JAX in the RHS)."""

    accel: Callable  # t -> (ax, az), non-rotating axes
    rotation: Callable  # t -> (beta, dbeta, ddbeta)

    @classmethod
    def from_samples(cls, t, ax, az=None, theta=None) -> "RefInput":
        """Linear interpolation of the acceleration, natural cubic spline of beta; both held outside."""
        t = np.asarray(t, float)
        ax = np.asarray(ax, float)
        az = np.zeros_like(t) if az is None else np.asarray(az, float)
        if theta is None or not np.any(np.asarray(theta) != 0.0):

            def rot(tt):
                return 0.0, 0.0, 0.0

        else:
            cs = CubicSpline(t, np.asarray(theta, float), bc_type="natural")
            knots = t.tolist()
            coef = cs.c.T.tolist()  # per interval: c3 (dt)^3 + c2 (dt)^2 + c1 dt + c0
            t0, t1 = knots[0], knots[-1]
            b_end = float(cs(t1))
            b_start = float(cs(t0))
            n_int = len(knots) - 1

            def rot(tt):
                # held outside the samples (rates zero), like the acceleration
                if tt <= t0:
                    return b_start, 0.0, 0.0
                if tt >= t1:
                    return b_end, 0.0, 0.0
                i = min(bisect.bisect_right(knots, tt) - 1, n_int - 1)
                c3, c2, c1, c0 = coef[i]
                h = tt - knots[i]
                return (
                    ((c3 * h + c2) * h + c1) * h + c0,
                    (3.0 * c3 * h + 2.0 * c2) * h + c1,
                    6.0 * c3 * h + 2.0 * c2,
                )

        def acc(tt):
            return float(np.interp(tt, t, ax)), float(np.interp(tt, t, az))

        return cls(accel=acc, rotation=rot)

    @classmethod
    def from_pulse(cls, pulse) -> "RefInput":
        """From a ``neckjax.simulation.pulse.Pulse``: its real samples only (the arrays may be padded)."""
        if hasattr(pulse, "samples"):
            s = pulse.samples()
        else:
            s = {k: np.asarray(getattr(pulse, k)) for k in ("t", "ax", "az", "theta")}
        theta = s["theta"] if getattr(pulse, "has_rotation", True) else None
        return cls.from_samples(s["t"], s["ax"], s["az"], theta)


# --------------------------------------------------------------------------------------------
# simulation
# --------------------------------------------------------------------------------------------
@dataclass
class RefResult:
    t: np.ndarray
    head_x: np.ndarray  # head CG - T1, non-rotating axes, minus initial value
    head_z: np.ndarray
    head_rot: np.ndarray  # Theta_8 - Theta_8(0), non-rotating axes (+ extension)
    head_rot_t1: np.ndarray  # theta_8 - theta0_8 = sum(phi)
    phi: np.ndarray  # (n_t, 8)
    q: np.ndarray  # (n_t, nq)
    qd: np.ndarray
    kinetic: np.ndarray
    potential: np.ndarray
    dissipated: np.ndarray
    work_in: np.ndarray
    nfev: int
    njev: int
    nsteps: int
    seconds: float


class Reference:
    def __init__(self, params: RefParams, model="1dof", law="camacho", limits="smooth", gravity=False):
        self.p = params
        self.model, self.law, self.limits, self.gravity = model, law, limits, gravity
        self.d = derive(model)
        self.P = self.Pn = params.sym_args()  # nested (lambdify) / flat (compiled) parameter values
        if self.d.backend == "c":  # the compiled function takes the parameters flat
            self.P = np.concatenate([np.asarray(v, float) for v in self.P])
        self._phi_off = None
        self.nq = self.d.nq
        p = params
        self._L = np.concatenate([p.A_flex, p.B_flex, p.A_ext, p.B_ext, p.lim_flex, p.lim_ext,
                                  [p.k_lim, p.delta_lim, DEG]]).astype(float)  # fmt: skip

    def q0(self):
        q = list(self.p.theta0) + (list(self.p.length) if self.model == "2dof" else [])
        return np.asarray(q, float)

    def phi(self, q):
        if self._phi_off is None:
            self._phi_off = self.d.jphi @ self.q0()
        return self.d.jphi @ q - self._phi_off

    def joint_law(self, phi):
        """Law moment plus stop moment per joint [N m] (+ extension)."""
        M = law_moment(phi, self.p, self.law)
        if self.limits != "none" and (
            np.any(phi > self.p.lim_ext) or np.any(-phi > self.p.lim_flex)
        ):  # the penalty is exactly zero inside the range
            M = M + limit_moment(phi, self.p, self.limits)
        return M

    def potential(self, q):
        phi = self.phi(q)
        V = float(np.sum(law_energy(phi, self.p, self.law) + limit_energy(phi, self.p, self.limits)))
        if self.model == "2dof":
            V += float(0.5 * np.sum(self.p.k_axial * (q[N:] - self.p.length) ** 2))
        return V

    def mass_matrix(self, q, beta=0.0):
        return self.d.mfq(q, np.zeros(self.nq), (beta, 0.0, 0.0), (0.0, 0.0), self.P)[0]

    def generalized_force(self, q, acc, beta=0.0):
        """Q of the inertial field alone (acc = measured T1 acceleration, non-rotating axes)."""
        return self.d.mfq(q, np.zeros(self.nq), (beta, 0.0, 0.0), acc, self.P)[2]

    def velocity_terms(self, q, qd, B=(0.0, 0.0, 0.0)):
        """h(q, qd, beta...) = d/dt dT/dqd - dT/dq - M qdd (Coriolis, centripetal, base rotation)."""
        zero = np.zeros(self.nq)
        f_all = self.d.mfq(q, qd, B, (0.0, 0.0), self.P)[1]
        f_stat = self.d.mfq(q, zero, (B[0], 0.0, 0.0), (0.0, 0.0), self.P)[1]  # -dV_axial
        # f_all = -(h + C qd + dV_axial), f_stat = -dV_axial
        return -(f_all - f_stat) - self.damping_force(qd)

    def damping_force(self, qd):
        C = self.d.jphi.T @ np.diag(self.p.c_rot) @ self.d.jphi
        f = C @ qd
        if self.model == "2dof":
            f = f + np.concatenate([np.zeros(N), self.p.c_axial * qd[N:]])
        return f

    def forces(self, q, qd, B, acc):
        """Everything on the right of M qdd = ...: Q - h - C qd - f_el - f_lim, and M, Q."""
        M, F, Q = self.d.mfq(q, qd, B, acc, self.P)
        return M, F - self.d.jphi.T @ self.joint_law(self.phi(q)), Q

    def rhs(self, t, y, inp: RefInput):
        """dy/dt of y = (q, qd, dissipated, input work): the compiled right-hand side."""
        rhs_c = compiled_rhs(self.model, self.law, self.limits)  # compiled at first use
        if rhs_c is None:
            return self.rhs_numpy(t, y, inp)
        nq = self.nq
        q, qd, B, acc = self._point(t, y, inp)
        out = rhs_c(q, qd, B, acc, self.P, self._L)
        o = nq * nq
        qdd, Q, mj = out[o : o + nq], out[o + nq : o + 2 * nq], out[o + 2 * nq :]
        return self._with_energy_rates(qd, qdd, Q, B, mj)

    def rhs_numpy(self, t, y, inp: RefInput):
        """The same dy/dt in NumPy (the derived M, F, Q plus :meth:`joint_law`, then a solve)."""
        q, qd, B, acc = self._point(t, y, inp)
        M, F, Q = self.forces(q, qd, B, acc)
        qdd = np.linalg.solve(M, F)
        mj = self.joint_law(self.phi(q)) if B[1] != 0.0 else None
        return self._with_energy_rates(qd, qdd, Q, B, mj)

    def _point(self, t, y, inp: RefInput):
        """q, qd, the T1 rotation (beta, dbeta, ddbeta) and the field acceleration (ax, az [+ g0])."""
        nq = self.nq
        ax, az = inp.accel(t)
        return y[:nq], y[nq : 2 * nq], inp.rotation(t), (ax, az + (G0 if self.gravity else 0.0))

    def _with_energy_rates(self, qd, qdd, Q, B, mj):
        """(qd, qdd) plus the energy bookkeeping: dissipation rate 2R and input power (module
        docstring); ``mj``: the joint law + stop moments, needed only with T1 rotation."""
        phid = self.d.jphi @ qd
        diss = float(self.p.c_rot @ phid**2)
        if self.model == "2dof":
            diss += float(self.p.c_axial @ qd[N:] ** 2)
        power = float(Q @ qd)
        if B[1] != 0.0:
            m1 = mj[0] + self.p.c_rot[0] * phid[0]
            power += B[1] * (float(np.sum(Q[:N])) - m1)
        return np.concatenate([qd, qdd, [diss, power]])

    def simulate(self, inp: RefInput, ts, rtol=1e-10, atol=1e-12, method="Radau") -> RefResult:
        ts = np.asarray(ts, float)
        nq = self.nq
        y0 = np.concatenate([self.q0(), np.zeros(nq), [0.0, 0.0]])
        start = time.perf_counter()
        sol = solve_ivp(
            lambda t, y: self.rhs(t, y, inp), (ts[0], ts[-1]), y0, method=method, t_eval=ts,
            rtol=rtol, atol=atol,
        )  # fmt: skip
        seconds = time.perf_counter() - start
        if not sol.success:
            raise RuntimeError(f"reference solve failed: {sol.message}")
        Y = sol.y.T
        q, qd = Y[:, :nq], Y[:, nq : 2 * nq]
        betas = np.array([inp.rotation(t) for t in ts])
        heads = np.array([self.d.head(q[k], betas[k, 0], self.Pn) for k in range(len(ts))])
        phi = np.array([self.phi(qq) for qq in q])
        kin = np.array([self.d.kinetic(q[k], qd[k], tuple(betas[k]), self.Pn) for k in range(len(ts))])
        pot = np.array([self.potential(qq) for qq in q])
        rot_abs = q[:, N - 1] + betas[:, 0]
        return RefResult(
            t=ts,
            head_x=heads[:, 0] - heads[0, 0],
            head_z=heads[:, 1] - heads[0, 1],
            head_rot=rot_abs - rot_abs[0],
            head_rot_t1=q[:, N - 1] - self.p.theta0[N - 1],
            phi=phi,
            q=q,
            qd=qd,
            kinetic=kin,
            potential=pot,
            dissipated=Y[:, 2 * nq],
            work_in=Y[:, 2 * nq + 1],
            nfev=sol.nfev,
            njev=sol.njev,
            nsteps=len(sol.t),  # (t_eval points; see nfev for cost)
            seconds=seconds,
        )
