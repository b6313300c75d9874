"""Sensitivity: the Sobol' pipeline recovers the analytic Ishigami indices, elasticity arithmetic,
input checks; (slow) criterion gradients through simulate against central differences."""

import math

import equinox as eqx
import jax
import numpy as np
import pytest

import neckjax as nj
from neckjax.studies import sensitivity as sens

PROBLEM = {"names": ["x1", "x2", "x3"], "bounds": [[-math.pi, math.pi]] * 3}


def test_ishigami_analytic_indices_by_hand():
    a, b, pi = 7.0, 0.1, math.pi
    # V1 = (1 + b π⁴/5)² / 2 = (1 + 1.9482)² / 2 = 4.3459; V2 = a²/8 = 6.125; V13 = 8 b² π⁸/225 = 3.3737
    v1, v2, v13 = (1 + b * pi**4 / 5) ** 2 / 2, a**2 / 8, 8 * b**2 * pi**8 / 225
    assert v1 == pytest.approx(4.3459, abs=1e-4) and v13 == pytest.approx(3.3737, abs=1e-4)
    ref = sens.ishigami_indices()
    v = v1 + v2 + v13  # 13.8446
    np.testing.assert_allclose(ref["S1"], [v1 / v, v2 / v, 0.0])  # 0.3139, 0.4424, 0
    np.testing.assert_allclose(ref["ST"], [(v1 + v13) / v, v2 / v, v13 / v])  # 0.5576, 0.4424, 0.2437
    np.testing.assert_allclose(ref["S1"], [0.3139, 0.4424, 0.0], atol=1e-4)


def test_sobol_pipeline_recovers_ishigami_within_sampling_error():
    model = jax.jit(jax.vmap(sens.ishigami))  # the same batched, jitted path as the simulator
    res = sens.sobol_indices(model, PROBLEM, 2**13, seed=1, batch_size=4096)
    assert res["X"].shape == (2**13 * 5, 3)
    ref = sens.ishigami_indices()
    out = res["y"]
    for key in ("S1", "ST"):
        err = np.abs(out[key] - ref[key])
        # within 3x the 95% bootstrap half-width (plus a floor for the Sobol' estimator bias)
        assert np.all(err <= 3 * out[f"{key}_conf"] + 0.01), (key, out[key], ref[key], out[f"{key}_conf"])
    assert np.all(out["S1_conf"] < 0.05)  # the sample is large enough for the test to mean something
    # and a wrong model is detected: swapping x1 and x2 moves the indices far outside the error
    swapped = sens.sobol_indices(lambda x: model(x[:, [1, 0, 2]]), PROBLEM, 2**13, seed=1)
    assert abs(swapped["y"]["S1"][0] - ref["S1"][0]) > 0.1


def test_sobol_input_checks():
    with pytest.raises(ValueError, match="power of 2"):
        sens.sobol_indices(sens.ishigami, PROBLEM, 1000)
    with pytest.raises(ValueError, match="'bounds'"):
        sens.sobol_indices(sens.ishigami, {"names": ["a"]}, 64)
    with pytest.raises(ValueError, match="non-finite"):
        sens.sobol_indices(lambda x: np.full(x.shape[0], np.nan), PROBLEM, 64)
    with pytest.raises(ValueError, match="unknown factor"):
        sens.neck_model(["neck_length"])


def test_elasticities_by_hand():
    p = nj.sagittal()
    # C = 20 with dC/dc_rot[0] = 4 and c_rot[0] = 1.5 N·m·s/rad: e = 4 · 1.5 / 20 = 0.3
    g = {f: np.zeros(np.shape(getattr(p, f))) for f in sens.FIELDS}
    g["c_rot"][0] = 4.0
    g["mass"][7] = -2.0  # e = -2 · 4.7 / 20 = -0.47
    el = sens.elasticities({"NIC": 20.0, "Nij": 0.0}, {"NIC": g, "Nij": g}, p)
    assert el["NIC"]["c_rot"][0] == pytest.approx(0.3)
    assert el["NIC"]["mass"][7] == pytest.approx(-0.47)
    assert np.all(el["Nij"]["c_rot"] == 0.0)  # C = 0: no relative change defined, reported as 0
    table = sens.elasticity_table({"NIC": 20.0}, {"NIC": g}, p)
    assert len(table) == 13 * 8 + 3
    row = table[(table.field == "c_rot") & (table.joint == "C7-T1")].iloc[0]
    assert row.elasticity == pytest.approx(0.3) and row.param == pytest.approx(1.5)
    head = table[(table.field == "mass") & (table.joint == "head")].iloc[0]
    assert head.elasticity == pytest.approx(-0.47) and head.param == pytest.approx(4.7)


@pytest.mark.slow
def test_criterion_gradients_match_central_differences():
    case = nj.builtin("rear-32kmh")
    p0 = nj.sagittal()
    kw = dict(t_end=0.12, n_save=121, max_steps=4096)
    values, grads = sens.criterion_gradients(p0, case.pulse, names=("NIC", "Nkm"), **kw)
    from neckjax.metrics import injury

    def crit(p, name):
        return float(injury.criteria(nj.simulate(p, case.pulse, **kw), temperature=0.01)[name])

    for name, field, j in (("NIC", "c_rot", 3), ("NIC", "mass", 7), ("Nkm", "mass", 7)):
        base = np.asarray(getattr(p0, field))
        h = 1e-3 * base[j]
        up = eqx.tree_at(lambda q: getattr(q, field), p0, base.copy() + np.eye(8)[j] * h)
        dn = eqx.tree_at(lambda q: getattr(q, field), p0, base.copy() - np.eye(8)[j] * h)
        fd = (crit(up, name) - crit(dn, name)) / (2 * h)
        assert grads[name][field][j] == pytest.approx(fd, rel=2e-3, abs=1e-6 * abs(values[name]))
    el = sens.elasticities(values, grads, p0)
    assert abs(el["NIC"]["mass"][7]) > 0.01  # head mass matters for NIC


def test_cli_sensitivity_config_errors(tmp_path, capsys):
    from neckjax.cli.main import main

    cfg = tmp_path / "s.toml"
    cfg.write_text("[sobol]\nn = 4\n[sobol.factors]\nneck_length = [0.1, 0.2]\n")
    assert main(["sensitivity", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "unknown factor 'neck_length'" in capsys.readouterr().err
    cfg.write_text("[gradients]\ncase = 'rear-32kmh'\ntend = 0.1\n")
    assert main(["sensitivity", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key 'tend' in [gradients]; expected one of" in capsys.readouterr().err
    cfg.write_text("[sobol]\nn = 4\n[sobol.factors]\nhead_mass = [6.0, 3.5]\n")
    assert main(["sensitivity", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "sobol.factors.head_mass must be a [min, max] pair with min < max [kg]" in capsys.readouterr().err


@pytest.mark.e2e
def test_cli_sensitivity_sobol_on_the_neck_model(tmp_path):
    import pandas as pd

    from neckjax.cli.main import main

    cfg = tmp_path / "s.toml"
    cfg.write_text("[sobol]\nn = 8\nbatch_size = 16\nt_end = 0.15\n"
                   "[sobol.factors]\nhead_mass = [3.5, 6.0]\ndelta_v = [2.0, 6.0]\n")
    assert main(["sensitivity", str(cfg), "--out", str(tmp_path / "o")]) == 0
    df = pd.read_csv(tmp_path / "o" / "sobol.csv")
    assert len(df) == 4 * 2 and np.all(np.isfinite(df[["S1", "ST"]].to_numpy()))
    nic = df[df.criterion == "NIC"].set_index("factor")
    assert nic.ST["delta_v"] > nic.ST["head_mass"]  # crash severity dominates NIC
    assert (tmp_path / "o" / "sobol.png").exists()
