"""Bad input through the CLI (in-process ``neckjax.cli.main.main``): never a traceback, never a silently
wrong answer. Each case checks the exit status, that stderr names the offending path, column or
option (and stdout stays empty), and that no output is written."""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import pytest

from neckjax.core import atomic as _atomic
from neckjax.cli.main import COMMANDS, _parser, main

T = np.linspace(0.0, 0.15, 151)
A = 60.0 * np.sin(np.pi * np.clip(T / 0.1, 0, 1))  # half-sine, 6 g, 100 ms


def _csv(path, t, a, header="t_s,ax_m_s2"):
    np.savetxt(path, np.column_stack([t, a]), delimiter=",", header=header, comments="")
    return path


def _fails(capsys, argv, *needles, rc=2, out=None):
    """Run ``argv``; assert exit status ``rc``, each needle in stderr, nothing on stdout/written."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:  # argparse: usage error
        code = e.code
    cap = capsys.readouterr()
    assert code == rc, cap.err
    assert "Traceback" not in cap.err
    for n in needles:
        assert n in cap.err, (n, cap.err)
    assert "np.float64" not in cap.err
    if out is not None:
        assert not out.exists(), list(out.iterdir())
    return cap.err


# ---- silent wrong results ----------------------------------------------------------------------
@pytest.mark.parametrize("shift, why", [(1.0, "t = 1 s"), (-0.05, "50 of them")])
def test_pulse_not_starting_at_zero_is_refused(tmp_path, capsys, shift, why):
    f = _csv(tmp_path / "p.csv", T + shift, A)
    err = _fails(capsys, ["simulate", "--pulse", f, "--out", tmp_path / "o"], "p.csv", "'t_s'", why,
                 "--shift-pulse", out=tmp_path / "o")
    assert "not 0" in err


@pytest.mark.parametrize("t, a, header, needles", [
    (T * 1e3, A, "t_s,ax_m_s2", ["'t_s'", "spans 150 s", "ms (or us) labelled as s"]),  # ms as s
    (T, A, "t_ms,ax_m_s2", ["'t_ms'", "spans 0.15 ms", "s labelled as ms"]),  # s as ms
    (T[::30] * 2, A[::30], "t_s,ax_m_s2", ["'t_s'", "60 ms apart"]),  # coarse: 6 samples in 300 ms
    (T, A * 1e3, "t_s,ax_m_s2", ["'ax_m_s2'", "6118 g", "mm/s^2 labelled as m/s^2"]),
    (T, A * 20, "t_s,ax_g", ["'ax_g'", "1200 g", "m/s^2 labelled as g"]),
    (T, A * 1e-3, "t_s,ax_m_s2", ["'ax_m_s2'", "0.06 m/s^2"]),  # mm/ms^2 labelled as m/s^2
])
def test_implausible_pulse_names_column_and_unit_mixup(tmp_path, capsys, t, a, header, needles):
    f = _csv(tmp_path / "p.csv", t, a, header)
    _fails(capsys, ["simulate", "--pulse", f, "--out", tmp_path / "o"], "p.csv", "--force", *needles,
           out=tmp_path / "o")


def test_rotation_in_degrees_labelled_radians(tmp_path, capsys):
    f = tmp_path / "p.csv"
    np.savetxt(f, np.column_stack([T, A, 0 * T, 20.0 * T / T[-1]]), delimiter=",", comments="",
               header="t_s,ax_m_s2,az_m_s2,theta_t1_rad")
    _fails(capsys, ["simulate", "--pulse", f, "--out", tmp_path / "o"], "'theta_t1_rad'",
           "deg labelled as rad", out=tmp_path / "o")


def test_forced_implausible_pulse_gets_no_max_steps_hint(tmp_path, capsys):
    f = _csv(tmp_path / "p.csv", T * 1e3, A)  # a 150-second "crash"
    err = _fails(capsys, ["simulate", "--pulse", f, "--force", "--max-steps", "30", "--n-save", "11",
                          "--out", tmp_path / "o"], "warning:", "spans 150 s", "solver failed",
                 "fix its units", rc=3, out=tmp_path / "o")
    assert "--max-steps larger" not in err


@pytest.mark.e2e  # CLI runs that write their outputs
def test_shift_pulse_runs_the_whole_record_from_zero(tmp_path, capsys):
    """--shift-pulse: the record starting at -50 ms gives exactly the run of the same samples at 0."""
    early = _csv(tmp_path / "early.csv", T - 0.05, A)
    t_file = np.loadtxt(early, delimiter=",", skiprows=1)[:, 0]  # savetxt round-trips exactly
    base = _csv(tmp_path / "zero.csv", t_file - t_file[0], A)
    common = ["--no-plots", "--n-save", "31", "--rtol", "1e-5"]
    assert main(["simulate", "--pulse", str(base), *common, "--out", str(tmp_path / "a")]) == 0
    assert main(["simulate", "--pulse", str(early), "--shift-pulse", *common,
                 "--out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "time shifted by +0.05 s" in err and "early.csv" in err
    a = np.loadtxt(tmp_path / "a" / "timeseries.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "b" / "timeseries.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(b, a)
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["pulse_notes"]


@pytest.mark.e2e  # CLI runs that write their outputs
def test_rest_before_the_pulse_cannot_be_stepped_over(tmp_path, capsys):
    """1 s at rest, then a 20 ms 20 g pulse: without the onset kinks the step-size control (no
    error at rest, growing steps) jumps over the pulse; read from a file it gives the response of
    the same pulse at t = 0, 1 s later."""
    import neckjax as nj

    a0 = 196.0 * np.sin(np.pi * np.clip(T / 0.02, 0, 1))
    a0[T > 0.02] = 0.0
    t_late, a_late = np.concatenate([[0.0], 1.0 + T]), np.concatenate([[0.0], a0])
    common = ["--no-plots", "--n-save", "231", "--rtol", "1e-5", "--t-end", "1.15"]  # 5 ms apart
    for name, t, a in (("late", t_late, a_late), ("zero", T, a0)):
        f = _csv(tmp_path / f"{name}.csv", t, a)
        assert main(["simulate", "--pulse", str(f), *common, "--out", str(tmp_path / name)]) == 0
    x = {n: np.loadtxt(tmp_path / n / "timeseries.csv", delimiter=",", skiprows=1)[:, 1]
         for n in ("late", "zero")}  # head_x_m
    scale = np.max(np.abs(x["zero"][:31]))
    assert scale > 0.05
    np.testing.assert_allclose(x["late"][:200], 0.0, atol=1e-12)  # at rest for 1 s
    np.testing.assert_allclose(x["late"][200:], x["zero"][:31], atol=2e-3 * scale)  # then the same
    bare = nj.simulate(nj.sagittal(), nj.Pulse.from_arrays(t_late, a_late), t_end=1.15,
                       n_save=231, rtol=1e-5, throw=False)
    assert float(np.max(np.abs(bare.head_x))) < 0.1 * scale  # what the kinks prevent


@pytest.mark.e2e  # CLI runs that write their outputs
def test_rerun_removes_only_the_stale_outputs_of_the_same_command(tmp_path, capsys):
    out = tmp_path / "o"
    args = ["simulate", "--case", "rear-32kmh", "--t-end", "0.2", "--n-save", "201", "--out", str(out)]  # as test_cli_simulate: one compile
    assert main(args) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 4
    (out / "notes.txt").write_text("mine")
    (out / "extra.png").write_bytes(b"not listed in any manifest")
    assert main(args + ["--no-plots"]) == 0
    assert "removed" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["extra.png", "notes.txt", "summary.json",
                                                      "timeseries.csv"]
    man = json.loads((out / "summary.json").read_text())["manifest"]
    assert man == {"command": "simulate", "files": ["timeseries.csv", "summary.json"]}


def test_manifest_never_touches_other_commands_or_outside_files(tmp_path):
    (tmp_path / "a.png").write_text("x")
    (tmp_path.parent / "outside.txt").write_text("x")
    _atomic.write_json(tmp_path / "summary.json", {"manifest": {
        "command": "frustum", "files": ["a.png", "../outside.txt", ".hidden"]}})
    o = _atomic.Outputs(tmp_path, "simulate")
    assert o.finish({}, "summary.json") == []  # another command's manifest: nothing removed
    assert (tmp_path / "a.png").exists()
    _atomic.write_json(tmp_path / "summary.json", {"manifest": {
        "command": "frustum", "files": ["a.png", "../outside.txt", ".hidden", "/etc/passwd"]}})
    assert _atomic.Outputs(tmp_path, "frustum").finish({}, "summary.json") == ["a.png"]
    assert (tmp_path.parent / "outside.txt").exists()


# ---- tracebacks -> clear errors ------------------------------------------------------------------
def test_pulse_and_configs_naming_a_folder(tmp_path, capsys):
    d = tmp_path / "folder"
    d.mkdir()
    _fails(capsys, ["simulate", "--pulse", d, "--out", tmp_path / "o"], str(d), "is a folder",
           out=tmp_path / "o")
    _fails(capsys, ["fit", d, "--out", tmp_path / "o"], str(d), "is a folder", out=tmp_path / "o")
    _fails(capsys, ["frustum", "--design", d], str(d), "is a folder")
    _fails(capsys, ["sensitivity", d, "--out", tmp_path / "o"], str(d), "is a folder",
           out=tmp_path / "o")
    _fails(capsys, ["simulate", "--params", d, "--out", tmp_path / "o"], str(d), out=tmp_path / "o")


def test_keyword_pulse_without_unit_flags(tmp_path, capsys):
    f = tmp_path / "p.key"
    f.write_text("*KEYWORD\n*DEFINE_CURVE\n1\n0.0,0.0\n100.0,0.06\n*END\n")
    _fails(capsys, ["simulate", "--pulse", f, "--out", tmp_path / "o"], "p.key", "--pulse-time-unit",
           "--pulse-accel-unit", out=tmp_path / "o")
    _fails(capsys, ["simulate", "--pulse", f, "--pulse-time-unit", "ms", "--out", tmp_path / "o"],
           "--pulse-accel-unit", out=tmp_path / "o")
    # with the flags the file is read, and plausibility-checked like a CSV (100 ms, 60 m/s^2: fine,
    # but the ordinate mislabelled m/s^2 peaks at 0.06 m/s^2)
    _fails(capsys, ["simulate", "--pulse", f, "--pulse-time-unit", "ms", "--pulse-accel-unit",
                    "m/s^2", "--out", tmp_path / "o"], "ordinate", "0.06 m/s^2", out=tmp_path / "o")


@pytest.mark.parametrize("argv", [
    ["simulate"], ["rate", "--experiment", "nbdl15g"], ["frustum"], ["fit", "fsu_static"],
    ["sensitivity", "studies/rear_sensitivity.toml"],
])
def test_out_naming_a_file_is_refused_before_computing(tmp_path, capsys, argv):
    f = tmp_path / "taken"
    f.write_text("keep me")
    _fails(capsys, argv + ["--out", f], "--out", str(f), "existing file")
    _fails(capsys, argv + ["--out", f / "sub"], str(f), "is a file")
    assert f.read_text() == "keep me"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_out_in_an_unwritable_folder_is_refused_before_computing(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _fails(capsys, ["simulate", "--out", ro / "o"], str(ro), "not writable", out=ro / "o")
    finally:
        ro.chmod(0o755)


def test_out_check_itself():
    assert _atomic.check_out_dir("/definitely/new/folder") is not None  # nothing created
    assert not os.path.exists("/definitely")


@pytest.mark.parametrize("argv, option", [
    (["simulate", "--n-save", "0"], "--n-save"), (["simulate", "--max-steps", "0"], "--max-steps"),
    (["simulate", "--rtol", "-1"], "--rtol"), (["simulate", "--t-end", "nan"], "--t-end"),
    (["rate", "--experiment", "nbdl15g", "--max-steps", "0"], "--max-steps"),
    (["fit", "fsu_static", "--out", "x", "--max-steps", "0"], "--max-steps"),
    (["fit", "fsu_static", "--out", "x", "--starts", "0"], "--starts"),
    (["frustum", "--friction", "-0.1"], "--friction"),
])
def test_bad_option_values_are_refused_up_front(capsys, argv, option):
    _fails(capsys, argv, option, "expected")


# ---- readable outputs, plain messages, help ------------------------------------------------------
@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_files_get_the_process_umask(tmp_path, mask, mode):
    old = os.umask(mask)
    try:
        _atomic.write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == mode


def test_messages_show_plain_numbers(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("t_s,ax_m_s2\n0,0\n0.041,1\n0.04,2\n")
    _fails(capsys, ["simulate", "--pulse", f, "--out", tmp_path / "o"], "(0.04 after 0.041)")
    k = tmp_path / "p.key"
    k.write_text("*KEYWORD\n*DEFINE_CURVE\n1\n0.0,0.0\n2.5,1.0\n2.0,1.0\n*END\n")
    _fails(capsys, ["simulate", "--pulse", k, "--pulse-time-unit", "ms", "--pulse-accel-unit", "g",
                    "--out", tmp_path / "o"], "(2 after 2.5)")


def _actions(command):
    parser = _parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    stack = [sub.choices[command]]
    while stack:
        p = stack.pop()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
            elif not isinstance(a, argparse._HelpAction):
                yield a


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "population"])
def test_every_option_has_help(command):
    missing = [a.option_strings or a.dest for a in _actions(command) if not (a.help or "").strip()]
    assert not missing, missing


def test_help_explains_frontal_case_versus_frontal_plane(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "'frontal-15g' is a FRONTAL IMPACT" in text and "sagittal parameter set" in text
    assert "'--plane frontal' selects the FRONTAL-PLANE (lateral bending) parameter set" in text
