"""A fit interrupted (Ctrl-C right after a checkpoint) and resumed equals the uninterrupted fit:
same iterates, same loss history from the true start, same step count, for every optimiser."""

from __future__ import annotations

import json
import pathlib

import pytest

import neckjax.fit.optimize as O
from neckjax.fit.config import build_problem, load_config
from neckjax.fit.optimize import OptimizerSettings, run_multistart, start_points

FITS = pathlib.Path(__file__).parent.parent / "fits"


@pytest.fixture(scope="module")
def static_problem():
    return build_problem(load_config(FITS / "fsu_static.toml"))[0]


def _interrupt_after(monkeypatch, n_writes):
    """Make the n-th checkpoint write the last one: Ctrl-C right after it is on disk."""
    real = O.write_json
    calls = {"n": 0}

    def write_then_interrupt(path, obj):
        real(path, obj)
        calls["n"] += 1
        if calls["n"] == n_writes:
            raise KeyboardInterrupt

    monkeypatch.setattr(O, "write_json", write_then_interrupt)
    return real


@pytest.mark.parametrize("method, steps, stop", [
    ("lm", 12, 4), ("adam", 10, 15),  # optimistix and optax states: fast suite
    pytest.param("bfgs", 12, 9, marks=pytest.mark.slow),
    pytest.param("lbfgs", 8, 3, marks=pytest.mark.slow),
])
def test_interrupted_and_resumed_fit_equals_uninterrupted(static_problem, tmp_path, monkeypatch,
                                                          method, steps, stop):
    prob = static_problem
    s = OptimizerSettings(method=method, max_steps=steps, rtol=1e-12, atol=1e-14, patience=0)
    starts = start_points(prob.pmap, 2, sampler="lhs", seed=1, spread=1.0)
    ref = run_multistart(prob, starts, s, progress=False)

    ck = tmp_path / "checkpoint.json"
    real = _interrupt_after(monkeypatch, stop)
    with pytest.raises(KeyboardInterrupt):
        run_multistart(prob, starts, s, checkpoint=ck, fingerprint="f", progress=False)
    monkeypatch.setattr(O, "write_json", real)
    saved = json.loads(ck.read_text())
    assert saved["current"] is not None and "state" in saved["current"]
    logged = []
    res = run_multistart(prob, starts, s, checkpoint=ck, fingerprint="f", progress=False,
                         log=logged.append)
    assert any("resuming" in m for m in logged)
    for a, b in zip(res, ref):
        assert a.z == b.z  # bit for bit
        assert a.history == b.history  # full history, from the true starting loss
        assert a.loss0 == b.loss0 and a.loss == b.loss
        assert a.steps == b.steps and a.evaluations == b.evaluations
    k = saved["current"]["start"]
    assert "optimiser state restored" in res[k].message


def test_checkpoint_without_state_says_it_restarted(static_problem, tmp_path):
    prob = static_problem
    s = OptimizerSettings(method="lm", max_steps=6, patience=0)
    starts = start_points(prob.pmap, 1)
    ck = tmp_path / "checkpoint.json"
    ck.write_text(json.dumps({"fingerprint": "f", "finished": [],
                              "current": {"start": 0, "z": starts[0].tolist(), "step": 2}}))
    (res,) = run_multistart(prob, starts, s, checkpoint=ck, fingerprint="f", progress=False)
    assert "RESTARTED at step 2" in res.message
    assert res.steps <= 6 and len(res.history) == res.steps - 2 + 1


def test_progress_lines_when_not_a_terminal(static_problem, capsys):
    lines = []
    s = OptimizerSettings(method="lm", max_steps=3, patience=0)
    run_multistart(static_problem, start_points(static_problem.pmap, 1), s, progress=True,
                   log=lines.append)
    assert sum("step" in m and "loss" in m and "/3" in m for m in lines) == 3, lines


@pytest.mark.e2e
def test_dynamic_fit_cli_interrupted_and_resumed_reports_the_truth(tmp_path, monkeypatch, capsys):
    """The issue-11 case end to end: a dynamic fit (ODE solves) killed after its 2nd step and rerun
    gives the uninterrupted outputs: the same history.csv (from step 0), params.json and loss line."""
    from neckjax.cli.main import main

    cfg = (FITS / "synthetic_recovery.toml").read_text()
    cfg = cfg.replace("window = [0.0, 0.2]", "window = [0.0, 0.12]")
    cfg = cfg.replace('profile = ["A_ext[all]"]', "profile = []\nenabled = false")
    (tmp_path / "tiny.toml").write_text(cfg)
    argv = [str(tmp_path / "tiny.toml"), "--max-steps", "4", "--no-progress", "--out"]
    assert main(["fit", *argv, str(tmp_path / "a")]) == 0
    real = _interrupt_after(monkeypatch, 2)
    assert main(["fit", *argv, str(tmp_path / "b")]) == 130
    assert "run the same command again to resume" in capsys.readouterr().err
    monkeypatch.setattr(O, "write_json", real)
    assert main(["fit", *argv, str(tmp_path / "b")]) == 0
    assert "resuming: 0 finished start(s), start 0 from step 2" in capsys.readouterr().err
    for f in ("history.csv", "params.json", "parameters.csv"):
        assert (tmp_path / "a" / f).read_text() == (tmp_path / "b" / f).read_text(), f
    sa, sb = (json.loads((tmp_path / d / "summary.json").read_text()) for d in "ab")
    assert sa["loss_nominal"] == sb["loss_nominal"] and sa["loss_best"] == sb["loss_best"]
    assert sb["resumed"] and not sa["resumed"]
    assert "Resumed from `checkpoint.json`" in (tmp_path / "b" / "report.md").read_text()
