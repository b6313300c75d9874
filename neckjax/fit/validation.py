"""Out-of-sample checks of a fitted parameter set.

:func:`nbdl_subject_check`: the NBDL 15 g fit uses the mean T1 input of the 7 volunteers; this
simulates the fitted model on each volunteer's **own** T1 input (x/z acceleration and rotation,
:func:`neckjax.experiments.nbdl15g_subject_pulses`) and reports, per subject and channel, the
fraction of the window's samples that lie inside the mean ± 1 SD corridor
(:meth:`neckjax.corridor.Corridor.fraction_inside`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["nbdl_subject_check"]


def nbdl_subject_check(params, *, channels=("head_x", "head_z", "head_rot"), window=(0.0, 0.2),
                       dt: float = 0.002, **options) -> list[dict]:
    """Rows ``{subject, channel, fraction_inside, ok}`` (``options`` go to ``neckjax.simulate``)."""
    import neckjax
    from neckjax import experiments as ex

    exp = ex.load("nbdl15g")
    ts = np.arange(int(round(window[1] / dt)) + 1) * dt
    rows = []
    for sid, pulse in ex.nbdl15g_subject_pulses().items():
        r = neckjax.simulate(params, pulse, ts=ts, throw=False, **options)
        ok = bool(r.ok)
        for name in channels:
            ch = exp.channel(name)
            t, y = ch.model_curve(r)
            m = t >= window[0]
            frac = ch.corridor.fraction_inside(t[m], y[m]) if ok else float("nan")
            rows.append({"subject": sid, "channel": name, "fraction_inside": frac, "ok": ok})
    return rows
