"""Reverse mode on the forward pass's own step grid.

**Why.** ``diffrax.RecursiveCheckpointAdjoint`` keeps only some loop states and, in the backward
pass, recomputes the steps in between from the nearest checkpoint. That is exact only if a
recomputed step is bit for bit the step that ran forward. XLA does not promise it: the backward
pass compiles the step inside a different program (linearised, with other fusions and
constants), and its results differ in the last bits. For a fixed grid that is harmless
(round-off). With adaptive steps it is not: the error estimate of an embedded pair is a
difference of nearly equal numbers (‖e‖ ≈ rtol·‖y‖), so last-bit noise in y becomes a relative
noise of ε‖y‖/‖e‖ in ‖e‖ (about 1e-10 at rtol 1e-6, 1e-7 at rtol 1e-9); the PI controller
integrates it into the step sizes, and the recomputed trajectory drifts away from the forward one
(measured on ``rear-32kmh``: step sizes apart by 2e-10 after one recomputed step, 3e-7 after ten).
The backward pass then pulls the cotangents back along steps that never ran, with states that do
not meet the checkpoints: a gradient off by 1e-6 at rtol 1e-6 over 100 ms and by tens of percent
on long, tight solves, and changing with ``max_steps`` (which sets the checkpoint count). The
Rosenbrock step itself is a pure function of (t₀, t₁, y₀, args); the state it lacks is the step
size decision, which the controller recomputes from noisy inputs.

**What.** :func:`diffeqsolve_on_forward_grid` runs the adaptive solve once, forward and without
derivatives, recording the accepted step times; its reverse-mode rule re-runs the solve on exactly
those times (:class:`ReplaySteps`, no step-size decisions) under the user's adjoint and pulls the
cotangents back through that. The gradient is then the exact derivative of the discrete map that
produced the outputs (with the step sizes held fixed, as diffrax's controllers already treat them:
their step factors carry no gradient), whatever the checkpoint count. Cost: the forward pass is
the plain solve (no checkpoint bookkeeping); the backward pass is the usual recompute-and-pull-back
on one fewer rejected step than before. Forward mode is untouched.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = ["ReplaySteps", "diffeqsolve_on_forward_grid", "replay_controller"]


class ReplaySteps(diffrax.AbstractStepSizeController):
    """Step exactly onto the recorded times ``grid`` (t₀, then the time each accepted step left
    the solve at [s]; entries after t₁ are ignored). Every step is accepted.

    Around a jump J diffrax's ``ClipStepSizeController`` ends a step at prevbefore(J) and starts
    the next at nextafter(J), and records the latter; :func:`replay_controller` therefore keeps
    the original clip around this controller, so the replayed steps end where the original ones
    did, bit for bit.
    """

    grid: jax.Array

    def wrap(self, direction):
        if isinstance(direction, int) and direction != 1:
            raise ValueError("ReplaySteps replays forward-time solves only")
        return self

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        del terms, t0, t1, y0, dt0, args, func, error_order
        return self.grid[1], jnp.asarray(2)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, state):
        del t0, y0, y1_candidate, args, y_error, error_order
        i = jnp.minimum(state, self.grid.shape[0] - 1)
        return True, t1, self.grid[i], False, state + 1, diffrax.RESULTS.successful


def replay_controller(controller, grid):
    """``controller`` with its step-size decisions replaced by the recorded ``grid``; a
    ``ClipStepSizeController`` keeps its jump and step times (see :class:`ReplaySteps`)."""
    if isinstance(controller, diffrax.ClipStepSizeController):
        return eqx.tree_at(lambda c: c.controller, controller, ReplaySteps(grid))
    return ReplaySteps(grid)


def _no_output(t, y, args):
    del y, args
    return jnp.zeros((), jnp.result_type(t))


def _solve(diff, solver, t0, t1, dt0, controller, adjoint, max_steps, throw, record: bool):
    term, y0, ts = diff
    saveat = [diffrax.SubSaveAt(ts=ts)]
    if record:  # the accepted steps' times (nothing else saved)
        saveat.append(diffrax.SubSaveAt(steps=True, fn=_no_output))
    return diffrax.diffeqsolve(
        term, solver, t0=t0, t1=t1, dt0=dt0, y0=y0, saveat=diffrax.SaveAt(subs=saveat),
        stepsize_controller=controller, adjoint=adjoint, max_steps=max_steps, throw=throw,
    )  # fmt: skip


@eqx.filter_custom_vjp
def diffeqsolve_on_forward_grid(
    diff, solver, t0, t1, dt0, *, stepsize_controller, adjoint, max_steps, throw
):
    """``diffrax.diffeqsolve(term, solver, t0, t1, dt0, y0, SaveAt(ts=ts), ...)`` with
    ``diff = (term, y0, ts)``, whose reverse mode re-runs the forward pass's steps (module doc).

    Returns ``(ys, result, stats)``. ``adjoint`` must be a ``RecursiveCheckpointAdjoint`` (it is
    used in the backward pass); ``throw`` applies to the forward solve. Jump times at or before
    ``t0`` must be left out of the controller: a rejected first step there moves the start to
    nextafter(t0), which the recorded grid cannot show.
    """
    sol = _solve(diff, solver, t0, t1, dt0, stepsize_controller, adjoint, max_steps, throw, False)
    return sol.ys[0], sol.result, sol.stats


@diffeqsolve_on_forward_grid.def_fwd
def _forward(perturbed, diff, solver, t0, t1, dt0, *, stepsize_controller, adjoint, max_steps,
             throw):  # fmt: skip
    del perturbed
    sol = _solve(diff, solver, t0, t1, dt0, stepsize_controller, adjoint, max_steps, throw, True)
    steps = sol.ts[1]  # accepted step ends (after any jump bump), +inf after the last
    grid = jnp.concatenate([jnp.reshape(jnp.asarray(t0, steps.dtype), (1,)), steps])
    return (sol.ys[0], sol.result, sol.stats), grid


@diffeqsolve_on_forward_grid.def_bwd
def _backward(grid, grad_out, perturbed, diff, solver, t0, t1, dt0, *, stepsize_controller,
              adjoint, max_steps, throw):  # fmt: skip
    del perturbed, dt0, throw
    grad_ys = grad_out[0]
    if grad_ys is None:
        return jax.tree_util.tree_map(lambda _: None, diff)
    replayed = replay_controller(stepsize_controller, grid)
    _, vjp = eqx.filter_vjp(
        lambda d: _solve(d, solver, t0, t1, None, replayed, adjoint, max_steps, False, False).ys[0],
        diff,
    )
    (grad_diff,) = vjp(grad_ys)
    return grad_diff
