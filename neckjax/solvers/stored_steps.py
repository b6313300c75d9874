"""Reverse mode through an adaptive Rodas solve: the discrete adjoint on the stored steps.

**Why not diffrax's ``RecursiveCheckpointAdjoint``.** It keeps a few loop states and recomputes
the steps in between in the backward pass, step-size decisions included. A recomputed step is not
bit for bit the step that ran forward (XLA compiles it inside another program), and the embedded
error estimate is a difference of nearly equal numbers (‖e‖ ≈ rtol·‖y‖), so last-bit noise in y
becomes a relative noise of ε‖y‖/‖e‖ in ‖e‖ that the PI controller integrates into the step
sizes: the recomputed trajectory drifted from the one that ran (rear 32 km/h: step sizes apart by
2e-10 after one recomputed step, 3e-7 after ten) and gradients were off by up to 58 % on tight
200 ms solves, changing with ``max_steps``. Replaying the recorded step times under that adjoint
(this module's first form) fixed the values but kept its cost: tracing and compiling the
checkpointed loop's linearisation took ~99 % of a gradient check's time.

**What.** :func:`diffeqsolve_on_forward_grid` runs the adaptive solve once, forward and without
derivatives. Its reverse-mode rule (``docs/validation.md``, "Reverse mode on the stored steps"):

1. the forward pass also stores the accepted steps: their end times t_k and states y_k
   (``max_steps`` × n_y floats; 2.4 MB for the 1-DOF neck at the default 16384);
2. the cotangent of each saved output y(τ_j) = I(θ_j; y_k, y_{k+1}, w_k) goes to the step k that
   holds τ_j (t_k < τ_j ≤ t_{k+1}, θ_j = (τ_j − t_k)/(t_{k+1} − t_k)); the dense output I is linear
   in (y_k, y_{k+1}, w_k), so the cotangents are summed per step before the loop;
3. one loop from the last step to the first pulls the cotangent back through
   (y_{k+1}, w_k) = Φ(t_k, t_{k+1}, y_k; θ) with the VJP of one Rodas step, and sums the
   parameter cotangents.

The gradient is the exact derivative of the discrete map that produced the outputs, with the step
sizes held fixed (diffrax's controllers treat them so too: their step factors carry no gradient),
whatever ``max_steps`` or the adjoint's checkpoint count. Nothing is recomputed from checkpoints;
each step is evaluated once more inside its VJP. The save times themselves get no cotangent
(``simulate`` fixes them by ``t_end`` and ``n_save``); differentiating with respect to them raises.

Around a jump J diffrax's ``ClipStepSizeController`` ends a step at prevbefore(J) and records
nextafter(J) as its end: the step pulled back here is then 2 ulp of time longer than the one that
ran, a relative change of ~1e-16 in its derivative.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = ["diffeqsolve_on_forward_grid", "pull_back_steps"]

_DENSE_ROWS = 3  # RodasInterpolation.k: w_1, w_2, w_3


def _state(t, y, args):
    del t, args
    return y


def _solve(diff, solver, t0, t1, dt0, controller, adjoint, max_steps, throw, record: bool):
    term, y0, ts = diff
    saveat = [diffrax.SubSaveAt(ts=ts)]
    if record:  # the accepted steps' end times and states
        saveat.append(diffrax.SubSaveAt(steps=True, fn=_state))
    return diffrax.diffeqsolve(
        term, solver, t0=t0, t1=t1, dt0=dt0, y0=y0, saveat=diffrax.SaveAt(subs=saveat),
        stepsize_controller=controller, adjoint=adjoint, max_steps=max_steps, throw=throw,
    )  # fmt: skip


@eqx.filter_custom_vjp
def diffeqsolve_on_forward_grid(
    diff, solver, t0, t1, dt0, *, stepsize_controller, adjoint, max_steps, throw
):
    """``diffrax.diffeqsolve(term, solver, t0, t1, dt0, y0, SaveAt(ts=ts), ...)`` with
    ``diff = (term, y0, ts)``, whose reverse mode is the discrete adjoint on the stored steps
    (module doc).

    Returns ``(ys, result, stats)``. ``solver`` must be a Rodas solver (its step is a pure function
    of (t₀, t₁, y₀, term) and its dense output linear in its dense information). ``adjoint`` is the
    forward solve's (a ``RecursiveCheckpointAdjoint``; its checkpoints do not matter here);
    ``throw`` applies to the forward solve. Jump times at or before ``t0`` must be left out of the
    controller: a rejected first step there moves the start to nextafter(t0), which the stored
    steps cannot show.
    """
    sol = _solve(diff, solver, t0, t1, dt0, stepsize_controller, adjoint, max_steps, throw, False)
    return sol.ys[0], sol.result, sol.stats


@diffeqsolve_on_forward_grid.def_fwd
def _forward(perturbed, diff, solver, t0, t1, dt0, *, stepsize_controller, adjoint, max_steps,
             throw):  # fmt: skip
    if any(jax.tree_util.tree_leaves(perturbed[2])):
        raise NotImplementedError(
            "reverse mode with respect to the save times ts is not supported (simulate fixes them "
            "by t_end and n_save); use forward mode (adjoint=diffrax.ForwardMode()) for that"
        )
    sol = _solve(diff, solver, t0, t1, dt0, stepsize_controller, adjoint, max_steps, throw, True)
    ends, states = sol.ts[1], sol.ys[1]  # +inf after the last accepted step
    t_start = jnp.reshape(jnp.asarray(t0, ends.dtype), (1,))
    grid = jnp.concatenate([t_start, ends])
    ys_steps = jnp.concatenate([diff[1][None], states])
    return (sol.ys[0], sol.result, sol.stats), (grid, ys_steps)


def pull_back_steps(solver, term, grid, ys_steps, ts, grad_ys):
    """Cotangents of (term, y0) from the cotangents ``grad_ys`` of the outputs at ``ts``.

    ``grid`` (S+1,): t0 then the end times of the accepted steps, +inf after the last;
    ``ys_steps`` (S+1, n_y): y0 then the state after each step (module doc, steps 2 and 3).
    Returns ``(term_cotangent, y0_cotangent)``; the term's non-array leaves get ``None``.
    """
    ends = grid[1:]
    n_slots = ends.shape[0]
    n_steps = jnp.sum(jnp.isfinite(ends)).astype(jnp.int32)
    # the step holding each save time (t_k < τ ≤ t_{k+1}; τ = t0 falls in the first, at θ = 0)
    owner = jnp.clip(jnp.searchsorted(ends, ts, side="left"), 0, jnp.maximum(n_steps - 1, 0))
    t_a, t_b = grid[owner], grid[owner + 1]

    def dense_vjp(t, a, b, ybar):
        def interp(y0, y1, k):
            return solver.interpolation_cls(t0=a, t1=b, y0=y0, y1=y1, k=k).evaluate(t)

        zero = jnp.zeros_like(ybar)
        _, vjp = jax.vjp(interp, zero, zero, jnp.zeros((_DENSE_ROWS,) + ybar.shape, ybar.dtype))
        return vjp(ybar)  # exact: the dense output is linear in (y0, y1, k)

    g0, g1, gk = jax.vmap(dense_vjp)(ts, t_a, t_b, grad_ys)
    seg = lambda x: jax.ops.segment_sum(x, owner, num_segments=n_slots)  # noqa: E731
    g0, g1, gk = seg(g0), seg(g1), seg(gk)

    dyn, static = eqx.partition(term, eqx.is_inexact_array)

    def step_map(d, y, a, b):
        y1, _, dense, _, _ = solver.step(eqx.combine(d, static), a, b, y, None, None, False)
        return y1, dense["k"]

    def body(carry):
        k, ybar, dbar = carry
        _, vjp = jax.vjp(lambda d, y: step_map(d, y, grid[k], grid[k + 1]), dyn, ys_steps[k])
        d_k, y_k = vjp((ybar + g1[k], gk[k]))
        dbar = jax.tree_util.tree_map(jnp.add, dbar, d_k)
        return k - 1, y_k + g0[k], dbar

    zeros = jax.tree_util.tree_map(jnp.zeros_like, dyn)
    init = (n_steps - 1, jnp.zeros_like(ys_steps[0]), zeros)
    _, y0_bar, dyn_bar = jax.lax.while_loop(lambda c: c[0] >= 0, body, init)
    return dyn_bar, y0_bar


@diffeqsolve_on_forward_grid.def_bwd
def _backward(residuals, grad_out, perturbed, diff, solver, t0, t1, dt0, *, stepsize_controller,
              adjoint, max_steps, throw):  # fmt: skip
    del perturbed, t0, t1, dt0, stepsize_controller, adjoint, max_steps, throw
    grid, ys_steps = residuals
    term, _, ts = diff
    grad_ys = grad_out[0]
    if grad_ys is None:
        return jax.tree_util.tree_map(lambda _: None, diff)
    term_bar, y0_bar = pull_back_steps(solver, term, grid, ys_steps, ts, grad_ys)
    return term_bar, y0_bar, None
