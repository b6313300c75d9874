"""Parameter identification (neckjax.fit): config validation, transforms, Jacobians against finite
differences, the covariance against linear least squares, synthetic recovery, resume, CLI."""

from __future__ import annotations

import json
import math
import pathlib
import tomllib

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax
from neckjax.fit.config import build_problem, load_config, validate
from neckjax.fit.objective import DynamicProblem, FitExperiment, forward_jacobian, make_targets
from neckjax.fit.optimize import OptimizerSettings, Stepper, run_multistart, start_points
from neckjax.fit.parameters import FreeParameter, ParameterMap
from neckjax.fit.uncertainty import analyse, profile

FITS = pathlib.Path(__file__).parent.parent / "fits"


def _raw(name):
    return tomllib.loads((FITS / name).read_text())


# ---- configuration ------------------------------------------------------------------------
@pytest.mark.parametrize("path", sorted(FITS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_fit_files_validate(path):
    cfg = load_config(path)
    assert cfg.name == path.stem
    assert len(cfg.hash) == 16


@pytest.mark.parametrize("mutate, key", [
    (lambda r: r["model"].update(solver="x"), "model.solver"),
    (lambda r: r.update(extra={}), "extra"),
    (lambda r: r["parameters"][0].update(bounds=[5.0, 0.1]), "bounds"),
    (lambda r: r["parameters"][0].update(bound=[0.1, 5.0]), "bound"),
    (lambda r: r["parameters"][0].update(name="A_flx"), "name"),
    (lambda r: r["parameters"][0].update(scale=False, unit="N m/deg"), "unit"),
    (lambda r: r["parameters"][0].update(scale=False), "unit"),
    (lambda r: r["parameters"][0].update(joints=["C8-C9"]), "joints"),
    (lambda r: r["experiments"][0].update(name="nbdl16g"), "experiments[0].name"),
    (lambda r: r.pop("experiments"), "experiments"),
    (lambda r: r["experiments"][0].update(window=[0.0, 200.0]), "window"),
    (lambda r: r["loss"].update(kind="rating"), "optimizer.method"),
    (lambda r: r["uncertainty"].update(profile=["A_flex"]), "uncertainty.profile"),
    (lambda r: r["parameters"][0].update(transform="interval", bounds=None) or
     r["parameters"][0].pop("bounds"), "bounds"),
])
def test_bad_config_names_the_key(mutate, key):
    raw = _raw("nbdl15g_frontal.toml")
    mutate(raw)
    with pytest.raises(ValueError, match=key.replace("[", r"\[").replace("]", r"\]")):
        validate(raw, "bad.toml")


def test_unknown_channel_and_plane_mismatch_are_errors():
    raw = _raw("nbdl15g_frontal.toml")
    raw["experiments"][0]["channels"] = {"head_y": 1.0}
    with pytest.raises(ValueError, match="channels.head_y"):
        build_problem(validate(raw, "bad.toml"))
    raw = _raw("nbdl15g_frontal.toml")
    raw["model"]["params"] = "frontal"
    with pytest.raises(ValueError, match="plane"):
        build_problem(validate(raw, "bad.toml"))


# ---- parameter transforms -------------------------------------------------------------------
@pytest.mark.parametrize("d", [
    {"name": "A_flex"}, {"name": "A_flex", "bounds": [0.2, 5.0]},
    {"name": "c_rot", "transform": "interval", "bounds": [0.0, 3.0]},
    {"name": "theta0", "transform": "none", "shared": False, "scale": False, "unit": "rad"},
    {"name": "A_ext", "scale": False, "unit": "N m", "bounds": [0.001, 5.0], "shared": False,
     "joints": ["C2-C3", "C4-C5"]},
])
def test_transform_round_trip_and_apply(d):
    p0 = neckjax.sagittal()
    g = FreeParameter.from_dict(d, "p")
    pm = ParameterMap(p0, [g])
    z0 = pm.z0()
    # the start reproduces the nominal set exactly (up to rounding)
    p = pm.params(jnp.asarray(z0))
    np.testing.assert_allclose(np.asarray(getattr(p, g.name)), np.asarray(getattr(p0, g.name)),
                               rtol=1e-12, atol=1e-15)
    v = np.asarray(pm.flat_values(jnp.asarray(z0 + 0.3)))
    np.testing.assert_allclose(pm.z0([v]), z0 + 0.3, rtol=1e-10, atol=1e-10)
    if g.bounds is not None:
        big = np.asarray(pm.flat_values(jnp.asarray(z0 + 50.0)))
        assert np.all(big <= g.bounds[1]) and np.all(big >= g.bounds[0])


def test_shared_factor_scales_the_chosen_joints_only():
    p0 = neckjax.sagittal()
    g = FreeParameter.from_dict({"name": "A_flex", "joints": ["C2-C3", "C0-C1"]}, "p")
    p = ParameterMap(p0, [g]).params(jnp.asarray([math.log(2.0)]))
    ratio = np.asarray(p.A_flex) / np.asarray(p0.A_flex)
    np.testing.assert_allclose(ratio, [1, 1, 1, 1, 1, 2, 1, 2], rtol=1e-12)
    h = ParameterMap(p0, [FreeParameter.from_dict({"name": "head_mass"}, "p")]).params(
        jnp.asarray([math.log(1.25)]))
    assert float(h.mass[-1]) == pytest.approx(1.25 * float(p0.mass[-1]))
    assert float(h.inertia[-1]) == pytest.approx(1.25 * float(p0.inertia[-1]))


def test_freeing_a_joint_twice_is_an_error():
    p0 = neckjax.sagittal()
    a = FreeParameter.from_dict({"name": "A_flex"}, "a")
    b = FreeParameter.from_dict({"name": "A_flex", "joints": ["C2-C3"]}, "b")
    with pytest.raises(ValueError, match="freed twice"):
        ParameterMap(p0, [a, b])


# ---- Jacobians and gradients ----------------------------------------------------------------
def test_forward_jacobian_wrapper_is_exact():
    f = lambda z: jnp.array([z[0] ** 2 * z[1], jnp.sin(z[1]), z[0] + 3 * z[1]])  # noqa: E731
    g = forward_jacobian(f)
    z = jnp.array([0.7, -1.3])
    np.testing.assert_allclose(jax.jacfwd(g)(z), jax.jacfwd(f)(z), rtol=1e-14)
    np.testing.assert_allclose(jax.jacrev(g)(z), jax.jacfwd(f)(z), rtol=1e-14)
    _, lin = jax.linearize(g, z)
    np.testing.assert_allclose(lin(jnp.array([1.0, 2.0])), jax.jacfwd(f)(z) @ np.array([1.0, 2.0]))


@pytest.fixture(scope="module")
def small_dynamic_problem():
    """Synthetic targets on the rear-32kmh input, 0-110 ms, fixed-step solve (clean differences)."""
    p0 = neckjax.sagittal()
    case = neckjax.builtin("rear-32kmh")
    truth = ParameterMap(p0, [FreeParameter("A_ext"), FreeParameter("c_rot")]).params(
        jnp.log(jnp.array([1.4, 0.8])))
    ts = np.arange(0, 0.11 + 1e-9, 0.005)
    r = neckjax.simulate(truth, case.pulse, ts=ts, rtol=1e-8, atol=1e-10)
    from neckjax.experiments.corridor import Corridor
    from neckjax.experiments.catalog import Channel, Experiment

    chans = {k: Channel(k, k, k, None, Corridor.from_mean_sd(ts, np.asarray(getattr(r, k)),
                                                               np.full(ts.size, s)), unit="")
             for k, s in (("head_x", 2e-3), ("head_rot", 0.02))}
    exp = Experiment("toy", "toy", "synthetic", "sagittal", case.pulse, (0.0, 0.11), chans, "")
    ts_fit, tg = make_targets(exp, {"head_x": 1.0, "head_rot": 1.0}, dt=0.005, window=(0.0, 0.11),
                              sd_floor=0.0)
    pm = ParameterMap(p0, [FreeParameter("A_ext"), FreeParameter("c_rot", prior_sd=1.0)])
    return _small_problem(pm, [FitExperiment(exp, ts_fit, tg)], loss="both")


def _small_problem(pmap, experiments, loss):
    """The fixed-step 1-DOF problem of :func:`small_dynamic_problem` with another loss."""
    return DynamicProblem(pmap, experiments, rtol=1e-8, atol=1e-10, loss=loss, max_steps=6001,
                          stepsize_controller=diffrax.ConstantStepSize(), dt0=2e-5,
                          solver=diffrax.Tsit5())


@pytest.mark.slow  # one forward-mode compile of a 110 ms fixed-step solve (~30-60 s on 2 cores)
def test_cold_dynamic_fit_compiles_the_solves_once(small_dynamic_problem):
    """LM's initial loss, steps and final loss, then the uncertainty analysis: one trace of the
    residual-and-Jacobian program (objective.TRACES), one compile of the solve under it."""
    from neckjax.fit import objective

    # LM is a least-squares method: the same data with the corridor loss alone (the fixture's
    # "both" adds the soft rating, which Stepper rightly refuses for LM).
    prob = _small_problem(small_dynamic_problem.pmap, small_dynamic_problem.experiments, "corridor")
    assert prob.least_squares
    before = objective.TRACES["outputs_and_jacobian"]
    s = OptimizerSettings(method="lm", max_steps=3, rtol=1e-10, atol=1e-12)
    res = Stepper(prob, s).run(0, np.asarray(prob.pmap.z0()))
    unc = analyse(prob, np.asarray(res.z))
    assert objective.TRACES["outputs_and_jacobian"] - before == 1
    assert res.loss < res.loss0 and np.isfinite(unc["s2"])


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_loss_gradient_matches_finite_differences(small_dynamic_problem):
    """Corridor + soft-rating + prior loss: reverse mode through the forward-mode Jacobian."""
    prob = small_dynamic_problem
    z = jnp.asarray(prob.pmap.z0() + np.array([0.2, -0.1]))
    assert bool(prob.simulate(prob.pmap.params(z), prob.experiments[0]).ok)
    loss = jax.jit(prob.loss_fn)
    res = jax.jit(prob.residuals)
    g = np.asarray(jax.jit(jax.grad(prob.loss_fn))(z))
    J = np.asarray(jax.jit(jax.jacfwd(prob.residuals))(z))
    assert np.all(np.abs(J[:-1]).max(0) > 0.1)  # the data (not only the prior) depend on both
    rating = float(jax.jit(prob.rating_loss)(z))
    assert 0.0 < rating < 2.0 and float(loss(z)) > rating
    h = 1e-5
    for i in range(z.size):
        e = jnp.zeros(z.size).at[i].set(h)
        fd = (float(loss(z + e)) - float(loss(z - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-5), (i, g[i], fd)
        fd_r = (np.asarray(res(z + e)) - np.asarray(res(z - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd_r, rtol=1e-5, atol=1e-6 * np.abs(J[:, i]).max())


@pytest.mark.slow  # 70 s wall at load ~4.5 on 2 cores: two more fixed-step compiles
def test_subject_inputs_vmap_equals_loop(small_dynamic_problem):
    """``inputs = "subjects"``: one vmapped solve over the subjects' own inputs gives the residuals
    (and forward-mode Jacobian) of one single-input problem per subject, each with weight 1/n."""
    import dataclasses

    prob = small_dynamic_problem
    fe = prob.experiments[0]
    p0 = fe.experiment.pulse
    pulses = {"a": p0, "b": dataclasses.replace(p0, ax=0.8 * p0.ax, name="other")}
    kw = dict(rtol=1e-8, atol=1e-10, max_steps=6001, dt0=2e-5, solver=diffrax.Tsit5(),
              stepsize_controller=diffrax.ConstantStepSize())
    batched = DynamicProblem(prob.pmap, [FitExperiment.with_subjects(fe.experiment, fe.ts,
                                                                     fe.targets, pulses)], **kw)
    assert batched.n_data == 2 * prob.n_data
    assert [t.experiment for t in batched.targets][::2] == ["toy[a]", "toy[b]"]
    z = jnp.asarray(prob.pmap.z0() + np.array([0.2, -0.1]))
    n_prior = z.size - 1  # c_rot has a prior
    loop_r, loop_J = [], []
    for pulse in pulses.values():
        exp = dataclasses.replace(fe.experiment, pulse=pulse)
        single = DynamicProblem(prob.pmap, [FitExperiment(exp, fe.ts, fe.targets)], **kw)
        loop_r.append(np.asarray(single._data_residuals(z)) / math.sqrt(2))
        loop_J.append(np.asarray(jax.jacfwd(single._data_residuals)(z)) / math.sqrt(2))
    r = np.asarray(jax.jit(batched.residuals)(z))
    J = np.asarray(jax.jit(jax.jacfwd(batched.residuals))(z))
    np.testing.assert_allclose(r[:-n_prior], np.concatenate(loop_r), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(J[:-n_prior], np.concatenate(loop_J), rtol=1e-8, atol=1e-10)
    assert np.abs(loop_r[0] - loop_r[1]).max() > 0.1  # the two inputs give different responses


def test_subject_inputs_only_where_available():
    raw = _raw("nbdl15g_frontal.toml")
    raw["experiments"][0]["inputs"] = "each"
    with pytest.raises(ValueError, match=r"experiments\[0\]\.inputs"):
        validate(raw, "bad.toml")
    raw = _raw("stemper2004_rear.toml")
    raw["experiments"][0]["inputs"] = "subjects"
    with pytest.raises(ValueError, match="nbdl15g"):
        validate(raw, "bad.toml")


# ---- covariance against linear least squares ------------------------------------------------
class _Linear:
    """r = (A v - b) with v = exp(z): the covariance of z follows from the linear theory."""

    kind = "static"
    least_squares = True
    loss = "corridor"

    def __init__(self, seed=0):
        rng = np.random.default_rng(seed)
        self.A = rng.normal(size=(60, 2))
        self.v_true = np.array([1.5, 0.4])
        self.b = self.A @ self.v_true + 0.3 * rng.normal(size=60)
        self.pmap = ParameterMap(neckjax.sagittal(), [FreeParameter("A_flex"), FreeParameter("B_flex")])
        self.curves = [type("C", (), {"moment": np.zeros(60)})()]
        self.n_data = 60

    def _data_residuals(self, z):
        return jnp.asarray(self.A) @ jnp.exp(z) - jnp.asarray(self.b)

    def residuals(self, z):
        return self._data_residuals(z)

    def loss_fn(self, z):
        return 0.5 * jnp.sum(self.residuals(z) ** 2)


def test_covariance_matches_linear_least_squares():
    prob = _Linear()
    v_hat, res, *_ = np.linalg.lstsq(prob.A, prob.b, rcond=None)
    s2 = float(res[0]) / (60 - 2)
    cov_v = s2 * np.linalg.inv(prob.A.T @ prob.A)
    unc = analyse(prob, np.log(v_hat))
    assert unc["s2"] == pytest.approx(s2, rel=1e-10)
    se_iid = np.array([p["se_iid"] for p in unc["parameters"]])
    np.testing.assert_allclose(se_iid, np.sqrt(np.diag(cov_v)), rtol=1e-8)
    r = cov_v[0, 1] / math.sqrt(cov_v[0, 0] * cov_v[1, 1])
    assert unc["correlation"][0][1] == pytest.approx(r, rel=1e-8)
    # the fitter finds the same optimum from the nominal start
    out = Stepper(prob, OptimizerSettings(max_steps=50, rtol=1e-10, atol=1e-12, ftol=1e-14,
                                         gtol=1e-12, xtol=1e-12)).run(0, np.zeros(2))
    np.testing.assert_allclose(np.exp(out.z), v_hat, rtol=1e-6)
    pr = profile(prob, np.log(v_hat), "A_flex[all]", se_z=unc["parameters"][0]["se_z"],
                 s2_eff=s2 * unc["variance_inflation"], points=9, span=3.0)
    lo, hi = pr["interval95"]
    # for a linear model the profile interval is the Wald interval (in z = log v, to first order)
    se_z = unc["parameters"][0]["se_z"]
    assert math.log(lo) == pytest.approx(math.log(v_hat[0]) - 1.96 * se_z, abs=0.15 * se_z)
    assert math.log(hi) == pytest.approx(math.log(v_hat[0]) + 1.96 * se_z, abs=0.15 * se_z)


# ---- static fit (FSU curves), methods, resume --------------------------------------------------
@pytest.fixture(scope="module")
def static_problem():
    return build_problem(load_config(FITS / "fsu_static.toml"))[0]


def test_static_jacobian_matches_finite_differences(static_problem):
    prob = static_problem
    z = jnp.asarray(prob.pmap.z0() + 0.1)
    J = np.asarray(jax.jacfwd(prob.residuals)(z))
    h = 1e-6
    for i in range(z.size):
        e = jnp.zeros(z.size).at[i].set(h)
        fd = (np.asarray(prob.residuals(z + e)) - np.asarray(prob.residuals(z - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("method, steps, factor", [("lm", 100, 100.0), ("bfgs", 200, 20.0),
                                                   ("adam", 300, 2.0), ("lbfgs", 100, 20.0)])
def test_every_method_reduces_the_static_loss(static_problem, method, steps, factor):
    s = OptimizerSettings(method=method, max_steps=steps, rtol=1e-8, atol=1e-10, learning_rate=0.05)
    out = Stepper(static_problem, s).run(0, static_problem.pmap.z0())
    assert math.isfinite(out.loss)
    assert out.loss < out.loss0 / factor, (method, out.loss0, out.loss)
    assert out.history[0] == pytest.approx(out.loss0)


def test_static_fit_reaches_the_curves(static_problem):
    s = OptimizerSettings(method="lm", max_steps=200, rtol=1e-8, atol=1e-10)
    out = Stepper(static_problem, s).run(0, static_problem.pmap.z0())
    p = static_problem.pmap.params(jnp.asarray(out.z))
    for c in static_problem.curves:
        err = np.asarray(static_problem.model_angle(p, c, jnp.asarray(c.moment))) - c.angle
        assert np.sqrt(np.mean(err ** 2)) < np.deg2rad(0.3), (c.level, c.branch)


@pytest.mark.slow  # CI's second tier: the fast tier stays under 10 min on 2 cores
def test_multistart_resume_gives_the_uninterrupted_result(static_problem, tmp_path, monkeypatch):
    prob = static_problem
    # tight criteria: each start must run for more than the 5 steps after which it is interrupted
    s = OptimizerSettings(method="lm", max_steps=60, rtol=1e-8, atol=1e-10, ftol=1e-12,
                          gtol=1e-10, xtol=1e-12)
    starts = start_points(prob.pmap, 3, sampler="lhs", seed=3, spread=1.0)
    ref = run_multistart(prob, starts, s, progress=False)

    ck = tmp_path / "checkpoint.json"
    calls = {"n": 0}
    real_run = Stepper.run

    def interrupted(self, k, z0, **kw):
        calls["n"] += 1
        if calls["n"] == 2:  # killed during the second start, after 5 steps
            def checkpoint(k_, snap, _inner=kw["checkpoint"]):
                _inner(k_, snap)
                if snap["step"] >= 5:
                    raise KeyboardInterrupt
            kw = {**kw, "checkpoint": checkpoint}
        return real_run(self, k, z0, **kw)

    monkeypatch.setattr(Stepper, "run", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_multistart(prob, starts, s, checkpoint=ck, fingerprint="abc", progress=False)
    state = json.loads(ck.read_text())
    assert len(state["finished"]) == 1 and state["current"]["start"] == 1
    monkeypatch.setattr(Stepper, "run", real_run)
    with pytest.raises(ValueError, match="different fit configuration"):
        run_multistart(prob, starts, s, checkpoint=ck, fingerprint="other", progress=False)
    seen = []
    monkeypatch.setattr(Stepper, "run", lambda self, k, z0, **kw: seen.append(k) or real_run(
        self, k, z0, **kw))
    res = run_multistart(prob, starts, s, checkpoint=ck, fingerprint="abc", progress=False)
    assert seen == [1, 2]  # the finished start is not recomputed
    assert res[0].z == ref[0].z  # identical (read back from the checkpoint)
    for a, b in zip(res, ref):  # the optimiser state is restored: the same steps, exactly
        assert a.z == b.z and a.history == b.history and a.steps == b.steps


@pytest.mark.e2e
def test_fit_cli_static_writes_every_output(tmp_path, capsys):
    from neckjax.cli.main import main

    out = tmp_path / "fsu"
    rc = main(["fit", str(FITS / "fsu_static.toml"), "--out", str(out), "--starts", "2",
               "--max-steps", "100", "--no-progress"])
    assert rc == 0
    for f in ("params.json", "parameters.csv", "values.csv", "history.csv", "starts.csv",
              "rating.csv", "uncertainty.json", "correlation.png", "overlay_moment_angle.png",
              "profile_A_flex_C4-C5.csv", "profile_A_flex_C4-C5.png", "summary.json", "report.md",
              "checkpoint.json"):
        assert (out / f).is_file(), f
    fitted = neckjax.load_params(out / "params.json")  # readable by `neckjax simulate --params`
    s = json.loads((out / "summary.json").read_text())
    assert s["config_hash"] == load_config(FITS / "fsu_static.toml").hash
    assert s["loss_best"] < s["loss_nominal"] / 100
    assert s["versions"]["jax"] == jax.__version__
    row = next(d for d in s["parameters"] if d["name"] == "A_flex[C4-C5]")
    assert float(fitted.A_flex[3]) == pytest.approx(row["value"] * float(neckjax.sagittal().A_flex[3]))
    assert not list(out.glob(".*.tmp"))  # nothing half-written
    # a rerun resumes: both starts are finished, nothing is optimised again
    rc = main(["fit", str(FITS / "fsu_static.toml"), "--out", str(out), "--starts", "2",
               "--max-steps", "100", "--no-progress"])
    assert rc == 0
    assert "resuming: 2 finished start(s)" in capsys.readouterr().err
    # another setting on the same directory is refused
    assert main(["fit", str(FITS / "fsu_static.toml"), "--out", str(out), "--starts", "3",
                 "--no-progress"]) == 2


def test_fit_cli_bad_file_is_a_clear_error(tmp_path, capsys):
    from neckjax.cli.main import main

    bad = tmp_path / "bad.toml"
    bad.write_text((FITS / "fsu_static.toml").read_text().replace("[loss]", "[loss]\nsd_flor = 1"))
    assert main(["fit", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "loss.sd_flor" in err
    assert not (tmp_path / "o").exists()


# ---- synthetic recovery (dynamic) -------------------------------------------------------------
@pytest.mark.slow  # 65 s wall at load ~4 on 2 cores (a whole dynamic fit and its intervals)
def test_synthetic_recovery_truth_inside_the_intervals(tmp_path):
    """Noisy data from known parameters, fitted from the thesis values: truth within the 95 % CIs."""
    raw = _raw("synthetic_recovery.toml")
    raw["model"].update(rtol=1e-5, atol=1e-7)
    raw["experiments"][0].update(window=[0.0, 0.15], channels={"head_x": 1.0, "head_rot": 1.0})
    raw["loss"]["dt"] = 0.003
    raw["optimizer"]["max_steps"] = 10
    raw["uncertainty"]["profile"] = []
    cfg = validate(raw, "synthetic.toml")
    from neckjax.fit.run import run_fit

    s = run_fit(cfg, tmp_path / "syn", progress=False, log=lambda m: None)
    unc = json.loads((tmp_path / "syn" / "uncertainty.json").read_text())
    truth = {"A_ext[all]": 1.5, "c_rot[all]": 0.7}
    for row in unc["parameters"]:
        lo, hi = row["ci95"]
        assert lo < truth[row["name"]] < hi, row
        assert row["se"] < 0.1 * row["value"]  # and the data do determine them
    assert 0.5 < unc["s2"] < 2.0  # residuals in units of the true noise
    assert s["loss_best"] < s["loss_nominal"] / 5


def test_subject_check_on_the_report_program_equals_its_own_solves():
    """The fit runs the per-volunteer check on its report responses' program (0.5 ms grid, no
    compile of its own); the fractions on the 2 ms samples equal those of the check's own solves.
    A solve whose save times miss the check grid is an error, not a silently other sample set."""
    from neckjax.core import executables
    from neckjax.fit.validation import nbdl_subject_check

    cfg = load_config("nbdl15g_frontal")
    prob, _ = build_problem(cfg)
    fe = prob.experiments[0]
    params = prob.pmap.nominal
    executables.COUNTS.pop("_solve", None)
    shared = nbdl_subject_check(params, channels=("head_x", "head_rot_t1"),
                                simulate=lambda p, pulse: prob.report_response(p, fe, pulse=pulse))
    prob.responses(prob.pmap.z0())  # the report's own call: no further compilation
    assert sum(executables.COUNTS["_solve"].values()) == 1
    own = nbdl_subject_check(params, channels=("head_x", "head_rot_t1"),
                             **cfg.run.simulate_kwargs())
    assert len(shared) == len(own) == 14
    for a, b in zip(shared, own):
        assert (a["subject"], a["channel"], a["ok"]) == (b["subject"], b["channel"], True)
        assert a["fraction_inside"] == pytest.approx(b["fraction_inside"], abs=1e-12)
    with pytest.raises(ValueError, match="do not include the check grid"):
        nbdl_subject_check(params, dt=0.0012, simulate=lambda p, pulse: prob.report_response(
            p, fe, pulse=pulse))


def test_parameter_map_compiled_equals_its_methods():
    """``ParameterMap.compiled(name)``: one program per method and map, the same numbers as the
    method evaluated operation by operation (to round-off), and the Jacobians it serves match
    central differences."""
    p0 = neckjax.sagittal()
    pm = ParameterMap(p0, [FreeParameter("A_ext", prior_sd=1.0),
                           FreeParameter("lim_flex", bounds=(0.5, 2.0)),
                           FreeParameter("c_rot", prior_sd=0.5)])
    z = jnp.asarray(pm.z0() + np.array([0.3, -0.4, 0.2]))
    assert pm.compiled("flat_values") is pm.compiled("flat_values")
    np.testing.assert_allclose(pm.compiled("flat_values")(z), pm.flat_values(z), rtol=1e-15)
    a, b = pm.compiled("params")(z), pm.params(z)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(x, y, rtol=1e-15)
    h = 1e-6
    e = np.eye(z.size) * h
    fd_v = np.array([(pm.flat_values(z + e[i]) - pm.flat_values(z - e[i]))[i] / (2 * h)
                     for i in range(z.size)])
    np.testing.assert_allclose(pm.value_jacobian(z), fd_v, rtol=1e-7)
    fd_p = np.stack([(pm.prior_residuals(z + e[i]) - pm.prior_residuals(z - e[i])) / (2 * h)
                     for i in range(z.size)], axis=1)
    np.testing.assert_allclose(pm.compiled("prior_jacobian")(z), fd_p, rtol=1e-7, atol=1e-9)
