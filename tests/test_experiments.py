"""Named experiments reproduce documented facts of the data; corridors; rating hook-up."""

import os
from pathlib import Path

import numpy as np
import pytest

from neckjax.experiments import catalog as E
from neckjax.experiments.corridor import Corridor, plot_vs_corridor
from neckjax.io.arcgen import read_response_curves
from neckjax.io.datasets import fetch

G0 = 9.80665
MIRROR = Path(os.environ.get("NECKJAX_DATA_MIRROR", "NECKJAX_DATA_MIRROR-unset"))  # conftest.py


@pytest.fixture(scope="module")
def nbdl():
    return E.load("nbdl15g")


def test_nbdl_documented_facts(nbdl):
    ch = nbdl.channel("head_rot")
    assert len(ch.subjects) == 7 and ch.subject_ids == (
        "1635", "1636", "1637", "1638", "1639", "1641", "1644")
    # head rotation peak 85.8 +- 5.4 deg (flexion; negative in the model frame) near 165 ms
    peaks = [-np.rad2deg(y.min()) for _, y in ch.subjects]
    assert np.mean(peaks) == pytest.approx(85.8, abs=1.0)
    t_peak = [t[np.argmin(y)] for t, y in ch.subjects]
    assert np.mean(t_peak) == pytest.approx(0.165, abs=0.005)
    mean = ch.corridor.center
    assert -np.rad2deg(mean.min()) == pytest.approx(86, abs=1.5)
    assert ch.corridor.t[np.argmin(mean)] == pytest.approx(0.165, abs=0.01)


def test_nbdl_t1_acceleration_minimum():
    # "T1 x acceleration -32.0 +- 4.6 g": the mean of the 7 subjects' minima
    s = read_response_curves(fetch("nbdl-frontal-15g", "NBDL 15g Frontal - T1 XAccel.mat"),
                             y_scale=G0)
    assert len(s) == 7
    assert np.mean([y.min() for y in s.y]) / G0 == pytest.approx(-32.0, abs=0.3)


def test_nbdl_input_pulse(nbdl):
    p = nbdl.pulse
    t, ax, az = p.samples()["t"], p.samples()["ax"], p.samples()["az"]
    assert p.has_rotation
    assert np.allclose(np.diff(t), 1e-4)  # 10 kHz after resampling
    assert ax.min() / G0 == pytest.approx(-29.1, abs=0.3)  # point-wise mean, CFC 60
    assert np.trapezoid(ax, t) == pytest.approx(-17.0, abs=0.2)  # Δv ~ 17 m/s (frontal)
    raw = read_response_curves(fetch("nbdl-frontal-15g", "NBDL 15g Frontal - T1 ZAccel.mat"))
    raw_mean = np.mean([np.interp(t, ti, yi) for ti, yi in zip(raw.t, raw.y)], axis=0) * G0
    # the input is the CFC 60 filtered mean of the subjects, so its peak is lower
    from neckjax.experiments.signal import cfc_filter

    want = cfc_filter(raw_mean, 60, dt=1e-4)
    np.testing.assert_allclose(az, want - want[0], atol=0.05 * G0)
    assert np.abs(az).max() < np.abs(raw_mean).max()
    theta = np.rad2deg(p.samples()["theta"])
    assert theta.min() == pytest.approx(-21.8, abs=0.5)  # T1 flexes ~22 deg
    assert nbdl.window == (0.0, 0.2)


def test_nbdl_frame_and_neck_angle(nbdl):
    hx, hz, hr, nk = (nbdl.channel(c).corridor for c in ("head_x", "head_z", "head_rot",
                                                         "head_rot_t1"))
    i = np.searchsorted(hx.t, 0.15)
    assert hx.center[i] > 0.1 and hz.center[i] < -0.05  # head forward and down [m]
    assert nk.center[np.searchsorted(nk.t, 0.165)] < hr.center[np.searchsorted(hr.t, 0.165)] * 0.5
    assert np.all(hr.lower <= hr.upper)


def test_nbdl_volunteers_inside_their_own_corridor(nbdl):
    """Scale of the per-volunteer target (neckjax.fit.validation): a volunteer's own curve lies
    inside the mean +- 1 SD corridor of the 7 for a fraction of the 0-200 ms samples near the
    normal 68 % (measured: x .70, z .68, rotation .71, neck angle .69)."""
    ts = np.arange(0.0, 0.2 + 1e-9, 0.002)
    for name in ("head_x", "head_z", "head_rot", "head_rot_t1"):
        ch = nbdl.channel(name)
        assert len(ch.subjects) == 7, name
        frac = [ch.corridor.fraction_inside(ts, np.interp(ts, t, y)) for t, y in ch.subjects]
        assert 0.6 < np.mean(frac) < 0.8, (name, frac)
        assert min(frac) < 0.5 < max(frac), (name, frac)  # some volunteers are mostly outside


def test_stemper_documented_facts():
    e = E.load("stemper2004-1.8")
    t, ax = e.pulse.samples()["t"], e.pulse.samples()["ax"]
    sel = t <= 0.2
    assert np.trapezoid(ax[sel], t[sel]) == pytest.approx(1.83, abs=0.01)
    assert ax.max() == pytest.approx(27.0, abs=0.6) and t[np.argmax(ax)] == pytest.approx(0.038, abs=0.002)
    assert set(e.channels) == {"head_rot_t1", "head_x", "phi_C2-C3", "phi_C3-C4", "phi_C4-C5",
                               "phi_C5-C6", "phi_C6-C7"}
    assert e.channel("phi_C2-C3").index == 5 and e.channel("phi_C6-C7").index == 1
    ang = e.channel("head_rot_t1").corridor
    assert np.rad2deg(ang.upper.max()) > 40  # extension
    assert e.channel("head_x").corridor.lower.min() < -0.04  # retraction, rearward [m]
    assert e.window[1] == pytest.approx(0.1265, abs=0.001)


def test_kang_documented_facts():
    fr = E.load("kang2018-frontal")
    t, ax = fr.pulse.samples()["t"], fr.pulse.samples()["ax"]
    # raw pulse 11.3 g at 28 ms (CFC 60 lowers the digitised peak slightly); frontal = -x
    assert -ax.min() / G0 == pytest.approx(11.3, abs=0.15)
    assert t[np.argmin(ax)] == pytest.approx(0.028, abs=0.001)
    assert np.trapezoid(ax, t) == pytest.approx(-3.16, abs=0.02)
    rot = fr.channel("head_rot").corridor
    assert np.rad2deg(rot.lower.min()) < -60  # the head flexes
    lat = E.load("kang2018-lateral")
    assert lat.pulse.samples()["ax"].max() / G0 == pytest.approx(11.3, abs=0.15)
    ch = lat.channel("head_rot")
    assert len(ch.subjects) == 2 and lat.plane == "frontal"
    assert np.rad2deg(max(y.max() for _, y in ch.subjects)) == pytest.approx(66.0, abs=1.0)


def test_unknown_experiment():
    with pytest.raises(ValueError, match="unknown experiment 'x'"):
        E.load("x")


# ---- corridors ----------------------------------------------------------------------------------
def test_corridor_constructors():
    t = np.linspace(0, 1, 11)
    c = Corridor.from_mean_sd(t, np.sin(t), 0.1 * np.ones_like(t), k=2)
    np.testing.assert_allclose(c.upper - c.lower, 0.4)
    env = Corridor.envelope(t, np.stack([t, 2 * t, 0.5 * t]))
    np.testing.assert_allclose(env.upper, 2 * t)
    np.testing.assert_allclose(env.center, 3.5 * t / 3)
    # a rectangle outline from 0 to 1 between y = -1 and y = 2
    pol = Corridor.from_polygon([0, 0.5, 1, 1, 0.5, 0], [-1, -1, -1, 2, 2, 2], n=5)
    np.testing.assert_allclose(pol.lower, -1)
    np.testing.assert_allclose(pol.upper, 2)
    assert pol.fraction_inside([0.1, 0.5, 0.9], [0, 3, 1]) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="lower bound exceeds"):
        Corridor(t, t + 1, t)


def test_plot_vs_corridor(tmp_path):
    import matplotlib.pyplot as plt

    t = np.linspace(0, 0.2, 50)
    c = Corridor.from_mean_sd(t, np.sin(10 * t), 0.1 + 0 * t)
    fig, ax = plt.subplots()
    plot_vs_corridor(ax, c, [("model", t, np.sin(10 * t) + 0.05)], subjects=[(t, np.sin(10 * t))],
                     ylabel="y", scale=2.0)
    labels = [x.get_text() for x in ax.get_legend().get_texts()]
    assert "model" in labels and "mean ± 1 SD" in labels
    plt.close(fig)


def test_rate_against_corridor_centre(nbdl):
    # a "response" equal to the corridor mean rates 1.0 on that channel
    class R:
        pass

    ch = nbdl.channel("head_rot")
    r = R()
    r.t = ch.corridor.t
    r.head_rot = ch.corridor.center
    s = E.rate(nbdl, r, channels=["head_rot"])["head_rot"]
    assert s.total == pytest.approx(1.0)


@pytest.mark.e2e
def test_cli_rate_kang_frontal(tmp_path, capsys):
    import json

    from neckjax.cli.main import main

    out = tmp_path / "rate"
    assert main(["rate", "--experiment", "kang2018-frontal", "--law", "thesis", "--out", str(out)]) == 0
    scores = json.loads((out / "scores.json").read_text())["scores"]
    assert set(scores) == {"head_rot", "oc_my"}
    for s in scores.values():
        assert 0.0 <= s["total"] <= 1.0
        assert s["total"] == pytest.approx(0.4 * s["corridor"] + 0.2 * (s["phase"] + s["magnitude"]
                                                                         + s["slope"]))
    assert (out / "scores.csv").read_text().startswith("channel,response_field,total,")
    assert (out / "head_rot.png").stat().st_size > 1000
    assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries
