"""One run configuration (neckjax.simulation.config.RunConfig) through every command: each field,
set away from its default, is recorded by the command, read back, applied again, and the re-run's
record equals the original's. Plus the bug that motivated it: an active-muscle fit re-rated from
its own params.json must give the fit's own ISO/TS 18571 scores. The batch formats' round trips
and the active fit compile several solvers each: they are ``e2e`` (CI's second tier)."""

from __future__ import annotations

import dataclasses
import json
import textwrap

import numpy as np
import pytest

import neckjax as nj
from neckjax.cli.main import main
from neckjax.simulation.config import FIELDS, RunConfig

#: a value away from the default for every field; loose tolerances keep the solves short
OTHER = {"model": "2dof", "law": "thesis", "limits": "stop", "gravity": True, "muscles": "reflex",
         "solver": "rodas4", "rtol": 1e-3, "atol": 1e-5, "dt0": 2e-5, "max_steps": 6000,
         "peak_dt": 0.0}


def _flags(values: dict) -> list[str]:
    out = []
    for k, v in values.items():
        flag = "--" + k.replace("_", "-")
        out += ([flag] if v is True else [f"--no-{k}"] if v is False else [flag, str(v)])
    return out


def _run(path):
    return json.loads(path.read_text())["run"]


def test_every_field_has_a_non_default_value_here():
    d = RunConfig()
    assert set(OTHER) == set(f.name for f in dataclasses.fields(RunConfig)) == set(FIELDS)
    for k, v in OTHER.items():
        assert getattr(d, k) != v, k
    assert RunConfig(**OTHER).to_record() == OTHER


def test_validation_names_field_type_and_unit():
    with pytest.raises(ValueError, match=r"RunConfig.rtol must be a finite number > 0 .*\[-\], got -1"):
        RunConfig(rtol=-1)
    with pytest.raises(ValueError, match=r"RunConfig.max_steps must be an integer >= 1 \[steps\]"):
        RunConfig(max_steps=2.5)
    with pytest.raises(ValueError, match=r"RunConfig.muscles must be one of \['none', 'reflex'\]"):
        RunConfig(muscles="active")
    with pytest.raises(ValueError, match=r"p.json: run.dt0 must be a finite number > 0"):
        RunConfig.from_record({"dt0": "1e-5"}, "p.json")


def test_simulate_keywords_and_config_agree():
    pulse = nj.builtin("rear-sled").pulse
    cfg = RunConfig(rtol=1e-4, atol=1e-6, law="thesis")
    a = nj.simulate(nj.sagittal(), pulse, t_end=0.05, n_save=11, config=cfg)
    b = nj.simulate(nj.sagittal(), pulse, t_end=0.05, n_save=11, rtol=1e-4, atol=1e-6, law="thesis")
    c = nj.simulate(nj.sagittal(), pulse, t_end=0.05, n_save=11, config=cfg.replace(law="camacho"),
                    law="thesis")  # a keyword overrides the config
    for r in (b, c):
        np.testing.assert_array_equal(np.asarray(a.head_rot), np.asarray(r.head_rot))


def test_old_run_block_loads_with_a_stated_default(tmp_path, capsys):
    p = tmp_path / "params.json"
    old = {"command": "fit", "source": "x.toml", "plane": "sagittal", "model": "1dof",
           "law": "thesis", "limits": "stop", "gravity": False, "solver": "rodas5p",
           "rtol": 1e-5, "atol": 1e-7, "max_steps": 8192}  # before muscles, dt0, peak_dt were recorded
    nj.save_params(nj.sagittal(), p, run=old)
    out = tmp_path / "sim"
    assert main(["simulate", "--case", "rear-sled", "--params", str(p), "--t-end", "0.05",
                 "--n-save", "11", "--out", str(out), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert f"{p}: run block has no 'muscles', 'dt0', 'peak_dt' (an older file)" in err
    assert "using muscles = 'none', dt0 = 1e-05, peak_dt = 2e-05" in err
    assert err.count("\n") == 2  # used + note
    run = _run(out / "summary.json")
    assert run["law"] == "thesis" and run["muscles"] == "none" and run["dt0"] == 1e-5
    assert run["peak_dt"] == 2e-5


# ---- write -> read -> re-run, command by command ---------------------------------------------
def test_simulate_records_and_reapplies_every_field(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    base = ["simulate", "--case", "rear-sled", "--t-end", "0.03", "--n-save", "7", "--no-plots"]
    assert main(base + _flags(OTHER) + ["--out", str(a)]) == 0
    first = _run(a / "summary.json")
    assert {k: first[k] for k in FIELDS} == OTHER
    capsys.readouterr()
    assert main(base + ["--params", str(a / "summary.json"), "--out", str(b)]) == 0
    assert "using the run settings of" in capsys.readouterr().err
    assert _run(b / "summary.json") == first | {"source": str(a / "summary.json")}
    np.testing.assert_array_equal(np.loadtxt(a / "timeseries.csv", delimiter=",", skiprows=1),
                                  np.loadtxt(b / "timeseries.csv", delimiter=",", skiprows=1))
    # a flag overrides the file, and says so
    assert main(base + ["--params", str(a / "summary.json"), "--rtol", "1e-4", "--out",
                        str(tmp_path / "c")]) == 0
    assert "--rtol 0.0001 overrides" in capsys.readouterr().err
    assert _run(tmp_path / "c" / "summary.json")["rtol"] == 1e-4


def _rate(tmp_path, name, params, extra=()):
    out = tmp_path / name
    assert main(["rate", "--experiment", "stemper2004-1.8", "--params", str(params),
                 "--no-plots", "--out", str(out), *extra]) == 0
    return json.loads((out / "scores.json").read_text())


def test_rate_records_and_reapplies_every_field(tmp_path):
    p = tmp_path / "params.json"
    nj.save_params(nj.sagittal(), p, run=RunConfig(**OTHER).to_record() | {"command": "test"})
    first = _rate(tmp_path, "a", p)
    assert {k: first["run"][k] for k in FIELDS} == OTHER
    again = tmp_path / "again.json"
    nj.save_params(nj.sagittal(), again, run=first["run"])
    second = _rate(tmp_path, "b", again)
    assert second["run"] | {"source": None} == first["run"] | {"source": None}
    assert second["scores"] == first["scores"]



#: the batch formats' values: every field away from its default, but cheap to compile and solve
CHEAP = dict(OTHER, model="1dof", muscles="none", max_steps=4000)


def _toml(values: dict, keys=None) -> str:
    return "\n".join(f"{k} = {json.dumps(v)}" for k, v in values.items() if keys is None or k in keys)


@pytest.mark.e2e  # a few minutes on 2 loaded CPUs (compiles)
def test_fit_records_every_field_and_simulate_reapplies_it(tmp_path, capsys):
    fit = tmp_path / "fit.toml"
    fit.write_text("[model]\nparams = \"sagittal\"\n" + _toml(CHEAP) + textwrap.dedent("""
        [[experiments]]
        name = "synthetic"
        source = "rear-sled"
        window = [0.0, 0.04]
        channels = { head_rot = 1.0 }
        truth = { c_rot = 0.8 }
        [[parameters]]
        name = "c_rot"
        [loss]
        dt = 0.004
        [optimizer]
        max_steps = 1
        [uncertainty]
        enabled = false
        """))
    out = tmp_path / "fit"
    assert main(["fit", str(fit), "--out", str(out), "--no-progress"]) == 0
    rec = _run(out / "params.json")
    assert {k: rec[k] for k in FIELDS} == CHEAP
    assert json.loads((out / "summary.json").read_text())["run"] == rec
    sim = tmp_path / "sim"
    assert main(["simulate", "--case", "rear-sled", "--params", str(out / "params.json"),
                 "--t-end", "0.03", "--n-save", "7", "--no-plots", "--out", str(sim)]) == 0
    assert _run(sim / "summary.json") == rec | {"command": "simulate",
                                                "source": str(out / "params.json")}
    # a flag overrides the file's [model] key, is reported, and is what the record says
    capsys.readouterr()
    assert main(["fit", str(fit), "--out", str(tmp_path / "fit2"), "--no-progress",
                 "--rtol", "2e-3"]) == 0
    assert "--rtol 0.002 overrides" in capsys.readouterr().err
    assert _run(tmp_path / "fit2" / "params.json") == rec | {"rtol": 2e-3}
    # design: a [neck] params file applies its run block, a [neck] key overrides it
    from neckjax.design.config import DEFAULT_CONFIG, load_config

    text = DEFAULT_CONFIG.read_text().replace('params = "sagittal"',
                                              f'params = "{out / "params.json"}"')
    design = tmp_path / "design.toml"
    design.write_text(text.replace("rtol = 1e-4\natol = 1e-6\n", ""))
    assert load_config(design).options.run == RunConfig(**CHEAP)
    design.write_text(text.replace("rtol = 1e-4", "rtol = 1e-4\nlaw = \"camacho\""))
    assert load_config(design).options.run == RunConfig(**CHEAP).replace(
        rtol=1e-4, atol=1e-6, law="camacho")


@pytest.mark.e2e  # a few minutes on 2 loaded CPUs (compiles)
def test_population_records_every_field_and_reapplies_it(tmp_path):
    model_keys = ("model", "law", "limits", "gravity", "muscles")

    def study(path, run):
        path.write_text(textwrap.dedent("""
            [study]
            n = 2
            chunk_size = 2
            [model]
            t_end = 0.05
            n_save = 11
            """) + _toml(run, model_keys) + textwrap.dedent("""
            [crash]
            duration_mean = 0.03
            duration_sd = 0.0
            duration_range = [0.02, 0.04]
            [solver]
            """) + _toml({k: v for k, v in run.items() if k not in model_keys}))
        return path

    args = ["--backend", "serial", "--no-progress", "--no-plots"]
    assert main(["population", str(study(tmp_path / "a.toml", CHEAP)), "--out",
                 str(tmp_path / "a"), *args]) == 0
    first = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert {k: first["run"][k] for k in FIELDS} == CHEAP
    again = {k: first["run"][k] for k in FIELDS}  # the record, written back as a study
    assert main(["population", str(study(tmp_path / "b.toml", again)), "--out",
                 str(tmp_path / "b"), *args]) == 0
    second = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert second["run"] | {"source": None} == first["run"] | {"source": None}
    import pandas as pd

    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "a" / "results.parquet"),
                                  pd.read_parquet(tmp_path / "b" / "results.parquet"))


@pytest.mark.e2e  # a few minutes on 2 loaded CPUs (compiles)
def test_sensitivity_records_every_field_and_reapplies_it(tmp_path):
    def run(path, values, out):
        path.write_text("[model]\n" + _toml(values) + "\n[gradients]\ncase = \"rear-sled\"\n"
                        "t_end = 0.04\ncriteria = [\"NIC\"]\n")
        assert main(["sensitivity", str(path), "--out", str(out), "--no-plots"]) == 0
        return json.loads((out / "summary.json").read_text())

    first = run(tmp_path / "a.toml", CHEAP, tmp_path / "a")
    assert {k: first["run"][k] for k in FIELDS} == CHEAP
    second = run(tmp_path / "b.toml", {k: first["run"][k] for k in FIELDS}, tmp_path / "b")
    assert second["run"] | {"source": None} == first["run"] | {"source": None}
    assert second["values_at_nominal"] == first["values_at_nominal"]


# ---- the motivating bug ---------------------------------------------------------------------------
@pytest.mark.e2e  # a few minutes on 2 loaded CPUs (compiles)
def test_active_fit_rerated_from_its_params_gives_its_own_scores(tmp_path, capsys):
    """`neckjax fit` of an active-muscle problem, then `neckjax rate --params its/params.json`:
    the re-rating must run the active neck (muscles from the run block), not a passive one."""
    fit = tmp_path / "active.toml"
    fit.write_text(textwrap.dedent("""
        [model]
        params = "sagittal"
        muscles = "reflex"
        rtol = 1e-4
        atol = 1e-6
        [[experiments]]
        name = "nbdl15g"
        window = [0.0, 0.2]
        channels = { head_rot = 1.0 }
        [[parameters]]
        name = "k_vest"
        scale = false
        unit = "N m/rad"
        bounds = [1.0, 300.0]
        [loss]
        dt = 0.005
        [optimizer]
        max_steps = 1
        [uncertainty]
        enabled = false
        """))
    assert main(["fit", str(fit), "--out", str(tmp_path / "fit"), "--no-progress"]) == 0
    fitted = {c: a for _, c, _, a in json.loads((tmp_path / "fit" / "summary.json").read_text())[
        "rating"]["rows"]}
    capsys.readouterr()
    assert main(["rate", "--experiment", "nbdl15g", "--params", str(tmp_path / "fit" / "params.json"),
                 "--no-plots", "--out", str(tmp_path / "rate")]) == 0
    assert "muscles=reflex" in capsys.readouterr().err
    rated = json.loads((tmp_path / "rate" / "scores.json").read_text())
    assert rated["run"]["muscles"] == "reflex"
    for channel, score in fitted.items():
        assert rated["scores"][channel]["total"] == pytest.approx(score, abs=1e-3), channel
