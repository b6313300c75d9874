"""Experiment files (experiments/*.toml, neckjax.experiments.files): the shipped files reproduce the
Python-built experiments exactly; loader guards reject mislabelled units and frames."""

import numpy as np
import pytest

import reference_experiments as ref
from neckjax.experiments import catalog as E


def _same_experiment(a, b):
    assert (a.name, a.plane, a.window, a.dataset) == (b.name, b.plane, b.window, b.dataset)
    assert a.pulse.has_rotation == b.pulse.has_rotation
    for f in ("t", "ax", "az", "theta", "spline", "kinks", "t_last"):
        np.testing.assert_array_equal(np.asarray(getattr(a.pulse, f)),
                                      np.asarray(getattr(b.pulse, f)), err_msg=f)
    assert list(a.channels) == list(b.channels)
    for name, ca in a.channels.items():
        cb = b.channels[name]
        assert (ca.response, ca.index, ca.unit, ca.plot_unit, ca.subject_ids) == (
            cb.response, cb.index, cb.unit, cb.plot_unit, cb.subject_ids), name
        assert ca.plot_scale == pytest.approx(cb.plot_scale, rel=1e-15)
        for f in ("t", "lower", "upper", "center"):
            np.testing.assert_array_equal(getattr(ca.corridor, f), getattr(cb.corridor, f),
                                          err_msg=f"{name}.{f}")
        assert (ca.corridor.kind, ca.corridor.k) == (cb.corridor.kind, cb.corridor.k)
        assert len(ca.subjects) == len(cb.subjects)
        for (ta, ya), (tb, yb) in zip(ca.subjects, cb.subjects):
            np.testing.assert_array_equal(ta, tb)
            np.testing.assert_array_equal(ya, yb)


@pytest.mark.parametrize("name", E.NAMES)
def test_shipped_file_reproduces_the_python_experiment(name):
    _same_experiment(E.load(name), ref._BUILDERS[name]())


# ---- bring your own experiment: CSV and ISO-MME, the same test --------------------------------
OWN = __import__("pathlib").Path(__file__).parent / "fixtures" / "own_test"


def test_own_csv_and_isomme_files_give_the_same_experiment():
    a = E.load(str(OWN / "own_csv.toml"))
    b = E.load(str(OWN / "own_isomme.toml"))
    assert a.rating_until == b.rating_until == 1.2
    np.testing.assert_array_equal(np.asarray(a.pulse.ax), np.asarray(b.pulse.ax))
    ca, cb = a.channels["head_rot"], b.channels["head_rot"]
    np.testing.assert_array_equal(ca.corridor.center, cb.corridor.center)
    np.testing.assert_array_equal(ca.corridor.upper, cb.corridor.upper)
    assert ca.subject_ids == ("S1", "S2", "S3")
    # J211 + flexion in the files; model + extension: the head flexes, so the mean goes negative
    assert ca.corridor.center.min() < np.radians(-60) and ca.corridor.center.max() < np.radians(1)
    # the input is -10 g (J211 x forward = model x), CFC 60 leaves the half-sine peak near 10 g
    assert np.asarray(a.pulse.ax).min() == pytest.approx(-10 * 9.80665, rel=0.02)


def test_rating_until_factor_of_reference_peak():
    """until = "1.2 x reference peak": the rating interval ends at 1.2 x the time of the
    reference's largest |value|; with a model curve equal to the reference the score is 1."""
    from types import SimpleNamespace

    exp = E.load(str(OWN / "own_csv.toml"))
    c = exp.channels["head_rot"].corridor
    t_peak = c.t[np.argmax(np.abs(c.mid))]
    r = SimpleNamespace(t=c.t, head_rot=c.mid)
    s = E.rate(exp, r)["head_rot"]
    assert s.total == pytest.approx(1.0, abs=1e-9)
    # a model that departs only after 1.2 x t_peak is not penalised
    late = np.where(c.t > 1.2 * t_peak + 2e-3, c.mid + np.radians(30), c.mid)
    assert E.rate(exp, SimpleNamespace(t=c.t, head_rot=late))["head_rot"].total == pytest.approx(
        1.0, abs=1e-9)
    import dataclasses

    fixed = dataclasses.replace(exp, rating_until=None)
    assert E.rate(fixed, SimpleNamespace(t=c.t, head_rot=late))["head_rot"].total < 0.99


# ---- guards: mislabelled units and frames fail loudly ------------------------------------------
_HEAD = """[experiment]
name = "x"
plane = "sagittal"
window = [0.0, 0.2]
[input]
dt = 1e-4
cfc = 60
zero_offset = "first"
ax = {{ file = "sled.csv", format = "csv", time_column = "time_ms", column = "t1_ax_g", time_unit = "ms", unit = "{ax_unit}", sign = 1, frame = "lab"{extra} }}
"""


def _csv(tmp_path, cols: dict):
    d = np.loadtxt(OWN / "sled.csv", delimiter=",", skiprows=2)
    t = d[:, 0]
    names = ["time_ms", "t1_ax_g", *cols]
    rows = [",".join(names)] + [",".join(f"{v:.9g}" for v in (t[i], d[i, 1], *(c[i] for c in
                                                                            cols.values())))
                                for i in range(len(t))]
    (tmp_path / "sled.csv").write_text("\n".join(rows) + "\n")
    return t, d


def _write(tmp_path, channel: str, ax_unit="g", extra=""):
    f = tmp_path / "exp.toml"
    f.write_text(_HEAD.format(ax_unit=ax_unit, extra=extra) + channel)
    return f


def _rot_channel(unit, col="rot"):
    return f"""[[channels]]
name = "head_rot"
response = "head_rot"
plot_unit = "deg"
corridor = {{ kind = "envelope" }}
[channels.subjects]
source = {{ file = "sled.csv", format = "csv", time_column = "time_ms", columns = ["{col}"], time_unit = "ms", unit = "{unit}", sign = -1, frame = "lab" }}
grid = {{ dt = 0.001, t_end = 0.2 }}
"""


def test_degrees_that_are_radians_fail(tmp_path):
    deg = np.loadtxt(OWN / "sled.csv", delimiter=",", skiprows=2)[:, 3]
    _csv(tmp_path, {"rot": np.radians(deg)})
    f = _write(tmp_path, _rot_channel("deg"))
    from neckjax.experiments.files import ExperimentFileError

    with pytest.raises(ExperimentFileError, match=r"sled\.csv.*channel rot.*'deg'.*radians"):
        E.load(str(f))
    f = _write(tmp_path, _rot_channel("rad"))  # declared right: loads, same as the degree file
    ch = E.load(str(f)).channels["head_rot"]
    np.testing.assert_allclose(ch.subjects[0][1], -np.radians(deg), atol=1e-9)


def test_wrong_quantity_unit_and_missing_sign(tmp_path):
    _csv(tmp_path, {"rot": np.zeros(201)})
    from neckjax.experiments.files import ExperimentFileError

    with pytest.raises(ExperimentFileError, match=r"exp\.toml: input\.ax\.unit: unknown "
                       r"acceleration unit 'deg'.*'g'"):
        E.load(str(_write(tmp_path, _rot_channel("rad"), ax_unit="deg")))
    f = _write(tmp_path, _rot_channel("rad"))
    f.write_text(f.read_text().replace("sign = -1, ", ""))
    with pytest.raises(ExperimentFileError, match=r"subjects\.source\.sign: missing"):
        E.load(str(f))


def test_formats_come_from_a_registry(tmp_path, monkeypatch):
    """An unknown format is an error listing the registered ones; a reader registered under a new
    name reads the sources of that format."""
    from neckjax.experiments.files import ExperimentFileError, formats

    monkeypatch.setattr(formats, "READERS", dict(formats.READERS))  # registrations stay local
    deg = np.loadtxt(OWN / "sled.csv", delimiter=",", skiprows=2)[:, 3]
    _csv(tmp_path, {"rot": np.radians(deg)})
    f = _write(tmp_path, _rot_channel("rad"))
    csv_rot = E.load(str(f)).channels["head_rot"].subjects[0][1]
    text = f.read_text()
    f.write_text(text.replace('format = "csv", time_column = "time_ms", columns',
                              'format = "halved", time_column = "time_ms", columns'))
    with pytest.raises(ExperimentFileError, match=r"subjects\.source\.format: unknown format 'halved'; "
                       r"one of \('csv', 'lsdyna', 'arcgen', 'arcgen-avg', 'safer', 'isomme'\)"):
        E.load(str(f))

    @formats.register("halved")
    def read_halved(source, path):
        raw = formats.read_csv(source, path)
        return formats.RawCurves(raw.ids, raw.t, [y / 2 for y in raw.y])

    assert formats.registered()[-1] == "halved"
    np.testing.assert_allclose(E.load(str(f)).channels["head_rot"].subjects[0][1], csv_rot / 2,
                               rtol=1e-15)


_DISP = """[[channels]]
name = "head_x"
response = "head_x"
plot_unit = "mm"
corridor = {{ kind = "envelope" }}
[channels.subjects]
source = {{ file = "sled.csv", format = "csv", time_column = "time_ms", columns = ["head_x"], time_unit = "ms", unit = "mm", sign = 1, frame = "{frame}" }}
grid = {{ dt = 0.001, t_end = 0.2 }}
{subtract}
"""


def test_sled_relative_displacement_declared_t1_relative_fails(tmp_path):
    from neckjax.experiments.files import ExperimentFileError

    t = np.arange(201) * 1e-3
    rel = 150.0 * np.sin(np.pi * t / 0.2) ** 2  # head rel. T1 [mm]
    t1 = 2000.0 * t ** 2 * 10  # T1 relative to the sled [mm]: 800 mm at 200 ms
    _csv(tmp_path, {"head_x": rel + t1, "t1_x": t1})
    with pytest.raises(ExperimentFileError, match=r"sled\.csv.*head_x.*frame 'T1'.*relative to "
                       r"the sled.*frame = 'sled'"):
        E.load(str(_write(tmp_path, _DISP.format(frame="T1", subtract=""))))
    with pytest.raises(ExperimentFileError, match=r"subtract.*needs the T1"):
        E.load(str(_write(tmp_path, _DISP.format(frame="sled", subtract=""))))
    sub = ('subtract = { file = "sled.csv", format = "csv", time_column = "time_ms", columns = '
           '["t1_x"], time_unit = "ms", unit = "mm", sign = 1, frame = "sled" }')
    ch = E.load(str(_write(tmp_path, _DISP.format(frame="sled", subtract=sub)))).channels["head_x"]
    np.testing.assert_allclose(ch.corridor.center, rel * 1e-3, atol=1e-9)


def test_isomme_header_unit_and_dimension_are_checked(tmp_path):
    import shutil

    from neckjax.experiments.files import ExperimentFileError

    shutil.copytree(OWN / "ISO01", tmp_path / "ISO01")
    text = (OWN / "own_isomme.toml").read_text()
    f = tmp_path / "e.toml"
    f.write_text(text.replace('unit = "g", sign = 1', 'unit = "m/s^2", sign = 1'))
    with pytest.raises(ExperimentFileError, match=r"input\.ax\.unit: declared 'm/s\^2' but "
                       r"channel '11THSP0100H3ACXD'.*ISO01\.001 is in 'g'"):
        E.load(str(f))
    f.write_text(text.replace('channel = "11THSP0100H3ACXD"', 'channel = "21HEAD0000H3ANYD"'))
    with pytest.raises(ExperimentFileError, match=r"measures AN \(angle\), expected a "
                       r"acceleration"):
        E.load(str(f))


@pytest.mark.e2e
def test_cli_rate_and_fit_an_experiment_file(tmp_path):
    """`neckjax rate --experiment FILE` and a fit file naming an experiment file, end to end
    (the README example). The subjects' mean is the thesis model, so the rating is ~1 and the
    fitted flexion stiffness stays near the thesis value."""
    import json

    from neckjax.cli.main import main

    out = tmp_path / "rate"
    assert main(["rate", "--experiment", str(OWN / "own_csv.toml"), "--out", str(out),
                 "--no-plots"]) == 0
    s = json.loads((out / "scores.json").read_text())
    assert s["experiment_file"].endswith("own_csv.toml") and s["rating_until"] == 1.2
    assert s["scores"]["head_rot"]["total"] > 0.98
    fit = tmp_path / "fit"
    assert main(["fit", str(OWN / "own_fit.toml"), "--out", str(fit), "--max-steps", "2",
                 "--no-progress"]) == 0
    vals = json.loads((fit / "params.json").read_text())
    assert vals["plane"] == "sagittal"
    import csv

    rows = {r["name"]: r for r in csv.DictReader((fit / "parameters.csv").open())}
    assert float(rows["A_flex[all]"]["fitted"]) == pytest.approx(1.0, abs=0.02)
    # the fitted params.json carries the fit's run settings: rating it again reproduces the fit's
    # "after" ISO/TS 18571 score (same model, law, limits, tolerances)
    assert json.loads((fit / "params.json").read_text())["run"]["rtol"] == 1e-6
    again = tmp_path / "again"
    assert main(["rate", "--experiment", str(OWN / "own_csv.toml"), "--params",
                 str(fit / "params.json"), "--out", str(again), "--no-plots"]) == 0
    after = next(csv.DictReader((fit / "rating.csv").open()))["iso18571_after"]
    total = json.loads((again / "scores.json").read_text())["scores"]["head_rot"]["total"]
    assert total == pytest.approx(float(after), rel=1e-9)


def test_nbdl_subject_pulses_unchanged():
    """The per-volunteer NBDL inputs (fit validation) go through the same pulse preparation."""
    new, old = E.nbdl15g_subject_pulses(), ref.nbdl15g_subject_pulses()
    assert list(new) == list(old)
    for sid in new:
        for f in ("t", "ax", "az", "theta", "spline"):
            np.testing.assert_array_equal(np.asarray(getattr(new[sid], f)),
                                          np.asarray(getattr(old[sid], f)), err_msg=f"{sid}.{f}")


def test_experiment_file_numbers_and_choices_use_the_schema_words(tmp_path):
    """The [input] and [experiment] checks name the file, the key, the expected value and unit in
    the words of every other configuration format (neckjax.core.schema)."""
    import re
    from pathlib import Path

    from neckjax.experiments.files import ExperimentFileError, load_experiment_file

    fixtures = Path(__file__).parent / "fixtures" / "own_test"
    good = (fixtures / "own_csv.toml").read_text()
    cases = [
        (re.sub(r"(?m)^dt = .*$", "dt = 0.5", good), r"input\.dt must be a finite number > 0 and "
         r"<= 0\.01 \[s\], got 0\.5"),
        (re.sub(r"(?m)^plane = .*$", 'plane = "axial"', good),
         r"experiment\.plane must be one of \['sagittal', 'frontal'\].*got 'axial'"),
        (re.sub(r'(?m)^zero_offset = .*$', 'zero_offset = "mean"', good),
         r"input\.zero_offset must be one of \['first', 'none'\].*got 'mean'"),
    ]
    for text, pattern in cases:
        assert text != good
        f = tmp_path / "exp.toml"
        f.write_text(text)
        (tmp_path / "sled.csv").write_bytes((fixtures / "sled.csv").read_bytes())
        with pytest.raises(ExperimentFileError, match=r"exp\.toml: " + pattern):
            load_experiment_file(f)
