"""Criteria with the exact loads evaluated around their peaks only (neckjax.metrics.peak_windows).

Checks: the loads from given accelerations equal the outputs when given the solved ones (both
models, reflex muscles); the estimated loads converge as h² (central differences); the candidate
search on known series; the windowed criteria equal the whole-grid ones on rear-32kmh (fast) and
on the catalogue's cases, the 2-DOF model and population members (slow); vmap equals loop."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj
from neckjax.metrics import injury, peak_windows
from neckjax.model.dynamics import HeadNeck, accelerations_from_rates, initial_state, n_coords

#: the criteria exact to round-off when their peaks lie in windows; the rest within the peak
#: grid's own resolution (1e-4 relative, tests/test_peak_grid.py): a near-tie of two refined
#: local maxima, or a quadrant entered between estimate and exact loads
MAIN = ("NIC", "NIC_front", "Nij", "Nkm", "IVNIC", "LIMFRAC")


def _compare(full, windows, *, main_rtol=1e-12, rtol=1e-4):
    assert set(full) == set(windows)
    for k in full:
        a, b = np.asarray(full[k]), np.asarray(windows[k])
        scale = np.maximum(np.abs(a), 1e-3)  # combinations the load barely enters: absolute
        tol = main_rtol if k in MAIN or k.startswith(("IVNIC_", "LIMFRAC_")) else rtol
        assert np.all(np.abs(a - b) <= tol * scale), (k, a, b)


def _whole_grid(r, p):
    src, _ = injury.peak_source(r)
    out = injury.criteria(src, params=p)
    out["NIC_front"] = injury.nic(src, direction="front")
    return out


@pytest.mark.parametrize("model,muscles", [("1dof", "none"), ("2dof", "none"), ("1dof", "reflex")])
def test_loads_from_the_solved_accelerations_are_the_outputs(model, muscles):
    p = nj.sagittal()
    field = HeadNeck(p, nj.builtin("rear-32kmh").pulse, model=model, muscles=muscles)
    y = initial_state(model, muscles=muscles)
    y = y + 0.05 * jnp.sin(jnp.arange(1, y.size + 1.0))  # an arbitrary state
    t = jnp.asarray(0.047)
    qdd, _, _, _ = field.dynamics(t, y)
    given, exact = field.loads_given_accelerations(t, y, qdd), field.outputs(t, y)
    for k, v in given.items():
        np.testing.assert_allclose(np.asarray(v), np.asarray(exact[k]), rtol=1e-13, atol=1e-12,
                                   err_msg=k)


def test_estimated_loads_converge_at_their_order():
    # a smooth made-up solution: q = a sin(w t) per coordinate, its rates exact, so the estimates'
    # only error is the central differences': (w h)^4 / 30 and (w h)^2 / 6 relative
    p, model = nj.sagittal(), "1dof"
    field = HeadNeck(p, nj.builtin("rear-32kmh").pulse, model=model)
    n = n_coords(model)
    amp, w = 0.02 * jnp.arange(1.0, n + 1.0), 40.0

    @functools.partial(jax.jit, static_argnums=0)
    def errors(n_t):
        t = jnp.linspace(0.0, 0.1, n_t)
        y = jnp.zeros((n_t, initial_state(model).size))
        y = y.at[:, :n].set(amp * jnp.sin(w * t)[:, None])
        y = y.at[:, n : 2 * n].set(amp * w * jnp.cos(w * t)[:, None])
        r = type("R", (), {"field": field, "fine_t": t, "fine_y": y})()
        fourth, second = peak_windows.estimated_loads(r)
        qdd = -(amp * w**2) * jnp.sin(w * t)[:, None]
        exact = jax.vmap(field.loads_given_accelerations)(t, y, qdd)["oc_fx"]
        inner = slice(2, -2)  # beside the ends the stencils are lower order
        return (jnp.max(jnp.abs(fourth.oc_fx - exact)[inner]),
                jnp.max(jnp.abs(second.oc_fx - exact)[1:-1]))

    (a4, a2), (b4, b2) = errors(101), errors(201)
    assert 14.0 < float(a4 / b4) < 18.0  # 4th order
    assert 3.5 < float(a2 / b2) < 4.5  # 2nd order
    assert float(b4) < 0.05 * float(b2)


@pytest.mark.parametrize("model", ["1dof", "2dof"])
def test_estimated_loads_are_the_loads_of_each_estimate(model):
    # estimated_loads evaluates both estimates from one kinematics per sample, in blocks of
    # samples (a loop, so that XLA keeps the loads in memory): the same numbers as evaluating
    # loads_given_accelerations on each estimate's accelerations separately
    p = nj.sagittal()
    field = HeadNeck(p, nj.builtin("rear-32kmh").pulse, model=model)
    n = n_coords(model)
    n_t = peak_windows._BLOCK + 7  # a full block and a remainder
    t = jnp.linspace(0.0, 0.1, n_t)
    rng = np.random.default_rng(3)
    y = jnp.zeros((n_t, initial_state(model).size))
    y = y.at[:, :n].set(0.05 * jnp.sin(30.0 * t)[:, None] * jnp.asarray(rng.uniform(-1, 1, n)))
    y = y.at[:, n : 2 * n].set(1.5 * jnp.cos(30.0 * t)[:, None] * jnp.asarray(rng.uniform(-1, 1, n)))
    r = type("R", (), {"field": field, "fine_t": t, "fine_y": y})()
    got = jax.jit(lambda: peak_windows.estimated_loads(r))()
    fourth, second = peak_windows._rate_derivatives(y[:, n : 2 * n], t[1] - t[0])
    for est, dv in zip(got, (fourth, second)):
        qdd = accelerations_from_rates(dv, model)
        want = peak_windows._load_samples(t, jax.vmap(field.loads_given_accelerations)(t, y, qdd))
        for k in ("oc_acc", "oc_vel", "oc_fx", "oc_fz", "oc_my"):
            np.testing.assert_allclose(np.asarray(getattr(est, k)), np.asarray(getattr(want, k)),
                                       rtol=1e-12, atol=1e-9, err_msg=k)


def test_candidates_are_the_largest_local_maxima():
    x = jnp.asarray([0.0, 1.0, 0.5, 3.0, 2.0, 2.5, -jnp.inf, 7.0, -jnp.inf, 0.0])
    got = [int(i) for i in peak_windows._local_maxima(x, 3)]
    assert got == [7, 3, 5]  # maxima beside unselected samples count: 7.0, and 2.5 over 1.0
    assert [int(i) for i in peak_windows._local_maxima(jnp.full(5, -jnp.inf), 2)] == [0, 0]


def test_windowed_criteria_equal_the_whole_grid_on_rear_32kmh():
    p, case = nj.sagittal(), nj.builtin("rear-32kmh")
    kw = dict(t_end=0.3, rtol=1e-5, atol=1e-7, n_save=31)

    @jax.jit
    def both(p, pulse):
        r = nj.simulate(p, pulse, throw=False, **kw)
        return _whole_grid(r, p), peak_windows.criteria(r, params=p, nic_directions=("rear", "front"))

    full, windows = both(p, case.pulse)
    _compare(full, windows)
    assert float(full["Nij"]) > 0.1 and float(full["NIC"]) > 1.0  # a case with loads to find


@pytest.mark.slow  # the catalogue's cases, the 2-DOF model and the reflex muscles: five compiles
@pytest.mark.parametrize("name,model,muscles", [
    ("frontal-15g", "1dof", "none"), ("lateral", "1dof", "none"), ("rear-sled", "1dof", "none"),
    ("rear-32kmh", "2dof", "none"), ("frontal-15g", "1dof", "reflex"),
])  # fmt: skip
def test_windowed_criteria_equal_the_whole_grid_on_the_catalogue(name, model, muscles):
    case = nj.builtin(name)
    p = nj.with_head_mass(nj.default_params(case.plane), case.head_mass)

    @jax.jit
    def both(p, pulse):
        r = nj.simulate(p, pulse, model=model, muscles=muscles, t_end=case.t_end, rtol=1e-5,
                        atol=1e-7, n_save=31, throw=False)  # fmt: skip
        return _whole_grid(r, p), peak_windows.criteria(r, params=p, nic_directions=("rear", "front"))

    full, windows = both(p, case.pulse)
    _compare(full, windows)


@pytest.mark.slow  # two chunks of the shipped population, vmapped and as a loop
def test_windowed_criteria_on_population_members_and_vmap_equals_loop():
    from neckjax.studies import population as pop
    from neckjax.studies.population import batch, sampling

    cfg = pop.load_config(nj.core.resources.find_file("studies/rear_population.toml"))
    cfg = cfg.replace(study={"n": 24, "chunk_size": 12})
    members = sampling.sample(cfg)
    runner = batch.ChunkRunner(cfg)
    run = cfg.run
    T, n_save = float(cfg.model.t_end), int(cfg.model.n_save)

    def one(p, pulse):
        r = nj.simulate(p, pulse, config=run, t_end=T, n_save=n_save, throw=False)
        return _whole_grid(r, p), peak_windows.criteria(r, params=p, nic_directions=("rear", "front"))

    batched, single = jax.jit(jax.vmap(one)), jax.jit(one)
    for idx in batch.chunk_members(cfg, members):
        params = sampling.member_params(runner.nominal, members, cfg, idx)
        pulses = sampling.member_pulses(members, cfg, idx)
        full, windows = batched(params, pulses)
        _compare(full, windows)
        for i in (0, len(idx) - 1):
            pick = jax.tree_util.tree_map(lambda a: a[i], (params, pulses))
            alone = single(*pick)[1]
            for k, v in alone.items():  # the solves differ at the tolerance between batch shapes
                np.testing.assert_allclose(np.asarray(v), np.asarray(windows[k][i]), rtol=1e-4,
                                           atol=1e-9, err_msg=k)
