"""Optimisers for a fit problem: optimistix LM / BFGS and optax Adam / L-BFGS, multistart, resume.

Every method runs as a Python loop over a jit-compiled step, so that each step's loss is recorded
(``history``), a progress bar can show it, and a checkpoint can be written between steps:

* ``"lm"``: :class:`optimistix.LevenbergMarquardt` on the residual vector (least squares only);
  Jacobians in forward mode (:func:`neckjax.fit.objective.forward_jacobian`).
* ``"bfgs"``: :class:`optimistix.BFGS` on the scalar loss (any loss kind).
* ``"adam"``, ``"lbfgs"``: :func:`optax.adam` / :func:`optax.lbfgs` (zoom line search) on the scalar
  loss, for large or non-least-squares problems.

The optimistix solvers are driven through their ``init``/``step``/``terminate`` interface, exactly
what :func:`optimistix.least_squares` does inside its loop. A resumed run continues the interrupted
start from the checkpoint of its last step with the optimiser state restored (the LM damping and
Jacobian, the BFGS Hessian estimate, the optax state: see :func:`run_multistart`), so it takes the
same steps as an uninterrupted run; finished starts are never recomputed.

Convergence (:func:`convergence`, checked after every step; the first that holds stops the start
and is recorded in ``StartResult.criterion`` and ``message``; if none holds within ``max_steps`` the
message says that the step limit was hit):

* ``ftol``: an accepted step (loss decreased) changed the loss by ``(L_prev − L)/L < ftol``;
* ``gtol``: scaled gradient norm ``max_i |∂L/∂z_i| · max(|z_i|, 1) / max(L, 1) < gtol`` (the
  relative change of L per relative change of z; LM: ∂L/∂z = Jᵀr from its own Jacobian, BFGS: its
  gradient, optax: the step's gradient);
* ``xtol``: an accepted step with ``‖Δz‖∞ < xtol (1 + ‖z‖∞)``;
* ``cauchy``: optimistix' own termination (``rtol``/``atol`` on step and residual change);
* ``stall``: the best loss fell by < ``rtol`` (relative) over the last ``patience`` steps.

Multistart: start 0 is the nominal (thesis) point or the configured start; the others are Latin
hypercube samples in the optimiser space (bounded entries: uniform over their logistic range,
z ∈ [−4, 4]; unbounded: z₀ ± ``spread``) or, with ``sampler = "prior"``, draws from the priors. Starts
run one after the other with one compiled step function. Batching them with ``vmap`` is not
implemented: it would run every start's ODE solves in lock-step with the slowest one, and on the CPU
the vmapped population chunks reach about the serial rate (``benchmarks/results/population.md``),
so it would not pay there.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import math
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from neckjax.core.atomic import write_json
from neckjax.fit.objective import lenient

__all__ = ["OptimizerSettings", "StartResult", "run_start", "start_points", "run_multistart"]

METHODS = ("lm", "bfgs", "adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    method: str = "lm"
    max_steps: int = 40
    rtol: float = 1e-4  #: optimistix: relative tolerance on the step / loss (Cauchy termination)
    atol: float = 1e-6
    learning_rate: float = 0.05  #: adam
    gtol: float = 1e-6  #: stop when the scaled gradient norm (see :func:`convergence`) is below
    patience: int = 6  #: stop when the best loss fell by < rtol (relative) over this many steps
    ftol: float = 1e-5  #: stop when an accepted step lowers the loss by < ftol (relative)
    xtol: float = 1e-6  #: stop when an accepted step is < xtol (1 + ‖z‖∞) in the max norm


@dataclasses.dataclass
class StartResult:
    start: int
    z0: list[float]
    z: list[float]
    loss0: float
    loss: float
    history: list[float]
    steps: int
    converged: bool
    message: str
    wall_s: float
    evaluations: int  #: loss or residual evaluations (each: one ODE solve per experiment)
    jacobians: int  #: Jacobian or gradient evaluations
    criterion: str = ""  #: "ftol", "gtol", "xtol", "cauchy", "stall", "max_steps" or "failure"
    grad_norm: float = math.nan  #: scaled gradient norm at the returned point (see convergence())

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _history_value(state) -> float:
    info = state.f_info
    if hasattr(info, "residual"):
        return float(0.5 * jnp.sum(info.residual ** 2))
    return float(info.f)


class Stepper:
    """Compiled init/step for one problem and method (reused across starts)."""

    def __init__(self, problem, s: OptimizerSettings):
        import optimistix as optx
        import optax

        self.problem, self.s = problem, s
        if s.method not in METHODS:
            raise ValueError(f"optimizer.method: {s.method!r} is not one of {METHODS}")
        if s.method == "lm" and not problem.least_squares:
            raise ValueError("optimizer.method: 'lm' needs a least-squares loss (loss.kind = "
                             "'corridor'); use 'bfgs', 'adam' or 'lbfgs' for a rating loss")
        tags = frozenset()
        if s.method in ("lm", "bfgs"):
            if s.method == "lm":
                solver = optx.LevenbergMarquardt(rtol=s.rtol, atol=s.atol)
                fn = lambda y, args: (_call(problem.residuals, y, args), None)  # noqa: E731
            else:
                solver = optx.BFGS(rtol=s.rtol, atol=s.atol)
                fn = lambda y, args: (_call(problem.loss_fn, y, args), None)  # noqa: E731

            @eqx.filter_jit
            def init(y, args):
                f_struct = jax.eval_shape(lambda: fn(y, args)[0])
                return solver.init(fn, y, args, {}, f_struct, None, tags)

            lm = s.method == "lm"

            @eqx.filter_jit
            def step(y, state, args):
                y, state, _ = solver.step(fn, y, args, {}, state, tags)
                done, result = solver.terminate(fn, y, args, {}, state, tags)
                grad = state.f_info.compute_grad() if lm else state.f_info.grad
                return y, state, done, result, grad

            self._init, self._step = lenient(init), lenient(step)
        else:
            if s.method == "adam":
                opt = optax.adam(s.learning_rate)

                @eqx.filter_jit
                def step(y, state, args):
                    value, grad = jax.value_and_grad(lambda x: _call(problem.loss_fn, x, args))(y)
                    updates, state = opt.update(grad, state, y)
                    return optax.apply_updates(y, updates), state, value, grad
            else:
                opt = optax.lbfgs()

                @eqx.filter_jit
                def step(y, state, args):
                    f = lambda x: _call(problem.loss_fn, x, args)  # noqa: E731
                    value, grad = optax.value_and_grad_from_state(f)(y, state=state)
                    updates, state = opt.update(grad, state, y, value=value, grad=grad,
                                                value_fn=f)
                    return optax.apply_updates(y, updates), state, value, grad

            self._init = eqx.filter_jit(lambda y, args: opt.init(y))
            self._step = lenient(step)
        self._loss = lenient(eqx.filter_jit(lambda y, args: _call(problem.loss_fn, y, args)))

    def loss(self, z, args=None) -> float:
        return float(self._loss(jnp.asarray(z, float), args))

    def run(self, k: int, z0, *, progress=None, on_step=None, args=None, resume=None,
            checkpoint=None) -> StartResult:
        """Optimise start ``k`` from ``z0``.

        ``checkpoint(k, snapshot)`` is called after every step with a JSON-able snapshot (history,
        counters and the packed optimiser state); passing such a snapshot back as ``resume``
        continues exactly where it was taken. ``on_step(k, y, history)`` is called after it.
        """
        import optimistix as optx

        s = self.s
        t0 = time.perf_counter()
        y = jnp.asarray(z0, float)
        note = ""
        if resume is None:
            loss0 = self.loss(y, args)
            history, evals, jacs, steps0, wall0 = [loss0], 1, 0, 0, 0.0
            state = self._init(y, args)
            best_y, best = y, loss0
            prev_y, prev = np.asarray(y), loss0
        elif "history" not in resume:  # checkpoint of an older neckjax: last iterate only
            y = jnp.asarray(resume["z"], float)
            loss0 = self.loss(y, args)
            history, evals, jacs, wall0 = [loss0], 1, 0, 0.0
            steps0 = int(resume.get("step", 0))
            state = self._init(y, args)
            best_y, best = y, loss0
            prev_y, prev = np.asarray(y), loss0
            note = (f"RESTARTED at step {steps0} from the last iterate of an older checkpoint (no "
                    "history, no optimiser state): loss0 and history of this start begin there")
        else:
            history = [float(h) for h in resume["history"]]
            loss0, evals, jacs = history[0], int(resume["evaluations"]), int(resume["jacobians"])
            steps0, wall0 = int(resume["step"]), float(resume.get("wall_s", 0.0))
            state = self._init(y, args)
            best_y, best = y, float(resume.get("best", min(history)))
            prev = float(resume.get("prev", history[-1]))
            prev_y = np.asarray(resume.get("prev_y", resume["z"]), float)
            try:
                y, state, best_y = _unpack((y, state, best_y), resume["state"])
                note = f"resumed at step {steps0} with the optimiser state restored"
            except (KeyError, ValueError, TypeError):  # checkpoint without (usable) state
                y = best_y = jnp.asarray(resume["z"], float)
                state = self._init(y, args)
                note = (f"resumed at step {steps0} from the last iterate with a FRESH optimiser "
                        "state (the checkpoint held none): the rest of this start is a restart")
        converged, steps = False, steps0
        message = f"step limit hit (max_steps = {s.max_steps}); no convergence criterion held"
        criterion, gscaled = "max_steps", math.nan
        done = False
        for steps in range(steps0 + 1, s.max_steps + 1):
            fired = None
            if s.method in ("lm", "bfgs"):
                y, state, done, result, grad = self._step(y, state, args)
                evals, jacs = evals + 1, jacs + 1
                value = _history_value(state)
                if bool(done):
                    converged = result == optx.RESULTS.successful
                    fired = ("cauchy", "optimistix termination (rtol/atol on step and residual "
                             "change)") if converged else ("failure", str(optx.RESULTS[result]))
                    done = True
                y_at, v_at = np.asarray(y), value  # grad is at the accepted y
            else:
                y_new, state, value, grad = self._step(y, state, args)
                value = float(value)  # loss at y (before the update)
                evals, jacs = evals + 1, jacs + 1
                if value < best:
                    best_y, best = y, value
                y_at, v_at = np.asarray(y), value
                y = y_new
                done = False
            history.append(float(value))
            if not math.isfinite(value):
                fired = ("failure", "non-finite loss (solver failure); stopped at the last good point")
                done = True
                y = best_y if s.method in ("adam", "lbfgs") else y
            else:
                gscaled = scaled_gradient_norm(np.asarray(grad), y_at, v_at)
                if fired is None:
                    # accepted: the iterate moved and the loss fell (LM's first step only
                    # re-evaluates the start, with a loss that may differ in the last bit)
                    accepted = (s.method in ("lm", "bfgs") and v_at < prev
                                and bool(np.any(y_at != prev_y)))
                    fired = convergence(s, prev, v_at, prev_y, y_at, gscaled, accepted)
                if fired is not None and fired[0] not in ("failure",):
                    done, converged = True, True
                if s.method in ("lm", "bfgs") and v_at < prev and bool(np.any(y_at != prev_y)):
                    prev_y, prev = y_at, v_at
            # stall test (after a first improvement: early trust-region/line-search rejections
            # are normal; BFGS backtracks, so it gets twice the patience)
            pat = s.patience * (2 if s.method == "bfgs" else 1)
            if (not bool(done) and pat and len(history) > pat + 1
                    and min(history) < history[0]):
                old = min(history[:-pat])
                if old - min(history) <= s.rtol * abs(old):
                    done, converged = True, True
                    fired = ("stall", f"loss changed by < rtol = {s.rtol:g} over {pat} steps")
            if fired is not None:
                criterion, message = fired
            if progress is not None:
                progress(k, steps, value)
            if checkpoint is not None and not bool(done):
                checkpoint(k, {"start": k, "step": steps, "z": np.asarray(y).tolist(),
                               "history": list(history), "evaluations": evals, "jacobians": jacs,
                               "best": best, "wall_s": wall0 + time.perf_counter() - t0,
                               "prev": prev, "prev_y": np.asarray(prev_y).tolist(),
                               "state": _pack((y, state, best_y))})
            if on_step is not None:
                on_step(k, np.asarray(y), history)
            if bool(done):
                break
        if s.method in ("adam", "lbfgs"):
            last = self.loss(y, args)
            evals += 1
            if last < best:
                best_y, best = y, last
            y = best_y
        loss = self.loss(y, args)
        evals += 1
        if note:
            message = f"{message}; {note}"
        return StartResult(k, np.asarray(z0, float).tolist(), np.asarray(y).tolist(), loss0, loss,
                           history, steps, converged, str(message),
                           wall0 + time.perf_counter() - t0, evals, jacs, criterion,
                           float(gscaled))


def _pack(tree) -> str:
    """The array leaves of ``tree`` as base64 of an ``.npz`` (dtypes and bits kept exactly)."""
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))]
    buf = io.BytesIO()
    np.savez(buf, *leaves)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _unpack(template, packed: str):
    """``template`` with its array leaves replaced by those of :func:`_pack` (shapes checked)."""
    dyn, static = eqx.partition(template, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    with np.load(io.BytesIO(base64.b64decode(packed))) as z:
        saved = [z[f"arr_{i}"] for i in range(len(z.files))]
    if len(saved) != len(leaves):
        raise ValueError(f"optimiser state has {len(saved)} arrays, expected {len(leaves)}")
    new = []
    for a, b in zip(leaves, saved):
        if a.shape != b.shape or jnp.asarray(a).dtype != b.dtype:
            raise ValueError(f"optimiser state array {b.shape} {b.dtype}, expected {a.shape} "
                             f"{jnp.asarray(a).dtype}")
        new.append(jnp.asarray(b))
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, new), static)


def scaled_gradient_norm(grad, z, loss) -> float:
    """``max_i |g_i| · max(|z_i|, 1) / max(L, 1)`` (dimensionless; see the module docstring)."""
    g = np.asarray(grad, float).ravel()
    if g.size == 0:
        return 0.0
    z = np.asarray(z, float).ravel()
    return float(np.max(np.abs(g) * np.maximum(np.abs(z), 1.0)) / max(abs(float(loss)), 1.0))


def convergence(s: OptimizerSettings, prev_loss, loss, prev_z, z, gscaled, accepted):
    """The first convergence criterion that holds, as ``(name, message)``, or None.

    ``accepted``: the step lowered the loss (only then are ``ftol``/``xtol`` tested: a rejected
    trust-region step changes neither loss nor z and says nothing about convergence).
    """
    if math.isfinite(gscaled) and gscaled < s.gtol:
        return "gtol", f"scaled gradient norm {gscaled:.3g} < gtol = {s.gtol:g}"
    if accepted:
        rel = (prev_loss - loss) / max(abs(loss), 1e-300)
        if rel < s.ftol:
            return "ftol", f"relative loss change {rel:.3g} < ftol = {s.ftol:g}"
        dz = float(np.max(np.abs(np.asarray(z) - np.asarray(prev_z)))) if np.size(z) else 0.0
        lim = s.xtol * (1.0 + float(np.max(np.abs(z))) if np.size(z) else 1.0)
        if dz < lim:
            return "xtol", f"step norm {dz:.3g} < xtol (1 + |z|) = {lim:.3g}"
    return None


def _call(f, y, args):
    """Problems take ``z`` only; profile problems (fixed entries passed as ``args``) take both."""
    return f(y) if args is None else f(y, args)


def run_start(problem, z0, settings: OptimizerSettings, **kw) -> StartResult:
    """Optimise one start (see :class:`Stepper`)."""
    return Stepper(problem, settings).run(0, z0, **kw)


def start_points(pmap, n: int, *, sampler: str = "lhs", seed: int = 0, spread: float = 0.5,
                 z_start=None) -> np.ndarray:
    """``(n, p)`` start vectors: the first is ``z_start`` (default nominal), then samples."""
    z0 = pmap.z0() if z_start is None else np.asarray(z_start, float)
    if n < 1:
        raise ValueError("multistart.n must be >= 1")
    out = [z0]
    if n > 1:
        rng = np.random.default_rng(seed)
        ranges = pmap.bounds_z()
        if sampler == "lhs":
            from scipy.stats import qmc

            u = qmc.LatinHypercube(d=pmap.size, seed=rng).random(n - 1)
            for row in u:
                z = np.empty(pmap.size)
                for i, (ui, r) in enumerate(zip(row, ranges)):
                    z[i] = (r[0] + (r[1] - r[0]) * ui) if r is not None else (
                        z0[i] + spread * (2 * ui - 1))
                out.append(z)
        elif sampler == "prior":
            sds = []
            for g in pmap.groups:
                sd = g.prior_sd if (g.prior_sd is not None and g.transform == "log"
                                    and g.bounds is None) else None
                sds += [sd] * g.size
            for _ in range(n - 1):
                z = z0.copy()
                for i, (sd, r) in enumerate(zip(sds, ranges)):
                    if sd is not None:
                        z[i] = z0[i] + sd * rng.standard_normal()
                    elif r is not None:
                        z[i] = rng.uniform(*r)
                    else:
                        z[i] = z0[i] + spread * rng.uniform(-1, 1)
                out.append(z)
        else:
            raise ValueError(f"multistart.sampler: {sampler!r} is not 'lhs' or 'prior'")
    return np.stack(out)


def run_multistart(problem, starts: np.ndarray, settings: OptimizerSettings, *,
                   checkpoint: str | Path | None = None, fingerprint: str = "",
                   progress: bool = True, log=None) -> list[StartResult]:
    """Run every start (resuming from ``checkpoint`` when it matches ``fingerprint``).

    The checkpoint (JSON, written atomically after every step) holds the finished starts and, for
    the current start, its loss history, counters and the full optimiser state (LM damping and
    Jacobian, BFGS Hessian estimate, optax state; :func:`_pack`). A resumed run therefore continues
    the interrupted start exactly where the last checkpoint left it: interrupted + resumed gives
    the same steps, history and optimum as an uninterrupted run. A checkpoint without the state
    (older format) restarts the start from its last iterate and says so in the start's message.

    Progress: a bar on a terminal; otherwise (log file, pipe) one ``log`` line per step.
    """
    stepper = Stepper(problem, settings)
    done: list[StartResult] = []
    resume = None
    ck = Path(checkpoint) if checkpoint is not None else None
    if ck is not None and ck.exists():
        try:
            data = json.loads(ck.read_text())
        except ValueError:
            raise ValueError(f"{ck}: unreadable checkpoint (not JSON); remove it to start the fit "
                             "afresh") from None
        if data.get("fingerprint") != fingerprint:
            raise ValueError(f"{ck}: checkpoint of a different fit configuration; remove it or use "
                             "another --out")
        done = [StartResult(**d) for d in data.get("finished", [])]
        resume = data.get("current")
        if log:
            log(f"resuming: {len(done)} finished start(s)"
                + (f", start {resume['start']} from step {resume['step']}" if resume is not None
                   else ""))

    def save(current):
        if ck is not None:
            write_json(ck, {"fingerprint": fingerprint, "finished": [d.to_dict() for d in done],
                            "current": current})

    bar = None
    show = None
    if progress:
        if sys.stderr.isatty():
            from tqdm.auto import tqdm

            bar = tqdm(total=settings.max_steps * (len(starts) - len(done)), desc="fit", unit="step",
                       file=sys.stderr)
            if resume is not None:
                bar.update(int(resume["step"]))

            def show(k, step, value):
                bar.set_postfix(start=k, step=step, loss=f"{value:.4g}")
                bar.update(1)
        elif log is not None:
            def show(k, step, value):
                log(f"start {k + 1}/{len(starts)} step {step}/{settings.max_steps}: loss {value:.6g}")

    try:
        for k in range(len(done), len(starts)):
            z0 = starts[k]
            this = resume if (resume is not None and resume.get("start") == k) else None
            z_init = np.asarray(this["z"], float) if this is not None else z0
            res = stepper.run(k, z_init, progress=show, resume=this,
                              checkpoint=lambda k_, snap: save(snap))
            res.z0 = np.asarray(z0, float).tolist()
            done.append(res)
            save(None)
            if log:
                log(f"start {k}: loss {res.loss0:.5g} -> {res.loss:.5g} in {res.steps} steps "
                    f"({res.message}, {res.wall_s:.1f} s)")
    finally:
        if bar is not None:
            bar.close()
    return done


def best_of(results: list[StartResult]) -> StartResult:
    finite = [r for r in results if math.isfinite(r.loss)]
    if not finite:
        raise RuntimeError("every start of the fit failed (non-finite loss)")
    return min(finite, key=lambda r: r.loss)
