"""The four built-in experiments as Python built them before experiment files (frozen copy).

tests/test_experiment_files.py checks that experiments/*.toml reproduce these objects exactly
(pulses, corridors, subject curves, windows) and hence today's ISO/TS 18571 scores. This is a
regression check only: the builders are neckjax's own earlier code, so agreement proves that
nothing changed, not that the experiments are right; tests/test_experiments.py checks them against
facts the papers and data sets document.
"""

import math

import numpy as np

from neckjax.experiments.corridor import Corridor
from neckjax.experiments.catalog import Channel, Experiment

G0 = 9.80665
DEG = math.pi / 180.0
PULSE_DT = 1e-4
PULSE_CFC = 60


# ---- helpers -------------------------------------------------------------------------------------
def _filtered_pulse(t, ax, az=None, theta=None, *, name, source, t_max=None):
    """Resample onto a 10 kHz grid from 0 [s], CFC 60 filter, build a Pulse."""
    from neckjax.simulation.pulse import Pulse
    from neckjax.experiments.signal import cfc_filter

    t = np.asarray(t, float)
    t_end = t[-1] if t_max is None else min(t[-1], t_max)
    grid = np.arange(int(np.floor(t_end / PULSE_DT + 1e-9)) + 1) * PULSE_DT

    def prep(y):
        return None if y is None else cfc_filter(np.interp(grid, t, y), PULSE_CFC, dt=PULSE_DT)

    ax_f, az_f, th_f = prep(ax), prep(az), prep(theta)
    # the data start at rest: keep the filtered input exactly zero at t = 0
    for a in (ax_f, az_f, th_f):
        if a is not None:
            a -= a[0]
    return Pulse.from_arrays(grid, ax_f, az_f, th_f, name=name, source=source)


def _fetch(dataset, name):
    from neckjax.io.datasets import fetch

    return fetch(dataset, name)


# ---- NBDL ----------------------------------------------------------------------------------------
def _nbdl() -> Experiment:
    from neckjax.io.arcgen import read_pointwise_avg, read_response_curves

    ds = "nbdl-frontal-15g"

    def files(ch):
        return (_fetch(ds, f"NBDL 15g Frontal - {ch}.mat"),
                _fetch(ds, f"NBDL 15g Frontal - {ch}_PointWiseAvg.mat"))

    # value factors into SI and the model frame: g -> m/s^2, mm -> m, deg (+flexion) -> rad (+ext.)
    conv = {"T1 XAccel": G0, "T1 ZAccel": G0, "T1 YrotDisp": -DEG, "Head XDisp": 1e-3,
            "Head ZDisp": 1e-3, "Head YrotDisp": -DEG}
    avg, subj = {}, {}
    for ch, f in conv.items():
        fc, fa = files(ch)
        subj[ch] = read_response_curves(fc, y_scale=f)
        avg[ch] = read_pointwise_avg(fa, y_scale=f)
    a = avg["T1 XAccel"]
    pulse = _filtered_pulse(
        a.t, a.mean, np.interp(a.t, avg["T1 ZAccel"].t, avg["T1 ZAccel"].mean),
        np.interp(a.t, avg["T1 YrotDisp"].t, avg["T1 YrotDisp"].mean),
        name="nbdl15g", source=str(files("T1 XAccel")[1]),
    )
    window = (0.0, 0.2)

    def from_avg(ch):
        s = avg[ch]
        return Corridor.from_mean_sd(s.t, s.mean, s.sd, k=1.0)

    def curves(ch):
        return tuple(zip(subj[ch].t, subj[ch].y))

    ids = subj["Head YrotDisp"].ids
    # neck angle = head rotation - T1 rotation, per subject, then mean +- sample SD
    grid = avg["Head YrotDisp"].t
    hr = subj["Head YrotDisp"].on_grid(grid)
    tr = subj["T1 YrotDisp"].on_grid(grid)
    neck = hr - tr
    neck_c = Corridor.from_mean_sd(grid, neck.mean(0), neck.std(0, ddof=1), k=1.0)
    mm, deg = 1e3, 1 / DEG
    chans = {
        "head_x": Channel("head_x", "head x rel. T1", "head_x", None, from_avg("Head XDisp"),
                          curves("Head XDisp"), ids, "m", mm, "mm",
                          "head point relative to T1, lab axes (which head point is not stated)"),
        "head_z": Channel("head_z", "head z rel. T1", "head_z", None, from_avg("Head ZDisp"),
                          curves("Head ZDisp"), ids, "m", mm, "mm",
                          "head point relative to T1, lab axes"),
        "head_rot": Channel("head_rot", "head rotation", "head_rot", None,
                            from_avg("Head YrotDisp"), curves("Head YrotDisp"), ids, "rad", deg,
                            "deg", "lab axes, + extension (file: + flexion)"),
        "head_rot_t1": Channel("head_rot_t1", "head rotation rel. T1 (neck angle)", "head_rot_t1",
                               None, neck_c, tuple((grid, y) for y in neck), ids, "rad", deg,
                               "deg", "head minus T1 rotation per subject"),
    }
    return Experiment(
        "nbdl15g", "NBDL 15 g frontal sled, 7 human volunteers", ds, "sagittal", pulse, window,
        chans, "Ewing & Thomas (1972); Hartlen & Cronin (2022) doi:10.3389/fbioe.2022.843148",
        "Input: point-wise mean of 7 subjects, CFC 60; T1 rotation prescribed. "
        "Frame inferred from the numbers (x forward, z up, + flexion in the files).",
    )


def nbdl15g_subject_pulses() -> dict[str, object]:
    """Each NBDL 15 g volunteer's own T1 input ``{subject id: Pulse}`` (same frame and CFC 60
    filtering as the mean input of :func:`load` ``("nbdl15g")``)."""
    from neckjax.io.arcgen import read_response_curves

    ds = "nbdl-frontal-15g"
    conv = {"T1 XAccel": G0, "T1 ZAccel": G0, "T1 YrotDisp": -DEG}
    curves = {ch: read_response_curves(_fetch(ds, f"NBDL 15g Frontal - {ch}.mat"), y_scale=f)
              for ch, f in conv.items()}
    out = {}
    ax = curves["T1 XAccel"]
    for i, sid in enumerate(ax.ids):
        def of(ch):
            c = curves[ch]
            if sid not in c.ids:
                raise ValueError(f"NBDL subject {sid}: no {ch} curve")
            k = c.ids.index(sid)
            return np.interp(ax.t[i], c.t[k], c.y[k])

        out[sid] = _filtered_pulse(ax.t[i], ax.y[i], of("T1 ZAccel"), of("T1 YrotDisp"),
                                   name=f"nbdl15g-{sid}", source=ax.source)
    return out


# ---- Stemper -------------------------------------------------------------------------------------
_STEMPER_SEGMENTS = {"C23": ("C2-C3", 5), "C34": ("C3-C4", 4), "C45": ("C4-C5", 3),
                     "C56": ("C5-C6", 2), "C67": ("C6-C7", 1)}


def _stemper() -> Experiment:
    from neckjax.io.lsdyna import read_key_curves
    from neckjax.io.safer import read_safer_csv

    ds = "stemper2004-rear"
    key = _fetch(ds, "acceleration_pulse_1.8-nooff.key")
    (curve,) = read_key_curves(key).values()
    t, a = curve.x * 1e-3, curve.y * 1e3  # ms -> s, mm/ms^2 -> m/s^2
    keep = t >= 0.0
    pulse = _filtered_pulse(t[keep], a[keep], name="stemper2004-1.8", source=str(key), t_max=0.3)
    csv = _fetch(ds, "1.8ms.csv")
    series = read_safer_csv(csv)

    def corridor(key_, f):
        s = series[key_]
        return Corridor.from_polygon(s.x * 1e-3, s.y * f)

    deg = 1 / DEG
    chans = {
        "head_rot_t1": Channel("head_rot_t1", "head-T1 angle", "head_rot_t1", None,
                               corridor("HT1/angle", DEG), (), (), "rad", deg, "deg",
                               "extension +"),
        "head_x": Channel("head_x", "head retraction rel. T1", "head_x", None,
                          corridor("HT1/Retraction", 1e-3), (), (), "m", 1e3, "mm",
                          "rearward -; T1 does not rotate, so lab = T1 axes"),
    }
    for k, (seg, j) in _STEMPER_SEGMENTS.items():
        chans[f"phi_{seg}"] = Channel(f"phi_{seg}", f"{seg} segmental angle", "phi", j,
                                      corridor(f"{k}/corr", DEG), (), (), "rad", deg, "deg",
                                      "extension +")
    t1 = min(c.corridor.t[-1] for c in chans.values())
    return Experiment(
        "stemper2004-1.8", "Stemper 2004 rear impact 1.8 m/s, PMHS head-neck complexes", ds,
        "sagittal", pulse, (0.0, float(t1)), chans,
        "Stemper, Yoganandan & Pintar (2004) AAAM 48:149-163",
        "Corridors digitised and scaled to a 50th-percentile male by the SAFER HBM team.",
    )


# ---- Kang ----------------------------------------------------------------------------------------
def _kang_pulse(direction_sign: float, name: str):
    from neckjax.io.lsdyna import read_key_pulse

    key = _fetch("kang2018-headneck", "Kang-2018.key")
    raw = read_key_pulse(key, time_unit="ms", accel_unit="g", curve=1500, apply_scale=False)
    t, a = np.asarray(raw.t), np.asarray(raw.ax)
    keep = (t >= 0.0) & (t <= 0.2)
    return _filtered_pulse(t[keep], direction_sign * a[keep], name=name, source=str(key))


def _kang_frontal() -> Experiment:
    from neckjax.io.safer import read_safer_csv

    ds = "kang2018-headneck"
    pulse = _kang_pulse(-1.0, "kang2018-frontal")
    csv = _fetch(ds, "front.csv")
    s = read_safer_csv(csv)
    deg = 1 / DEG
    chans = {
        "head_rot": Channel("head_rot", "head sagittal rotation", "head_rot", None,
                            Corridor.from_polygon(s["rot_y"].x * 1e-3, s["rot_y"].y * DEG), (),
                            (), "rad", deg, "deg", "J211 rot_y; flexion negative in the file"),
        "oc_my": Channel("oc_my", "upper-neck My", "oc_my", None,
                         Corridor.from_polygon(s["mom_y"].x * 1e-3, s["mom_y"].y), (), (),
                         "N*m", 1.0, "N m",
                         "SAE J211 My (+ flexion). Peaks near 127 N m, large for an upper-neck "
                         "moment: the reference point may differ; treat with care."),
    }
    return Experiment(
        "kang2018-frontal", "Kang 2018 frontal, PMHS head-neck on a mini-sled", ds, "sagittal",
        pulse, (0.0, 0.2), chans, "Kang et al. (2018) IRCOBI IRC-18-21",
        "Pulse applied as -x (BC_front.key scale -1); corridors are digitised polygons.",
    )


def _kang_lateral() -> Experiment:
    from neckjax.io.safer import read_safer_csv

    ds = "kang2018-headneck"
    pulse = _kang_pulse(+1.0, "kang2018-lateral")
    csv = _fetch(ds, "side.csv")
    s = read_safer_csv(csv)
    grid = np.arange(0.0, 0.2 + 1e-12, 5e-4)
    curves = []
    for pm in ("1", "2"):
        c = s[f"rotx/{pm}"]
        curves.append((grid, np.interp(grid, c.x * 1e-3, -c.y * DEG)))
    env = Corridor.envelope(grid, np.stack([y for _, y in curves]))
    chans = {
        "head_rot": Channel("head_rot", "head lateral rotation", "head_rot", None, env,
                            tuple(curves), ("PMHS 1", "PMHS 2"), "rad", 1 / DEG, "deg",
                            "model sense = -J211 rot_x (head bends away from the T1 motion)"),
    }
    return Experiment(
        "kang2018-lateral", "Kang 2018 side impact, PMHS head-neck on a mini-sled (2 PMHS)", ds,
        "frontal", pulse, (0.0, 0.2), chans, "Kang et al. (2018) IRCOBI IRC-18-21",
        "Frontal-plane model; model x = subject's right, T1 a_x = +pulse. Only 2 subjects: the "
        "envelope is narrow and the mean is a 2-curve mean.",
    )


_BUILDERS = {"nbdl15g": _nbdl, "stemper2004-1.8": _stemper, "kang2018-frontal": _kang_frontal,
             "kang2018-lateral": _kang_lateral}


