"""Named experiments: a measured T1 input pulse bundled with target channels and a time window.

An :class:`Experiment` holds

* ``pulse``: a :class:`~neckjax.simulation.pulse.Pulse` in SI and the model frame (x forward, z up, rotation
  + extension): T1 x/z acceleration resampled to 10 kHz and SAE J211 CFC 60 filtered
  (:func:`neckjax.experiments.signal.cfc_filter`), and the T1 rotation where it was measured (NBDL; also
  CFC 60 filtered, because the simulator differentiates it twice through a spline);
* ``channels``: target :class:`Channel` s, each naming the :class:`~neckjax.simulation.simulate.Response` field
  it is compared with, a :class:`~neckjax.experiments.corridor.Corridor` (mean ± SD, digitised polygon or
  subject envelope) and the per-subject curves where available;
* ``window``: the time interval [s] in which the data are trusted and rated.

Every experiment is defined by an experiment file (TOML, :mod:`neckjax.experiments.files`); the
four named ones (:func:`load`, :data:`NAMES`) are the files ``experiments/*.toml`` shipped with
the package (``neckjax/_experiments`` in a wheel):

``nbdl15g``
    NBDL 15 g frontal volunteers (7 subjects, ARCGen .mat). Input: point-wise mean T1 x/z
    acceleration and T1 rotation (+ flexion in the file, flipped). Targets: head displacement
    relative to T1 (lab axes; the files' Head X/ZDisp are already relative to T1), head rotation,
    head rotation relative to T1 (neck angle). Mean ± 1 SD from the point-wise files (the neck angle
    from the per-subject differences). Window 0-200 ms (double-integrated displacements drift
    later). Frame inferred from the numbers (dataset notes).
``stemper2004-1.8``
    Stemper 2004 rear impact, 1.8 m/s, PMHS head-neck complexes with T1 on the mini-sled (no T1
    rotation). Input: the SAFER ``*DEFINE_CURVE`` pulse (ms vs mm/ms²). Targets: head-T1 angle,
    head retraction relative to T1 (rearward −), segmental angles C2-C3 … C6-C7 (extension +),
    digitised corridor polygons. Window 0-126 ms (the corridors' extent).
``kang2018-frontal`` / ``kang2018-lateral``
    Kang 2018 head-neck PMHS on a mini-sled, the SAFER pulse (raw g vs ms, the file's SFO and
    OFFA ignored). Frontal: T1 a_x = −pulse (BC_front applies it with −1; the head flexes), targets
    head rotation and upper-neck My corridors (polygons; SAE J211 My, + flexion, as ``oc_my``).
    Lateral (frontal-plane model, model x = subject's right): T1 a_x = +pulse; target head lateral
    rotation of PMHS 1 and 2 (J211 rot_x, right ear down +) mapped to the model's sense
    (−rot_x), corridor = envelope of the two. Window 0-200 ms.
"""

from __future__ import annotations

import math

import numpy as np

from neckjax.experiments.files import Channel, Experiment  # the types live with their reader

__all__ = ["Channel", "Experiment", "NAMES", "load", "rate", "simulate_experiment",
           "nbdl15g_subject_pulses", "builtin_file"]

NAMES = ("nbdl15g", "stemper2004-1.8", "kang2018-frontal", "kang2018-lateral")

G0 = 9.80665
DEG = math.pi / 180.0
PULSE_DT = 1e-4  #: input resampling step [s] (10 kHz) before CFC filtering
PULSE_CFC = 60


# ---- loading ------------------------------------------------------------------------------------
def _filtered_pulse(t, ax, az=None, theta=None, *, name, source, t_max=None):
    """Resample onto a 10 kHz grid from 0 [s], CFC 60 filter, zero at t = 0, build a Pulse
    (:func:`neckjax.experiments.files.prepare_pulse` with the built-in experiments' settings)."""
    from neckjax.experiments.files import prepare_pulse

    return prepare_pulse(t, ax, az, theta, name=name, source=source, dt=PULSE_DT, cfc=PULSE_CFC,
                         zero_offset="first", t_end=t_max)


def nbdl15g_subject_pulses() -> dict[str, object]:
    """Each NBDL 15 g volunteer's own T1 input ``{subject id: Pulse}`` (same frame and CFC 60
    filtering as the mean input of :func:`load` ``("nbdl15g")``)."""
    from neckjax.io.arcgen import read_response_curves
    from neckjax.io.datasets import fetch

    ds = "nbdl-frontal-15g"
    conv = {"T1 XAccel": G0, "T1 ZAccel": G0, "T1 YrotDisp": -DEG}
    curves = {ch: read_response_curves(fetch(ds, f"NBDL 15g Frontal - {ch}.mat"), y_scale=f)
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


def builtin_file(name: str):
    """Path of the shipped experiment file of a built-in experiment (``experiments/NAME.toml``)."""
    from neckjax.core.resources import shipped_dir

    if name not in NAMES:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(NAMES)}")
    d = shipped_dir("experiments")
    if d is None or not (d / f"{name}.toml").is_file():
        raise FileNotFoundError(f"shipped experiment file {name}.toml not found (installation "
                                "without neckjax/_experiments?)")
    return d / f"{name}.toml"


def load(name: str) -> Experiment:
    """A built-in experiment by name (:data:`NAMES`), or an experiment file (``.toml`` path).

    Both are read by :func:`neckjax.experiments.files.load_experiment_file`; the data come through
    :mod:`neckjax.io.datasets` (``"dataset:..."`` files) or from paths beside the file.
    """
    from pathlib import Path

    from neckjax.experiments.files import load_experiment_file

    name = str(name)
    if name in NAMES:
        return load_experiment_file(builtin_file(name))
    if name.endswith(".toml") or Path(name).is_file():
        return load_experiment_file(name)
    raise ValueError(f"unknown experiment {name!r}; known: {', '.join(NAMES)} (or an experiment "
                     "file, FILE.toml)")


# ---- simulation and rating -----------------------------------------------------------------------
def simulate_experiment(exp: Experiment, params=None, *, dt_save: float = 5e-4, **options):
    """Simulate the experiment's input with :func:`neckjax.simulate` over its window.

    ``params`` defaults to the thesis default parameters of the experiment's plane; ``options`` go
    to ``simulate`` (``config=RunConfig(...)``, or ``model``, ``law``, ``limits``, ...; unset
    options take the :class:`~neckjax.simulation.config.RunConfig` defaults).
    """
    from neckjax.model.params import default_params
    from neckjax.simulation.simulate import simulate

    if params is None:
        params = default_params(exp.plane)
    t0, t1 = exp.window
    ts = np.arange(int(round((t1 - t0) / dt_save)) + 1) * dt_save + t0
    ts = ts[ts <= t1 + 1e-12]
    return simulate(params, exp.pulse, t_end=float(ts[-1]), ts=ts, **options)


def rate(exp: Experiment, response, channels=None) -> dict:
    """ISO/TS 18571 rating of a Response against each channel's corridor centre curve.

    Returns ``{channel: Rating}``; the evaluation interval is the experiment window intersected with
    the corridor's and the response's time ranges, and, when the experiment's rating rule says
    ``until = "F x reference peak"`` (``rating_until = F``), ended at F times the time of the
    reference (corridor centre) curve's largest absolute value, as the SAFER validation notebooks
    do.
    """
    from neckjax.metrics.rating import iso18571

    out = {}
    for name in channels or exp.channels:
        ch = exp.channel(name)
        t, y = ch.model_curve(response)
        c = ch.corridor
        t0 = max(exp.window[0], c.t[0], t[0])
        t1 = min(exp.window[1], c.t[-1], t[-1])
        if exp.rating_until is not None:
            t1 = min(t1, exp.rating_until * float(c.t[int(np.argmax(np.abs(c.mid)))]))
        out[name] = iso18571(c.t, c.mid, t, y, t_window=(t0, t1))
    return out
