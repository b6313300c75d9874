"""Reverse-mode gradients through the default solver, with the backward pass recomputing steps.

``RecursiveCheckpointAdjoint(checkpoints=4)`` forces the backward pass to recompute almost every
step from a few saved states, which is where adaptive solves went wrong: recomputed steps are not
bit-identical to the forward ones (XLA compiles them inside another program), the step-size
controller amplified that last-bit noise, and the pulled-back trajectory was not the one that ran
(``neckjax.solvers.stored_steps``). Each check compares reverse mode with forward mode (the exact
derivative of the same discrete map: agreement ~1e-12) and with central differences.

Reverse mode is called eagerly (``jax.grad`` outside ``jit``), as users and the README call it:
the forward and backward passes are then separate executables, the case that drifted most.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj
from neckjax.metrics import injury
from neckjax.solvers import Rodas4, Rodas5P
from neckjax.solvers.stored_steps import diffeqsolve_on_forward_grid

CASE = nj.builtin("rear-32kmh")
P0 = nj.default_params(CASE.plane)
RECOMPUTE = diffrax.RecursiveCheckpointAdjoint(checkpoints=4)


def agreement(rtol):
    """Reverse vs forward mode, relative. Each is the derivative of the discrete map on the step
    grid its own program chose, and two programs choose grids apart by last-bit noise amplified by
    the controller, so the two agree to the solve's tolerance, not to round-off: measured on the
    rear case (100 ms) 3e-7 at rtol 1e-6 (8e-13 when both programs happen to pick the same grid)
    and 3e-9 at rtol 1e-9. Before the fix reverse mode was off by 1.6-58 % at rtol 1e-9."""
    return 1e-4 if rtol >= 1e-6 else 1e-6


def _kinematics_loss(resp):
    """A scalar touching every output a fit or criterion uses [SI, weighted to O(1)]."""
    return (
        jnp.sum(resp.head_x**2) * 1e2 + jnp.sum(resp.head_rot**2)
        + jnp.sum(resp.oc_my**2) * 1e-4 + jnp.sum(resp.oc_fz**2) * 1e-6
    )  # fmt: skip


def _sim(p, adjoint, *, t_end=0.1, rtol=1e-6, solver="rodas5p", model="1dof", muscles="none",
         max_steps=16384, pulse=CASE.pulse):  # fmt: skip
    return nj.simulate(p, pulse, t_end=t_end, n_save=51, rtol=rtol, atol=rtol * 1e-2,
                       adjoint=adjoint, solver=solver, model=model, muscles=muscles,
                       max_steps=max_steps)  # fmt: skip


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _directions(p, n):
    """``n`` random directions through every leaf: relative (x·r) plus 1e-3·r where x = 0."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        out.append(jax.tree_util.tree_map(
            lambda x: jnp.asarray(rng.standard_normal(np.shape(x)))
            * jnp.where(x == 0, 1e-3, jnp.asarray(x, float)), p))  # fmt: skip
    return out


def _dot(a, b):
    return sum(float(jnp.vdot(x, y)) for x, y in
               zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))  # fmt: skip


def _every_leaf_check(p, *, fd_rtol=1e-10, **kw):
    """Reverse mode (recomputing) vs forward mode (jvp) vs central differences of a tight solve,
    along random directions that move every leaf of ``p`` at once."""
    loss = lambda q, adj, **o: _kinematics_loss(_sim(q, adj, **{**kw, **o}))  # noqa: E731
    g_rev = jax.grad(lambda q: loss(q, RECOMPUTE))(p)
    for leaf in jax.tree_util.tree_leaves(g_rev):
        assert np.all(np.isfinite(np.asarray(leaf)))
    fwd_loss = jax.jit(lambda q, v: jax.jvp(lambda r: loss(r, diffrax.ForwardMode()), (q,), (v,))[1])
    tight = jax.jit(lambda q: loss(q, None, rtol=fd_rtol))
    h = 1e-4
    for v in _directions(p, 2):
        rev, fwd = _dot(g_rev, v), float(fwd_loss(p, v))
        assert abs(rev - fwd) <= agreement(kw.get("rtol", 1e-6)) * abs(fwd), (rev, fwd)
        plus = jax.tree_util.tree_map(lambda x, d: x + h * d, p, v)
        minus = jax.tree_util.tree_map(lambda x, d: x - h * d, p, v)
        fd = (float(tight(plus)) - float(tight(minus))) / (2 * h)
        # the derivative of the rtol-1e-6 discrete map against the true derivative (tight solve)
        assert abs(rev - fd) <= 1e-3 * abs(fd), (rev, fd)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_reverse_mode_recomputing_steps_equals_forward_mode_for_every_leaf():
    _every_leaf_check(P0)


@pytest.mark.slow
@pytest.mark.parametrize(
    "kw",
    [
        dict(solver="rodas4"),
        dict(model="2dof", t_end=0.06),
        dict(muscles="reflex", t_end=0.08),
        dict(rtol=1e-9, t_end=0.06),
    ],
    ids=["rodas4", "2dof", "reflex", "rtol1e-9"],
)
def test_reverse_mode_recomputing_steps_equals_forward_mode_other_solvers_and_models(kw):
    _every_leaf_check(P0, **kw)


@pytest.mark.slow  # 70-160 s each on 2 workers; the unfixed solver failed at rtol 1e-9 (IV-NIC 8 %)
@pytest.mark.parametrize("rtol", [1e-6, 1e-9])
def test_criterion_gradients_recomputing_steps_match_forward_mode_and_differences(rtol):
    """NIC, Nij, Nkm, IV-NIC w.r.t. log c_rot (the issue's case, on a shorter window)."""

    def crit(logc, adjoint, tol=rtol):
        p = eqx.tree_at(lambda q: q.c_rot, P0, P0.c_rot * jnp.exp(logc))
        c = injury.criteria(_sim(p, adjoint, rtol=tol, t_end=0.12), temperature=0.01)
        return jnp.stack([c[n] for n in ("NIC", "Nij", "Nkm", "IVNIC")])

    rev = jax.jacrev(lambda x: crit(x, RECOMPUTE))(0.0)
    fwd = jax.jacfwd(lambda x: crit(x, diffrax.ForwardMode()))(0.0)
    h = 1e-4  # central differences of a tight solve (at rtol 1e-6 their own grids move: 0.4 %)
    fd = (np.asarray(crit(h, None, 1e-10)) - np.asarray(crit(-h, None, 1e-10))) / (2 * h)
    for i in range(4):
        assert abs(rev[i] - fwd[i]) <= agreement(rtol) * abs(fwd[i]) + 1e-12, (i, rev, fwd)
        # measured 2e-5 (Nij) at rtol 1e-6 and 1e-9
        assert abs(rev[i] - fd[i]) <= 2e-4 * abs(fd[i]) + 1e-9, (i, rev, fd)


@pytest.mark.slow
def test_reverse_mode_does_not_depend_on_max_steps_or_checkpoints():
    def g(adjoint, max_steps):
        return jax.grad(
            lambda x: _kinematics_loss(_sim(eqx.tree_at(lambda q: q.c_rot, P0, P0.c_rot * x),
                                            adjoint, max_steps=max_steps))  # fmt: skip
        )(1.0)

    ref = g(diffrax.RecursiveCheckpointAdjoint(checkpoints=20000), 20000)
    for adjoint, ms in [(None, 200000), (diffrax.RecursiveCheckpointAdjoint(checkpoints=2), 4096)]:
        assert abs(g(adjoint, ms) - ref) <= 1e-9 * abs(ref), (adjoint, ms)  # same grid: round-off


@pytest.mark.parametrize("solver", [
    Rodas5P(second_order=8),
    pytest.param(Rodas4(second_order=8), marks=pytest.mark.slow),  # the fast tier's 10 min
], ids=["rodas5p", "rodas4"])
def test_stored_steps_are_the_steps_that_ran(solver):
    """The backward pass differentiates the stored steps: stepping again from each stored state
    over its stored interval reproduces the next stored state (to round-off: another program), and
    the dense output on those steps gives the saved outputs (``neckjax.solvers.stored_steps``)."""
    from neckjax.model.dynamics import HeadNeck, initial_state
    from neckjax.solvers.choice import make_controller

    field = HeadNeck(P0, CASE.pulse)
    term, y0 = diffrax.ODETerm(field), initial_state("1dof")
    ts = jnp.linspace(0.0, 0.1, 41)
    kinks = CASE.pulse.kinks[CASE.pulse.kinks > 0]  # as simulate: none at t0
    ctrl = make_controller("rodas5p", 1e-6, 1e-8, kinks)

    @jax.jit
    def run():
        (ys, result, stats), (grid, ys_steps) = diffeqsolve_on_forward_grid.fn_fwd(
            (False, False, False), (term, y0, ts), solver, 0.0, 0.1, 1e-5,
            stepsize_controller=ctrl, adjoint=diffrax.RecursiveCheckpointAdjoint(),
            max_steps=4096, throw=False,
        )  # fmt: skip
        n = stats["num_accepted_steps"]
        k = jnp.arange(grid.shape[0] - 1)
        ok = k < n
        a, b = jnp.where(ok, grid[:-1], 0.0), jnp.where(ok, grid[1:], 1e-6)

        def one(a, b, y):
            y1, _, dense, _, _ = solver.step(term, a, b, y, None, None, False)
            return y1, dense["k"]

        y_next, dense = jax.vmap(one)(a, b, jnp.where(ok[:, None], ys_steps[:-1], y0))
        owner = jnp.clip(jnp.searchsorted(grid[1:], ts, side="left"), 0, n - 1)
        interp = jax.vmap(lambda t, i: solver.interpolation_cls(
            t0=grid[i], t1=grid[i + 1], y0=ys_steps[i], y1=ys_steps[i + 1], k=dense[i]
        ).evaluate(t))(ts, owner)  # fmt: skip
        return ys, interp, y_next, ys_steps[1:], ok, n, grid

    ys, interp, y_next, stored, ok, n, grid = run()
    ok = np.asarray(ok)
    assert int(n) > 50 and np.all(np.isfinite(np.asarray(grid)[: int(n) + 1]))
    assert np.all(np.isinf(np.asarray(grid)[int(n) + 1 :]))
    scale = np.max(np.abs(np.asarray(stored)[ok]), axis=0) + 1e-12
    step_err = np.max(np.abs(np.asarray(y_next)[ok] - np.asarray(stored)[ok]) / scale)
    assert step_err < 1e-12, step_err
    out_err = np.max(np.abs(np.asarray(interp) - np.asarray(ys)) / scale)
    assert out_err < 1e-12, out_err


def test_reverse_mode_with_respect_to_the_save_times_is_refused():
    """The stored-step adjoint gives the save times no cotangent, so asking for one raises."""
    from neckjax.model.dynamics import HeadNeck, initial_state
    from neckjax.solvers.choice import make_controller

    term, y0 = diffrax.ODETerm(HeadNeck(P0, CASE.pulse)), initial_state("1dof")
    ctrl = make_controller("rodas5p", 1e-6, 1e-8, CASE.pulse.kinks[CASE.pulse.kinks > 0])

    def last(t_end):
        ys, _, _ = diffeqsolve_on_forward_grid(
            (term, y0, jnp.linspace(0.0, t_end, 5)), Rodas5P(second_order=8), 0.0, 0.02, 1e-5,
            stepsize_controller=ctrl, adjoint=diffrax.RecursiveCheckpointAdjoint(),
            max_steps=4096, throw=False,
        )  # fmt: skip
        return ys[-1, 0]

    with pytest.raises(NotImplementedError, match="save times"):
        jax.grad(last)(0.02)
