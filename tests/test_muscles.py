"""Active neck muscles (``muscles="reflex"``, neckjax.model.muscles): passive limit, delay chain,
statics with tone, energy, gradients, vmap, parameter files, synthetic recovery of the gains."""

import json
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import neckjax as nj
from neckjax.model import muscles
from neckjax.model.dynamics import GRAVITY, N_LINKS, HeadNeck, initial_state, n_coords

MUSCLE_LEAVES = ("k_vest", "c_vest", "k_prop", "c_prop", "t_delay", "tau_act", "M_flex_max",
                 "M_ext_max", "M_tone", "k_cocon", "w_musc")


def _zero_gains(p):
    return eqx.tree_at(lambda q: (q.k_vest, q.c_vest, q.k_prop, q.c_prop),
                       p, (0.0, 0.0, 0.0, 0.0))


def _rest_pulse(t_end=2.0):
    return nj.Pulse.from_arrays([0.0, t_end], [0.0, 0.0], [0.0, 0.0])


def test_state_layout_and_options():
    assert initial_state("1dof").shape == (18,)  # passive: exactly as before
    assert initial_state("2dof").shape == (34,)
    assert initial_state("1dof", muscles="reflex").shape == (18 + muscles.N_STATES,)
    with pytest.raises(ValueError, match="unknown muscles"):
        HeadNeck(nj.sagittal(), _rest_pulse(), muscles="hill")
    with pytest.raises(ValueError, match=r"RunConfig.muscles must be one of .*got 'active'"):
        nj.simulate(nj.sagittal(), _rest_pulse(), muscles="active")


@pytest.mark.parametrize("model", ["1dof", "2dof"])
def test_zero_gains_reproduce_the_passive_vector_field_exactly(model):
    """With zero gains (and no tone/co-contraction) the motion derivatives are bit-identical to the
    passive model's at any state; y[:N]' = y[N:2N] holds for the active field too."""
    case = nj.builtin("frontal-15g")
    p = _zero_gains(nj.sagittal())
    passive = HeadNeck(p, case.pulse, model=model)
    active = HeadNeck(p, case.pulse, model=model, muscles="reflex")
    n = n_coords(model)
    rng = np.random.default_rng(3)
    call = eqx.filter_jit(lambda field, t, y: field(t, y))
    for t in (0.01, 0.05, 0.09):
        y = initial_state(model).at[: 2 * n].set(0.2 * rng.standard_normal(2 * n))
        ya = jnp.concatenate([y, jnp.zeros(muscles.N_STATES)])
        fp, fa = call(passive, t, y), call(active, t, ya)
        np.testing.assert_array_equal(np.asarray(fa[: 2 * n + 2]), np.asarray(fp))
        np.testing.assert_array_equal(np.asarray(fa[:n]), np.asarray(ya[n : 2 * n]))
        np.testing.assert_array_equal(np.asarray(fa[2 * n + 2 :]), 0.0)


@pytest.mark.slow
def test_zero_gains_simulation_equals_passive_to_solver_tolerance():
    """The extra (zero) states enter the solver's RMS error norm, so the step sequence differs:
    the responses agree to the integration tolerance, not bit for bit."""
    case = nj.builtin("frontal-15g")
    p = _zero_gains(nj.sagittal())
    a = nj.simulate(p, case.pulse, t_end=0.1, n_save=51)
    b = nj.simulate(p, case.pulse, t_end=0.1, n_save=51, muscles="reflex")
    for name in ("head_x", "head_z", "head_rot"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-5 * np.abs(x).max())
    d = nj.simulate(nj.sagittal(), case.pulse, t_end=0.1, n_save=51, muscles="reflex")
    assert float(jnp.max(jnp.abs(d.head_rot - a.head_rot))) > 1e-3  # the default gains act


def _chain_solve(u_of_t, t_delay, n, ts, plant=None):
    """Integrate the n-stage lag chain (and optionally a plant x' = plant(x, y_n, t))."""

    def f(t, y, args):
        x = y[:n]
        if plant is None:
            return muscles.delay_chain_rhs(x, u_of_t(t, None), t_delay)
        dx = muscles.delay_chain_rhs(x, u_of_t(t, y[n]), t_delay)
        return jnp.concatenate([dx, jnp.reshape(plant(y[n], x[-1], t), (1,))])

    m = n + (0 if plant is None else 1)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(f), diffrax.Tsit5(), 0.0, float(ts[-1]), 1e-5, jnp.zeros(m),
        saveat=diffrax.SaveAt(ts=jnp.asarray(ts)),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12, jump_ts=jnp.array([0.0])),
        max_steps=100_000,
    )  # fmt: skip
    return np.asarray(sol.ys)


def test_delay_chain_step_response_is_erlang_with_mean_the_delay():
    """Step response of the chain = Erlang(n) CDF (the derivation in muscles.py), its mean delay
    ∫(1 − y) dt equals t_delay, and it approaches the exact delayed step as n grows."""
    T = 0.025
    ts = np.linspace(0.0, 0.25, 2501)
    errs = []
    for n in (muscles.N_DELAY, 16):
        y = _chain_solve(lambda t, _: 1.0, T, n, ts)[:, -1]
        np.testing.assert_allclose(y, np.asarray(muscles.erlang_step(ts, T, n)), atol=1e-8)
        mean_delay = np.trapezoid(1.0 - y, ts)
        assert mean_delay == pytest.approx(T, rel=1e-4)
        errs.append(np.trapezoid(np.abs(y - (ts >= T)), ts))  # L1 distance to the exact delay
    # L1 distance = E|D − T| for an Erlang(n) delay D: ~ T·sqrt(2/(π n)) for large n
    assert errs[1] < 0.55 * errs[0]
    assert errs[0] == pytest.approx(T * math.sqrt(2 / (math.pi * muscles.N_DELAY)), rel=0.15)


def _exact_dde(a, T, ts, dt=1e-5):
    """x'(t) = 1 − a x(t − T), x = 0 for t ≤ 0: method of steps (exact history), fine RK2."""
    n = int(round(ts[-1] / dt)) + 1
    lag = int(round(T / dt))
    x = np.zeros(n)
    for k in range(n - 1):
        xd = x[k - lag] if k >= lag else 0.0
        xd1 = x[k + 1 - lag] if k + 1 >= lag else 0.0
        # x(t - T) is known history: the trapezoidal rule is exact for its linear interpolant
        x[k + 1] = x[k] + dt * (1.0 - a * 0.5 * (xd + xd1))
    return np.interp(ts, np.arange(n) * dt, x)


def test_delay_chain_in_a_linear_feedback_loop_matches_the_exact_delay():
    """Closed loop x' = 1 − a x(t − T) with a T = 0.5 (a reflex-like loop gain): the chain's
    response stays within 3 % (of the steady state 1/a) of the exact delay-differential solution,
    and the error falls when n grows."""
    a, T = 20.0, 0.025
    ts = np.linspace(0.0, 0.4, 401)
    exact = _exact_dde(a, T, ts)
    errs = []
    for n in (muscles.N_DELAY, 16):
        y = _chain_solve(lambda t, x: x, T, n, ts, plant=lambda x, yd, t: 1.0 - a * yd)[:, -1]
        errs.append(np.max(np.abs(y - exact)) * a)
    assert errs[0] < 0.03
    assert errs[1] < 0.6 * errs[0]
    assert exact[-1] * a == pytest.approx(1.0, abs=0.01)  # settled


_UNIT_G = nj.Pulse.from_arrays([0.0, 1.0], [0.0, 0.0], [1.0, 1.0])


def _field_at(p, g):
    """Reflex model under a constant T1 field a_z = g (what ``gravity=True`` adds for g = 9.81)."""
    return HeadNeck(p, eqx.tree_at(lambda u: u.az, _UNIT_G, _UNIT_G.az * g), muscles="reflex",
                    limits="none")


def _static_state(q, p):
    n = n_coords("1dof")
    y = initial_state("1dof", muscles="reflex").at[:n].set(q)
    phi = jnp.diff(q, prepend=0.0)
    u = muscles.excitation(p, q[-1], 0.0, p.w_musc @ phi, 0.0)  # steady: chain = activation = u
    return y.at[2 * n + 2 : 2 * n + 2 + muscles.N_DELAY + 1].set(u)


def _static_residual(q, args):
    p, g = args
    qdd, _, _, k = _field_at(p, g).dynamics(0.5, _static_state(q, p))
    return k["A"] @ qdd  # moment balance at zero velocity


def _equilibrium(p):
    """Static equilibrium under gravity (no T1 motion), by continuation in the field magnitude:
    Newton-type solvers stall at the 13x jump of the Camacho tangent stiffness at φ = 0 when
    started far away. (Module-level residual with traced args: one compile for every call.)"""
    solver = optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13)
    q = jnp.zeros(n_coords("1dof"))
    for g in np.linspace(GRAVITY / 8, GRAVITY, 8):
        q = optx.least_squares(_static_residual, solver, q, args=(p, jnp.asarray(g)),
                               max_steps=500, throw=False).value
    q = optx.least_squares(_static_residual, solver, q, args=(p, jnp.asarray(GRAVITY)),
                           max_steps=500).value
    return _field_at(p, GRAVITY), _static_state(q, p)


@pytest.mark.parametrize("tone", [0.0, -1.5])
def test_static_equilibrium_with_gravity_tone_and_cocontraction(tone):
    """Gravity on, no T1 motion: at the equilibrium the muscle states equal the steady excitation,
    every derivative vanishes, and the total joint moments (passive + muscles) equal the moments of
    the gravity forces on the masses above each joint (geometry)."""
    p = eqx.tree_at(lambda q: (q.M_tone, q.k_cocon), nj.sagittal(), (tone, 2.0))
    field, y = _equilibrium(p)
    n = n_coords("1dof")
    dy = np.asarray(field(0.5, y))
    assert np.max(np.abs(dy[: 2 * n + 2 + muscles.N_DELAY + 1])) < 1e-7
    out = field.outputs(0.5, y)
    pts = np.asarray(out["points"])
    m = np.asarray(p.mass)
    # moment of gravity (-m g z) of the masses above joint k about that joint, + extension
    expected = np.array([np.sum(m[k:] * GRAVITY * -(pts[k + 1 :, 0] - pts[k, 0]))
                         for k in range(N_LINKS)])
    np.testing.assert_allclose(np.asarray(out["joint_moment"]), expected, rtol=1e-8, atol=1e-10)
    assert float(out["muscle_activation"]) == pytest.approx(float(out["muscle_excitation"]))
    if tone:  # an extensor tone (M_tone < 0) extends the head (θ_8 larger) against gravity
        _, y0 = _equilibrium(eqx.tree_at(lambda q: q.M_tone, p, 0.0))
        assert float(y[n - 1]) > float(y0[n - 1]) + 1e-3


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_power_balance_with_muscles_tone_cocontraction_and_t1_rotation():
    """T + V + E_diss = work_in (field + T1 rotation + muscle work) along a rear pulse with T1
    rotation, with tone and co-contraction (whose energy is in V); the muscles do real work."""
    case = nj.builtin("rear-32kmh")
    t = np.asarray(case.pulse.t)
    pulse = case.pulse.with_rotation(np.deg2rad(-12.0) * np.sin(np.pi * np.clip(t / 0.15, 0, 1)) ** 2)
    p = eqx.tree_at(lambda q: (q.M_tone, q.k_cocon), nj.sagittal(), (-2.0, 5.0))
    field = HeadNeck(p, pulse, muscles="reflex")
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Kvaerno5(), 0.0, 0.12, 1e-5,
        initial_state("1dof", muscles="reflex"), saveat=diffrax.SaveAt(ts=jnp.linspace(0, 0.12, 61)),
        stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-8), max_steps=16384,
    )  # fmt: skip
    out = jax.vmap(field.outputs)(sol.ts, sol.ys)
    residual = out["kinetic"] + out["potential"] + out["dissipated"] - out["work_in"]
    assert float(jnp.max(jnp.abs(residual)) / jnp.max(jnp.abs(out["work_in"]))) < 1e-5
    assert float(jnp.max(jnp.abs(out["muscle_work"]))) > 0.05 * float(jnp.max(out["work_in"]))
    assert float(jnp.max(jnp.abs(out["muscle_moment"]))) > 1.0  # N m


def _scalar_output(params, pulse):
    r = nj.simulate(
        params, pulse, t_end=0.06, n_save=7, solver=diffrax.Tsit5(), muscles="reflex",
        stepsize_controller=diffrax.ConstantStepSize(), dt0=2e-5, max_steps=3001,
    )  # fmt: skip
    return r.head_x[-1] + 0.05 * r.head_rot[-1] + 0.01 * r.oc_my[-2]


@pytest.mark.slow
def test_gradients_of_the_muscle_leaves_match_finite_differences():
    case = nj.builtin("frontal-15g")
    p = eqx.tree_at(lambda q: (q.M_tone, q.k_cocon), nj.sagittal(), (-1.0, 3.0))
    p = eqx.tree_at(lambda q: q.w_musc, p, jnp.linspace(0.6, 1.4, N_LINKS))
    g = jax.grad(_scalar_output)(p, case.pulse)
    f = jax.jit(_scalar_output)
    rng = np.random.default_rng(1)
    for name in MUSCLE_LEAVES:
        leaf = np.asarray(getattr(p, name))
        v = rng.standard_normal(leaf.shape)
        scale = np.maximum(np.abs(leaf), 1e-3)
        h = 1e-5

        def at(sign):
            return float(f(eqx.tree_at(lambda q: getattr(q, name), p,
                                       jnp.asarray(leaf + sign * h * v * scale)), case.pulse))

        fd = (at(+1) - at(-1)) / (2 * h)
        ad = float(np.sum(np.asarray(getattr(g, name)) * v * scale))
        assert ad == pytest.approx(fd, rel=1e-4, abs=1e-9), name
        if name not in ("M_flex_max",):  # the flexor cap is not reached in a frontal test
            assert abs(ad) > 1e-7, name


@pytest.mark.slow
def test_vmap_over_muscle_parameters_equals_loop():
    case = nj.builtin("frontal-15g")
    base = nj.sagittal()
    sets = [eqx.tree_at(lambda q: (q.k_vest, q.t_delay), base, (k, d))
            for k, d in ((10.0, 0.02), (30.0, 0.025), (90.0, 0.04))]
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *sets)
    run = lambda q: nj.simulate(q, case.pulse, t_end=0.1, n_save=51, muscles="reflex")  # noqa: E731
    vm = jax.vmap(run)(batch)
    for i, q in enumerate(sets):
        r = run(q)
        for name in ("head_x", "head_rot"):
            a, b = np.asarray(getattr(vm, name)[i]), np.asarray(getattr(r, name))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * np.abs(b).max())
    assert float(jnp.ptp(vm.head_rot[:, -1])) > 1e-3


def test_parameter_files_with_and_without_muscle_fields(tmp_path):
    p = eqx.tree_at(lambda q: (q.k_vest, q.w_musc), nj.sagittal(), (55.0, jnp.full(8, 0.5)))
    path = tmp_path / "p.json"
    nj.save_params(p, path)
    d = json.loads(path.read_text())
    assert d["units"]["k_vest"] == "N m/rad" and d["units"]["t_delay"] == "s"
    q = nj.load_params(path)
    assert float(q.k_vest) == 55.0 and np.all(np.asarray(q.w_musc) == 0.5)
    for name in MUSCLE_LEAVES:  # a file from before the muscles existed: defaults
        del d["values"][name], d["units"][name]
    path.write_text(json.dumps(d))
    q = nj.load_params(path)
    assert float(q.k_vest) == muscles.K_VEST and float(q.t_delay) == muscles.T_DELAY
    bad = eqx.tree_at(lambda q: q.t_delay, p, 0.0)
    with pytest.raises(ValueError, match="'t_delay'.*s"):
        bad.validate()


@pytest.mark.slow
def test_synthetic_recovery_of_the_controller_gains(tmp_path):
    """Noisy synthetic responses of the reflex model with known gains (k_vest ×2, c_vest ×0.5 of
    the defaults): LM from the defaults recovers both within 5 % and stops on a criterion."""
    from neckjax.fit.config import build_problem, load_config
    from neckjax.fit.optimize import OptimizerSettings, run_start

    cfg = tmp_path / "syn.toml"
    cfg.write_text("""
[model]
muscles = "reflex"
rtol = 1e-6
atol = 1e-8
[[experiments]]
name = "synthetic"
source = "frontal-15g"
window = [0.0, 0.15]
channels = { head_x = 1.0, head_z = 1.0, head_rot = 1.0 }
truth = { k_vest = 2.0, c_vest = 0.5 }
noise = 0.01
seed = 2
[[parameters]]
name = "k_vest"
[[parameters]]
name = "c_vest"
[loss]
sd_floor = 0.0
""")
    problem, info = build_problem(load_config(str(cfg)))
    res = run_start(problem, problem.pmap.z0(), OptimizerSettings(max_steps=30))
    v = np.exp(np.asarray(res.z))
    np.testing.assert_allclose(v, [2.0, 0.5], rtol=0.05)
    assert res.converged and res.criterion in ("ftol", "gtol", "xtol", "cauchy", "stall")
