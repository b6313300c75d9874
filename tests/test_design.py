"""Integrated absorber/seat/neck design (neckjax.design): seat model limits, energy balance,
vmap, gradients against finite differences, configuration errors."""

import math
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj
from neckjax.design.absorber import CrushCurve, crush_curve, curve_force
from neckjax.design.seat import rigid_response, seat_pulse, seat_response
from neckjax.frustum import FrustumDesign

CASE = nj.builtin("rear-32kmh")
T = np.asarray(CASE.pulse.t)
AV = np.asarray(CASE.pulse.ax)
MASS = 75.0


def _design(**kw):
    base = dict(t0=0.9e-3, alpha=math.radians(2.0), R_top=20e-3, L=140e-3, sigma_y=125e6,
                sigma_foam=0.0, rho_foam=0.0)  # fmt: skip
    base.update(kw)
    return FrustumDesign(**base)


def _constant(force, stroke=0.3):
    """Curve of an ideal constant-force absorber (a check of the seat model alone)."""
    e = jnp.linspace(0.0, 0.3, 301)
    return CrushCurve(e, force * e, 0.5 * (e[1:] + e[:-1]), jnp.full(300, force),
                      jnp.asarray(stroke), jnp.asarray(2e7), jnp.asarray(0.0), True, True)  # fmt: skip


# ---- seat model ---------------------------------------------------------------------------------
def test_rigid_seat_reproduces_the_input_pulse_exactly():
    r = rigid_response(T, AV, MASS)
    assert np.array_equal(np.asarray(r.a_seat), AV)
    p = seat_pulse(CASE.pulse, r.a_seat)
    assert np.array_equal(np.asarray(p.ax), np.asarray(CASE.pulse.ax))
    ts = jnp.linspace(0.0, 0.3, 777)
    assert np.array_equal(np.asarray(jax.vmap(p.accel)(ts)[0]), np.asarray(jax.vmap(CASE.pulse.accel)(ts)[0]))
    # an absorber stronger than m a_v never crushes: the time stepping returns a_v to the last bit
    s = seat_response(T, AV, _constant(MASS * 80.0), 1.0, MASS)
    assert np.array_equal(np.asarray(s.a_seat), AV)
    assert float(s.u_max) == 0.0 and float(s.work_absorbed[-1]) == 0.0


def test_constant_force_absorber_clips_the_pulse_and_conserves_energy():
    A = 40.0  # plateau [m/s^2], below the 78.5 m/s^2 peak
    s1 = seat_response(T, AV, _constant(MASS * A / 2), 2.0, MASS)  # 2 absorbers of half the force
    a = np.asarray(s1.a_seat)
    assert a.max() == pytest.approx(A, rel=1e-12)  # the plateau is the crush force / mass
    assert np.all(np.asarray(s1.w) >= 0.0) and np.all(np.diff(np.asarray(s1.u)) >= 0.0)  # no rebound
    assert float(s1.w[-1]) == 0.0  # the seat catches up: crush ends
    # Δv of the seat = Δv of the vehicle (to the O(dt) Euler/trapezoid difference)
    assert np.trapezoid(a, T) == pytest.approx(np.trapezoid(AV, T), rel=1e-5)
    # energy: absorbed = F u_max (constant force), = input work - final relative kinetic energy
    wa = float(s1.work_absorbed[-1])
    assert wa == pytest.approx(MASS * A * float(s1.u_max), rel=1e-5)
    assert wa == pytest.approx(float(s1.work_in[-1]) - 0.5 * MASS * float(s1.w[-1]) ** 2, rel=1e-12)
    # first order in the time step: a 10x finer step moves u_max by < 0.1 %
    tf = np.linspace(0.0, 0.3, 30001)
    sf = seat_response(tf, np.interp(tf, T, AV), _constant(MASS * A / 2), 2.0, MASS)
    assert float(sf.u_max) == pytest.approx(float(s1.u_max), rel=1e-3)


def test_bottoming_out_stops_the_seat_within_the_stroke():
    s = seat_response(T, AV, _constant(MASS * 30.0, stroke=0.05), 1.0, MASS)
    assert bool(s.bottomed)
    # the stiff contact k_b = 2e7 N/m holds the seat a few mm past the usable stroke
    assert 0.05 < float(s.u_max) < 0.06
    assert float(jnp.max(s.a_seat)) > 78.5  # the price: a contact spike above the rigid peak


def _seat_of_design(d, n):
    c = crush_curve(d)
    return c, seat_response(CASE.pulse.t, CASE.pulse.ax, c, n, MASS)


@pytest.fixture(scope="module")
def seat_of_design():
    return eqx.filter_jit(_seat_of_design)


def test_energy_balance_with_the_frustum_crush_curve(seat_of_design):
    d = _design()
    c, s = seat_of_design(d, jnp.asarray(1.0))
    assert bool(c.complete) and bool(c.converged)
    u_max = float(s.u_max)
    assert 0.05 < u_max < float(c.stroke)  # crushes, does not bottom out
    # absorbed work = N ∫_0^u_max F du of the tabulated curve ...
    uu = np.linspace(0.0, u_max, 20001)
    FF = np.asarray(jax.vmap(lambda x: curve_force(c, x))(jnp.asarray(uu)))
    int_F = np.trapezoid(FF, uu)
    assert float(s.work_absorbed[-1]) == pytest.approx(int_F, rel=2e-3)
    # ... and the tabulated curve carries the crush model's fold energies (eq 7.24 works)
    ends = np.asarray(c.u_edges)[1:]
    k = int(np.searchsorted(ends, u_max))  # folds complete within u_max
    for i in range(1, k):
        ui = np.linspace(0.0, ends[i], 4001)
        Fi = np.asarray(jax.vmap(lambda x: curve_force(c, x))(jnp.asarray(ui)))
        assert np.trapezoid(Fi, ui) == pytest.approx(float(c.work[i + 1]), rel=1e-2)
    # discrete energy identity of the time stepping: absorbed = input - final relative KE
    assert float(s.work_absorbed[-1]) == pytest.approx(
        float(s.work_in[-1]) - 0.5 * MASS * float(s.w[-1]) ** 2, rel=1e-12)  # fmt: skip


def test_vmap_over_designs_equals_loop(seat_of_design):
    ds = [_design(), _design(t0=1.1e-3, R_top=16e-3, alpha=0.0)]
    ns = [1.0, 2.0]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ds)
    cb, sb = eqx.filter_jit(jax.vmap(_seat_of_design))(batch, jnp.asarray(ns))
    for i, (d, n) in enumerate(zip(ds, ns)):
        c, s = seat_of_design(d, jnp.asarray(n))
        np.testing.assert_allclose(np.asarray(cb.force[i]), np.asarray(c.force), rtol=1e-9)
        # The crush sticks and slips (w1 = max(·, 0)): a round-off difference between the batched
        # and the single code (platform-dependent vectorisation) can move one switch by a sample,
        # so a_seat agrees to round-off except at isolated samples, and there to 1e-6 of its peak.
        a_b, a_1 = np.asarray(sb.a_seat[i]), np.asarray(s.a_seat)
        off = ~np.isclose(a_b, a_1, rtol=1e-9, atol=1e-9)
        assert off.sum() <= 2, np.flatnonzero(off)
        np.testing.assert_allclose(a_b, a_1, rtol=0, atol=1e-6 * np.max(np.abs(a_1)))
        assert float(sb.u_max[i]) == pytest.approx(float(s.u_max), rel=1e-9)


# ---- configuration ------------------------------------------------------------------------------
GOOD = """
[vehicle]
case = "rear-32kmh"
[seat]
mass = 75.0
stroke_available = 100.0
[absorber]
t0 = 0.9
alpha = 2.0
R_top = 20.0
L = 140.0
sigma_y = 125.0
[bounds]
t0 = [0.5, 1.5]
"""


def _write(tmp_path, text, name="cfg.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_default_and_minimal_configs_load(tmp_path):
    from neckjax.design.config import DEFAULT_CONFIG, load_config

    cfg = load_config(DEFAULT_CONFIG)
    assert cfg.seat_mass == 75.0 and cfg.stroke_available == pytest.approx(0.1)
    assert cfg.mass_budget == 1.0 and cfg.vehicle_name == "builtin:rear-32kmh"
    sp = cfg.space()
    d = sp.design(sp.z_of(cfg.start))
    assert float(d.t0) == pytest.approx(float(cfg.start.t0), rel=1e-3)
    cfg = load_config(_write(tmp_path, GOOD))
    assert cfg.bounds == {"t0": pytest.approx((0.5e-3, 1.5e-3))}
    assert cfg.weights == {"NIC": 1.0}


def test_config_reads_a_vehicle_pulse_file(tmp_path):
    from neckjax.design.config import load_config

    t = np.linspace(0.0, 0.2, 2001)
    a = np.where(t <= 0.08, 60.0 * np.sin(np.pi * np.clip(t, 0, 0.08) / 0.08), 0.0)
    (tmp_path / "sled.csv").write_text("t_s,ax_m_s2\n" + "".join(f"{x:.6f},{y:.9g}\n" for x, y in zip(t, a)))
    cfg = load_config(_write(tmp_path, GOOD.replace('case = "rear-32kmh"', 'pulse = "sled.csv"')))
    assert cfg.vehicle_name.endswith("sled.csv")
    np.testing.assert_allclose(cfg.vehicle.samples()["ax"], a, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[seat]", "[seats]"), "unknown section(s) ['seats']"),
        (("mass = 75.0", "mass = -75.0"), "[seat].mass must be a finite number > 0 [kg]"),
        (("mass = 75.0", 'mass = "heavy"'), "[seat].mass must be a finite number > 0 [kg], got 'heavy'"),
        (("stroke_available = 100.0", "stroke = 100.0"), "[seat] unknown key(s) ['stroke']"),
        (("t0 = 0.9\n", ""), "[absorber] missing required key t0 [mm]"),
        (("t0 = [0.5, 1.5]", "t0 = [1.5, 0.5]"), "[bounds].t0 must satisfy lo < hi [mm]"),
        (("t0 = [0.5, 1.5]", "t0 = [1.0, 1.5]"), "[absorber].t0 = 0.9 [mm] lies outside"),
        (("t0 = [0.5, 1.5]", "mass = [1, 2]"), "[bounds] unknown key(s) ['mass']"),
        (("t0 = [0.5, 1.5]", "t0 = 0.7"), "[bounds].t0 must be [lo, hi] [mm]"),
        (("t0 = [0.5, 1.5]", "t0 = [0.5, 25.0]"), "t0 must be smaller than R_top"),
        (('case = "rear-32kmh"', 'case = "moon"'), "[vehicle].case must be one of"),
        (('case = "rear-32kmh"', 'pulse = "nope.csv"'), "[vehicle].pulse file not found"),
        (("sigma_y = 125.0", "sigma_y = 125.0\nn_absorbers = 1.5"),
         "[absorber].n_absorbers must be an integer > 0 [-]"),
        (("sigma_y = 125.0", "sigma_y = 125.0\nalpha_max = 3"), "[absorber] unknown key(s) ['alpha_max']"),
        (("[bounds]", "[neck]\nt_end = 0.5\n[bounds]"), "[neck].t_end = 0.5 s is after the last"),
        (("[bounds]", "[objective]\nNIC = 0.0\n[bounds]"), "[objective] needs a positive weight"),
        (("[bounds]", 'x = 1\n[bounds]'), "[absorber] unknown key(s) ['x']"),
        (("R_top = 20.0", "R_top = 20.0 mm"), "not valid TOML"),
    ],
)
def test_bad_configs_raise_naming_file_key_and_unit(tmp_path, edit, message):
    from neckjax.design.config import load_config

    text = textwrap.dedent(GOOD)
    assert edit[0] in text
    p = _write(tmp_path, text.replace(edit[0], edit[1], 1))
    with pytest.raises((ValueError, FileNotFoundError)) as err:
        load_config(p)
    assert message in str(err.value)
    assert str(p) in str(err.value)


def test_cli_reports_bad_config_in_one_line(tmp_path, capsys):
    from neckjax.cli.main import main

    assert main(["design", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert "neckjax design: error:" in err and "missing.toml" in err
    p = _write(tmp_path, GOOD.replace("mass = 75.0", "mass = 0"))
    assert main(["design", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "[seat].mass must be a finite number > 0 [kg]" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written for a bad config


# ---- end to end (slow: the neck ODE and its reverse-mode gradient compile for minutes) ----------
@pytest.mark.slow
def test_end_to_end_gradients_match_central_differences():
    from neckjax.design.chain import CRITERIA, ChainOptions, evaluate

    o = ChainOptions(rtol=1e-8, atol=1e-10, t_end=0.12, n_save=241, nic_window=(0.0, 0.12))
    p = nj.sagittal()
    names = ("t0", "alpha", "R_top", "L", "sigma_foam", "n")
    base = _design(sigma_foam=0.2e6, rho_foam=50.0)

    def crit(x, options=o):
        d = base
        for i, nm in enumerate(names[:-1]):
            d = eqx.tree_at(lambda q, nm=nm: getattr(q, nm), d, x[i])
        e = evaluate(d, x[-1], CASE.pulse, p, MASS, options=options)
        return jnp.stack([e.criteria[c] for c in CRITERIA])

    x0 = jnp.asarray([0.9e-3, math.radians(2.0), 20e-3, 140e-3, 0.2e6, 1.0])
    J = np.asarray(eqx.filter_jit(jax.jacrev(crit))(x0))
    # forward mode (the optimiser's): the neck solve's tangents through diffrax's ForwardMode
    o_fwd = ChainOptions(rtol=1e-8, atol=1e-10, t_end=0.12, n_save=241, nic_window=(0.0, 0.12),
                         derivatives="forward")
    J_fwd = np.asarray(eqx.filter_jit(jax.jacfwd(lambda x: crit(x, o_fwd)))(x0))
    f = eqx.filter_jit(crit)
    for i in range(len(names)):
        h = 1e-4 * float(x0[i])
        fd = (np.asarray(f(x0.at[i].add(h))) - np.asarray(f(x0.at[i].add(-h)))) / (2 * h)
        scale = np.abs(J).max(axis=1) * float(x0[i])  # criterion change per relative change, max over vars
        for mode, jac in (("reverse", J), ("forward", J_fwd)):
            np.testing.assert_allclose(jac[:, i] * float(x0[i]), fd * float(x0[i]), rtol=2e-2,
                                       atol=2e-3 * scale.max(), err_msg=f"{names[i]}, {mode} mode")
    # L enters only through the stroke and the mass (inactive here): no spurious dependence
    assert np.all(np.abs(J[:, 3]) * 0.14 < 1e-6 * np.abs(J[:, 0] * 0.9e-3))
    assert np.all(np.abs(J_fwd[:, 3]) * 0.14 < 1e-6 * np.abs(J_fwd[:, 0] * 0.9e-3))


@pytest.mark.slow
def test_end_to_end_vmap_equals_loop_and_target_design():
    from neckjax.design.chain import ChainOptions, evaluate, evaluate_rigid

    o = ChainOptions(rtol=1e-4, atol=1e-6)
    p = nj.sagittal()
    ds = [_design(), _design(t0=1.1e-3)]
    f = eqx.filter_jit(lambda d, n: evaluate(d, n, CASE.pulse, p, MASS, options=o).criteria)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ds)
    cb = eqx.filter_jit(jax.vmap(lambda d, n: evaluate(d, n, CASE.pulse, p, MASS, options=o).criteria))(
        batch, jnp.asarray([1.0, 1.0]))  # fmt: skip
    loop = [f(d, jnp.asarray(1.0)) for d in ds]
    for i in range(2):
        for k in ("NIC", "Nij", "Nkm"):
            # batched XLA arithmetic differs in the last bits; the adaptive steps amplify that up
            # to the ODE tolerance (rtol 1e-4), so compare at that level
            assert float(cb[k][i]) == pytest.approx(float(loop[i][k]), rel=1e-3)
    rigid = eqx.filter_jit(evaluate_rigid)(CASE.pulse, p, MASS, o).criteria
    # the shipped start design (0.9 mm, 2°, R 20 mm, empty, one absorber) already meets the target
    assert float(loop[0]["NIC"]) < 0.7 * float(rigid["NIC"])


@pytest.mark.e2e
def test_cli_design_writes_outputs(tmp_path):
    import json

    from neckjax.cli.main import main

    out = tmp_path / "out"
    assert main(["design", "--out", str(out), "--no-optimise", "--no-plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["rigid"]["criteria"]["NIC"] > s["optimum"]["criteria"]["NIC"]
    assert s["optimum"]["constraints"]["u_max"] <= 0.1
    for name in ("crush_curve.csv", "pulses.csv", "neck.csv"):
        assert (out / name).stat().st_size > 0
    assert not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_optimiser_keeps_the_best_feasible_iterate(tmp_path, monkeypatch):
    """... and its value-and-gradient program is kept on disk: it holds no host callback (equinox's
    raising checks are one), so a second ``neckjax design`` loads it instead of compiling (the
    first gradient is ~30 s of a cold run's ~55 s)."""
    from neckjax.core import executables
    from neckjax.design.config import DEFAULT_CONFIG, load_config
    from neckjax.design.optimize import DesignProblem, optimise, reference_criteria

    cfg = load_config(DEFAULT_CONFIG)
    o = cfg.options
    ref = reference_criteria(cfg.vehicle, cfg.params, cfg.seat_mass, o)
    sp = cfg.space()
    pr = DesignProblem(
        sp, cfg.vehicle, cfg.params, jnp.asarray(cfg.seat_mass), jnp.asarray(1.0),
        jnp.asarray(cfg.stroke_available), jnp.asarray(cfg.mass_budget),
        jnp.asarray(cfg.stroke_efficiency), jnp.asarray(cfg.k_bottom), cfg.weights, ref,
        jnp.asarray(cfg.penalty), o,
    )  # fmt: skip
    monkeypatch.setattr(executables, "folder", lambda: tmp_path)
    executables.clear_memory()
    res = optimise(pr, n_start=1, n_local=1, steps=3, z_start=sp.z_of(cfg.start))
    executables.clear_memory()
    assert len(list(tmp_path.glob("terms_and_gradient-*.bin"))) == 1
    assert len(res.history) == 2 + 3 and res.feasible
    feas = [h["objective"] for h in res.history if h["feasible"]]
    assert float(res.terms.objective) == pytest.approx(min(feas))
    assert float(res.terms.u_max) <= cfg.stroke_available and float(res.terms.mass) <= cfg.mass_budget
    # the configured start already meets the target; the optimum is no worse
    assert float(res.terms.criteria["NIC"]) <= res.history[0]["NIC"] < 0.7 * ref["NIC"]
    assert set(res.gradient) == set(sp.names) and res.gradient["L"] == 0.0
