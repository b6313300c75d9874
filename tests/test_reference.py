"""neckjax against the independent sympy/scipy reference model (``tests/reference_model.py``).

The reference (equations derived separately from the Lagrangian, integrated with scipy Radau at
rtol 1e-10) agrees with ``neckjax.simulate`` for both models, both laws, with and without T1
rotation, for the thesis' linear stops (``limits="stop"``) and without stops, and for the
frontal-plane parameter set (lateral bending); the issue asked for 0.01 mm and 0.01 deg, the
tolerances below are set from the measured agreement.

The sagittal load case is the built-in ``rear-32kmh`` half-sine (Δv 5 m/s in 100 ms), 0-200 ms (the
primary excursion peaks at 105-120 ms), with the default smooth stops; the rotation case adds a
smooth T1 extension history of 10 deg over 150 ms. The frontal-plane case is the built-in
``lateral`` half-sine (10 g, 80 ms). A reference run takes ~30 s on the 2-core machine (plus ~10 s
to compile each combination's C right-hand side once), so every combination is marked ``slow``.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import neckjax  # noqa: F401  (float64)
from neckjax.model.params import sagittal
from neckjax.simulation.cases import builtin

from reference_model import DEG, N, RefInput, RefParams, Reference

T_END = 0.2
TS = np.linspace(0.0, T_END, 201)
# neckjax tolerances for the comparison. The reference runs at rtol 1e-10 / atol 1e-12. neckjax at
# 1e-8 / 1e-10 agrees with it to 2e-7..2e-6 mm and 1e-7..1e-6 deg on the 8 smooth-stop
# combinations, to 9.1e-6 mm / 4.0e-6 deg with the linear stops (their kinks cost accuracy) and to
# 2.5e-6 mm / 1.5e-6 deg on the lateral case (measured 2026-12-17); the tolerances are ~10x the
# worst of these.
NJ_RTOL, NJ_ATOL, NJ_MAX_STEPS = 1e-8, 1e-10, 400_000
TOL_MM = 1e-4
TOL_DEG = 1e-4
BETA_TOTAL = 10.0 * DEG
BETA_RISE = 0.150


def _beta_history(t):
    """Smooth T1 extension: 10 deg over 150 ms, zero rate and acceleration at both ends."""
    s = np.clip(np.asarray(t) / BETA_RISE, 0.0, 1.0)
    return BETA_TOTAL * (s - np.sin(2 * np.pi * s) / (2 * np.pi))


def _pulse(rotation: bool, case: str = "rear-32kmh"):
    pulse = builtin(case).pulse
    if rotation:
        t = _samples(pulse)["t"]
        pulse = pulse.with_rotation(_beta_history(t), t=t)
    return pulse


def _samples(pulse):
    if hasattr(pulse, "samples"):  # real samples (the Pulse arrays may be padded)
        return pulse.samples()
    return {k: np.asarray(getattr(pulse, k)) for k in ("t", "ax", "az", "theta")}


def _params(case: str):
    """The case's own parameter set (sagittal or frontal plane) with its head mass."""
    from neckjax import default_params, with_head_mass

    c = builtin(case)
    return sagittal() if case == "rear-32kmh" else with_head_mass(default_params(c.plane), c.head_mass)


def reference_run(model, law, rotation, limits="smooth", case="rear-32kmh"):
    return _reference_run(model, law, rotation, limits, case)  # one cache key however called


@functools.lru_cache(maxsize=None)
def _reference_run(model, law, rotation, limits, case):
    ref = Reference(RefParams.from_neckjax(_params(case)), model=model, law=law, limits=limits)
    return ref.simulate(RefInput.from_pulse(_pulse(rotation, case)), TS)


def neckjax_run(model, law, rotation, limits="smooth", case="rear-32kmh"):
    return _neckjax_run(model, law, rotation, limits, case)


@functools.lru_cache(maxsize=None)
def _neckjax_run(model, law, rotation, limits, case):
    from neckjax import simulate

    return simulate(
        _params(case), _pulse(rotation, case), model=model, law=law, limits=limits, ts=TS,
        rtol=NJ_RTOL, atol=NJ_ATOL, max_steps=NJ_MAX_STEPS,
    )  # fmt: skip


def _errors(model, law, rotation, limits="smooth", case="rear-32kmh"):
    ref = reference_run(model, law, rotation, limits, case)
    res = neckjax_run(model, law, rotation, limits, case)
    assert bool(res.ok), res.message
    np.testing.assert_allclose(np.asarray(res.t), TS, rtol=0, atol=1e-15)
    ex = np.max(np.abs(np.asarray(res.head_x) - ref.head_x)) * 1e3
    ez = np.max(np.abs(np.asarray(res.head_z) - ref.head_z)) * 1e3
    er = np.max(np.abs(np.asarray(res.head_rot) - ref.head_rot)) / DEG
    ephi = np.max(np.abs(np.asarray(res.phi) - ref.phi)) / DEG
    return ref, res, dict(x_mm=ex, z_mm=ez, rot_deg=er, phi_deg=ephi)


_COMBOS = [
    pytest.param("1dof", "camacho", True, id="1dof-camacho-rot", marks=pytest.mark.slow),
    pytest.param("1dof", "camacho", False, id="1dof-camacho", marks=pytest.mark.slow),
    pytest.param("1dof", "thesis", False, id="1dof-thesis", marks=pytest.mark.slow),
    pytest.param("1dof", "thesis", True, id="1dof-thesis-rot", marks=pytest.mark.slow),
    pytest.param("2dof", "camacho", False, id="2dof-camacho", marks=pytest.mark.slow),
    pytest.param("2dof", "camacho", True, id="2dof-camacho-rot", marks=pytest.mark.slow),
    pytest.param("2dof", "thesis", False, id="2dof-thesis", marks=pytest.mark.slow),
    pytest.param("2dof", "thesis", True, id="2dof-thesis-rot", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("model,law,rotation", _COMBOS)
def test_simulate_matches_reference(model, law, rotation):
    ref, res, err = _errors(model, law, rotation)
    # the case must be non-trivial: large displacement, rotation and (with rotation) T1 motion
    assert ref.head_x.min() < -0.1 and ref.head_rot.max() > 50 * DEG
    assert err["x_mm"] < TOL_MM and err["z_mm"] < TOL_MM, err
    assert err["rot_deg"] < TOL_DEG and err["phi_deg"] < TOL_DEG, err
    # in T1 axes the head rotation is the sum of the joint angles
    np.testing.assert_allclose(np.asarray(res.head_rot_t1), ref.head_rot_t1, rtol=0, atol=TOL_DEG * DEG)
    if rotation:
        beta = _beta_history(TS)
        np.testing.assert_allclose(ref.head_rot - ref.head_rot_t1, beta, rtol=0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("limits", ["none", "stop"])
def test_simulate_matches_reference_without_and_with_linear_stops(limits):
    """limits='none' (pure laws; the stiffer thesis law keeps the rotation bounded) and the
    thesis-faithful linear stops, which the rear case drives into (C1-C2, C2-C3 extension)."""
    ref, _, err = _errors("1dof", "thesis", False, limits=limits)
    assert err["x_mm"] < TOL_MM and err["z_mm"] < TOL_MM and err["rot_deg"] < TOL_DEG, err
    if limits == "stop":
        assert np.any(ref.phi > RefParams.from_neckjax(sagittal()).lim_ext)  # a stop was hit


@pytest.mark.slow
def test_frontal_plane_parameters_match_reference_in_lateral_bending():
    """The frontal-plane set (symmetric law, zero initial angles, thesis Tables 4.1-4.4) on the
    built-in lateral case: a 1-DOF reference run with the frontal parameter values."""
    ref, res, err = _errors("1dof", "camacho", False, case="lateral")
    assert np.max(np.abs(ref.head_x)) > 0.05 and np.max(np.abs(ref.head_rot)) > 30 * DEG
    assert err["x_mm"] < TOL_MM and err["z_mm"] < TOL_MM, err
    assert err["rot_deg"] < TOL_DEG and err["phi_deg"] < TOL_DEG, err


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_reference_energy_balance():
    """The reference's own power balance, dE/dt = Q.dTheta/dt - 2R - M1 dbeta/dt (with T1 rotation)."""
    for args in [("1dof", "camacho", True)]:
        r = reference_run(*args)
        resid = r.kinetic + r.potential + r.dissipated - r.work_in
        assert np.max(np.abs(resid)) / np.max(np.abs(r.work_in)) < 1e-7
        assert np.max(r.work_in) > 1.0  # J: the pulse does real work


def test_reference_input_interpolation_matches_pulse():
    """The reference re-implements the pulse interpolation in NumPy; check it against Pulse."""
    pulse = _pulse(True)
    inp = RefInput.from_pulse(pulse)
    tt = np.concatenate([np.random.default_rng(0).uniform(-0.01, 0.31, 400), [0.0, 0.05, 0.3]])
    for t in tt:
        ax, az = pulse.accel(t)
        b, bd, bdd = pulse.rotation(t)
        np.testing.assert_allclose(inp.accel(t), (float(ax), float(az)), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(inp.rotation(t), (float(b), float(bd), float(bdd)), rtol=1e-10, atol=1e-10)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
@pytest.mark.parametrize("model", ["1dof", "2dof"])
def test_reference_generalized_forces_equal_vector_statics(model):
    """Reference self-check by vector statics at a random configuration (no velocity, no rotation):
    the derived generalized forces summed from the head down equal the moments of the inertial forces
    -m_i a about each joint (what the joint moments must balance), the length rows equal the axial
    components of the distal field forces, and the elastic rows are T^T M(phi) + k_e (l - l0)."""
    p = RefParams.from_neckjax(sagittal())
    ref = Reference(p, model=model, law="camacho", limits="smooth")
    rng = np.random.default_rng(2)
    q = ref.q0() + np.concatenate([rng.normal(0, 3 * DEG, N), rng.normal(0, 1e-4, ref.nq - N)])
    acc = (20.0, -5.0)
    Q = ref.generalized_force(q, acc)
    pts = ref.d.points(q, 0.0, ref.Pn).T  # (8, 2): mass points, x forward, z up
    joints = np.vstack([[0.0, 0.0], pts[:-1]])  # lower joint of link i
    field = -p.mass[:, None] * np.asarray(acc)  # inertial force on each mass
    for k in range(N):
        arm = pts[k:] - joints[k]
        moment_ccw = np.sum(arm[:, 0] * field[k:, 1] - arm[:, 1] * field[k:, 0])  # + = extension
        assert abs(np.sum(Q[k:N]) - moment_ccw) < 1e-12 * max(1.0, abs(moment_ccw))
        if model == "2dof":
            e_k = (pts[k] - joints[k]) / np.linalg.norm(pts[k] - joints[k])
            assert abs(Q[N + k] - np.sum(field[k:] @ e_k)) < 1e-11
    zero = np.zeros(ref.nq)
    F = ref.forces(q, zero, (0.0, 0.0, 0.0), acc)[1]
    phi = ref.phi(q)
    el = np.zeros(ref.nq)
    Mj = ref.joint_law(phi)
    el[:N] = Mj - np.append(Mj[1:], 0.0)
    if model == "2dof":
        el[N:] = p.k_axial * (q[N:] - p.length)
    np.testing.assert_allclose(F, Q - el, rtol=1e-12, atol=1e-9)


def _random_state(ref, rng, spread_deg=6.0):
    q = ref.q0() + np.concatenate([rng.normal(0, spread_deg * DEG, N), rng.normal(0, 2e-4, ref.nq - N)])
    qd = np.concatenate([rng.normal(0, 20.0, N), rng.normal(0, 0.05, ref.nq - N)])
    return q, qd


@pytest.mark.parametrize("model", ["1dof", pytest.param("2dof", marks=pytest.mark.slow)])
def test_closed_form_terms_match_reference(model):
    """neckjax's closed-form A, h and Q (neckjax.model.dynamics) against the sympy-derived ones."""
    import jax.numpy as jnp

    from neckjax.model import dynamics as dyn

    params = sagittal()
    ref = Reference(RefParams.from_neckjax(params), model=model)
    rng = np.random.default_rng(7)
    for _ in range(3):
        q, qd = _random_state(ref, rng)
        beta, dbeta, ddbeta = rng.normal(0, 0.3), rng.normal(0, 5.0), rng.normal(0, 300.0)
        Theta = jnp.asarray(q[:N] + beta)
        l = jnp.asarray(q[N:] if model == "2dof" else ref.p.length)
        ldot = jnp.asarray(qd[N:] if model == "2dof" else np.zeros(N))
        A = np.asarray(dyn.mass_matrix(Theta, l, params, model))
        A_ref = ref.mass_matrix(q, beta)
        np.testing.assert_allclose(A, A_ref, rtol=1e-13, atol=1e-15 * np.abs(A_ref).max())
        # velocity terms: neckjax uses lab rates dTheta = dtheta + dbeta
        h = np.asarray(dyn.velocity_terms(Theta, l, jnp.asarray(qd[:N] + dbeta), ldot, params, model))
        h_ref = ref.velocity_terms(q, qd, (beta, dbeta, 0.0))
        np.testing.assert_allclose(h, h_ref, rtol=1e-11, atol=1e-11 * np.abs(h_ref).max())
        # the base acceleration enters as A (ddbeta on the angle rows), i.e. Theta_dd = theta_dd + ddbeta
        h_acc = ref.velocity_terms(q, qd, (beta, dbeta, ddbeta)) - h_ref
        e = np.concatenate([np.ones(N), np.zeros(ref.nq - N)])
        np.testing.assert_allclose(h_acc, A_ref @ e * ddbeta, rtol=1e-11, atol=1e-11 * np.abs(h_acc).max())
        acc = (rng.normal(0, 50.0), rng.normal(0, 20.0))
        Q = np.asarray(dyn.generalized_force(Theta, l, acc[0], acc[1], params, model))
        np.testing.assert_allclose(Q, ref.generalized_force(q, acc, beta), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("law", ["camacho", "thesis"])
@pytest.mark.parametrize("model", ["1dof", "2dof"])
def test_vector_field_matches_reference(model, law):
    """The complete neckjax vector field (law, stops, damping, axial springs, rotating T1 base,
    energy-rate states) at random states, some beyond the rotational limits, against the reference."""
    import jax.numpy as jnp

    from neckjax.model import dynamics as dyn

    params = sagittal()
    pulse = _pulse(True)
    ref = Reference(RefParams.from_neckjax(params), model=model, law=law, limits="smooth")
    inp = RefInput.from_pulse(pulse)
    field = dyn.HeadNeck(params, pulse, model=model, law=law, limits="smooth")
    rng = np.random.default_rng(11)
    beyond = 0
    for t in (0.03, 0.07, 0.12):
        q, qd = _random_state(ref, rng, spread_deg=9.0)
        phi = ref.phi(q)
        beyond += int(np.any(phi > ref.p.lim_ext) or np.any(-phi > ref.p.lim_flex))
        y_ref = np.concatenate([q, qd, [0.0, 0.0]])
        dy_ref = ref.rhs_numpy(t, y_ref, inp)  # the compiled one: test_compiled_rhs_equals_numpy
        if model == "1dof":
            y = np.concatenate([q - ref.p.theta0, qd, [0.0, 0.0]])
        else:
            s = (q[N:] - ref.p.length) / dyn.L_SCALE
            y = np.concatenate([q[:N] - ref.p.theta0, s, qd[:N], qd[N:] / dyn.L_SCALE, [0.0, 0.0]])
        dy = np.asarray(field(jnp.asarray(t), jnp.asarray(y)))
        n = ref.nq
        qdd = dy[n : 2 * n].copy()
        if model == "2dof":
            qdd[N:] *= dyn.L_SCALE
        qdd_ref = dy_ref[n : 2 * n]
        np.testing.assert_allclose(qdd, qdd_ref, rtol=1e-9, atol=1e-9 * np.abs(qdd_ref).max())
        # dissipation rate and input power (the energy-bookkeeping states)
        np.testing.assert_allclose(dy[-2:], dy_ref[-2:], rtol=1e-9, atol=1e-9 * np.abs(dy_ref[-2:]).max())
    assert beyond >= 1  # the stops were exercised


@pytest.mark.slow  # four C compilations of the derived equations (the slow checks use them)
@pytest.mark.parametrize("model,law,limits", [("1dof", "camacho", "smooth"), ("1dof", "thesis", "stop"),
                                              ("2dof", "thesis", "smooth"), ("1dof", "thesis", "none")])
def test_compiled_rhs_equals_numpy(model, law, limits):
    """The reference's compiled right-hand side (derived M, F, Q, the law and stops as sympy
    Piecewise, an elimination in C), which the reference runs integrate, equals its NumPy one
    (the same derived terms plus law_moment / limit_moment and numpy.linalg.solve) at random
    states inside and beyond the limits, with T1 rotation."""
    from reference_model import compiled_rhs

    if compiled_rhs(model, law, limits) is None:
        pytest.skip("no C compiler: the reference integrates the NumPy right-hand side itself")
    ref = Reference(RefParams.from_neckjax(sagittal()), model=model, law=law, limits=limits)
    inp = RefInput.from_pulse(_pulse(True))
    rng = np.random.default_rng(5)
    beyond = 0
    for t in (0.02, 0.06, 0.11, 0.16):
        q, qd = _random_state(ref, rng, spread_deg=9.0)
        phi = ref.phi(q)
        beyond += int(np.any(phi > ref.p.lim_ext) or np.any(-phi > ref.p.lim_flex))
        y = np.concatenate([q, qd, [0.0, 0.0]])
        a, b = ref.rhs(t, y, inp), ref.rhs_numpy(t, y, inp)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
    assert beyond >= 1
