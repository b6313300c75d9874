"""Tests of the foam-filled frustum crush model (neckjax.frustum), docs/frustum.md.

Compiled functions are module-level and shared between tests so that each program compiles once.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax  # noqa: F401  (float64)
from neckjax.frustum import CrushOptions, FrustumDesign, table_7_1
from neckjax.frustum.crush import (
    crush_history,
    cylinder_mean_force,
    cylinder_optimum,
    energy_rates,
    fold_mean_force,
    shell_work,
    work_at,
)
from neckjax.frustum.geometry import K_ratio, fold_geometry, h0, kinematics, theta_final
from neckjax.frustum.indicators import curve_indicators, frustum_indicators
from neckjax.frustum.optimize import grid_optimum, optimal_fold, optimise_designs
from neckjax.frustum.report import friction_cases, stack

OPTS = CrushOptions()
SAMPLE = table_7_1()
FIELDS = ("t0", "alpha", "R_top", "sigma_y", "sigma_foam", "c_f")

_history = eqx.filter_jit(crush_history)
_opt_jit = eqx.filter_jit(optimal_fold)
_fmf_jit = eqx.filter_jit(fold_mean_force)


def _opt_one(d, a1, R_in, opts=OPTS):
    return _opt_jit(d, jnp.asarray(a1, dtype=float), jnp.asarray(R_in, dtype=float), opts)


def _fmf(d, m, h2, a1, R_in, opts=OPTS):
    """Jitted fold_mean_force; numbers passed as arrays so that new values do not recompile."""
    return _fmf_jit(d, *(jnp.asarray(x, dtype=float) for x in (m, h2, a1, R_in)), opts)


@jax.jit
def _rates(d, fold, th):
    return energy_rates(d, fold, th, OPTS)


@jax.jit
def _shell(d, fold, th):
    return shell_work(d, fold, th, OPTS)


@jax.jit
def _kin(fold, th):
    return kinematics(fold, th)


def _gauss(f, a, b, n=400):
    x, w = np.polynomial.legendre.leggauss(n)
    t = 0.5 * (b - a) * (x + 1) + a
    return float(np.sum(0.5 * (b - a) * w * np.asarray(f(jnp.asarray(t)))))


@pytest.fixture(scope="module")
def cases():
    """Optimal first fold for c_f = 0, 0.1, 0.2, 0.3 and the empty shell: one vmapped solve."""
    c = friction_cases(SAMPLE.replace(c_f=0.0))
    return list(c), optimise_designs(stack(list(c.values())), a1=1.0, opts=OPTS)


# ------------------------------------------------------- closed forms (docs/frustum.md §7, §3)


def test_cylinder_later_fold_matches_closed_form():
    cyl = table_7_1(alpha=0.0, sigma_foam=0.0, rho_foam=0.0)
    R, t, s = 45e-3, 1.8e-3, 125e6
    for m, h in [(0.3, 0.015), (0.5, 0.021), (0.7, 0.03)]:
        ff = _fmf(cyl, m, h, 0.0, R)
        np.testing.assert_allclose(float(ff.total), float(cylinder_mean_force(R, t, s, m, h)), rtol=1e-12)
        ff1 = _fmf(cyl, m, h, 1.0, R)
        np.testing.assert_allclose(
            float(ff1.total), float(cylinder_mean_force(R, t, s, m, h, first=True)), rtol=1e-12
        )
    # optimum of the model (BFGS through optimistix) against the closed-form optimum of
    # docs/frustum.md §7
    m_c, h_c, f_c = cylinder_optimum(R, t, s)
    np.testing.assert_allclose([m_c, h_c * 1e3, f_c / 1e3], [0.5248, 20.968, 14.822], atol=1e-3)
    opt = _opt_one(cyl, 0.0, cyl.R_top, OPTS)
    assert bool(opt.converged)
    np.testing.assert_allclose(float(opt.m), m_c, rtol=1e-6)
    np.testing.assert_allclose(float(opt.h2), h_c, rtol=1e-6)
    np.testing.assert_allclose(float(opt.force.total), f_c, rtol=1e-10)
    # h* ≈ 1.65 h0 (docs/frustum.md §7)
    assert abs(h_c / float(h0(R, t)) - 1.65) < 0.01


def test_shell_closed_form_equals_quadrature_of_rates():
    for a1 in (1.0, 0.0):
        fold = fold_geometry(SAMPLE, 0.37, 0.011, a1, SAMPLE.R_top)
        for th in (0.4, float(theta_final(SAMPLE.alpha))):
            Wb, Wc = _shell(SAMPLE, fold, jnp.asarray(th))
            qb = _gauss(lambda x: _rates(SAMPLE, fold, x).bend, 0.0, th)
            qc = _gauss(lambda x: _rates(SAMPLE, fold, x).hoop, 0.0, th)
            np.testing.assert_allclose([float(Wb), float(Wc)], [qb, qc], rtol=1e-10)


def test_kinematics_compatibility_and_full_collapse():
    fold = fold_geometry(SAMPLE, 0.4, 0.012, 1.0, SAMPLE.R_top)
    th = jnp.linspace(0.0, theta_final(SAMPLE.alpha), 50)
    k = _kin(fold, th)
    K = K_ratio(SAMPLE.alpha)
    sa = math.sin(float(SAMPLE.alpha))
    # eq 7.6, and θ2 reaches π/2 + α when θ1 reaches π/2 - α
    np.testing.assert_allclose(np.sin(k.theta2 - SAMPLE.alpha), K * np.sin(th + SAMPLE.alpha) - (K + 1) * sa, atol=1e-12)
    np.testing.assert_allclose(float(k.theta2[-1]), math.pi / 2 + float(SAMPLE.alpha), atol=1e-7)
    # du/dθ1 is the derivative of u; full-fold crush = [h2 + (1 + a1 m) h1] cos α
    du_num = np.gradient(np.asarray(k.u), np.asarray(th))
    np.testing.assert_allclose(du_num[1:-1], np.asarray(k.du)[1:-1], rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(float(k.u[-1]), (0.012 + 1.4 * float(fold.h1)) * math.cos(float(SAMPLE.alpha)), rtol=1e-12)
    # finite gradients at full collapse (robust forms)
    g = jax.jit(jax.grad(lambda t: kinematics(fold, t).du))(theta_final(SAMPLE.alpha))
    assert np.isfinite(float(g))


def test_penetration_and_friction_match_printed_eqs_7_37_7_43():
    """Fold 1 (λ1 = m h1): the I0/I1 assembly equals the expanded eq 7.37 and eq 7.43
    (docs/frustum.md §3.4-5)."""
    d = SAMPLE.replace(c_f=0.2)
    m, h2 = 0.4, 0.8 * float(h0(d.R_top, d.t0))
    fold = fold_geometry(d, m, h2, 1.0, d.R_top)
    th = jnp.linspace(0.05, 1.4, 7)
    k = _kin(fold, th)
    rt = _rates(d, fold, th)
    p, h1 = d.sigma_foam, fold.h1
    L1, L2, s1, s2, t2p = rt.L1, rt.L2, k.s1, k.s2, k.dtheta2
    Rb, Rd, Rf = fold.R_b, fold.R_d, fold.R_f
    mh1, mh2 = m * h1, m * h2
    eq737 = (
        (Rb * (mh1**2 - L1**2) + Rf * mh1**2) / 2
        - s1 * (2 * mh1**3 + L1**3) / 3
        + t2p * (Rd * (mh2**2 - L2**2) / 2 - s2 * (mh2**3 + L2**3) / 3)
        + (h1 * s1 + h2 * s2 * t2p)
        * (s1 * (Rb * (mh1 + L1) - s1 * (mh1**2 - L1**2) / 2) - m * s2 * (Rd * (mh2 + L2) - s2 * (mh2**2 - L2**2) / 2))
    )
    np.testing.assert_allclose(rt.ind, 2 * np.pi * p * eq737, rtol=1e-10)
    sin12 = np.sin(th + k.theta2)
    eq743 = sin12 * (
        t2p * h2 * ((mh1 + L1) * Rb - (mh1**2 - L1**2) / 2 * s1) + mh1 * ((mh2 + L2) * Rd - (mh2**2 - L2**2) / 2 * s2)
    )
    np.testing.assert_allclose(rt.fr, 2 * np.pi * d.c_f * p * eq743, rtol=1e-10)
    # the revised lengths vanish for a cylinder and at θ1 → 0
    cyl = fold_geometry(d.replace(alpha=0.0), m, h2, 1.0, d.R_top)
    assert float(jnp.max(jnp.abs(_rates(d.replace(alpha=0.0), cyl, th).L1))) == 0.0
    assert float(_rates(d, fold, jnp.zeros(7)).L1[0]) == 0.0


def test_gauss_quadrature_converged():
    d = SAMPLE.replace(c_f=0.3)
    f64 = _fmf(d, 0.3, 0.012, 1.0, d.R_top)
    f256 = _fmf(d, 0.3, 0.012, 1.0, d.R_top, CrushOptions(n_gauss=256))
    np.testing.assert_allclose(float(f64.inter), float(f256.inter), rtol=1e-5)


# ---------------------------------------------------------------- empty vs filled


def test_empty_vs_foam_filled():
    e = SAMPLE.empty()
    fe = _fmf(e, 0.4, 0.012, 1.0, e.R_top)
    ff = _fmf(SAMPLE, 0.4, 0.012, 1.0, SAMPLE.R_top)
    assert float(fe.ind) == float(fe.fr) == float(fe.foam) == 0.0
    np.testing.assert_allclose(float(fe.shell), float(ff.shell), rtol=1e-14)  # same shell work
    np.testing.assert_allclose(float(ff.foam), 4e6 * math.pi * float(ff.R_b + ff.R_f) ** 2 / 4, rtol=1e-14)
    assert float(ff.ind) > 0 and float(ff.total) > float(fe.total) + float(ff.foam)


# ---------------------------------------------------------------- minimisation


def test_optimum_matches_dense_grid_and_vmap_equals_loop(cases):
    names, batch = cases
    designs = list(friction_cases(SAMPLE.replace(c_f=0.0)).values())
    dense = eqx.filter_jit(grid_optimum)
    for i, d in enumerate(designs):
        one = _opt_one(d, 1.0, d.R_top, OPTS)
        assert bool(one.converged)
        for field in ("m", "h2", "h_over_h0"):
            # BFGS tolerance 1e-10 in q; vmapped members iterate until the slowest converges
            np.testing.assert_allclose(float(getattr(batch, field)[i]), float(getattr(one, field)), rtol=1e-7)
        np.testing.assert_allclose(float(batch.force.total[i]), float(one.force.total), rtol=1e-10)
        if i in (0, 4):  # dense grid: 0.01 in m, 1.3 % in h
            gm, gh, gc = dense(d, 1.0, d.R_top, OPTS, 91, 201)
            cost = float((one.force.shell + one.force.inter) / (2 * np.pi * d.R_top * d.t0 * d.sigma_y))
            assert cost <= float(gc) + 1e-12
            assert abs(float(one.m) - float(gm)) < 0.01
            assert abs(float(one.h_over_h0) / float(gh) - 1) < 0.015


def test_friction_raises_force_lowers_m_and_fold_length(cases):
    """Thesis §7.4.3 / Fig 7.8; docs/frustum.md §13, the reproduced statements."""
    names, opt = cases
    cost = np.asarray((opt.force.shell + opt.force.inter) / opt.force.N)
    m, hr = np.asarray(opt.m), np.asarray(opt.h_over_h0)
    foam = slice(0, 4)  # c_f = 0, 0.1, 0.2, 0.3
    assert np.all(np.diff(cost[foam]) > 0)
    assert np.all(np.diff(np.asarray(opt.force.total)[foam]) > 0)
    assert np.all(np.diff(m[foam]) < 0)
    assert np.all(np.diff(hr[foam]) < 0)
    # empty frustum: largest m and the longest fold (fold 1: m 0.527 vs 0.27-0.32,
    # docs/frustum.md §13)
    assert names[4] == "empty"
    assert m[4] > m[foam].max() + 0.15 and hr[4] > hr[foam].max() + 0.2
    np.testing.assert_allclose(m[4], 0.527, atol=2e-3)
    assert np.all((m[foam] > 0.25) & (m[foam] < 0.33))
    # "h around h0" (docs/frustum.md §11.1: h2* = 0.92-0.93 h0 for the foam-filled first fold)
    assert np.all((hr[foam] > 0.9) & (hr[foam] < 0.95))


def test_penetration_force_grows_with_taper_angle():
    """Fig 7.10(a); docs/frustum.md §13: fold 1, m = 0.4, h2 = 0.8 h0: mean 3.5 -> 8.1 kN for 0 ->
    12°."""
    d = SAMPLE.replace(c_f=0.2)
    hh = 0.8 * float(h0(d.R_top, d.t0))
    ind = []
    for a in (0.0, 3.0, 6.0, 9.0, 12.0):
        da = d.replace(alpha=math.radians(a))
        ind.append(float(_fmf(da, 0.4, hh, 1.0, da.R_top, OPTS).ind))
    assert np.all(np.diff(ind) > 0)
    np.testing.assert_allclose([ind[0] / 1e3, ind[-1] / 1e3], [3.5, 8.1], atol=0.06)


def test_revised_interaction_region_raises_forces_more_at_small_m():
    """Thesis §7.4.2 / Fig 7.6; docs/frustum.md §13: F_ind +28 % at m = 0.2, +5 % at m = 0.6 (fold
    1, h = h0)."""
    d = SAMPLE.replace(c_f=0.2)
    hh = float(h0(d.R_top, d.t0))
    old = CrushOptions(update_L=False)
    gain = []
    for m in (0.2, 0.6):
        new_, old_ = _fmf(d, m, hh, 1.0, d.R_top, OPTS), _fmf(d, m, hh, 1.0, d.R_top, old)
        assert float(new_.ind) > float(old_.ind) and float(new_.fr) > float(old_.fr)
        gain.append(float(new_.ind / old_.ind) - 1)
    assert gain[0] > gain[1]
    np.testing.assert_allclose(gain, [0.28, 0.05], atol=0.02)


@pytest.mark.slow
def test_successive_folds_grow_and_fill_the_stroke():
    """Thesis Fig 7.5: the force grows fold to fold with the radius; docs/frustum.md §6
    procedure."""
    h = _history(SAMPLE.replace(c_f=0.2), OPTS)
    act = np.asarray(h.active)
    n = int(act.sum())
    assert bool(h.complete) and 3 <= n <= 6 and np.all(act[:n]) and not np.any(act[n:])
    assert np.all(np.asarray(h.converged)[:n])
    f = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], h.fold)
    assert np.all(np.diff(f.total) > 0) and np.all(np.diff(f.R_b) > 0)
    np.testing.assert_allclose(f.R_b[1:], f.R_f[:-1], rtol=1e-14)  # b^(i+1) = f^(i)
    u0 = np.asarray(h.u0)[:n]
    np.testing.assert_allclose(u0[1:], np.cumsum(f.du)[:-1], rtol=1e-12)
    assert u0[-1] < float(SAMPLE.L) <= u0[-1] + f.du[-1]
    run = np.asarray(h.running_mean)[:n]
    np.testing.assert_allclose(run[-1], np.sum(f.total * f.du) / np.sum(f.du), rtol=1e-12)
    # later folds (default, consistent kinematics): m* ≈ 0.48-0.53, h2 ≈ 1.37-1.44 h0
    # (docs/frustum.md §12)
    hr = f.h2 / f.h0
    assert np.all((f.m[1:] > 0.47) & (f.m[1:] < 0.54)) and np.all((hr[1:] > 1.35) & (hr[1:] < 1.46))
    # energy at fold boundaries equals the sum of fold works
    W = [float(work_at(SAMPLE.replace(c_f=0.2), h, jnp.asarray(x), OPTS)) for x in (u0[2], float(SAMPLE.L))]
    np.testing.assert_allclose(W[0], np.sum((f.total * f.du)[:2]), rtol=1e-9)
    assert np.sum((f.total * f.du)[:3]) < W[1] < np.sum(f.total * f.du)


# ---------------------------------------------------------------- gradients


def test_gradient_of_fold_force_matches_central_differences():
    d = SAMPLE.replace(c_f=0.2)
    args = (0.35, 0.012, 1.0)
    def F(dd):
        return _fmf(dd, *args, dd.R_top).total

    g = eqx.filter_jit(jax.grad(F))(d)
    for f in FIELDS:
        x = float(getattr(d, f))
        eps = 1e-6 * (abs(x) if f not in ("alpha", "c_f") else 0.05)
        fd = (float(F(d.replace(**{f: x + eps}))) - float(F(d.replace(**{f: x - eps})))) / (2 * eps)
        np.testing.assert_allclose(float(getattr(g, f)), fd, rtol=1e-6, err_msg=f)


@pytest.mark.slow
def test_implicit_gradient_of_optimum_matches_central_differences():
    """dF̄*/d(t0, α, R, σ_y, σ_f, c_f) and dh2*/d(...) through the implicit adjoint vs FD of the
    re-minimised problem (the perturbed designs are solved in one vmapped batch)."""
    d = SAMPLE.replace(c_f=0.2)
    def q(dd):
        o = optimal_fold(dd, 1.0, dd.R_top, OPTS)
        return {"cost": o.force.cost, "h2": o.h2, "m": o.m}

    jac = eqx.filter_jit(jax.jacrev(q))(d)  # one program for the three derivatives
    perturbed, steps = [], []
    for f in FIELDS:
        x = float(getattr(d, f))
        eps = 1e-5 * (abs(x) if x != 0 else 1.0) if f != "alpha" else 1e-5
        perturbed += [d.replace(**{f: x + eps}), d.replace(**{f: x - eps})]
        steps.append(eps)
    opt = optimise_designs(stack(perturbed), a1=1.0, opts=OPTS)
    assert np.all(np.asarray(opt.converged))
    for name, rtol in (("cost", 1e-5), ("h2", 1e-3), ("m", 1e-3)):
        g = jac[name]
        vals = np.asarray(opt.force.cost if name == "cost" else getattr(opt, name))
        for i, f in enumerate(FIELDS):
            fd = (vals[2 * i] - vals[2 * i + 1]) / (2 * steps[i])
            scale = max(abs(fd), 1e-8 * abs(vals[0]) / steps[i])
            assert abs(float(getattr(g, f)) - fd) <= rtol * scale, (name, f, float(getattr(g, f)), fd)


# ---------------------------------------------------------------- indicators


def test_curve_indicators_on_known_curves():
    u = jnp.linspace(0.0, 0.1, 101)
    ind = curve_indicators(u, jnp.full_like(u, 2e4), mass=0.5, length=0.12)
    np.testing.assert_allclose([float(ind.TEA), float(ind.SEA), float(ind.CFE), float(ind.SE)], [2e3, 4e3, 1.0, 0.1 / 0.12], rtol=1e-12)
    tri = curve_indicators(u, 1e5 * u, mass=1.0, length=0.1)
    np.testing.assert_allclose([float(tri.TEA), float(tri.F_mean), float(tri.CFE)], [500.0, 5e3, 0.5], rtol=1e-12)


@pytest.mark.slow
def test_frustum_indicators_consistent_with_history():
    d = SAMPLE.replace(c_f=0.2)
    h = _history(d, OPTS)
    ind = frustum_indicators(d, OPTS, history=h)
    n = int(np.sum(h.active))
    f = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], h.fold)
    np.testing.assert_allclose(float(ind.F_mean), float(ind.TEA) / float(d.L), rtol=1e-14)
    # the peak is the squash load of the last fold reached (each fold starts above it,
    # docs/frustum.md §10)
    sq = 2 * np.pi * f.R_b * float(d.t0 * d.r * d.sigma_y) + float(d.sigma_foam) * np.pi * (f.R_b + f.R_f) ** 2 / 4
    np.testing.assert_allclose(float(ind.F_peak), sq.max(), rtol=1e-12)
    assert 0 < float(ind.CFE) < 1 and 0 < float(ind.SE) <= 1 and 0.3 < float(ind.mass) < 0.6


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(t0=0.05), r"t0 must be smaller than R_top.*\[m\]"),
        (dict(t0=-1e-3), r"t0 must be > 0 \[m\]"),
        (dict(alpha=math.radians(30.0)), r"alpha must lie in \[0, 30°\).*\[rad\]"),
        (dict(alpha=-0.01), r"alpha must lie"),
        (dict(sigma_y=-1.0), r"sigma_y must be > 0 \[Pa\]"),
        (dict(sigma_foam=-1e6), r"sigma_foam must be >= 0 \[Pa\]"),
        (dict(c_f=-0.1), r"c_f must be >= 0"),
        (dict(L=float("nan")), r"L must be finite"),
    ],
)
def test_non_physical_design_raises(change, match):
    with pytest.raises(ValueError, match=match):
        table_7_1(**change)
    with pytest.raises(ValueError, match=match):
        SAMPLE.replace(**change)


def test_bad_options_and_fields_raise():
    with pytest.raises(ValueError, match="hinge"):
        CrushOptions(hinge="plastic")
    with pytest.raises(ValueError, match="m_bounds"):
        CrushOptions(m_bounds=(0.0, 1.0))
    with pytest.raises(ValueError, match="unknown FrustumDesign field"):
        SAMPLE.replace(thickness=1e-3)
    with pytest.raises(ValueError, match=r"t0 must be smaller"):  # batched designs are checked too
        FrustumDesign(t0=jnp.array([1e-3, 0.1]), alpha=0.05, R_top=0.045, L=0.13, sigma_y=1e8, sigma_foam=0.0)


def test_traced_designs_skip_validation_under_vmap():
    ds = stack([SAMPLE, SAMPLE.replace(t0=2e-3)])
    out = jax.jit(jax.vmap(lambda d: fold_mean_force(d, 0.4, 0.012, 1.0, d.R_top, OPTS).total))(ds)
    assert out.shape == (2,) and float(out[1]) > float(out[0])


@pytest.mark.slow
def test_assumption_options_reproduce_spec_variants():
    """Spec §12 A5/A6: ab_sub (printed eq 7.32) gives later-fold m* ≈ 0.11-0.17, h2 ≈ 1.06 h0;
    clip (positive work) gives fold-1 m* 0.25 -> 0.22 for c_f 0 -> 0.3 and later folds ≈ 0.38."""
    ds = stack([table_7_1(c_f=c) for c in (0.0, 0.3)])
    later = optimise_designs(ds, a1=0.0, opts=CrushOptions(ab_sub=True))
    assert np.all((np.asarray(later.m) > 0.10) & (np.asarray(later.m) < 0.175))
    np.testing.assert_allclose(np.asarray(later.h_over_h0), 1.06, atol=0.03)
    clip = CrushOptions(clip=True)
    first = optimise_designs(ds, a1=1.0, opts=clip)
    np.testing.assert_allclose(np.asarray(first.m), [0.25, 0.22], atol=0.006)
    np.testing.assert_allclose(np.asarray(optimise_designs(ds, a1=0.0, opts=clip).m), 0.38, atol=0.01)
    # fold 1 does not depend on ab_sub (λ1 = m h1 there either way)
    np.testing.assert_allclose(np.asarray(optimise_designs(ds, a1=1.0, opts=CrushOptions(ab_sub=True)).m),
                               np.asarray(optimise_designs(ds, a1=1.0, opts=OPTS).m), rtol=1e-9)
