"""Benchmark: neckjax.simulate against scipy solve_ivp and compiled peers (numba, CasADi CVODES).

One process, one case: the built-in ``rear-32kmh`` (half-sine T1 x-acceleration, Δv 5 m/s in
100 ms, peak 78.5 m/s², 300 ms, Camacho law, smooth stops, no T1 rotation), for the 1-DOF and the
2-DOF model, at the same (rtol, atol) pairs for every solver. Writes ``benchmarks/results/simulate.md``.

Solvers (rows):

* neckjax: ``neckjax.simulate(..., solver=NAME)`` for each name in ``--solvers`` (default
  ``kvaerno5``). A neckjax that does not take solver names yet runs ``kvaerno5`` as its default
  (``solver=None``, Kvaerno5) and reports any other name as "not available in this neckjax";
  ``kvaerno5-chord`` is Kvaerno5 with optimistix ``Chord`` at the step tolerance (the old
  "alt. chord" variant).
* scipy ``solve_ivp`` LSODA / BDF / Radau on ``numpy_model.py`` (the NumPy RHS a scipy user would
  write); LSODA on it is the baseline of the ratio column.
* peers (``--peers``, optional: ``pip install neckjax[bench]``; a missing package skips its rows):
  ``numba`` = scipy LSODA on the same equations with a numba-compiled RHS (``numba_model.py``);
  ``casadi`` = CasADi CVODES (BDF + Newton) on the same equations in CasADi SX
  (``casadi_model.py``), generated C compiled by ``gcc -O2`` when a C compiler is present, the SX
  virtual machine otherwise; ``casadi-sens`` = the same plus forward sensitivities for
  ``--sens-params`` (4 scale factors); ``casadi-vm`` forces the SX virtual machine.

Timing: per (model, tolerance) every solver is prepared (compiled/built, one untimed call), then
the timed runs are interleaved (A B C A B C ...) and the median of ``--repeat`` is reported, so the
ratios come from the same stretch of machine load. A solver whose run takes > 20 s is not repeated.
Accuracy: min(head_x) (peak posterior head displacement relative to T1, the quantity every row
reports) against scipy Radau at rtol 1e-10 / atol 1e-12 on the NumPy model; at rtol 1e-6 and 1e-8
every solver must agree to 0.01 mm (the "ok" column).

neckjax's RHS and Jacobian counts come from a separate, instrumented run (a host callback in the
vector field), not from the timed runs (``--no-count`` skips it).

    python benchmarks/bench_simulate.py                          # full table (~35 min, loaded 2-core box)
    python benchmarks/bench_simulate.py --quick                  # rtol 1e-6 only, 3 repeats
    python benchmarks/bench_simulate.py --solvers kvaerno5,rodas5p --peers numba,casadi
    python benchmarks/bench_simulate.py --explore                # + neckjax solver settings
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import BDF, LSODA, Radau, solve_ivp  # noqa: E402

import neckjax  # noqa: E402
from _common import git_revision  # noqa: E402  (benchmarks/)
from neckjax.simulation import simulate as nj_solve  # noqa: E402
from neckjax.model.params import sagittal  # noqa: E402
from neckjax.simulation.cases import builtin  # noqa: E402
from numpy_model import NumpyNeck  # noqa: E402

CASE = "rear-32kmh"
TOLS = [(1e-3, 1e-5), (1e-6, 1e-8), (1e-8, 1e-10)]
MODELS = ["1dof", "2dof"]
SCIPY_METHODS = {"LSODA": LSODA, "BDF": BDF, "Radau": Radau}
PEERS = ("numba", "casadi", "casadi-sens")
ALL_PEERS = (*PEERS, "casadi-vm", "casadi-vm-sens")
SENS_PARAMS = ("A_flex", "B_flex", "c_rot", "lim_flex")  # the default fit's (nbdl15g_frontal.toml)
MAX_STEPS = 20_000  # cap per neckjax solve (reported when hit)
DEFAULTS_MAX_STEPS = MAX_STEPS  # (run_neckjax / count_neckjax_evals, --explore)
SLOW_RUN_S = 20.0  # [s] a timed run longer than this is not repeated
AGREE_MM = 0.01  # every solver at rtol <= 1e-6 must match the reference peak to this [mm]


class Unavailable(Exception):
    """A solver that cannot run here (package missing, name unknown to this neckjax)."""


# ---- scipy ------------------------------------------------------------------------------------
def _counting(cls):
    """Subclass of a scipy OdeSolver that counts its (accepted) steps."""

    class Counting(cls):
        nsteps = 0

        def _step_impl(self):
            ok, msg = super()._step_impl()
            if ok:
                type(self).nsteps += 1
            return ok, msg

    Counting.__name__ = cls.__name__
    return Counting



class Runner:
    """One solver configuration: ``prepare()`` once (compiles / builds, untimed), then ``once()``
    per timed run; ``result()`` summarises the timed runs."""

    def __init__(self, name, kind, prepare, once):
        self.name, self.kind = name, kind
        self._prepare, self._once = prepare, once
        self.times, self.out, self.first, self.error, self.done = [], None, 0.0, None, False

    def prepare(self):
        t0 = time.perf_counter()
        try:
            self.out = self._prepare()
        except Unavailable as err:
            self.error, self.done = str(err), True
        self.first = time.perf_counter() - t0

    def run_once(self):
        if self.done:
            return
        t0 = time.perf_counter()
        self.out = self._once()
        self.times.append(time.perf_counter() - t0)
        if self.times[-1] > SLOW_RUN_S:  # a slow configuration: one timed run is enough
            self.done = True

    def result(self):
        if self.error:
            return None
        r = dict(self.out)
        r["wall"] = statistics.median(self.times)
        r["runs"] = list(self.times)
        r["compile"] = max(self.first - r["wall"], 0.0) if r.get("compiles") else None
        return r


def scipy_runner(model, method, rtol, atol, ts, pulse, rhs_cls=NumpyNeck, label=None):
    """scipy ``solve_ivp`` (``method``) on ``rhs_cls`` (NumPy RHS, or the numba one)."""
    params = sagittal()

    def once():
        rhs = rhs_cls(params, np.asarray(pulse.t), np.asarray(pulse.ax), np.asarray(pulse.az), model=model)
        cls = _counting(SCIPY_METHODS[method])
        sol = solve_ivp(rhs, (ts[0], ts[-1]), rhs.y0(), method=cls, t_eval=ts, rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"scipy {method} failed: {sol.message}")
        hx, hz, rot = rhs.head(sol.y.T)
        return dict(
            steps=cls.nsteps, rejected=None, nfev=sol.nfev, njev=sol.njev, nlu=sol.nlu,
            head_x=hx, head_rot=rot, ok=True, compiles=rhs_cls is not NumpyNeck,
        )  # fmt: skip

    def prepare():
        if rhs_cls is NumpyNeck:
            return None  # nothing to compile: no untimed call
        return once()

    return Runner(label or f"scipy {method}", "scipy" if rhs_cls is NumpyNeck else "peer", prepare, once)


def numba_runner(model, rtol, atol, ts, pulse):
    try:
        import numba  # noqa: F401
    except ImportError:
        return _missing("scipy LSODA + numba RHS", "numba is not installed (pip install 'neckjax[bench]')")
    from numba_model import NumbaNeck

    return scipy_runner(model, "LSODA", rtol, atol, ts, pulse, NumbaNeck, "scipy LSODA + numba RHS")


def casadi_runner(model, rtol, atol, ts, pulse, sens=False, vm=False, sens_params=SENS_PARAMS):
    """CasADi CVODES on ``casadi_model.CasadiNeck`` (compiled C unless ``vm`` or no compiler)."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        label = "CasADi CVODES" + (" + fwd sens." if sens else "")
        return _missing(label, "casadi is not installed (pip install 'neckjax[bench]')")
    from casadi_model import CasadiNeck, c_compiler

    compiled = (not vm) and c_compiler() is not None
    label = "CasADi CVODES " + ("(C, gcc -O2)" if compiled else "(SX VM)")
    if sens:
        label += f" + fwd sens. ({len(sens_params)} p)"
    state = {}

    def once():
        cm = state["cm"]
        if sens:
            Y, _ = cm.simulate_sens()
            st = {}
        else:
            Y = cm.simulate()
            st = cm.stats()
        hx, hz, rot = cm.head(Y)
        return dict(
            steps=st.get("nsteps"), rejected=None, nfev=st.get("nfevals"), njev=st.get("nlinsetups"),
            nlu=None, head_x=hx, head_rot=rot, ok=True, compiles=True,
        )  # fmt: skip

    def prepare():
        d = pulse.samples()
        state["cm"] = cm = CasadiNeck(
            sagittal(), d["t"], d["ax"], d["az"], ts=ts, kinks=np.asarray(pulse.kinks), model=model,
            free=sens_params, compiled=compiled, rtol=rtol, atol=atol,
        )  # fmt: skip
        if sens:
            cm.sens_function()
        return once()

    return Runner(label, "peer", prepare, once)


def _missing(label, why):
    def prepare():
        raise Unavailable(why)

    return Runner(label, "peer", prepare, lambda: None)


def peer_runners(peers, model, rtol, atol, ts, pulse, sens_params):
    out = []
    for peer in peers:
        if peer == "numba":
            out.append(numba_runner(model, rtol, atol, ts, pulse))
        elif peer in ("casadi", "casadi-sens", "casadi-vm", "casadi-vm-sens"):
            out.append(casadi_runner(
                model, rtol, atol, ts, pulse, sens=peer.endswith("sens"), vm="vm" in peer,
                sens_params=sens_params,
            ))  # fmt: skip
        else:
            raise SystemExit(f"--peers: unknown peer {peer!r}; expected some of {ALL_PEERS}")
    return out


# ---- neckjax ----------------------------------------------------------------------------------
def neckjax_kwargs(name, rtol, atol, pulse):
    """simulate() keyword arguments for a solver name ('kvaerno5-chord' is built here)."""
    if name == "kvaerno5-chord":
        return proposed_settings(rtol, atol, pulse), "neckjax Kvaerno5 + Chord (alt. chord)"
    return dict(solver=name), f"neckjax {name}"


def neckjax_runner(model, name, rtol, atol, ts, pulse, max_steps=MAX_STEPS):
    """``neckjax.simulate(..., solver=name)``; today's main takes no names: 'kvaerno5' then runs as
    the default (solver=None, which is Kvaerno5 there), other names are reported unavailable."""
    params = sagittal()
    kw, label = neckjax_kwargs(name, rtol, atol, pulse)
    state = {"kw": kw, "label": label}

    def call():
        return _block(neckjax.simulate(
            params, pulse, model=model, rtol=rtol, atol=atol, ts=ts, max_steps=max_steps,
            throw=False, **state["kw"],
        ))  # fmt: skip

    def summary(res):
        hx = np.asarray(res.head_x)
        ok = bool(res.ok)
        return dict(
            steps=int(res.num_steps), rejected=int(res.num_rejected_steps), nfev=None, njev=None,
            nlu=None, head_x=hx if ok else np.full_like(hx, np.nan), head_rot=np.asarray(res.head_rot),
            ok=ok, max_steps=max_steps, compiles=True,
        )  # fmt: skip

    def prepare():
        try:
            return summary(call())
        except Exception as err:  # a name this neckjax does not know
            if name != "kvaerno5":
                msg = f"{type(err).__name__}: {err}".splitlines()[0][:120]
                raise Unavailable(f"not available in this neckjax ({msg})") from err
            state["kw"] = {}  # this neckjax takes solver=None (its default, Kvaerno5) only
            runner.name = "neckjax kvaerno5 (solver=None: the shipped default)"
            return summary(call())

    runner = Runner(label, "neckjax", prepare, lambda: summary(call()))
    runner.nj_kwargs = state
    return runner


# ---- neckjax: fixed-repeat runs (--explore) and the instrumented count --------------------
def _block(res):
    jax.block_until_ready(res.head_x)
    return res


def run_neckjax(model, rtol, atol, ts, repeat, proposed=False, lu=False, max_steps=None, **kw):
    """Time neckjax.simulate. ``lu``: LU instead of Cholesky in the vector field (see _lu_solve);
    ``proposed``: LU plus the solver settings of :func:`proposed_settings`."""
    params, pulse = sagittal(), builtin(CASE).pulse
    max_steps = (MAX_STEPS if proposed or lu else DEFAULTS_MAX_STEPS) if max_steps is None else max_steps
    lu = lu or proposed
    if proposed:
        kw = {**proposed_settings(rtol, atol, pulse), **kw}
    if lu:
        max_steps += 2  # distinct static argument -> fresh trace with the patched linear solve

    def call():
        with _lu_solve(lu):
            return _block(neckjax.simulate(
                params, pulse, model=model, rtol=rtol, atol=atol, ts=ts, max_steps=max_steps,
                throw=False, **kw,
            ))  # fmt: skip

    t0 = time.perf_counter()
    res = call()
    first = time.perf_counter() - t0
    if first > SLOW_RUN_S:  # a slow configuration: one more timed run is enough for the table
        repeat = 1
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = call()
        times.append(time.perf_counter() - t0)
    wall = statistics.median(times)
    hx = np.asarray(res.head_x)
    return dict(
        wall=wall, compile=max(first - wall, 0.0), steps=int(res.num_steps),
        rejected=int(res.num_rejected_steps), nfev=None, njev=None, nlu=None,
        peak_x=hx.min() if bool(res.ok) else float("nan"), head_x=hx,
        head_rot=np.asarray(res.head_rot), runs=times, ok=bool(res.ok),
        max_steps=max_steps,
    )  # fmt: skip


def proposed_settings(rtol, atol, pulse):
    """Solver settings found by ``--explore`` (reported to the lead, not applied in neckjax):
    chord Newton at the step tolerance (not 100x tighter) and a step-growth cap of 2."""
    import optimistix as optx

    ctrl = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.3, icoeff=0.4, factormax=2.0)
    return dict(
        solver=diffrax.Kvaerno5(root_finder=optx.Chord(rtol=rtol, atol=atol)),
        stepsize_controller=diffrax.ClipStepSizeController(ctrl, jump_ts=pulse.kinks),
    )


class _lu_solve:
    """Context: swap the Cholesky solve in neckjax.model.dynamics for an LU solve (jnp.linalg.solve).

    Forward-mode differentiation through ``jax.scipy.linalg.cho_factor`` (which diffrax does to
    build the Newton matrix) costs ~15 ms per Jacobian on CPU here, against ~0.1 ms for LU.
    """

    def __init__(self, active):
        self.active = active

    def __enter__(self):
        from neckjax.model import dynamics as dyn

        self.active = self.active and hasattr(dyn, "cho_factor")  # already LU in neckjax
        if self.active:
            import jax.numpy as jnp

            from neckjax.model import dynamics as dyn

            self._saved = (dyn.cho_factor, dyn.cho_solve)
            dyn.cho_factor = lambda A: (A, False)
            dyn.cho_solve = lambda c, b: jnp.linalg.solve(c[0], b)

    def __exit__(self, *exc):
        if self.active:
            from neckjax.model import dynamics as dyn

            dyn.cho_factor, dyn.cho_solve = self._saved


def count_neckjax_evals(model, rtol, atol, ts, proposed=False, lu=False, max_steps=None, **kw):
    """RHS / Jacobian evaluations of one neckjax solve, from a host callback in the vector field.

    The lead's ``HeadNeck`` vector field is swapped for a subclass that fires a host callback per
    evaluation; ``max_steps`` differs by one from the timed runs to force a fresh trace. A call
    traced with a JVP tangent (the forward-mode Jacobian of the Newton matrix, one batched JVP per
    Jacobian) is counted as a Jacobian evaluation, every other call as an RHS evaluation.
    """
    from jax.interpreters import ad

    counts = {"f": 0, "jac": 0}
    Base = nj_solve.HeadNeck

    class Counted(Base):
        def __call__(self, t, y, args=None):
            key = "jac" if isinstance(y, ad.JVPTracer) else "f"
            jax.debug.callback(lambda: counts.__setitem__(key, counts[key] + 1))
            return super().__call__(t, y, args)

    nj_solve.HeadNeck = Counted
    pulse = builtin(CASE).pulse
    lu = lu or proposed
    if proposed:
        kw = {**proposed_settings(rtol, atol, pulse), **kw}
    max_steps = (MAX_STEPS if lu else DEFAULTS_MAX_STEPS) if max_steps is None else max_steps
    try:
        with _lu_solve(lu):
            res = neckjax.simulate(
                sagittal(), pulse, model=model, rtol=rtol, atol=atol, ts=ts,
                max_steps=max_steps + 1 + 2 * lu, throw=False, **kw,
            )  # fmt: skip
        jax.block_until_ready(res.head_x)
        jax.effects_barrier()
    finally:
        nj_solve.HeadNeck = Base
    return counts


# ---- report -----------------------------------------------------------------------------------
def machine_info():
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    rev = git_revision(HERE)
    return {
        "CPU": cpu,
        "cores visible": os.cpu_count(),
        "load average at start": ", ".join(f"{x:.1f}" for x in os.getloadavg()),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "jax": jax.__version__,
        "jax backend": jax.default_backend(),
        "diffrax": diffrax.__version__,
        "equinox": eqx.__version__,
        "neckjax": f"{neckjax.__version__} (git {rev})",
        **peer_versions(),
    }


def peer_versions():
    out = {}
    for mod in ("numba", "casadi"):
        try:
            out[mod] = __import__(mod).__version__
        except ImportError:
            out[mod] = "not installed"
    try:
        from casadi_model import c_compiler

        cc = c_compiler()
        ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0] if cc else "none"
    except (OSError, IndexError):
        ver = "?"
    out["C compiler (CasADi JIT)"] = ver
    return out


def run_explore(models, ts, rtol=1e-6, atol=1e-8):
    """Time neckjax under alternative solver settings (same tolerance)."""
    import optimistix as optx

    def pid(**kw):
        pulse = builtin(CASE).pulse
        return diffrax.ClipStepSizeController(diffrax.PIDController(rtol=rtol, atol=atol, **kw), jump_ts=pulse.kinks)

    variants = {
        "default (Kvaerno5, Chord tol x1e-2, PID p0.3 i0.4, jump_ts)": {},
        "Kvaerno5, VeryChord (diffrax default root finder)": dict(solver=diffrax.Kvaerno5()),
        "Kvaerno5, Newton tol x1e-2": dict(
            solver=diffrax.Kvaerno5(root_finder=optx.Newton(rtol=rtol * 1e-2, atol=atol * 1e-2))
        ),
        "Kvaerno5, Chord tol x1e-1": dict(
            solver=diffrax.Kvaerno5(root_finder=optx.Chord(rtol=rtol * 1e-1, atol=atol * 1e-1))
        ),
        "Kvaerno5, I controller (p0 i1)": dict(stepsize_controller=pid(pcoeff=0.0, icoeff=1.0)),
        "Kvaerno5, PID p0.4 i0.3 d0": dict(stepsize_controller=pid(pcoeff=0.4, icoeff=0.3)),
        "Kvaerno4, Chord tol x1e-2": dict(
            solver=diffrax.Kvaerno4(root_finder=optx.Chord(rtol=rtol * 1e-2, atol=atol * 1e-2))
        ),
        "Kvaerno3, Chord tol x1e-2": dict(
            solver=diffrax.Kvaerno3(root_finder=optx.Chord(rtol=rtol * 1e-2, atol=atol * 1e-2))
        ),
        "Tsit5 (explicit)": dict(solver=diffrax.Tsit5()),
    }
    out = []
    for model in models:
        for name, kw in variants.items():
            try:
                r = run_neckjax(model, rtol, atol, ts, 3, lu=True, **kw)
                try:
                    c = count_neckjax_evals(model, rtol, atol, ts, lu=True, **kw)
                    r["nfev"], r["njev"] = c["f"], c["jac"]
                except Exception:
                    pass
            except Exception as err:
                print(model, name, "failed:", err)
                r = None
            out.append((model, name, r))
            if r:
                print(f"explore {model} {name}: {fmt_t(r['wall'])} steps={r['steps']} rej={r['rejected']} nfev={r['nfev']}", flush=True)
    return out


def fmt_t(s):
    return f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s"


def run_group(runners, repeat):
    """Prepare every runner, then interleave the timed runs (A B C A B C ...)."""
    for r in runners:
        r.prepare()
        status = r.error or f"first call {fmt_t(r.first)}"
        print(f"  prepared {r.name}: {status}", flush=True)
    for _ in range(repeat):
        for r in runners:
            r.run_once()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per solver (median), interleaved")
    ap.add_argument("--quick", action="store_true", help="rtol 1e-6 only, 3 repeats")
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--tols", default=None, help="comma-separated rtols (atol = rtol/100)")
    ap.add_argument("--solvers", default="kvaerno5",
                    help="neckjax solver names, passed as simulate(solver=NAME) (kvaerno5-chord: "
                         "Kvaerno5 with optimistix Chord at the step tolerance)")
    ap.add_argument("--scipy", default=",".join(SCIPY_METHODS), help="scipy methods on the NumPy RHS")
    ap.add_argument("--peers", default=",".join(PEERS),
                    help=f"peers from {ALL_PEERS} ('' for none); a missing package skips its rows")
    ap.add_argument("--sens-params", default=",".join(SENS_PARAMS),
                    help="NeckParams fields whose scale factors get forward sensitivities")
    ap.add_argument("--no-count", action="store_true", help="skip the instrumented neckjax run")
    ap.add_argument("--explore", action="store_true", help="also time neckjax solver settings")
    ap.add_argument("--out", default=str(HERE / "results" / "simulate.md"))
    args = ap.parse_args(argv)
    tols = [(1e-6, 1e-8)] if args.quick else TOLS
    if args.tols:
        tols = [(float(r), float(r) * 1e-2) for r in args.tols.split(",")]
    repeat = 3 if args.quick else args.repeat
    models = args.models.split(",")
    solvers = [x for x in args.solvers.split(",") if x]
    scipy_methods = [x for x in args.scipy.split(",") if x]
    if "LSODA" not in scipy_methods:
        scipy_methods.insert(0, "LSODA")  # the baseline of the ratios
    peers = [x for x in args.peers.split(",") if x]
    sens_params = tuple(x for x in args.sens_params.split(",") if x)
    case = builtin(CASE)
    pulse = case.pulse
    ts = np.linspace(0.0, case.t_end, 301)
    info = machine_info()
    print(info, flush=True)

    rows, refs = [], {}
    for model in models:
        # tight reference: scipy Radau on the NumPy model at rtol 1e-10 (independent of neckjax)
        ref = scipy_runner(model, "Radau", 1e-10, 1e-12, ts, pulse)
        ref.run_once()
        ref = ref.result()
        refs[model] = ref
        print(f"{model}: reference peak head x {ref['head_x'].min() * 1e3:.4f} mm", flush=True)
        for rtol, atol in tols:
            print(f"{model} rtol={rtol:g} atol={atol:g}", flush=True)
            runners = [neckjax_runner(model, name, rtol, atol, ts, pulse) for name in solvers]
            runners += [scipy_runner(model, m, rtol, atol, ts, pulse) for m in scipy_methods]
            runners += peer_runners(peers, model, rtol, atol, ts, pulse, sens_params)
            run_group(runners, repeat)
            results = {id(r): r.result() for r in runners}
            for r in runners:
                res = results[id(r)]
                if r.kind != "neckjax" or res is None or args.no_count:
                    continue
                if res["wall"] * (1 + res["rejected"] / max(res["steps"], 1)) > 3 * SLOW_RUN_S:
                    continue  # counting costs another full solve; skip for the very slow ones
                try:
                    c = count_neckjax_evals(model, rtol, atol, ts, **r.nj_kwargs["kw"])
                    res.update(nfev=c["f"], njev=c["jac"])
                except Exception as err:  # instrumentation is best effort
                    print("eval counting failed:", err)
            lsoda = next(results[id(r)] for r in runners if r.name == "scipy LSODA")["wall"]
            for r in runners:
                res = results[id(r)]
                if res is None:
                    rows.append((model, rtol, atol, r.name, None, r.error, None, None, None))
                    print(f"{model} rtol={rtol:g} {r.name:44s} {r.error}", flush=True)
                    continue
                dpk = (np.min(res["head_x"]) - ref["head_x"].min()) * 1e3
                dmax = np.max(np.abs(res["head_x"] - ref["head_x"])) * 1e3
                ratio = lsoda / res["wall"]
                rows.append((model, rtol, atol, r.name, res, None, ratio, dpk, dmax))
                print(f"{model} rtol={rtol:g} {r.name:44s} wall={fmt_t(res['wall'])} ({len(res['runs'])} runs) "
                      f"steps={res['steps']} nfev={res['nfev']} ok={res['ok']} vs LSODA={ratio:.2f}x "
                      f"dpeak={dpk:+.5f} mm max|dx|={dmax:.1e} mm", flush=True)  # fmt: skip
            # the table so far (a long run on a shared machine can be cut short)
            write_report(args.out, info, rows, refs, [], [], repeat, sens_params, partial=True)

    explore = run_explore(models, ts) if args.explore else []
    sens_check = check_sensitivities(models, ts, pulse, sens_params) if any("sens" in p for p in peers) else []
    write_report(args.out, info, rows, refs, explore, sens_check, repeat, sens_params)
    print("wrote", args.out)
    bad = [r for r in rows if r[4] is not None and r[1] <= 1e-6 and not (abs(r[7]) <= AGREE_MM)]
    if bad:
        print("DISAGREE (> 0.01 mm at rtol <= 1e-6):", [(r[0], r[1], r[3]) for r in bad])


def check_sensitivities(models, ts, pulse, sens_params, rtol=1e-8, atol=1e-10, h=1e-3):
    """CasADi's forward sensitivities of head_x against central differences of its own solves."""
    try:
        from casadi_model import CasadiNeck
    except ImportError:
        return []
    try:
        import casadi  # noqa: F401
    except ImportError:
        return []
    out = []
    d = pulse.samples()
    for model in models:
        cm = CasadiNeck(
            sagittal(), d["t"], d["ax"], d["az"], ts=ts, kinks=np.asarray(pulse.kinks),
            model=model, free=sens_params, rtol=rtol, atol=atol,
        )  # fmt: skip
        Y, J = cm.simulate_sens()
        dx = cm.head_sens(Y, J)[0]
        for j, name in enumerate(sens_params):
            e = np.ones(len(sens_params))
            e[j] += h
            xp = cm.head(cm.simulate(e))[0]
            e[j] -= 2 * h
            xm = cm.head(cm.simulate(e))[0]
            fd = (xp - xm) / (2 * h)
            scale = max(np.max(np.abs(fd)), 1e-300)
            out.append((model, name, np.max(np.abs(dx[:, j])), np.max(np.abs(dx[:, j] - fd)) / scale))
            print(f"sens check {model} {name}: max|dx/dp| {out[-1][2]:.3e} m, rel. diff to FD {out[-1][3]:.1e}")
    return out


def write_report(path, info, rows, refs, explore, sens_check, repeat, sens_params, partial=False):
    lines = [
        "# Benchmark: neckjax.simulate vs scipy solve_ivp and compiled peers",
        "",
        *(["**Partial: the run is still going (or was cut short).**", ""] if partial else []),
        f"Case `{CASE}`: half-sine T1 x-acceleration, Δv 5 m/s in 100 ms (peak 78.5 m/s²), 0–300 ms, "
        "Camacho law, smooth stops, no T1 rotation, 301 saved points. Same (rtol, atol) for every "
        "solver. Generated by `python benchmarks/bench_simulate.py` (see `benchmarks/README.md`).",
        "",
        "* neckjax: `simulate(..., solver=NAME)`; on a neckjax without solver names, `kvaerno5` is "
        "the default `solver=None` (Kvaerno5 + VeryChord, PID with factormax 2, pulse kinks as jump "
        "times).",
        "* scipy: `solve_ivp` on the NumPy closed-form RHS in `benchmarks/numpy_model.py` "
        "(finite-difference Jacobians); **LSODA on it is the baseline of the ratio column**.",
        "* scipy LSODA + numba RHS: the same equations, `@numba.njit` (`benchmarks/numba_model.py`).",
        "* CasADi CVODES: the same equations in CasADi SX (`benchmarks/casadi_model.py`; mass-matrix "
        "solve by symbolic LDLᵀ), SUNDIALS CVODES BDF + Newton with CasADi's exact (AD) Jacobian and "
        "its default linear solver, generated C compiled with gcc -O2 (or the SX virtual machine); "
        "the pulse interpolated linearly from the same samples; integration restarted at the pulse "
        "kink t = 100 ms. '+ fwd sens.' also integrates the forward sensitivities of the state to "
        f"{len(sens_params)} parameter scale factors ({', '.join(sens_params)}).",
        "",
        f"Wall time: median of {repeat} timed runs per solver, **interleaved** (every solver once, "
        "then again, ...) after one untimed call per solver; a solver whose run takes > "
        f"{SLOW_RUN_S:g} s is not repeated. Compile: first call minus the median (neckjax: JAX compile; numba: kernel "
        "compile; CasADi: integrator build + C generation + gcc, where identical C is compiled once "
        "per process, so later tolerances reuse it). Steps: neckjax accepted + rejected; scipy and "
        "CVODES accepted. RHS / Jacobians: scipy's nfev / njev, CVODES' RHS evaluations / "
        "linear-solver setups, neckjax's from a separate instrumented run (the forward-mode "
        "Jacobian columns are counted as RHS calls, as scipy's finite-difference columns are). "
        "Δpeak: min(head_x) minus that of scipy Radau at rtol 1e-10/atol 1e-12 on the NumPy model; "
        "max |Δx|: largest head_x difference to it over the 301 points; ok: |Δpeak| ≤ "
        f"{AGREE_MM} mm (required at rtol ≤ 1e-6).",
        "",
        "| model | rtol / atol | solver | wall | compile | steps | RHS evals | Jacobians | × LSODA (NumPy RHS) | Δpeak head x [mm] | max \\|Δx\\| [mm] | ok |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for model, rtol, atol, name, r, err, ratio, dpk, dmax in rows:
        if r is None:
            lines.append(f"| {model} | {rtol:g} / {atol:g} | {name} | {err} | | | | | | | | |")
            continue
        steps = "n/a" if r["steps"] is None else f"{r['steps']}" + (f" ({r['rejected']} rej.)" if r.get("rejected") else "")
        if not r.get("ok", True):
            steps = f"**max_steps {r['max_steps']} hit** ({r['rejected']} rej.)"
        comp = fmt_t(r["compile"]) if r.get("compile") is not None else "–"
        finite = np.isfinite(dpk)
        dpk_s = f"{dpk:+.5f}" if finite else "–"
        dmax_s = f"{dmax:.1e}" if finite else "–"
        ratio_s = f"{ratio:.2f}" if r.get("ok", True) else f"< {ratio:.2f}"
        ok = "yes" if finite and abs(dpk) <= AGREE_MM else ("**no**" if rtol <= 1e-6 else "(no)")
        nfev = r["nfev"] if r["nfev"] is not None else "n/a"
        njev = r["njev"] if r["njev"] else "n/a"
        lines.append(
            f"| {model} | {rtol:g} / {atol:g} | {name} | {fmt_t(r['wall'])} | {comp} | {steps} | "
            f"{nfev} | {njev} | {ratio_s} | {dpk_s} | {dmax_s} | {ok} |"
        )
    lines += ["", "Reference (scipy Radau, rtol 1e-10 / atol 1e-12, NumPy model):", ""]
    for model, ref in refs.items():
        lines.append(f"* {model}: min head_x = {ref['head_x'].min() * 1e3:.5f} mm ({ref['steps']} steps, {fmt_t(ref['wall'])})")
    if sens_check:
        lines += [
            "",
            "CasADi forward sensitivities (rtol 1e-8) against central differences (h = 1e-3) of its "
            "own solves, d head_x / d(scale factor), over the 301 points:",
            "",
            "| model | parameter | max \\|∂x/∂p\\| [m] | max \\|sens − FD\\| / max \\|FD\\| |",
            "|---|---|---:|---:|",
        ]
        lines += [f"| {m} | {n} | {a:.3e} | {b:.1e} |" for m, n, a, b in sens_check]
    if explore:
        lines += [
            "",
            "## neckjax solver settings at rtol 1e-6 / atol 1e-8",
            "",
            "| model | setting | wall | steps | rejected | RHS evals | Jacobians |",
            "|---|---|---:|---:|---:|---:|---:|",
        ]
        for model, name, r in explore:
            if r is None:
                lines.append(f"| {model} | {name} | failed | | | | |")
            else:
                lines.append(
                    f"| {model} | {name} | {fmt_t(r['wall'])} | {r['steps']} | {r['rejected']} | "
                    f"{r['nfev'] if r['nfev'] is not None else 'n/a'} | {r['njev'] if r['njev'] is not None else 'n/a'} |"
                )
    lines += [
        "", "## Machine", "",
        "Shared machine (other jobs running; see the load average): absolute wall times move by up "
        "to 2-3x between runs; the ratios come from interleaved runs of the same stretch.", "",
    ] + [f"* {k}: {v}" for k, v in info.items()] + [""]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
