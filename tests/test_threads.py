"""One CPU per process gives XLA:CPU a one-thread intra-op pool (neckjax.core.threads): what keeps
jaxlib 0.10's batched-LAPACK deadlock out of the test and population worker processes."""

import glob
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")

_CHILD = """
import glob, os
from neckjax.core.threads import pin_to_one_cpu
cpu = pin_to_one_cpu({slot})
import jax, jax.numpy as jnp
jax.jit(lambda a: jnp.linalg.solve(a, a))(jnp.eye(3) + 1.0).block_until_ready()
pool = [open(p).read().strip() for p in glob.glob("/proc/self/task/*/comm")].count("tf_XLAEigen")
print(cpu, pool, sorted(os.sched_getaffinity(0)))
"""


def _child(slot, cpus):
    """A fresh interpreter on ``cpus`` that pins itself to slot ``slot`` and starts JAX."""
    return subprocess.run(["taskset", "-c", ",".join(map(str, cpus)), sys.executable, "-c",
                           _CHILD.format(slot=slot)], capture_output=True, text=True,
                          timeout=120, check=True).stdout.strip().split(maxsplit=2)  # fmt: skip


def test_pinned_process_has_a_one_thread_pool_on_the_slot_cpu():
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:  # the test process itself is pinned (conftest): use the machine's CPUs
        cpus = sorted(range(os.cpu_count() or 1))
    if len(cpus) < 2 or not glob.glob("/proc/self/task/*/comm"):
        pytest.skip("needs two CPUs and /proc")
    cpu, pool, affinity = _child(1, cpus[:2])
    assert int(cpu) == cpus[1] and affinity == f"[{cpus[1]}]"
    assert pool == "1"  # jaxlib runs batched LAPACK calls inline with one pool thread
    cpu, _, _ = _child(2, cpus[:2])  # the slot wraps around the CPUs the process may use
    assert int(cpu) == cpus[0]


def test_pinning_after_the_backend_started_changes_nothing():
    import jax.numpy as jnp

    from neckjax.core.threads import backend_started, pin_to_one_cpu

    (jnp.ones(2) + 1).block_until_ready()
    before = os.sched_getaffinity(0)
    assert backend_started() and pin_to_one_cpu(1) is None
    assert os.sched_getaffinity(0) == before


def test_the_test_processes_run_on_one_cpu():
    """tests/conftest.py pins each test process (an xdist worker or a serial run)."""
    if os.environ.get("NECKJAX_TEST_PIN", "1") == "0":
        pytest.skip("NECKJAX_TEST_PIN=0")
    assert len(os.sched_getaffinity(0)) == 1
