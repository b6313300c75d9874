"""ODE solvers for the head-neck model: linearly implicit Rosenbrock (Rodas) methods inside diffrax,
and the named solver choices of :func:`neckjax.simulate` (see :mod:`neckjax.solvers.choice`).

The solver classes are imported on first use (``neckjax.solvers.Rodas5P``): importing diffrax takes
~0.4 s, which a process that only loads a compiled solve (:mod:`neckjax.core.executables`) never
needs."""

_LAZY = ("Rodas4", "Rodas5P", "RodasInterpolation")


def __getattr__(name: str):
    if name in _LAZY:
        from neckjax.solvers import rosenbrock

        return getattr(rosenbrock, name)
    raise AttributeError(f"module 'neckjax.solvers' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
