"""Frustum CLI, TOML design files and absorber design (neckjax.frustum.design)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import neckjax  # noqa: F401  (float64)
from neckjax.cli.main import main
from neckjax.frustum import table_7_1
from neckjax.frustum.design import (
    evaluate,
    foam_density,
    maximise_sea,
    meet_mean_force,
    pareto_mask,
    pareto_sweep,
)
from neckjax.frustum.io import load_design

GOOD = """
[design]
t0 = 1.8
alpha = 3.0
R_top = 45.0
L = 130.0
sigma_y = 125.0
sigma_foam = 4.0
c_f = 0.2

[options]
max_folds = 8
"""


def test_toml_design_round_trip(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text(GOOD)
    d, o = load_design(p)
    ref = table_7_1(c_f=0.2)
    for f in ("t0", "alpha", "R_top", "L", "sigma_y", "sigma_foam", "c_f"):
        np.testing.assert_allclose(float(getattr(d, f)), float(getattr(ref, f)), rtol=1e-14)
    assert o.max_folds == 8


@pytest.mark.parametrize(
    "text, match",
    [
        (GOOD.replace("t0 = 1.8", ""), r"missing required key\(s\): t0 \[mm\]"),
        (GOOD.replace("c_f = 0.2", "cf = 0.2"), r"\[design\] unknown key\(s\) \['cf'\]"),
        (GOOD.replace("alpha = 3.0", 'alpha = "3"'), r"\[design\]\.alpha must be a finite number \[deg\]"),
        (GOOD.replace("alpha = 3.0", "alpha = 35.0"), r"\[design\].*alpha must lie in \[0, 30°\)"),
        (GOOD.replace("t0 = 1.8", "t0 = 50.0"), r"t0 must be smaller than R_top"),
        (GOOD.replace("sigma_foam = 4.0", "sigma_foam = -4.0"), r"sigma_foam must be >= 0 \[Pa\]"),
        (GOOD.replace("max_folds = 8", "max_folds = 8.5"), r"\[options\]\.max_folds must be an integer \[-\], got 8.5"),
        (GOOD.replace("max_folds = 8", "speed = 1"), r"\[options\] unknown key 'speed'"),
        (GOOD + "\n[extra]\na = 1\n", r"unknown section"),
        ("[design\n", r"invalid TOML"),
    ],
)
def test_bad_toml_names_file_and_key(tmp_path, text, match, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        load_design(p)
    assert str(p) in str(err.value)
    # the CLI reports the same error on one line with exit code 2, before any computation
    assert main(["frustum", "--design", str(p)]) == 2
    e = capsys.readouterr().err
    assert "neckjax frustum: error:" in e and str(p) in e


def test_missing_design_file(tmp_path, capsys):
    assert main(["frustum", "--design", str(tmp_path / "nope.toml")]) == 2
    assert "not found" in capsys.readouterr().err


def test_pareto_mask_and_foam_density():
    sea = np.array([1.0, 2.0, 3.0, 2.5, 0.5])
    peak = np.array([1.0, 2.0, 3.0, 3.5, 0.2])
    np.testing.assert_array_equal(pareto_mask(sea, peak), [True, True, True, False, True])
    np.testing.assert_allclose(float(foam_density(4e6)), 270.0)
    np.testing.assert_allclose(float(foam_density(4e6 * 8)), 270.0 * 4)  # ρ ∝ σ^(2/3)
    assert float(foam_density(0.0)) == 0.0


@pytest.mark.e2e
def test_frustum_cli_writes_summary_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["frustum", "--friction", "0.2", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    for n in ("summary.json", "folds.csv", "curve.csv", "force_displacement.png",
              "fig7_8_mean_force_fold_length_vs_m.png", "fig7_10_taper_angle.png",
              "fig7_8_mean_force_fold_length_vs_m.csv", "fig7_10_taper_angle.csv"):  # fmt: skip
        assert n in names, n
    assert not any(n.endswith(".tmp") for n in names)
    s = json.loads((out / "summary.json").read_text())
    assert s["design"]["c_f"] == pytest.approx(0.2)
    assert len(s["folds"]) >= 3 and s["indicators"]["CFE"] < 1
    table = s["friction_table_first_fold"]
    assert [r["case"] for r in table] == ["c_f=0", "c_f=0.1", "c_f=0.2", "c_f=0.3", "empty"]
    assert "TEA=" in capsys.readouterr().out


@pytest.mark.slow
def test_design_meet_target_mean_force_and_maximise_sea():
    base = table_7_1(c_f=0.2)
    f0 = float(evaluate(base).F_mean)
    d = meet_mean_force(base, 1.2 * f0, variable="t0")
    np.testing.assert_allclose(float(evaluate(d).F_mean), 1.2 * f0, rtol=1e-6)
    assert float(d.t0) > float(base.t0)
    with pytest.raises(ValueError, match="outside"):
        meet_mean_force(base, 1e7, variable="t0")

    limit = 0.9 * float(evaluate(base).F_peak)
    res = maximise_sea(base, peak_limit=limit, n_start=16, steps=15)
    assert res.feasible and float(res.indicators.F_peak) <= limit
    # the gradient stage never ends below the best feasible point of its start batch
    assert np.isfinite(res.start_SEA) and float(res.indicators.SEA) >= res.start_SEA
    with pytest.raises(ValueError, match="peak_limit"):
        maximise_sea(base)

    sweep = pareto_sweep(base, {"t0": np.array([1.4e-3, 1.8e-3]), "alpha": np.radians([0.0, 6.0])})
    assert sweep.pareto.sum() >= 1 and sweep.indicators.SEA.shape == (4,)
    # thicker walls absorb more energy per unit mass here (SEA grows with t0 at fixed alpha)
    sea = np.asarray(sweep.indicators.SEA).reshape(2, 2)
    assert np.all(sea[1] > sea[0])
