"""The test processes compile with XLA:CPU's classic loop emitters (``tests/conftest.py``, for
compile time); a user's process compiles with XLA's defaults, the MLIR fusion emitters. The option
changes how XLA generates the code, not the program, so the results must agree to solver
tolerance: not bit for bit, because the two code generators evaluate exp, sin and cos
differently in the last bits and the adaptive step controller then picks slightly different steps.
Measured at rtol 1e-6 on rear-32kmh (2026-12-18): head x 4e-9 of its largest value, a gradient
3.5e-10 (``benchmarks/results/compile_options.md``).

Each check compiles the same program both ways in this process (``compiler_options`` per
executable override ``XLA_FLAGS``) and compares, so the suite's verdicts hold for the default
build too.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neckjax as nj

DEFAULTS = {"xla_cpu_use_fusion_emitters": True}  # XLA's own default, explicitly
CLASSIC = {"xla_cpu_use_fusion_emitters": False}  # what conftest sets through XLA_FLAGS
CASE = nj.builtin("rear-32kmh")


def _known() -> bool:
    """Whether this jaxlib knows the option (per executable it raises on an unknown one)."""
    try:
        jax.jit(lambda x: x + 1, compiler_options=CLASSIC).lower(1.0).compile()
    except Exception as e:  # noqa: BLE001 - jaxlib's XlaRuntimeError
        assert "no such compile option" in str(e).lower(), e
        return False
    return True


pytestmark = pytest.mark.skipif(jax.default_backend() != "cpu" or not _known(),
                                reason="an XLA:CPU option this jaxlib does not know")


def test_the_test_processes_compile_with_the_classic_emitters():
    """conftest's probe accepted the flag on this jaxlib (unless the run opted out of it)."""
    if os.environ.get("NECKJAX_TEST_XLA_DEFAULTS", "").strip() not in ("", "0"):
        pytest.skip("NECKJAX_TEST_XLA_DEFAULTS is set: XLA's defaults")
    assert "--xla_cpu_use_fusion_emitters=false" in os.environ.get("XLA_FLAGS", "")


@pytest.mark.parametrize("model", ["1dof", pytest.param("2dof", marks=pytest.mark.slow)])
def test_a_solve_agrees_with_xla_defaults_to_solver_tolerance(model):
    p = nj.default_params(CASE.plane)

    def outputs(q):
        r = nj.simulate(q, CASE.pulse, model=model, t_end=0.2, n_save=101, rtol=1e-6, atol=1e-8)
        return r.head_x, r.head_rot, r.oc_my

    a = jax.jit(outputs, compiler_options=DEFAULTS)(p)
    b = jax.jit(outputs, compiler_options=CLASSIC)(p)
    assert np.max(np.abs(a[0])) > 0.05  # a real excursion [m]
    np.testing.assert_allclose(b[0], a[0], rtol=0, atol=1e-7)  # head x [m]: 0.0001 mm
    np.testing.assert_allclose(b[1], a[1], rtol=0, atol=1e-6)  # head rotation [rad]
    np.testing.assert_allclose(b[2], a[2], rtol=0, atol=1e-5 * float(np.max(np.abs(a[2]))))


@pytest.mark.slow
def test_a_reverse_mode_gradient_agrees_with_xla_defaults():
    p = nj.default_params(CASE.plane)

    def loss(q):
        r = nj.simulate(q, CASE.pulse, t_end=0.06, n_save=51, rtol=1e-6, atol=1e-8)
        return jnp.sum(r.head_x ** 2) * 1e2 + jnp.sum(r.head_rot ** 2)

    ga = jax.jit(jax.grad(loss), compiler_options=DEFAULTS)(p)
    gb = jax.jit(jax.grad(loss), compiler_options=CLASSIC)(p)
    a = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(ga)])
    b = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(gb)])
    assert np.max(np.abs(a)) > 0
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-6 * np.max(np.abs(a)))
