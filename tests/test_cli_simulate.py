"""``neckjax simulate`` end to end: outputs, units in headers, bad input, no partial output."""

import json

import numpy as np
import pytest

from neckjax.cli.main import main


@pytest.mark.e2e
def test_simulate_case_writes_outputs(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["simulate", "--case", "rear-32kmh", "--t-end", "0.2", "--n-save", "201", "--out", str(out)])
    assert rc == 0
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in ["t_s", "head_x_m", "head_z_m", "head_rot_rad"] + [f"phi_{i}_rad" for i in range(1, 9)]:
        assert col in header
    data = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert data.shape == (201, len(header))
    x = data[:, header.index("head_x_m")]
    assert x.min() < -0.05  # rear impact: head moves backward relative to T1
    s = json.loads((out / "summary.json").read_text())
    assert s["options"]["model"] == "1dof" and s["params"]["format"] == "neckjax.params/1"
    # the peaks come from the 20 us peak grid, the series from the 1 ms save times: the peak is at
    # least as deep as the saved minimum, and near it (the curvature over half a save interval)
    peak = s["peaks_primary_excursion"]["head_x_m"]["peak"]
    assert s["options"]["peak_dt"] == pytest.approx(2e-5)
    assert x.min() * (1 + 1e-3) <= peak <= x.min() + 1e-12
    for png in ["trajectory.png", "rotation.png", "joint_angles.png", "stick_figure.png"]:
        assert (out / png).stat().st_size > 5000
    assert not list(out.glob(".*.tmp"))
    assert "peak head x" in capsys.readouterr().out


@pytest.mark.e2e
def test_simulate_pulse_csv_and_params_roundtrip(tmp_path):
    t = np.linspace(0, 0.15, 151)
    a = 60.0 * np.sin(np.pi * np.clip(t / 0.1, 0, 1))
    csv = tmp_path / "pulse.csv"
    np.savetxt(csv, np.column_stack([t, a, 0 * t, np.deg2rad(5) * t / 0.15]), delimiter=",",
               header="t_s,ax_m_s2,az_m_s2,theta_t1_rad", comments="")  # fmt: skip
    out = tmp_path / "a"
    assert main(["simulate", "--pulse", str(csv), "--no-plots", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["t1_rotation_input"] is True
    pfile = tmp_path / "params.json"
    pfile.write_text(json.dumps(s["params"]))
    out2 = tmp_path / "b"
    assert main(["simulate", "--pulse", str(csv), "--params", str(pfile), "--no-plots", "--out", str(out2)]) == 0
    a1 = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    a2 = np.loadtxt(out2 / "timeseries.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(a1, a2)


@pytest.mark.parametrize(
    "content, message",
    [
        ("t,ax,az\n0,0,0\n0.1,1,0\n", "unit"),
        ("t_s,ax_m_s2,az_m_s2\n0,0,0\n0.2,1,0\n0.1,2,0\n", "increasing|sorted"),
        ("t_s,ax_m_s2,az_m_s2\n0,0,0\n0.1,nan,0\n0.2,1,0\n", "ax"),
        ("t_s,ax_m_s2,az_m_s2\n0,0,0\n0.1,abc,0\n", "ax|numeric|number"),
    ],
)
def test_bad_pulse_file_gives_clear_error_and_no_output(tmp_path, capsys, content, message):
    csv = tmp_path / "bad.csv"
    csv.write_text(content)
    out = tmp_path / "out"
    rc = main(["simulate", "--pulse", str(csv), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "bad.csv" in err
    import re

    assert re.search(message, err, re.I), err
    assert not out.exists()


def test_bad_simulate_options_exit_2_naming_the_option(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--model", "3dof"])
    assert main(["simulate", "--head-mass", "-1", "--out", str(tmp_path / "o")]) == 2
    assert "head-mass" in capsys.readouterr().err
    assert main(["simulate", "--params", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.json" in capsys.readouterr().err


@pytest.mark.e2e
def test_solver_failure_exits_nonzero_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["simulate", "--case", "rear-32kmh", "--t-end", "0.2", "--max-steps", "20", "--out", str(out)])
    assert rc == 3
    assert "maximum number of solver steps" in capsys.readouterr().err.lower()
    assert not out.exists()
