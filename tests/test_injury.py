"""Injury criteria: hand-worked examples (arithmetic in the test), quadrant bookkeeping, smooth max,
and the gradient of NIC with respect to damping against central finite differences."""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj
from neckjax.metrics import injury


class _Loads(eqx.Module):
    """A minimal pytree stand-in with the Response fields the criteria read."""

    t: jax.Array
    oc_fx: jax.Array
    oc_fz: jax.Array
    oc_my: jax.Array
    points_acc: jax.Array
    points_vel: jax.Array
    phi: jax.Array


def _response(t, *, fx=None, fz=None, my=None, ax_c1=None, vx_c1=None, phi=None):
    t = np.asarray(t, float)
    n = t.size
    z = np.zeros(n)
    acc = np.zeros((n, 9, 2))
    vel = np.zeros((n, 9, 2))
    if ax_c1 is not None:
        acc[:, 7, 0] = ax_c1
    if vx_c1 is not None:
        vel[:, 7, 0] = vx_c1
    return _Loads(
        t=jnp.asarray(t),
        oc_fx=jnp.asarray(z if fx is None else fx, float),
        oc_fz=jnp.asarray(z if fz is None else fz, float),
        oc_my=jnp.asarray(z if my is None else my, float),
        points_acc=jnp.asarray(acc),
        points_vel=jnp.asarray(vel),
        phi=jnp.asarray(np.zeros((n, 8)) if phi is None else phi, float),
    )


def test_nic_hand_worked_and_window():
    # C1 relative to T1 (lab x): the head lags, so C1-T1 is negative; Boström's a_rel = T1 - C1.
    t = [0.00, 0.05, 0.10, 0.20]
    a_c1 = [0.0, -50.0, -20.0, -300.0]  # [m/s^2]
    v_c1 = [0.0, -1.0, -3.0, -4.0]  # [m/s]
    r = _response(t, ax_c1=a_c1, vx_c1=v_c1)
    # samples: 0.2*0 + 0^2 = 0 ; 0.2*50 + 1^2 = 11 ; 0.2*20 + 3^2 = 13 ; 0.2*300 + 4^2 = 76 (t=0.2)
    np.testing.assert_allclose(injury.nic_series(*injury.nic_relative(r)), [0.0, 11.0, 13.0, 76.0])
    assert float(injury.nic(r)) == pytest.approx(13.0)  # t = 0.2 s is outside the first 150 ms
    assert float(injury.nic(r, window=(0.0, 0.25))) == pytest.approx(76.0)
    # front direction flips a_rel (v_rel is squared): 0.2*(-20) + 9 = 5 ; 0.2*(-50) + 1 = -9
    assert float(injury.nic(r, direction="front")) == pytest.approx(5.0)
    assert injury.NIC_THRESHOLD == 15.0
    with pytest.raises(ValueError, match="direction"):
        injury.nic(r, direction="side")
    with pytest.raises(ValueError, match="window"):
        injury.nic(r, window=(0.2, 0.1))


def test_nij_hand_worked_each_combination():
    # one sample in each quadrant, thesis intercepts 4500 N / 310 N·m flexion / 125 N·m extension
    fz = [900.0, 2250.0, -450.0, -1800.0, 0.0]
    my = [-25.0, 62.0, -100.0, 155.0, 0.0]
    r = _response(np.arange(5) * 1e-3, fz=fz, my=my)
    out = injury.nij(r)
    # NTE: 900/4500 + 25/125 = 0.2 + 0.2 = 0.4
    assert float(out["NTE"]) == pytest.approx(0.4)
    # NTF: 2250/4500 + 62/310 = 0.5 + 0.2 = 0.7 (sample 5, Fz = My = 0 -> NTF with value 0)
    assert float(out["NTF"]) == pytest.approx(0.7)
    # NCE: 450/4500 + 100/125 = 0.1 + 0.8 = 0.9
    assert float(out["NCE"]) == pytest.approx(0.9)
    # NCF: 1800/4500 + 155/310 = 0.4 + 0.5 = 0.9
    assert float(out["NCF"]) == pytest.approx(0.9)
    assert float(out["max"]) == pytest.approx(0.9)
    # Hybrid III 50th (FMVSS 208): NTF = 2250/6806 + 62/310; NCE = 450/6160 + 100/135
    h3 = injury.nij(r, intercepts="hybrid3-50m")
    assert float(h3["NTF"]) == pytest.approx(2250 / 6806 + 0.2)
    assert float(h3["NCE"]) == pytest.approx(450 / 6160 + 100 / 135)
    with pytest.raises(ValueError, match="unknown intercept set"):
        injury.nij(r, intercepts="thor")
    with pytest.raises(ValueError, match="'flexion' must be > 0"):
        injury.nij(r, intercepts=(4500.0, 4500.0, 0.0, 125.0))


def test_nij_combination_absent_is_zero_not_borrowed():
    # all tension + extension: the other three combinations never occur -> exactly 0
    r = _response([0.0, 0.01, 0.02], fz=[100.0, 450.0, 200.0], my=[-5.0, -12.5, -1.0])
    out = injury.nij(r)
    assert float(out["NTE"]) == pytest.approx(450 / 4500 + 12.5 / 125)  # 0.1 + 0.1 = 0.2
    assert float(out["NTF"]) == float(out["NCE"]) == float(out["NCF"]) == 0.0


def test_nij_never_double_counts():
    rng = np.random.default_rng(0)
    fz = rng.normal(0.0, 2000.0, 500)
    my = rng.normal(0.0, 80.0, 500)
    fz[:5] = 0.0  # boundaries must also fall in exactly one combination
    my[3:8] = 0.0
    q = np.asarray(injury.quadrants(fz, my))
    assert q.shape == (500, 4)
    np.testing.assert_array_equal(q.sum(axis=1), 1)  # exactly one combination per sample
    # a sample's value uses its own quadrant's intercepts only: recompute by hand per quadrant
    value = np.asarray(injury.normalised_load(fz, my, injury.NIJ_THESIS))
    f_int = np.array([4500.0, 4500.0, 4500.0, 4500.0])
    m_int = np.array([125.0, 310.0, 125.0, 310.0])  # NTE, NTF, NCE, NCF
    k = q.argmax(axis=1)
    np.testing.assert_allclose(value, np.abs(fz) / f_int[k] + np.abs(my) / m_int[k])
    # the per-combination peaks partition the overall peak: max of the four == overall max,
    # and each equals the max over its own samples only
    r = _response(np.arange(500) * 1e-4, fz=fz, my=my)
    out = injury.nij(r)
    for j, name in enumerate(injury.NIJ_NAMES):
        assert float(out[name]) == pytest.approx(value[q[:, j]].max())
    assert float(out["max"]) == pytest.approx(max(float(out[n]) for n in injury.NIJ_NAMES))


def test_nkm_hand_worked_schmitt_intercepts():
    # Schmitt et al. (2002): 845 N shear, 88.1 N·m flexion, 47.5 N·m extension
    fx = [-422.5, 169.0, -84.5, 0.0]
    my = [-23.75, 44.05, 8.81, -47.5]
    r = _response(np.arange(4) * 1e-3, fx=fx, my=my)
    out = injury.nkm(r)
    # NEP: 422.5/845 + 23.75/47.5 = 0.5 + 0.5 = 1.0
    assert float(out["NEP"]) == pytest.approx(1.0)
    # NFA: 169/845 + 44.05/88.1 = 0.2 + 0.5 = 0.7
    assert float(out["NFA"]) == pytest.approx(0.7)
    # NFP: 84.5/845 + 8.81/88.1 = 0.1 + 0.1 = 0.2
    assert float(out["NFP"]) == pytest.approx(0.2)
    # NEA (Fx = 0 counts as anterior): 0 + 47.5/47.5 = 1.0
    assert float(out["NEA"]) == pytest.approx(1.0)
    assert float(out["max"]) == pytest.approx(1.0)


def test_iv_nic_hand_worked_and_range_table_is_thesis_table_3_5():
    deg = math.pi / 180
    p = nj.sagittal()
    np.testing.assert_allclose(injury.IV_NIC_RANGE_FLEX, p.lim_flex, rtol=1e-12)
    np.testing.assert_allclose(injury.IV_NIC_RANGE_EXT, p.lim_ext, rtol=1e-12)
    phi = np.zeros((3, 8))
    phi[1, 0] = 5.3 * deg  # C7-T1 extension: 5.3 / 10.6 = 0.5
    phi[2, 0] = -2.9 * deg  # C7-T1 flexion: 2.9 / 14.5 = 0.2
    phi[1, 7] = -29.2 * deg  # C0-C1 flexion: 29.2 / 14.6 = 2.0
    phi[2, 4] = 14.4 * deg  # C3-C4 extension: 14.4 / 9.6 = 1.5
    out = injury.iv_nic(_response([0.0, 0.01, 0.02], phi=phi))
    assert float(out["extension"][0]) == pytest.approx(0.5)
    assert float(out["flexion"][0]) == pytest.approx(0.2)
    assert float(out["level"][0]) == pytest.approx(0.5)
    assert float(out["level"][7]) == pytest.approx(2.0)
    assert float(out["level"][4]) == pytest.approx(1.5)
    assert float(out["level"][2]) == 0.0
    assert float(out["max"]) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="shape"):
        injury.iv_nic(_response([0.0, 0.01, 0.02], phi=phi), range_flex=[0.1] * 7)


def test_smooth_max_bounds_and_gradient():
    x = jnp.array([1.0, 3.0, 2.9, -4.0])
    mask = jnp.array([True, True, True, False])
    hard = injury.smooth_max(x)
    assert float(hard) == 3.0
    for T in (1.0, 0.1, 0.01):
        s = float(injury.smooth_max(x, temperature=T, where=mask))
        assert 3.0 <= s <= 3.0 + T * math.log(3) + 1e-12
    # T·log(e^{1/T} + e^{3/T} + e^{2.9/T}) at T = 1, by hand
    expect = math.log(math.e**1 + math.e**3 + math.e**2.9)
    assert float(injury.smooth_max(x, temperature=1.0, where=mask)) == pytest.approx(expect)
    g = jax.grad(lambda y: injury.smooth_max(y, temperature=0.1, where=mask))(x)
    assert float(g[3]) == 0.0 and float(g.sum()) == pytest.approx(1.0)  # softmax weights
    assert float(g[1]) > float(g[2]) > float(g[0]) > 0.0
    with pytest.raises(ValueError, match="temperature"):
        injury.smooth_max(x, temperature=0.0)


def test_criteria_vmappable_on_batch():
    fz = np.array([[900.0, -450.0], [2250.0, -1800.0]])
    my = np.array([[-25.0, -100.0], [62.0, 155.0]])
    r = _response([0.0, 0.01], fz=fz[0], my=my[0])
    batch = jax.tree_util.tree_map(lambda v: jnp.stack([v, v]), r)
    batch = eqx.tree_at(lambda b: (b.oc_fz, b.oc_my), batch, (jnp.asarray(fz), jnp.asarray(my)))
    out = jax.vmap(lambda rr: injury.criteria(rr))(batch)
    np.testing.assert_allclose(out["Nij"], [0.9, 0.9])  # 0.1+0.8 ; 0.4+0.5
    np.testing.assert_allclose(out["NTF"], [0.0, 0.7])  # -, 0.5+0.2
    assert out["IVNIC_C0-C1"].shape == (2,)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_nic_gradient_wrt_damping_matches_central_differences():
    """dNIC/ds for c_rot -> s·c_rot on the rear 32 km/h case (120 ms), forward mode vs central FD."""
    case = nj.builtin("rear-32kmh")
    p0 = nj.sagittal()

    def nic_of(s):
        p = eqx.tree_at(lambda q: q.c_rot, p0, p0.c_rot * s)
        r = nj.simulate(p, case.pulse, t_end=0.12, n_save=121, adjoint=diffrax.ForwardMode(),
                        max_steps=4096)  # fmt: skip
        return injury.nic(r, temperature=0.05)

    value, slope = jax.jvp(nic_of, (1.0,), (1.0,))
    h = 1e-3
    fd = (float(nic_of(1.0 + h)) - float(nic_of(1.0 - h))) / (2 * h)
    assert float(value) > injury.NIC_THRESHOLD  # the 32 km/h case is well above 15 m²/s²
    assert abs(float(slope)) > 1.0  # damping matters: the test is not comparing two zeros
    assert float(slope) == pytest.approx(fd, rel=1e-3)
