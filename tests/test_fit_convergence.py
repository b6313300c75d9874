"""Stopping criteria of the fit optimisers and the at-a-bound flags (no ODE solves: cheap)."""

import jax.numpy as jnp
import numpy as np
import pytest

import neckjax
from neckjax.fit.optimize import OptimizerSettings, Stepper, convergence, scaled_gradient_norm
from neckjax.fit.parameters import FreeParameter, ParameterMap


class _Exp:
    """r(z) = exp(z) - b + small nonlinearity: a least-squares problem with a known optimum."""

    least_squares = True
    loss = "corridor"

    def __init__(self):
        rng = np.random.default_rng(0)
        self.A = rng.normal(size=(40, 2))
        self.b = self.A @ np.array([1.5, 0.4]) + 0.05 * rng.normal(size=40)
        self.pmap = ParameterMap(neckjax.sagittal(), [FreeParameter("A_flex"),
                                                      FreeParameter("k_vest")])

    def residuals(self, z):
        return jnp.asarray(self.A) @ jnp.exp(z) - jnp.asarray(self.b)

    def loss_fn(self, z):
        return 0.5 * jnp.sum(self.residuals(z) ** 2)


@pytest.mark.parametrize("method", ["lm", "bfgs"])
def test_fit_stops_on_a_stated_criterion_or_says_step_limit(method):
    prob = _Exp()
    res = Stepper(prob, OptimizerSettings(method=method, max_steps=200)).run(0, np.zeros(2))
    assert res.converged and res.criterion in ("ftol", "gtol", "xtol", "cauchy")
    assert res.steps < 200
    v_hat = np.linalg.lstsq(prob.A, prob.b, rcond=None)[0]
    np.testing.assert_allclose(np.exp(res.z), v_hat, rtol=1e-3)
    short = Stepper(prob, OptimizerSettings(method=method, max_steps=1, ftol=0.0, gtol=0.0,
                                             xtol=0.0)).run(0, np.zeros(2))
    assert not short.converged and short.criterion == "max_steps"
    assert "step limit" in short.message


def test_convergence_criteria_definitions():
    s = OptimizerSettings(ftol=1e-4, gtol=1e-3, xtol=1e-6)
    z = np.array([2.0, -0.5])
    assert convergence(s, 100.0, 99.999, z, z + 0.1, 1.0, True)[0] == "ftol"
    assert convergence(s, 100.0, 90.0, z, z + 1e-7, 1.0, True)[0] == "xtol"
    assert convergence(s, 100.0, 90.0, z, z + 0.1, 1.0, True) is None
    assert convergence(s, 100.0, 100.0, z, z, 1.0, False) is None  # rejected step: no test
    assert convergence(s, 100.0, 100.0, z, z, 5e-4, False)[0] == "gtol"
    # scaled gradient: |g| max(|z|, 1) / max(L, 1)
    assert scaled_gradient_norm([0.1, 2.0], [3.0, 0.2], 10.0) == pytest.approx(0.2)


def test_parameters_at_a_bound_are_flagged():
    g = FreeParameter("c_vest", scale=False, unit="N m s/rad", bounds=(0.1, 20.0))
    pmap = ParameterMap(neckjax.sagittal(), [g, FreeParameter("A_flex", bounds=(0.1, 20.0))])
    d = pmap.describe(np.array([12.0, 0.0]))
    assert d[0]["at_bound"] == "upper" and d[0]["value"] == pytest.approx(20.0, rel=1e-3)
    assert d[1]["at_bound"] == ""
    d = pmap.describe(np.array([-12.0, -12.0]))
    assert [x["at_bound"] for x in d] == ["lower", "lower"]
    with pytest.raises(ValueError, match="whole neck"):
        FreeParameter.from_dict({"name": "k_vest", "joints": ["C0-C1"]}, "p")
