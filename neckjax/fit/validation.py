"""Out-of-sample checks of a fitted parameter set.

:func:`nbdl_subject_check`: the NBDL 15 g fit uses the mean T1 input of the 7 volunteers; this
simulates the fitted model on each volunteer's **own** T1 input (x/z acceleration and rotation,
:func:`neckjax.experiments.catalog.nbdl15g_subject_pulses`) and reports, per subject and channel, the
fraction of the window's samples that lie inside the mean ± 1 SD corridor
(:meth:`neckjax.experiments.corridor.Corridor.fraction_inside`), for head x and z relative to T1, the head
rotation in space and the neck angle (head relative to T1, ``head_rot_t1``).

For scale: the volunteers' own curves lie inside their ±1 SD corridor for 68-71 % of the 0-200 ms
samples on average (head x .70, z .68, rotation .71, neck angle .69; ``tests/test_experiments.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["nbdl_subject_check"]


CHANNELS = ("head_x", "head_z", "head_rot", "head_rot_t1")  #: head x/z rel. T1, head and neck angle


def nbdl_subject_check(params, *, channels=CHANNELS, window=(0.0, 0.2), dt: float = 0.002,
                       simulate=None, **options) -> list[dict]:
    """Rows ``{subject, channel, fraction_inside, ok}``, the fractions taken on the samples every
    ``dt`` [s] in ``window``.

    ``simulate(params, pulse)`` -> Response solves one subject; by default ``neckjax.simulate`` on
    the ``dt`` grid with ``options``. A caller may pass a solve it has already compiled (the fit's
    report responses, :meth:`~neckjax.fit.objective.DynamicProblem.report_response`): its save
    times must include the ``dt`` grid.
    """
    from neckjax.experiments import catalog as ex

    exp = ex.load("nbdl15g")
    ts = np.arange(int(round(window[1] / dt)) + 1) * dt
    if simulate is None:
        from neckjax.simulation.simulate import simulate as solve

        def simulate(p, pulse):
            return solve(p, pulse, ts=ts, throw=False, **options)

    rows = []
    for sid, pulse in ex.nbdl15g_subject_pulses().items():
        r = simulate(params, pulse)
        ok = bool(r.ok)
        k = _on_grid(np.asarray(r.t), ts)
        for name in channels:
            ch = exp.channel(name)
            t, y = ch.model_curve(r)
            t, y = t[k], y[k]
            m = t >= window[0]
            frac = ch.corridor.fraction_inside(t[m], y[m]) if ok else float("nan")
            rows.append({"subject": sid, "channel": name, "fraction_inside": frac, "ok": ok})
    return rows


def _on_grid(t, grid):
    """Indices of the times ``grid`` in the save times ``t`` (an error if one is missing)."""
    k = np.clip(np.searchsorted(t, grid - 1e-9), 0, t.size - 1)
    if not np.allclose(t[k], grid, rtol=0.0, atol=1e-9):
        raise ValueError(f"the subject solves' save times do not include the check grid "
                         f"({grid[0]:g} to {grid[-1]:g} s every {grid[1] - grid[0]:g} s)")
    return k
