"""Peak values of a :class:`~neckjax.simulation.simulate.Response` as the thesis reports them.

The thesis tables give peak head displacements and rotation over the **primary excursion**: from
t = 0 to the first sign change of the head rotation after it has exceeded 2° (``docs/model.md`` §5);
rear runs rebound into flexion after ~190 ms and the rebound is not part of the reported peak.
"""

from __future__ import annotations

import numpy as np

PRIMARY_THRESHOLD = np.deg2rad(2.0)


def primary_excursion(t, rot, threshold: float = PRIMARY_THRESHOLD) -> int:
    """Index one past the end of the primary excursion of ``rot`` [rad] (the whole record if none)."""
    rot = np.asarray(rot)
    above = np.flatnonzero(np.abs(rot) > threshold)
    if above.size == 0:
        return rot.size
    i0 = above[0]
    sign = np.sign(rot[i0])
    back = np.flatnonzero(np.sign(rot[i0:]) == -sign)
    return rot.size if back.size == 0 else int(i0 + back[0])


def _peak(t, x, end):
    seg = np.asarray(x)[:end]
    i = int(np.argmax(np.abs(seg)))
    return float(seg[i]), float(np.asarray(t)[i])


def peak_summary(resp, *, window: str = "primary") -> dict[str, dict[str, float]]:
    """Signed peak (largest magnitude) and its time [s] of the main head channels.

    ``window="primary"`` restricts to the primary excursion, ``"all"`` uses the whole record.
    """
    t = np.asarray(resp.t)
    end = primary_excursion(t, resp.head_rot) if window == "primary" else t.size
    channels = {
        "head_x_m": resp.head_x, "head_z_m": resp.head_z, "head_rot_rad": resp.head_rot,
        "head_x_t1_m": resp.head_x_t1, "head_z_t1_m": resp.head_z_t1,
        "head_rot_t1_rad": resp.head_rot_t1,
        "oc_fx_N": resp.oc_fx, "oc_fz_N": resp.oc_fz, "oc_my_Nm": resp.oc_my,
    }  # fmt: skip
    out = {}
    for name, x in channels.items():
        v, tv = _peak(t, x, end)
        out[name] = {"peak": v, "time_s": tv}
    phi = np.asarray(resp.phi)[:end]
    out["phi_max_rad"] = {"peak": phi.max(0).tolist(), "time_s": t[:end][phi.argmax(0)].tolist()}
    out["phi_min_rad"] = {"peak": phi.min(0).tolist(), "time_s": t[:end][phi.argmin(0)].tolist()}
    out["window_end_s"] = {"peak": float(t[end - 1]), "time_s": float(t[end - 1])}
    return out
