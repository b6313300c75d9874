"""``simulate``: integrate the head-neck model for one T1 pulse and return a :class:`Response`.

The integration is a jit-compiled ``diffrax.diffeqsolve`` (the linearly implicit Rosenbrock
``Rodas5P`` of :mod:`neckjax.solvers` by default, or diffrax's ESDIRK ``Kvaerno5``; PID step-size
control that is told about the pulse's known kinks). All numbers in ``params`` and
``pulse`` are traced array leaves: new values reuse the compiled solver; the options (model, law,
limits, gravity, solver, tolerances' *types*, ``n_save``) are static.

**Peak grid.** Besides the save times, every solve samples its dense output (the solver's
interpolant between accepted steps, the same that produces the saved values) on a uniform grid of
spacing <= ``peak_dt`` (default :data:`PEAK_DT` = 20 us; :func:`peak_grid_size`), stored as the
states ``Response.fine_y`` at ``Response.fine_t``. :meth:`Response.fine` evaluates the outputs
there on demand, and the injury criteria and reported peaks (:mod:`neckjax.metrics`) are taken
from it, refined between its samples: they do not depend on ``n_save`` (the steps do not depend on
the save times) and resolve the peaks to ~2e-5 relative (``tests/test_peak_grid.py``).
"""

from __future__ import annotations

import contextlib
import copy
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from neckjax.core import executables, loop_kernels
from neckjax.core.arrays import asarray
from neckjax.core.errors import lenient_errors
from neckjax.model.dynamics import HeadNeck, initial_state, n_coords
from neckjax.model.params import NeckParams
from neckjax.simulation.config import PEAK_DT, RunConfig
from neckjax.simulation.pulse import Pulse
from neckjax.solvers.choice import DEFAULT_SOLVER, check_solver_name, make_controller, make_solver

# diffrax (and the Rodas solvers built on it) is imported where a solve is traced: a process that
# loads the compiled solve from disk (neckjax.core.executables) never needs its ~0.4 s import

_TRACES = {"simulate": 0}  # incremented each time the solver is (re)traced; see tests

#: diffrax.RESULTS.successful's code (tests/test_dynamics.py::test_throw_false_reports_failure
#: checks it against diffrax)
_SUCCESSFUL = 0


def _code(result):
    """The integer code of a diffrax ``RESULTS`` item (or a code already)."""
    return getattr(result, "_value", result)


#: most samples of the peak grid (2**17 + 1: 2.6 s at PEAK_DT; longer runs get a coarser grid)
PEAK_MAX_SAMPLES = 2**17 + 1


def peak_grid_size(t0: float, t1: float, peak_dt: float | None = PEAK_DT) -> int:
    """Samples of the peak grid on [t0, t1] [s]: 2^k + 1 with spacing <= ``peak_dt`` [s], at most
    :data:`PEAK_MAX_SAMPLES`; 0 (no peak grid) for ``peak_dt`` 0 or None. Powers of two keep the
    compiled solve shared between nearby end times (the size is static)."""
    if peak_dt is None or (isinstance(peak_dt, (int, float)) and peak_dt == 0):
        return 0
    if not (isinstance(peak_dt, (int, float)) and peak_dt > 0 and math.isfinite(peak_dt)):
        raise ValueError(f"peak_dt must be a positive number of seconds (0: none), got {peak_dt!r}")
    n = max(2, math.ceil((float(t1) - float(t0)) / float(peak_dt) - 1e-9))
    return min(2 ** math.ceil(math.log2(n)) + 1, PEAK_MAX_SAMPLES)


class Response(eqx.Module):
    """Time histories of one simulation (SI units; leading axis = saved times).

    Conventions: head displacements are head CG minus T1, relative to t = 0, in non-rotating lab axes
    (x forward, z up) unless suffixed ``_t1`` (axes fixed to T1). Angles + extension. Joint arrays
    are ordered C7-T1 ... C0-C1. Occipital-condyle (OC) loads are those the head exerts on the neck,
    in head axes (x anterior, z superior): Fz > 0 tension, My with the SAE J211 sign (+ flexion).
    """

    t: jax.Array  # (n_t,) [s]
    head_x: jax.Array  # [m]
    head_z: jax.Array  # [m]
    head_x_t1: jax.Array  # [m]
    head_z_t1: jax.Array  # [m]
    head_rot: jax.Array  # [rad] lab axes
    head_rot_t1: jax.Array  # [rad] relative to T1 (= Σ φ)
    t1_rot: jax.Array  # [rad] T1 rotation from its initial orientation
    phi: jax.Array  # (n_t, 8) [rad]
    phi_dot: jax.Array  # (n_t, 8) [rad/s]
    joint_moment: jax.Array  # (n_t, 8) [N m]
    extension: jax.Array  # (n_t, 8) [m]
    points: jax.Array  # (n_t, 9, 2) [m] T1 origin + 8 mass points, relative to T1, lab axes
    points_vel: jax.Array  # (n_t, 9, 2) [m/s]
    points_acc: jax.Array  # (n_t, 9, 2) [m/s^2]
    oc_fx: jax.Array  # [N]
    oc_fz: jax.Array  # [N]
    oc_my: jax.Array  # [N m]
    kinetic: jax.Array  # [J]
    potential: jax.Array  # [J]
    dissipated: jax.Array  # [J]
    work_in: jax.Array  # [J]
    result_code: jax.Array  # int: diffrax.RESULTS code, 0 = successful (``result``, ``ok``)
    num_steps: jax.Array
    num_accepted_steps: jax.Array
    num_rejected_steps: jax.Array
    fine_t: jax.Array | None = None  # (n_f,) [s] peak grid (module doc); None: none
    fine_y: jax.Array | None = None  # (n_f, n_y) solver states on it
    field: HeadNeck | None = None  # the vector field, to evaluate the outputs on the peak grid
    dense_grid: bool = eqx.field(static=True, default=False)  # True: this is a peak-grid response

    def fine(self) -> "Response":
        """This response on its peak grid (``fine_t``; itself if it has none): every output
        evaluated from the dense solution, ``dense_grid=True``. Works on a batch (leading axes)."""
        if self.fine_t is None:
            return self
        if self.fine_t.ndim > 2:
            return jax.vmap(Response.fine)(self)
        stats = {"num_steps": self.num_steps, "num_accepted_steps": self.num_accepted_steps,
                 "num_rejected_steps": self.num_rejected_steps}
        # host (NumPy) leaves, as a loaded executable returns them, become arrays: the outputs
        # index the pulse's tables with traced times
        field = jax.tree_util.tree_map(
            lambda x: asarray(x) if isinstance(x, np.ndarray) else x, self.field)
        # one compiled program, kept like the solver's (neckjax.core.executables): evaluated op by
        # op it cost a second simulate process ~4 s of dispatch and small compilations
        program = _fine_responses if self.fine_t.ndim > 1 else _fine_response
        return executables.call(program, field, self.fine_t, self.fine_y, self.result_code, stats)

    @property
    def result(self):
        """The solve's outcome as diffrax's ``RESULTS`` item (from :attr:`result_code`)."""
        import diffrax

        return eqx.tree_at(lambda r: r._value, diffrax.RESULTS.successful, self.result_code)

    @property
    def ok(self):
        """True where the solve succeeded (an array under vmap)."""
        code = self.result_code
        if isinstance(code, (np.ndarray, jax.Array)) and not isinstance(code, jax.core.Tracer):
            return np.asarray(code) == _SUCCESSFUL  # on the host: NumPy, no compiled program
        return code == _SUCCESSFUL

    @property
    def message(self) -> str:
        """The diffrax result as text (for a single, un-batched response)."""
        if self.ok:
            return "successful"
        import diffrax

        return str(diffrax.RESULTS[self.result])


def default_solver(rtol: float = 1e-6, atol: float = 1e-8, model: str = "1dof"):
    """The default solver: Rodas5P with the model's second-order structure (``solvers.choice``).

    Measured on the 300 ms rear case at rtol 1e-6 (``benchmarks/results/simulate.md``): ~1000 steps
    (10 % rejected, all by the error test) against ~5000 for diffrax's Kvaerno5, whose chord Newton
    iterations fail on ~95 % of its rejected steps.
    """
    del rtol, atol
    return make_solver(DEFAULT_SOLVER, n_coords(model))


def default_controller(rtol: float, atol: float, kinks=None, solver: str | None = DEFAULT_SOLVER):
    """PID step-size control tuned for ``solver`` (a name), stepping onto ``kinks`` (``jump_ts``)."""
    return make_controller(solver, rtol, atol, kinks)


class _Solution(NamedTuple):
    ts: jax.Array
    ys: jax.Array
    result: object  # diffrax.RESULTS
    stats: dict


def _response(field, ts, ys, result, stats, *, fine_t=None, fine_y=None, dense=False):
    """The :class:`Response` of states ``ys`` at ``ts`` (outputs vmapped over the times)."""
    out = jax.vmap(field.outputs)(ts, ys)
    head = out["points"][:, -1, :]
    head_t1 = out["head_t1"]
    return Response(
        t=ts,
        head_x=head[:, 0] - head[0, 0], head_z=head[:, 1] - head[0, 1],
        head_x_t1=head_t1[:, 0] - head_t1[0, 0], head_z_t1=head_t1[:, 1] - head_t1[0, 1],
        head_rot=out["head_rot"], head_rot_t1=out["head_rot_t1"], t1_rot=out["t1_rot"],
        phi=out["phi"], phi_dot=out["phi_dot"], joint_moment=out["joint_moment"],
        extension=out["extension"], points=out["points"], points_vel=out["points_vel"],
        points_acc=out["points_acc"], oc_fx=out["oc_fx"], oc_fz=out["oc_fz"], oc_my=out["oc_my"],
        kinetic=out["kinetic"], potential=out["potential"], dissipated=out["dissipated"],
        work_in=out["work_in"], result_code=_code(result), num_steps=stats["num_steps"],
        num_accepted_steps=stats["num_accepted_steps"],
        num_rejected_steps=stats["num_rejected_steps"],
        fine_t=fine_t, fine_y=fine_y, field=None if fine_t is None else field, dense_grid=dense,
    )  # fmt: skip


def _fine_response(field, fine_t, fine_y, result, stats):
    """:meth:`Response.fine`'s program: the outputs on the peak grid (``dense_grid=True``)."""
    return _response(field, fine_t, fine_y, result, stats, dense=True)


def _fine_responses(field, fine_t, fine_y, result, stats):
    """:func:`_fine_response` of a batch (every leaf has the batch as its leading axis)."""
    return jax.vmap(_fine_response)(field, fine_t, fine_y, result, stats)


def _solve(
    params: NeckParams, pulse: Pulse, ts, t0, t1, rtol, atol, dt0, *,
    model, law, limits, gravity, solver, solver_name, stepsize_controller, adjoint, max_steps,
    throw, muscles="none", n_fine=0,
):  # fmt: skip
    import diffrax

    from neckjax.solvers.rosenbrock import Rodas
    from neckjax.solvers.stored_steps import diffeqsolve_on_forward_grid

    _TRACES["simulate"] += 1
    if solver is None:  # a named solver, built while tracing (simulate: no diffrax in the key)
        solver = make_solver(solver_name, n_coords(model))
    if adjoint is None:
        adjoint = diffrax.RecursiveCheckpointAdjoint()
    field = HeadNeck(params, pulse, model=model, law=law, limits=limits, gravity=gravity,
                     muscles=muscles)
    if stepsize_controller is None:
        # kinks at or before t0 are no jumps inside the solve (neckjax.solvers.stored_steps)
        kinks = jnp.where(pulse.kinks > t0, pulse.kinks, t0 - 1.0)
        stepsize_controller = make_controller(solver_name, rtol, atol, kinks)
    y0 = initial_state(model, muscles=muscles)
    term = diffrax.ODETerm(field)
    n_user = ts.shape[0]
    if n_fine:  # save times = the user's and the peak grid's, merged (the steps do not change)
        fine_t = jnp.linspace(t0, t1, n_fine)
        merged = jnp.concatenate([ts, fine_t])
        order = jnp.argsort(merged, stable=True)
        where = jnp.argsort(order)  # position of each time of `merged` in the sorted grid
        ts_user, ts = ts, merged[order]
    if isinstance(adjoint, diffrax.RecursiveCheckpointAdjoint) and isinstance(solver, Rodas):
        # reverse mode on the forward pass's stored steps (neckjax.solvers.stored_steps:
        # recomputed adaptive steps are not bit-identical, and the drift made gradients wrong)
        ys, result, stats = diffeqsolve_on_forward_grid(
            (term, y0, ts), solver, t0, t1, dt0, stepsize_controller=stepsize_controller,
            adjoint=adjoint, max_steps=max_steps, throw=throw,
        )  # fmt: skip
    else:
        sol = diffrax.diffeqsolve(
            term, solver, t0=t0, t1=t1, dt0=dt0, y0=y0, saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=stepsize_controller, adjoint=adjoint, max_steps=max_steps,
            throw=throw,
        )  # fmt: skip
        ys, result, stats = sol.ys, sol.result, sol.stats
    if not n_fine:
        return _response(field, ts, ys, result, stats)
    return _response(field, ts_user, ys[where[:n_user]], result, stats, fine_t=fine_t,
                     fine_y=ys[where[n_user:]])  # fmt: skip


def simulate(
    params: NeckParams,
    pulse: Pulse,
    *,
    config: RunConfig | None = None,
    model: str | None = None,
    law: str | None = None,
    limits: str | None = None,
    gravity: bool | None = None,
    t_end: float | None = None,
    t0: float = 0.0,
    ts=None,
    n_save: int = 301,
    rtol: float | None = None,
    atol: float | None = None,
    dt0: float | None = None,
    solver=None,
    stepsize_controller=None,
    adjoint=None,
    max_steps: int | None = None,
    throw: bool = True,
    muscles: str | None = None,
    peak_dt: float | None = None,
) -> Response:
    """Simulate the head-neck response to a T1 pulse.

    **Arguments:**

    - ``config``: a :class:`~neckjax.simulation.config.RunConfig`, the run options below in one
      object (default ``RunConfig()``: 1dof, camacho, smooth, no gravity, no muscles, rodas5p,
      rtol 1e-6, atol 1e-8, dt0 1e-5 s, 16384 steps). A run keyword that is given (not None)
      overrides the config's field.
    - ``params``: :class:`~neckjax.model.params.NeckParams` (may be batched under ``jax.vmap``).
    - ``pulse``: :class:`~neckjax.simulation.pulse.Pulse`, the measured T1 acceleration (and rotation).
    - ``model``: ``"1dof"`` (rotation per joint, 8 coordinates) or ``"2dof"`` (+ axial, 16).
    - ``law``: ``"camacho"`` (true moment A(e^{Bψ}-1)) or ``"thesis"`` (k(φ)·φ as the thesis' appendix).
    - ``limits``: ``"smooth"`` (C² penalty, docs/model.md §4), ``"stop"`` (stiff linear stop),
      ``"none"``.
    - ``gravity``: add g = 9.80665 m/s² (the thesis has none; the rest posture is then not static).
    - ``t_end`` [s]: end time (default: last pulse sample); ``ts``: save times [s] (default
      ``n_save`` equally spaced from ``t0`` to ``t_end``).
    - ``rtol``, ``atol``, ``dt0``; ``solver``: a name from :data:`neckjax.solvers.choice.SOLVERS`
      (default ``"rodas5p"``: Rosenbrock Rodas5P, see :mod:`neckjax.solvers`; ``"kvaerno5"``: diffrax's
      ESDIRK, tuned) or a diffrax solver instance (``None`` = the config's); ``stepsize_controller``
      (default PID tuned for the named solver, with the pulse kinks as ``jump_ts``); ``adjoint`` (default
      ``RecursiveCheckpointAdjoint``, which for the Rodas solvers means reverse mode by the
      discrete adjoint on the forward pass's stored steps, :mod:`neckjax.solvers.stored_steps`;
      pass ``diffrax.ForwardMode()`` for forward-mode Jacobians),
      ``max_steps`` (16384 covers 400 ms with smooth stops at rtol 1e-6; reverse mode stores
      ``max_steps`` states, so fits set it to what their window needs).
    - ``muscles``: ``"none"`` (passive, the thesis model) or ``"reflex"`` (closed-loop active neck
      muscles with neural delay, :mod:`neckjax.model.muscles`; its gains are ``params`` leaves).
    - ``peak_dt`` [s]: largest spacing of the peak grid from which the criteria and peaks are
      taken (module doc; :func:`peak_grid_size`; ``None`` = the config's, default
      :data:`PEAK_DT`); ``0``: no peak grid (they then come from the save times).
    - ``throw``: raise on solver failure; with ``False`` the failure is in ``Response.result``
      (needed for batches, where one failed member must not kill the others).
    """
    if not isinstance(params, NeckParams):
        raise TypeError(f"params must be NeckParams, got {type(params).__name__}")
    if not isinstance(pulse, Pulse):
        raise TypeError(f"pulse must be a Pulse, got {type(pulse).__name__}")
    params.validate()
    if pulse.name != "":  # the name is static metadata: without this every name would recompile
        pulse = copy.copy(pulse)
        object.__setattr__(pulse, "name", "")
    given = dict(model=model, law=law, limits=limits, gravity=gravity, muscles=muscles,
                 rtol=rtol, atol=atol, dt0=dt0, max_steps=max_steps, peak_dt=peak_dt,
                 solver=solver if isinstance(solver, str) else None)
    given = {k: v for k, v in given.items() if v is not None}
    if "gravity" in given and not isinstance(given["gravity"], bool):
        given["gravity"] = bool(given["gravity"])  # NumPy/JAX booleans
    if "max_steps" in given and hasattr(given["max_steps"], "__index__"):
        given["max_steps"] = int(given["max_steps"])
    for k in ("rtol", "atol", "dt0"):  # arrays (traced tolerances) pass through unchecked
        if k in given and not isinstance(given[k], (int, float)):
            del given[k]
    cfg = (RunConfig() if config is None else config).replace(**given)
    if ts is None:
        t1 = float(pulse.t_last) if t_end is None else float(t_end)
        if not t1 > t0:
            raise ValueError(f"t_end must be > t0 = {t0} s, got {t1} s")
        ts = np.linspace(t0, t1, int(n_save))  # NumPy: no compiled program (core.arrays)
        n_fine = peak_grid_size(t0, t1, cfg.peak_dt)
    else:
        ts = asarray(ts, dtype=float)
        t1 = ts[-1]
        # a traced grid has no static length for the peak grid: the criteria use the save times
        n_fine = (0 if isinstance(ts, jax.core.Tracer)
                  else peak_grid_size(t0, float(t1), cfg.peak_dt))
    model, law, limits, gravity, muscles = cfg.model, cfg.law, cfg.limits, cfg.gravity, cfg.muscles
    max_steps = cfg.max_steps
    rtol = cfg.rtol if "rtol" in given or rtol is None else rtol
    atol = cfg.atol if "atol" in given or atol is None else atol
    dt0 = cfg.dt0 if "dt0" in given or dt0 is None else dt0
    if solver is None or isinstance(solver, str):
        solver = cfg.solver
    # Runtime checks as host callbacks (equinox's error_if, diffrax's throw=True) keep the compiled
    # solver out of JAX's persistent compilation cache. So the solve is traced with NaN-mode checks
    # and, when called with concrete values, a failure is raised here on the host; only inside a
    # user's jit/vmap/grad (traced inputs) does throw=True use diffrax's in-graph error.
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((params, pulse)))
    # a solve of its own (concrete inputs) is compiled as one loop kernel where that is on and pays
    # (neckjax.core.loop_kernels); a traced one follows its caller's program
    with contextlib.nullcontext() if traced else loop_kernels.kernel_trace(model):
        if isinstance(solver, str):  # built by _solve while tracing: the key holds its name
            solver_name, solver = check_solver_name(solver), None
        else:  # an instance: the controller tuned for its family
            from neckjax.solvers.choice import Rodas

            solver_name = "rodas5p" if isinstance(solver, Rodas) else None
        in_graph_throw = bool(throw) and traced
        with contextlib.nullcontext() if in_graph_throw else lenient_errors():
            # compiled once per signature; with concrete inputs the executable is kept on disk and
            # a later process loads it instead of tracing (neckjax.core.executables)
            resp = executables.call(
                _solve, params, pulse, asarray(ts, float), asarray(t0, float), asarray(t1, float),
                rtol, atol, dt0,
                model=model, law=law, limits=limits, gravity=bool(gravity), solver=solver,
                solver_name=solver_name, stepsize_controller=stepsize_controller, adjoint=adjoint,
                max_steps=int(max_steps), throw=in_graph_throw, muscles=muscles, n_fine=n_fine,
                compiler_options=loop_kernels.compiler_options(),
            )  # fmt: skip
    if throw and not traced and not bool(resp.ok):
        raise RuntimeError(
            f"neckjax.simulate: the solver failed: {resp.message} after {int(resp.num_steps)} "
            f"steps (max_steps={int(max_steps)}, rtol={rtol}); pass throw=False to get the "
            "Response with its result code instead"
        )
    return resp

