"""Invariants, statics, gradients, vmap and compile behaviour of the head-neck model."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import neckjax as nj
from neckjax.model import stiffness
from neckjax.model.dynamics import N_LINKS, HeadNeck, initial_state, n_coords, unpack
from neckjax.simulation.simulate import _TRACES

MODELS = ["1dof", "2dof"]
LAWS = ["camacho", "thesis"]


def _undamped(params):
    return eqx.tree_at(
        lambda p: (p.c_rot, p.c_axial), params, (params.c_rot * 0.0, params.c_axial * 0.0)
    )


def _rest_pulse():
    t = np.array([0.0, 2.0])
    return nj.Pulse.from_arrays(t, np.zeros(2), np.zeros(2))

def _combinations(fast):
    """Both models × both laws: ``fast`` in the fast tier, the other three slow."""
    combos = [(m, law) for law in ("camacho", "thesis") for m in ("1dof", "2dof")]
    return [c if c == fast else pytest.param(*c, marks=pytest.mark.slow) for c in combos]



@pytest.mark.parametrize("model, law", _combinations(fast=("1dof", "camacho")))
def test_energy_conserved_without_damping_and_input(model, law):
    """No damping, no pulse, an initial kick that drives several joints into their smooth stops:
    E_kin + V must stay constant (relative drift < 1e-8 over 1 s; with the thesis law the kick
    reaches a stop only after 0.4 s)."""
    params = _undamped(nj.sagittal())
    field = HeadNeck(params, _rest_pulse(), model=model, law=law, limits="smooth")
    n = n_coords(model)
    y0 = initial_state(model)
    rates = 3.0 * jnp.array([1.0, -2.0, 3.0, -2.0, 2.0, -3.0, 4.0, -3.0])  # [rad/s]
    y0 = y0.at[n : n + N_LINKS].set(rates)
    if model == "2dof":
        y0 = y0.at[n + N_LINKS : 2 * n].set(20.0)  # axial rates, scaled units (mm/s)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, 1.0, 1e-5, y0,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0, 1, 201)),
        stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-14),
        max_steps=200_000,
    )  # fmt: skip
    out = jax.vmap(field.outputs)(sol.ts, sol.ys)
    energy = np.asarray(out["kinetic"] + out["potential"])
    phi = np.asarray(out["phi"])
    hit = (phi > np.asarray(params.lim_ext)) | (-phi > np.asarray(params.lim_flex))
    assert hit.any(), "the kick should reach at least one rotational limit"
    assert np.ptp(energy) / energy[0] < 1e-8
    assert np.all(np.asarray(out["dissipated"]) == 0.0)


@pytest.mark.parametrize("model, gravity, c_lim", [
    ("1dof", False, 0.0),
    pytest.param("2dof", False, 0.0, marks=pytest.mark.slow),
    pytest.param("1dof", True, 2.0, marks=pytest.mark.slow),
    pytest.param("2dof", True, 2.0, marks=pytest.mark.slow),
])  # fmt: skip
def test_power_balance_with_damping_input_and_t1_rotation(model, gravity, c_lim):
    """T + V + E_diss = W_in along a rear impact with T1 rotation; with gravity (its work is part
    of W_in: the field is -(a_T1 + g)) and gated stop damping c_lim [N m s/rad] in the stops."""
    case = nj.builtin("rear-32kmh")
    t = np.asarray(case.pulse.t)
    pulse = case.pulse.with_rotation(np.deg2rad(-12.0) * np.sin(np.pi * np.clip(t / 0.15, 0, 1)) ** 2)
    params = eqx.tree_at(lambda p: p.c_lim, nj.sagittal(), jnp.asarray(c_lim))
    r = nj.simulate(params, pulse, model=model, limits="smooth", gravity=gravity, t_end=0.2)
    residual = r.kinetic + r.potential + r.dissipated - r.work_in
    assert float(jnp.max(jnp.abs(residual)) / jnp.max(jnp.abs(r.work_in))) < 1e-5
    assert float(r.dissipated[-1]) > 0.1 * float(jnp.max(r.work_in))  # damping really worked
    if c_lim > 0:  # the gated stop damping was switched on during the run
        assert float(jnp.max(stiffness.limit_damping(r.phi, params, "smooth"))) > 0.1 * c_lim


@pytest.mark.parametrize("model, law", _combinations(fast=("2dof", "camacho")))
def test_static_equilibrium_matches_moment_of_field_forces(model, law):
    """Under a constant forward T1 acceleration the equilibrium joint moments equal the moments of
    the inertial field forces of all masses above each joint, computed from the geometry."""
    ax = 20.0  # [m/s^2]
    params = nj.sagittal()
    n = n_coords(model)

    unit = nj.Pulse.from_arrays([0.0, 1.0], [1.0, 1.0], [0.0, 0.0])

    def field_at(a):
        pulse = eqx.tree_at(lambda p: p.ax, unit, unit.ax * a)
        return HeadNeck(params, pulse, model=model, law=law, limits="none")

    def residual(q, a):
        y = initial_state(model).at[:n].set(q)
        f = field_at(a)
        qdd, _, _, k = f.dynamics(0.5, y)
        return k["A"] @ qdd  # = Q - Tᵀτ (- axial forces) at zero velocity: a moment balance

    # Continuation in the load: Newton from the unloaded posture diverges on the exponential law.
    # Start on the extension branch (φ > 0): at φ = 0 the two Camacho branches meet with a 13x jump
    # in tangent stiffness. Levenberg-Marquardt is robust against the exponential law.
    q = jnp.cumsum(jnp.full(N_LINKS, 1e-3))
    if model == "2dof":
        q = jnp.concatenate([q, jnp.zeros(N_LINKS)])
    solver = optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13)
    for a in np.linspace(ax / 4, ax, 4):
        q = optx.least_squares(residual, solver, q, args=a, max_steps=500).value
    field = field_at(ax)
    sol = optx.least_squares(residual, solver, q, args=ax, max_steps=500)
    assert float(jnp.max(jnp.abs(field(0.5, initial_state(model).at[:n].set(sol.value))[n : 2 * n]))) < 1e-6
    y = initial_state(model).at[:n].set(sol.value)
    out = field.outputs(0.5, y)
    phi = np.asarray(out["phi"])
    assert np.all(phi > 0), "a forward T1 acceleration extends every joint"
    pts = np.asarray(out["points"])  # (9, 2): T1 origin, then mass points
    m = np.asarray(params.mass)
    expected = np.array([np.sum(m[k:] * ax * (pts[k + 1 :, 1] - pts[k, 1])) for k in range(N_LINKS)])
    np.testing.assert_allclose(np.asarray(out["joint_moment"]), expected, rtol=1e-9, atol=1e-12)
    if model == "2dof":  # axial springs carry the field's component along each link
        st = unpack(y, model)
        # static axial balance of link k: k_e,k (l_k - l0_k) = the component along link k of the
        # field forces -m_i a_T1 of all masses from k up (unpack gives the extension in m)
        ext = np.asarray(st.ext)
        e = pts[1:] - pts[:-1]
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        along = np.array([np.sum(m[k:]) * (-ax) * e[k, 0] for k in range(N_LINKS)])
        np.testing.assert_allclose(np.asarray(params.k_axial) * ext, along, rtol=1e-6, atol=1e-9)


def test_stiffness_potentials_are_integrals_of_moments():
    params = nj.sagittal()
    phi = jnp.linspace(-0.3, 0.3, 41)[:, None] * jnp.ones(N_LINKS)
    for law in LAWS:
        dV = jax.vmap(jax.grad(lambda p: jnp.sum(stiffness.elastic_potential(p, params, law))))(phi)
        np.testing.assert_allclose(dV, stiffness.elastic_moment(phi, params, law), rtol=1e-10, atol=1e-12)
    for limits in ["smooth", "stop"]:
        dV = jax.vmap(jax.grad(lambda p: jnp.sum(stiffness.limit_potential(p, params, limits))))(phi)
        np.testing.assert_allclose(
            dV, stiffness.limit_moment(phi, 0.0 * phi, params, limits), rtol=1e-10, atol=1e-9
        )


def test_camacho_law_reference_values():
    """Hand-computed values of the two laws at C2-C3 in extension (docs/model.md §2.3: 19.9 vs 2.97 N·m
    at the 6.6° limit)."""
    params = nj.sagittal()
    j = nj.model.params.JOINT_NAMES.index("C2-C3")
    phi = jnp.zeros(N_LINKS).at[j].set(np.deg2rad(6.6))
    u = 1.0137 * 6.6
    assert float(stiffness.elastic_moment(phi, params, "camacho")[j]) == pytest.approx(0.0037 * (np.exp(u) - 1), rel=1e-12)
    assert float(stiffness.elastic_moment(phi, params, "camacho")[j]) == pytest.approx(2.97, abs=0.01)
    assert float(stiffness.elastic_moment(phi, params, "thesis")[j]) == pytest.approx(19.9, abs=0.1)
    flex = jnp.zeros(N_LINKS).at[j].set(-np.deg2rad(5.0))
    assert float(stiffness.elastic_moment(flex, params, "camacho")[j]) == pytest.approx(
        -0.1029 * (np.exp(0.4714 * 5.0) - 1), rel=1e-12
    )


def test_t1_axes_are_lab_axes_rotated_by_t1():
    case = nj.builtin("frontal-15g")
    t = np.asarray(case.pulse.t)
    beta = np.deg2rad(20.0) * np.clip(t / 0.15, 0, 1) ** 2
    r = nj.simulate(nj.sagittal(), case.pulse.with_rotation(beta), t_end=0.2)
    head = np.asarray(r.points[:, -1, :])
    b = np.asarray(r.t1_rot)
    # lab = R(beta) @ t1, with R counter-clockwise in (x, z)
    h0 = head[0]
    x_t1 = np.asarray(r.head_x_t1) + h0[0]
    z_t1 = np.asarray(r.head_z_t1) + h0[1]
    np.testing.assert_allclose(np.cos(b) * x_t1 - np.sin(b) * z_t1, head[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.sin(b) * x_t1 + np.cos(b) * z_t1, head[:, 1], atol=1e-12)
    np.testing.assert_allclose(np.asarray(r.head_rot), np.asarray(r.head_rot_t1) + b, atol=1e-12)
    assert abs(float(r.t1_rot[-1]) - np.deg2rad(20.0)) < 1e-9


def test_stiff_neck_follows_t1_rotation():
    """A neck 1e4 x stiffer than nominal rotates rigidly with T1: the head stays put in T1 axes."""
    p = nj.sagittal()
    p = eqx.tree_at(lambda q: (q.A_flex, q.A_ext), p, (p.A_flex * 1e4, p.A_ext * 1e4))
    t = np.linspace(0, 0.2, 201)
    beta = np.deg2rad(15.0) * np.sin(np.pi * t / 0.4) ** 2
    pulse = nj.Pulse.from_arrays(t, np.zeros_like(t), np.zeros_like(t), beta)
    r = nj.simulate(p, pulse, limits="none", t_end=0.2)
    assert float(jnp.max(jnp.abs(r.head_rot_t1))) < 0.05 * float(jnp.max(r.t1_rot))
    assert float(r.head_rot[-1]) == pytest.approx(float(r.t1_rot[-1]), rel=0.02)


def _scalar_output(params, pulse):
    # Fixed steps make the discrete solution a smooth function of the parameters, so that central
    # differences are accurate to ~1e-8 and test the derivatives of the vector field and of the
    # solve (adaptive step selection would add tolerance-level noise to the differences).
    r = nj.simulate(
        params, pulse, t_end=0.08, n_save=9, solver=diffrax.Tsit5(),
        stepsize_controller=diffrax.ConstantStepSize(), dt0=2e-5, max_steps=4001,
    )  # fmt: skip
    return r.head_x[-1] + 0.05 * r.head_rot[6] + 0.01 * r.oc_fz[-1] / 100.0


@pytest.mark.slow  # ~400 s wall on the loaded 2-core machine (reverse mode through 4000 steps)
def test_gradient_matches_finite_differences_for_every_leaf():
    """d(output)/d(leaf) along a random direction per leaf vs central differences, frontal 15 g
    case to 80 ms (stops engaged at several joints; c_lim switched on so that it matters)."""
    case = nj.builtin("frontal-15g")
    params = eqx.tree_at(lambda p: p.c_lim, nj.sagittal(), jnp.asarray(2.0))
    grad = jax.grad(_scalar_output)(params, case.pulse)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    gleaves = jax.tree_util.tree_leaves(grad)
    f = jax.jit(_scalar_output)
    # The differences' noise floor: 4000 fixed steps leave ~1e-12 relative round-off in the output
    # (measured on the inertia leaf, whose derivative is 2.5e-6: differences at h = 1e-6, 1e-5 and
    # 1e-4 lie 3e-8, 1e-9 and 5e-10 from reverse mode, falling as 1/h; it failed abs=1e-9 once
    # the trig identities changed the round-off), so |fd - ad| <= 1e-12 |f| / h + 1e-4 |fd|
    noise = 1e-12 * abs(float(f(params, case.pulse)))
    rng = np.random.default_rng(0)
    checked = 0
    for i, (leaf, g) in enumerate(zip(leaves, gleaves)):
        v = rng.standard_normal(np.shape(leaf))
        scale = np.maximum(np.abs(np.asarray(leaf)), 1e-3)
        h = 1e-5
        step = h * v * scale

        def at(sign):
            new = list(leaves)
            new[i] = leaf + sign * step
            return float(f(jax.tree_util.tree_unflatten(treedef, new), case.pulse))

        fd = (at(+1) - at(-1)) / (2 * h)
        ad = float(np.sum(np.asarray(g) * v * scale))
        assert ad == pytest.approx(fd, rel=1e-4, abs=noise / h), f"leaf {i}"
        checked += abs(ad) > 1e-9
    assert checked >= 10  # most leaves influence the response (axial ones do not in 1-DOF)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_vmap_over_parameter_sets_equals_loop_and_no_recompile():
    case = nj.builtin("rear-32kmh")
    base = nj.sagittal()
    sets = [nj.with_head_mass(base, m) for m in (3.0, 4.7, 6.0)]
    sets[1] = eqx.tree_at(lambda p: p.c_rot, sets[1], sets[1].c_rot * 2.0)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *sets)
    run = lambda p: nj.simulate(p, case.pulse, t_end=0.2, n_save=101)
    vm = jax.vmap(run)(batch)
    before = _TRACES["simulate"]
    loop = [run(p) for p in sets]
    assert _TRACES["simulate"] - before <= 1  # one trace for the unbatched signature, then none
    # Rodas5P is linearly implicit (no Newton iteration). Under vmap its linear solves run as
    # batched kernels whose round-off differs from the unbatched ones, the error estimates differ
    # in the last digits and the adaptive steps drift apart a little: the members agree with the
    # loop to 1.3e-7 of the peak (measured 2026-12-17 at the default rtol 1e-6), not bit for bit.
    for i, r in enumerate(loop):
        for name in ("head_x", "head_z", "head_rot"):
            a, b = np.asarray(getattr(vm, name)[i]), np.asarray(getattr(r, name))
            np.testing.assert_allclose(a, b, rtol=0, atol=2e-6 * np.abs(b).max())
    assert bool(jnp.all(vm.ok))
    again = run(nj.with_head_mass(base, 5.5))  # new values: no new trace
    assert _TRACES["simulate"] - before <= 1
    assert float(jnp.max(jnp.abs(again.head_x))) > 0.0


def test_throw_false_reports_failure():
    case = nj.builtin("rear-32kmh")
    r = nj.simulate(nj.sagittal(), case.pulse, t_end=0.2, max_steps=16, throw=False)
    assert not bool(r.ok)
    assert "max" in r.message.lower()
    # the code is diffrax's: Response.result is its RESULTS item, and 0 (the code ok compares
    # against without importing diffrax) is diffrax's "successful"
    assert r.result == diffrax.RESULTS.max_steps_reached
    assert int(r.result_code) == int(diffrax.RESULTS.max_steps_reached._value)
    assert diffrax.RESULTS.successful._value == 0
    with pytest.raises(Exception, match="maximum number of solver steps"):
        nj.simulate(nj.sagittal(), case.pulse, t_end=0.2, max_steps=16)


def test_bad_parameters_and_options():
    p = nj.sagittal()
    neg = eqx.tree_at(lambda q: q.mass, p, p.mass.at[3].set(-1.0))
    with pytest.raises(ValueError, match="'mass'.*kg.*C4-C5"):
        nj.simulate(neg, nj.builtin("rear-32kmh").pulse)
    short = eqx.tree_at(lambda q: q.length, p, p.length.at[0].set(0.0))
    with pytest.raises(ValueError, match="'length'.*m"):
        short.validate()
    with pytest.raises(ValueError, match=r"RunConfig.law must be one of .*got 'linear'"):
        nj.simulate(p, nj.builtin("rear-32kmh").pulse, law="linear")
    with pytest.raises(ValueError, match=r"RunConfig.model must be one of .*got '3dof'"):
        nj.simulate(p, nj.builtin("rear-32kmh").pulse, model="3dof")
    with pytest.raises(ValueError, match="trailing shape"):
        nj.NeckParams(**{**{k: getattr(p, k) for k in p.to_dict()["values"]}, "mass": jnp.ones(7)})


def test_params_json_roundtrip_and_errors(tmp_path):
    p = nj.with_head_mass(nj.frontal(), 3.0)
    path = tmp_path / "p.json"
    nj.save_params(p, path)
    q = nj.load_params(path)
    assert q.plane == "frontal"
    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(q)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    import json

    d = json.loads(path.read_text())
    d["values"]["stiffness"] = 1.0
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="unknown field.*stiffness"):
        nj.load_params(path)
    del d["values"]["stiffness"]
    d["units"]["length"] = "mm"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="'length'.*'mm'.*expected 'm'"):
        nj.load_params(path)
