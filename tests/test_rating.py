"""ISO/TS 18571: exact metric vs the TU Graz reference implementation, properties, surrogate."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from neckjax.metrics.rating import ISO18571Params, iso18571, iso18571_arrays, soft_iso18571

FIX = Path(__file__).parent / "fixtures"


def _pairs():
    spec = importlib.util.spec_from_file_location("mkref", FIX / "make_iso18571_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.make_pairs()


REFERENCE = json.loads((FIX / "iso18571_reference.json").read_text())["pairs"]
PAIRS = _pairs()


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_agrees_with_reference_implementation(name):
    ref, cmp = PAIRS[name]
    got = iso18571_arrays(ref, cmp).as_dict()
    want = REFERENCE[name]
    # the largest difference over all pairs and scores is 2.9e-14 (measured 2026-12-17): the two
    # implementations compute the same numbers up to round-off
    for key in ("total", "corridor", "phase", "magnitude", "slope"):
        assert got[key] == pytest.approx(want[key], abs=1e-12), key
    assert got["shift"] == want["shift"]


def test_fixture_covers_the_score_range():
    totals = [v["total"] for v in REFERENCE.values()]
    assert min(totals) < 0.4 and max(totals) == 1.0 and len(totals) >= 12


def _base():
    t = np.arange(0, 0.2, 1e-4)
    y = np.sin(np.pi * np.clip((t - 0.02) / 0.1, 0, 1)) * np.exp(-((t - 0.07) / 0.1) ** 2)
    return t, y


def test_identical_curves_score_exactly_one():
    t, y = _base()
    r = iso18571(t, y, t, y)
    assert (r.total, r.corridor, r.phase, r.magnitude, r.slope) == (1.0, 1.0, 1.0, 1.0, 1.0)


def test_same_curve_at_1_and_2_khz_scores_near_one_after_resampling():
    # a 1 kHz reference and a 2 kHz comparison of the same curve rate (almost) 1
    t, y = _base()
    t1, t2 = t[::10], t[::5]
    r = iso18571(t1, y[::10], t2, y[::5])
    assert r.total > 0.99


@pytest.mark.parametrize(
    "make",
    [
        lambda t, y, s: y + s * 0.05,  # offset
        lambda t, y, s: np.interp(t - s * 0.004, t, y),  # time shift
        lambda t, y, s: y * (1 + 0.15 * s),  # scale
    ],
    ids=["offset", "shift", "scale"],
)
def test_monotonic_decrease(make):
    t, y = _base()
    totals = [iso18571(t, y, t, make(t, y, s)).total for s in range(0, 7)]
    assert all(a > b for a, b in zip(totals, totals[1:])), totals


def test_bad_input():
    t, y = _base()
    with pytest.raises(ValueError, match="constant"):
        iso18571(t, np.zeros_like(t), t, y)
    with pytest.raises(ValueError, match="NaN"):
        yy = y.copy()
        yy[5] = np.nan
        iso18571(t, y, t, yy)
    with pytest.raises(ValueError, match="empty evaluation interval"):
        iso18571(t, y, t + 1.0, y)
    with pytest.raises(ValueError, match="equal length"):
        iso18571_arrays(y, y[:-1])


def test_weights_are_the_standards():
    p = ISO18571Params()
    assert p.weights == (0.4, 0.2, 0.2, 0.2) and sum(p.weights) == pytest.approx(1.0)
    assert (p.a0, p.b0, p.kz, p.eps_p, p.eps_m, p.eps_s) == (0.05, 0.5, 2.0, 0.2, 0.5, 2.0)


# ---- surrogate ----------------------------------------------------------------------------------
def _variants():
    """Model-like variants of a real-shaped response (NBDL-like head flexion), 1 kHz."""
    t = np.arange(0, 0.2, 1e-3)
    ref = -np.deg2rad(86) * np.sin(np.pi * np.clip((t - 0.06) / 0.21, 0, 1)) ** 2
    out = {}
    for k, (sc, sh, off) in enumerate([(1.0, 0.0, 0.0), (0.95, 0.002, 0.0), (0.9, 0.004, 0.01),
                                       (0.8, 0.006, 0.0), (0.7, 0.01, 0.03), (1.3, 0.012, 0.0),
                                       (0.55, 0.016, 0.05), (1.6, 0.02, 0.08)]):
        out[k] = sc * np.interp(t - sh, t, ref) + off
    return t, ref, out


def test_surrogate_ranks_like_exact():
    from scipy.stats import spearmanr

    t, ref, var = _variants()
    exact = [iso18571(t, ref, t, v).total for v in var.values()]
    soft = [float(soft_iso18571(ref, v)) for v in var.values()]
    rho = spearmanr(exact, soft).statistic
    assert rho > 0.95, (exact, soft)
    assert np.argmax(soft) == np.argmax(exact) == 0
    assert float(soft_iso18571(ref, ref)) == pytest.approx(1.0, abs=0.02)


def test_surrogate_is_differentiable():
    import jax
    import jax.numpy as jnp

    t, ref, var = _variants()
    f = lambda s: soft_iso18571(ref, s * jnp.asarray(ref))  # noqa: E731
    g = jax.grad(f)(0.8)
    assert np.isfinite(g) and g > 0  # growing towards the reference scale improves the score
    h = 1e-6  # the corridor score has kinks where points cross the corridor edges
    fd = (f(0.8 + h) - f(0.8 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5)
