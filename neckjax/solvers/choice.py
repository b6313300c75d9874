"""Named solver choices of :func:`neckjax.simulate`, the CLI (``--solver``) and the TOML files.

Each name is a (solver, step-size controller) pair tuned on the head-neck model
(``benchmarks/bench_simulate.py``, ``benchmarks/results/simulate.md``):

* ``"rodas5p"`` (default): :class:`~neckjax.solvers.Rodas5P` with the second-order structure of the
  model (10×10 / 18×18 linear systems instead of 18×18 / 34×34), PID control. Linearly implicit: no
  Newton iteration, so steps are limited by accuracy alone.
* ``"rodas5p-batch"``: the same with the element-wise (vmap-friendly) LU, for populations.
* ``"rodas4"``: :class:`~neckjax.solvers.Rodas4`, 6 stages, order 4(3).
* ``"kvaerno5"``: diffrax ``Kvaerno5`` (ESDIRK) with ``VeryChord(kappa=0.5)`` Newton iterations and step
  growth up to 5×. diffrax's default chord test (kappa = 1e-2) rejects >95 % of the failed steps of the
  neck model for Newton non-convergence, not for accuracy (issue #10).
* ``"kvaerno5-diffrax"``: diffrax's defaults (kappa 1e-2, growth 2×), the solver neckjax shipped before.

A diffrax solver instance may be passed instead of a name; it then gets the PID controller of
``"kvaerno5-diffrax"`` unless a ``stepsize_controller`` is given.
"""

from __future__ import annotations

from neckjax.core import loop_kernels

SOLVERS = ("rodas5p", "rodas5p-batch", "rodas4", "kvaerno5", "kvaerno5-diffrax")
DEFAULT_SOLVER = "rodas5p"


def __getattr__(name: str):
    # ``Rodas``: the base class of the Rodas (Rosenbrock) solvers; an instance of this family gets
    # the Rodas step-size controller. Imported on first use, with diffrax (neckjax.solvers)
    if name == "Rodas":
        from neckjax.solvers.rosenbrock import Rodas

        return Rodas
    raise AttributeError(f"module 'neckjax.solvers.choice' has no attribute {name!r}")


def check_solver_name(name: str) -> str:
    if name not in SOLVERS:
        raise ValueError(f"unknown solver {name!r}; expected one of {SOLVERS} or a diffrax solver")
    return name


def make_solver(name: str, n_coords: int):
    """The diffrax solver for ``name``; ``n_coords`` is the number of generalized coordinates."""
    import diffrax

    from neckjax.solvers.rosenbrock import Rodas4, Rodas5P

    check_solver_name(name)
    # in-graph elimination instead of LAPACK where the step loop is one kernel (core.loop_kernels)
    ls = "unrolled" if loop_kernels.in_graph() else "lapack"
    if name == "rodas5p":
        return Rodas5P(second_order=n_coords, linear_solver=ls)
    if name == "rodas5p-batch":
        return Rodas5P(second_order=n_coords, linear_solver="unrolled")
    if name == "rodas4":
        return Rodas4(second_order=n_coords, linear_solver=ls)
    if name == "kvaerno5":
        return diffrax.Kvaerno5(
            root_finder=diffrax.with_stepsize_controller_tols(diffrax.VeryChord)(kappa=0.5)
        )
    return diffrax.Kvaerno5()


def make_controller(name: str | None, rtol: float, atol: float, kinks=None):
    """PID step-size control for ``name`` (``None``: a user-supplied solver), stepping onto ``kinks``."""
    import diffrax

    if name in ("rodas5p", "rodas5p-batch", "rodas4"):
        # no Newton failures to guard against: larger growth, a little less proportional action
        ctrl = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.2, icoeff=0.5, factormax=10.0)
    elif name == "kvaerno5":
        ctrl = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.3, icoeff=0.4, factormax=5.0)
    else:
        ctrl = diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=0.3, icoeff=0.4, factormax=2.0)
    if kinks is not None and kinks.shape[0]:
        ctrl = diffrax.ClipStepSizeController(ctrl, jump_ts=kinks)
    return ctrl


def sensitivity_solver(name: str | None, model: str):
    """The solver for forward-mode Jacobians (fits): for the Rodas names, the same method with the
    tangents propagated through a frozen W = I/(hγ) − J (no second derivatives of the field; 3.45
    plain solves for 4 parameters instead of 4.1, measured 2026-12-16, and agreeing with the exact discrete tangents to
    ~1e-4 relative on the rear case at rtol 1e-5). Other names are returned unchanged."""
    from neckjax.model.dynamics import n_coords

    name = DEFAULT_SOLVER if name is None else name
    if not isinstance(name, str) or not name.startswith("rodas"):
        return name
    solver = make_solver(name, n_coords(model))
    return type(solver)(second_order=solver.second_order, linear_solver=solver.linear_solver,
                        frozen_jacobian_tangents=True)
