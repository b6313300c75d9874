"""Mixed-effects estimation (neckjax.fit.mixed): recovery, limits, consistency and bad input.

The fast checks use a closed-form nonlinear model (``tests/mixed_toy.py``, milliseconds per
evaluation); the NBDL subject problem and coverage over seeds are in the slow tier.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mixed_toy as toy  # noqa: E402

from neckjax.fit.mixed import (  # noqa: E402
    VarParams, fit_mixed, laplace_ofv, lme_objective, shrinkage, whiten)

Z95 = 1.959963984540054
ROOT = Path(__file__).resolve().parent.parent


def _fit(seed, **kw):
    data, u, b = toy.simulate(seed)
    kw.setdefault("ar1", False)
    fit = fit_mixed(toy.jac_fn(u), data, toy.RIDX, toy.TRUE_BETA + 0.2, max_outer=15, **kw)
    return data, u, b, fit


@pytest.fixture(scope="module")
def fitted():
    return _fit(3)


def _inside(est, se, truth, z=Z95):
    return np.abs(np.asarray(est) - truth) <= z * np.asarray(se)


def test_synthetic_recovery_12_subjects(fitted):
    """12 virtual subjects from known population values + noise: recovered inside their 95 %
    intervals (fixed effects, residual SDs); the between-subject SDs inside 99 % (12 subjects
    determine an SD to ~±20 %)."""
    data, u, b, fit = fitted
    assert fit.converged
    se_beta = np.sqrt(np.diag(fit.cov_beta))
    assert np.all(_inside(fit.beta, se_beta, toy.TRUE_BETA)), (fit.beta, se_beta)
    se_th = np.sqrt(np.diag(fit.cov_theta))
    assert np.all(_inside(fit.theta[2:], se_th[2:], np.log(toy.TRUE_SIGMA)))
    assert np.all(_inside(fit.theta[:2], se_th[:2], np.log(toy.TRUE_OMEGA), z=2.576))
    # EBEs follow the true random effects (shrinkage small: 20 points per channel per subject)
    for j in range(2):
        assert np.corrcoef(fit.b[:, j], b[:, j])[0, 1] > 0.9
    sh = shrinkage(fit, VarParams(2, 2, False, False))
    assert np.all(sh < 0.2)


def test_ofv_equals_linearised_likelihood_at_convergence(fitted):
    """At convergence the LME objective (linearised model, β by GLS) equals the Laplace OFV and its
    β equals the PNLS one (the two steps agree)."""
    data, u, _, fit = fitted
    vp = VarParams(2, 2, False, False)
    E = np.zeros((3, 2))
    E[[0, 1], [0, 1]] = 1.0
    phi = fit.beta[None, :] + fit.b @ E.T
    w = data.y - fit.f + np.einsum("imp,ip->im", fit.J, phi)
    P, d = jnp.zeros((0, 3)), jnp.zeros((0,))
    v, beta, _ = lme_objective(vp, data, np.array(toy.RIDX), jnp.asarray(fit.theta),
                               jnp.asarray(fit.J), jnp.asarray(w), P, d)
    assert float(v) == pytest.approx(fit.ofv, rel=1e-6, abs=1e-3)
    np.testing.assert_allclose(np.asarray(beta), fit.beta, atol=2e-3)


def test_fd_gradient_of_approximate_marginal_likelihood(fitted):
    """JAX gradients of the approximate −2 log L (LME objective in θ; Laplace OFV in θ at fixed
    EBEs) against central differences, diagonal and full Ω, iid and AR(1) residuals."""
    data, u, _, fit = fitted
    E = np.zeros((3, 2))
    E[[0, 1], [0, 1]] = 1.0
    phi = fit.beta[None, :] + fit.b @ E.T
    w = jnp.asarray(data.y - fit.f + np.einsum("imp,ip->im", fit.J, phi))
    J = jnp.asarray(fit.J)
    P, d = jnp.eye(3)[:1] * 2.0, jnp.asarray([1.3])  # a prior row on β_0
    for full, ar1 in ((False, False), (True, True)):
        vp = VarParams(2, 2, full, ar1)
        th = np.concatenate([fit.theta[:2], [0.3] if full else [], fit.theta[2:4],
                             [0.4] if ar1 else []]) + 0.2  # off the optimum: gradients O(10-100)
        f1 = lambda t: lme_objective(vp, data, np.array(toy.RIDX), t, J, w, P, d)[0]  # noqa: E731
        f2 = lambda t: laplace_ofv(vp, data, np.array(toy.RIDX), t, jnp.asarray(fit.f), J,  # noqa: E731
                                   jnp.asarray(fit.b), jnp.zeros(0))
        for f in (jax.jit(f1), jax.jit(f2)):
            g = np.asarray(jax.jit(jax.grad(f))(jnp.asarray(th)))
            h = 1e-5
            fd = np.array([(float(f(jnp.asarray(th + h * e))) - float(f(jnp.asarray(th - h * e))))
                           / (2 * h) for e in np.eye(th.size)])
            assert np.max(np.abs(g)) > 1.0
            np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-4)


def test_variances_to_zero_reproduce_pooled_fit():
    """ω → 0 (held at 1e-5) with the residual SDs held: the fixed effects equal the pooled
    weighted least-squares fit of all subjects with one parameter set (scipy)."""
    from scipy.optimize import least_squares

    data, u, _ = toy.simulate(5)
    theta0 = np.concatenate([np.log([1e-5, 1e-5]), np.log(toy.TRUE_SIGMA)])
    fit = fit_mixed(toy.jac_fn(u), data, toy.RIDX, toy.TRUE_BETA + 0.2, ar1=False,
                    theta0=theta0, fixed_theta=range(4), max_outer=10, pnls_steps=10)
    t = jnp.asarray(toy.layout(20)[0])
    sig = toy.TRUE_SIGMA[data.channel]

    def res(z):
        return np.concatenate([(data.y[i] - np.asarray(toy.predict(jnp.asarray(z), u[i], t))) / sig
                               for i in range(data.n)])

    ref = least_squares(res, toy.TRUE_BETA + 0.2, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    np.testing.assert_allclose(fit.beta, ref.x, atol=1e-5)
    assert np.max(np.abs(fit.b)) < 1e-5  # EBEs pinned at 0 (well below ω = 1e-5)


def test_forward_solve_trials_give_the_same_fit_with_fewer_jacobians(fitted):
    """With ``fwd_fn`` an LM trial point costs a forward solve only: the fit is the same (the same
    accepted steps), and the Jacobians are exactly the start plus one per accepted step."""
    data, u, _, ref = fitted
    fit = fit_mixed(toy.jac_fn(u), data, toy.RIDX, toy.TRUE_BETA + 0.2, max_outer=15, ar1=False,
                    fwd_fn=toy.fwd_fn(u))
    np.testing.assert_allclose(fit.beta, ref.beta, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fit.theta, ref.theta, rtol=1e-6, atol=1e-8)
    assert fit.ofv == pytest.approx(ref.ofv, rel=1e-10)
    assert fit.forward_solves >= fit.jacobians - 1 > 0
    assert fit.jacobians <= ref.jacobians


def test_failed_jacobian_at_an_accepted_point_reuses_the_last_one(fitted):
    """A Jacobian that fails (non-finite) where the forward solve succeeded: the step is kept with
    the last Jacobian as the next step's model, and every LME step and the OFV use a point with
    its own Jacobian; the fit converges to the same estimates."""
    data, u, _, ref = fitted
    jac, calls = toy.jac_fn(u), {"n": 0}

    def flaky(Phi):
        calls["n"] += 1
        J, f = jac(Phi)
        return (J * np.nan if calls["n"] % 3 == 0 else J), f

    fit = fit_mixed(flaky, data, toy.RIDX, toy.TRUE_BETA + 0.2, max_outer=15, ar1=False,
                    fwd_fn=toy.fwd_fn(u))
    assert fit.converged and np.all(np.isfinite(fit.J))
    np.testing.assert_allclose(fit.beta, ref.beta, atol=1e-3)
    np.testing.assert_allclose(fit.theta, ref.theta, atol=1e-2)


def test_stalled_pnls_is_not_converged(fitted):
    """Every trial point fails (a non-finite forward solve): the PNLS cannot move β or the EBEs, the
    LME step settles θ on the start's linearisation, and the OFV stops changing. That is no
    optimum: the fit must not say converged (an NBDL run with NaN Jacobians once did)."""
    data, u, _, _ = fitted
    fwd = toy.fwd_fn(u)

    def failing(Phi):
        return np.asarray(fwd(Phi)) * np.nan

    # ofv_tol wide enough that the OFV and θ tests alone pass from the third iteration on
    fit = fit_mixed(toy.jac_fn(u), data, toy.RIDX, toy.TRUE_BETA + 0.2, max_outer=6, ar1=False,
                    fwd_fn=failing, ofv_tol=50.0)
    steady = [abs(a["ofv"] - b["ofv"]) < 50.0 and b["max_dtheta"] < 1e-2
              for a, b in zip(fit.history, fit.history[1:])]
    assert any(steady)  # the old test (OFV and θ only) would have said converged
    assert not fit.converged
    assert all(h["pnls_stalled"] and h["pnls_accepted"] == 0 for h in fit.history)
    np.testing.assert_array_equal(fit.beta, toy.TRUE_BETA + 0.2)  # never moved
    # the same fit with working solves converges, and its last PNLS stage did not stall
    ok = fit_mixed(toy.jac_fn(u), data, toy.RIDX, toy.TRUE_BETA + 0.2, max_outer=15, ar1=False,
                   fwd_fn=fwd)
    assert ok.converged and not ok.history[-1]["pnls_stalled"]


def test_warm_started_refit_needs_few_iterations(fitted):
    """A fit started from a converged fit's β, EBEs and θ converges again at once (two outer
    iterations: the OFV test needs a previous value) at the same estimates."""
    data, u, _, ref = fitted
    fit = fit_mixed(toy.jac_fn(u), data, toy.RIDX, ref.beta, max_outer=15, ar1=False,
                    b0=ref.b, theta0=ref.theta, fwd_fn=toy.fwd_fn(u))
    assert fit.converged and len(fit.history) <= 2
    np.testing.assert_allclose(fit.beta, ref.beta, atol=1e-4)


def test_batched_ebes_equal_per_subject_solves(fitted):
    """The joint (vmapped) PNLS solve gives each subject the EBE of a separate MAP solve of that
    subject alone at the fitted β, Ω and σ (vmap = loop for the inner optima)."""
    from scipy.optimize import least_squares

    data, u, _, fit = fitted
    vp = VarParams(2, 2, False, False)
    t = jnp.asarray(toy.layout(20)[0])
    omega = np.exp(fit.theta[:2])
    for i in range(data.n):
        def res(bi):
            z = fit.beta.copy()
            z[list(toy.RIDX)] += bi
            e = data.y[i] - np.asarray(toy.predict(jnp.asarray(z), u[i], t))
            r, _ = whiten(vp, data, jnp.asarray(fit.theta), jnp.asarray(e))
            return np.concatenate([np.asarray(r), bi / omega])

        ref = least_squares(res, np.zeros(2), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        np.testing.assert_allclose(fit.b[i], ref.x, atol=2e-4)


@pytest.mark.parametrize("z", [-800.0, -40.0, 0.0, 40.0, 800.0])
def test_bounded_parameter_far_past_its_bound_has_a_finite_derivative(z):
    """An estimate run onto a bound (z → ±∞ on the optimiser scale, as the NBDL fit's delay and
    muscle share do) keeps a finite derivative (0 there): 1/(1 + exp(−z)) gave NaN below z = −709,
    and forward mode then made every column of the batched Jacobian NaN."""
    from neckjax.fit.parameters import FreeParameter

    for spec in ({"name": "t_delay", "scale": False, "unit": "s", "bounds": [0.01, 0.06]},
                 {"name": "w_musc", "joints": ["C7-T1"], "bounds": [0.2, 3.0]},
                 {"name": "theta0", "joints": ["head"], "scale": False, "unit": "rad",
                  "transform": "interval", "bounds": [-1.0, 0.0]}):
        g = FreeParameter.from_dict(spec, "test")
        v = float(np.ravel(g.to_value(jnp.asarray(z)))[0])
        d = float(np.ravel(jax.jacfwd(g.to_value)(jnp.asarray(z)))[0])
        lo, hi = spec["bounds"]
        assert lo <= v <= hi and math.isfinite(d) and d >= 0.0, (spec, v, d)


def test_ar1_whitening_inverts_the_correlation():
    """A Σ_R Aᵀ = I for the AR(1) residual model (per channel, restarting at each curve)."""
    _, channel, first = toy.layout(5)
    from neckjax.fit.mixed import MixedData

    data = MixedData(np.zeros((1, 10)), channel, first, ("a", "b"))
    vp = VarParams(1, 2, False, True)
    theta = jnp.asarray([0.0, math.log(0.5), math.log(2.0), math.atanh(0.6)])
    A, logdet = whiten(vp, data, theta, jnp.eye(10))
    sig = np.array([0.5, 2.0])[channel]
    k = np.arange(10)
    R = np.where(channel[:, None] == channel[None, :], 0.6 ** np.abs(k[:, None] - k[None, :]), 0.0)
    S = R * np.outer(sig, sig)
    np.testing.assert_allclose(np.asarray(A) @ S @ np.asarray(A).T, np.eye(10), atol=1e-12)
    assert float(logdet) == pytest.approx(-0.5 * np.linalg.slogdet(S)[1], rel=1e-12)


# ---- fit files -----------------------------------------------------------------------------
def _write(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


def _mixed_text(**repl):
    text = (ROOT / "fits" / "nbdl15g_frontal_mixed.toml").read_text()
    for old, new in repl.items():
        assert old in text, old
        text = text.replace(old, new)
    return text


@pytest.mark.parametrize("old,new,key", [
    ('covariance = "diagonal"', 'covariance = "dense"', "mixed.covariance"),
    ('residual = "iid"', 'residual = "ma2"', "mixed.residual"),
    ('random = ["length[all]", "theta0[head]"]', 'random = ["length[all]", "c_vest"]',
     "mixed.random"),
    ('random = ["length[all]", "theta0[head]"]', 'random = ["A_flex[all]"]',
     "mixed.random"),
    ('random = ["length[all]", "theta0[head]"]', 'random = ["nope"]', "mixed.random"),
    ('omega0 = 0.1', 'omega0 = -1.0', "mixed.omega0"),
    ('max_outer = 6', 'max_outer = 0', "mixed.max_outer"),
    ('ofv_tol = 5.0', 'ofv_tol = 0', "mixed.ofv_tol"),
    ('pnls_rtol = 1e-4', 'pnls_rtol = "small"', "mixed.pnls_rtol"),
    ('seed = 0', 'seed = 0\nbogus = 1', "unknown key 'bogus' in [mixed]"),
    ('inputs = "subjects"', 'inputs = "mean"', "experiments[0].inputs"),
])
def test_bad_mixed_file_names_the_key(tmp_path, old, new, key):
    from neckjax.fit.mixed_problem import load_mixed

    import re

    p = _write(tmp_path, _mixed_text(**{old: new}))
    with pytest.raises(ValueError, match=re.escape(f"{p}: {key}")):
        load_mixed(p)


def test_mixed_file_without_mixed_table(tmp_path):
    from neckjax.fit.mixed_problem import load_mixed

    text = _mixed_text()
    p = _write(tmp_path, text[:text.index("\n[mixed]\n")])
    with pytest.raises(ValueError, match=r": mixed: a \[mixed\] table is required"):
        load_mixed(p)


def test_shipped_mixed_file_loads():
    from neckjax.fit.mixed_problem import is_mixed, load_mixed

    cfg = load_mixed("nbdl15g_frontal_mixed")
    assert is_mixed("nbdl15g_frontal_mixed") and not is_mixed("nbdl15g_frontal_active")
    assert cfg.mixed["random"] == ["length[all]", "theta0[head]"]
    assert len(cfg.mixed["random"]) <= 3


# ---- slow ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_interval_coverage_over_seeds_near_nominal():
    """Over 40 seeds the 95 % intervals of the fixed effects and residual SDs cover the truth in
    about 95 % of the fits (binomial 2-SD band for 40 draws: ≥ 0.85)."""
    hits = []
    for seed in range(100, 140):
        _, _, _, fit = _fit(seed)
        se_b = np.sqrt(np.diag(fit.cov_beta))
        se_t = np.sqrt(np.diag(fit.cov_theta))
        hits.append(np.concatenate([_inside(fit.beta, se_b, toy.TRUE_BETA),
                                    _inside(fit.theta[2:], se_t[2:], np.log(toy.TRUE_SIGMA))]))
    cover = np.mean(hits, axis=0)
    assert np.all(cover >= 0.85), cover
    assert np.mean(cover) >= 0.9, cover


@pytest.mark.slow
def test_nbdl_subject_problem_vmap_equals_loop():
    """The NBDL subject problem: one vmapped solve of the 7 volunteers, each with their own
    parameters and own T1 input, equals solving them one by one; the data are each volunteer's
    own measured curves (not the corridor)."""
    from neckjax.experiments import catalog as ex
    from neckjax.fit.mixed_problem import SubjectProblem, load_mixed

    sp = SubjectProblem(load_mixed("nbdl15g_frontal_mixed"))
    rng = np.random.default_rng(1)
    Phi = np.tile(sp.pmap.z0(), (sp.n_subjects, 1))
    Phi[:, sp.ridx] += rng.normal(0.0, 0.05, (sp.n_subjects, len(sp.ridx)))
    J, f = sp.jac_fn(jnp.asarray(Phi))
    assert np.asarray(J).shape == (7, sp.data.y.shape[1], sp.pmap.size)
    # equal within the adaptive solver's tolerance (rtol 1e-5 of values up to ~1 m or rad): a
    # rounding difference between the batched and the single solve can flip a step acceptance
    # (measured: 1.3e-5 at most); the volunteers' responses differ by centimetres
    loop = sp.predict_loop(Phi)
    np.testing.assert_allclose(np.asarray(sp.fwd_fn(jnp.asarray(Phi))), loop, rtol=0, atol=5e-5)
    np.testing.assert_allclose(np.asarray(f), loop, rtol=0, atol=5e-5)  # the Jacobian's solve
    ch = ex.load("nbdl15g").channel("head_x")
    t, y = ch.subjects[list(ch.subject_ids).index(sp.subjects[2])]
    tg = sp.targets[0]
    np.testing.assert_allclose(sp.data.y[2, sp.data.channel == 0], np.interp(tg.t, t, y))


def test_a_random_effect_the_data_cannot_support_is_flagged():
    """Each reason of ``mixed_run.supported``: ω below omega_min, SE(log ω) undetermined or above
    rse_max, and shrinkage above shrinkage_max. The last one is what a third NBDL random effect
    (the maximum extension moment) showed: ω 1.64 with shrinkage 0.92 passed the first two."""
    from types import SimpleNamespace

    from neckjax.fit.mixed_run import supported

    fit = SimpleNamespace(theta=np.log([0.12, 0.01, 0.3, 0.3, 1.64]),
                          cov_theta=np.diag([0.05, 0.05, np.nan, 2.0, 0.1]))
    shrink = np.array([-0.07, 0.0, 0.1, 0.1, 0.92])
    flags = supported(fit, list("abcde"), shrink, omega_min=0.02, rse_max=1.0, shrinkage_max=0.5)
    reasons = [f["reason"] for f in flags]
    assert reasons[0] == ""
    assert "omega_min" in reasons[1]
    assert "undetermined" in reasons[2]
    assert "rse_max" in reasons[3]
    assert "shrinkage 0.92 > shrinkage_max 0.5" in reasons[4]
    assert [f["shrinkage"] for f in flags] == pytest.approx(shrink)
    # a NaN shrinkage (one subject) is not a pass
    assert supported(fit, list("abcde"), np.full(5, np.nan), omega_min=0.02, rse_max=1.0,
                     shrinkage_max=0.5)[0]["reason"].startswith("shrinkage nan")


def test_shrinkage_max_is_a_checked_key_left_out_of_the_hash_at_its_default(tmp_path):
    """A file that does not set the new key keeps its hash; setting it otherwise changes the hash;
    a value outside [0, 1] names the key."""
    from neckjax.fit.mixed_problem import load_mixed

    def load(name, **repl):
        (tmp_path / name).mkdir()
        return load_mixed(_write(tmp_path / name, _mixed_text(**repl)))

    base = load("a")
    assert base.mixed["shrinkage_max"] == 0.5
    same = load("b", **{"seed = 0": "seed = 0\nshrinkage_max = 0.5"})
    assert same.hash == base.hash
    other = load("c", **{"seed = 0": "seed = 0\nshrinkage_max = 0.3"})
    assert other.hash != base.hash and other.mixed["shrinkage_max"] == 0.3
    with pytest.raises(ValueError, match="mixed.shrinkage_max"):
        load("d", **{"seed = 0": "seed = 0\nshrinkage_max = 1.5"})
