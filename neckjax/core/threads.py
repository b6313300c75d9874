"""One CPU per process, so that XLA:CPU's intra-op thread pool has one thread.

Why: jaxlib 0.10.0 to 0.11.0 split a batched LAPACK call (``getrf``, ``trsm``, ... under ``vmap``,
once the batch holds more than ~2·10⁵ flop) into chunks that it schedules on XLA's intra-op pool
and then *waits for* from the pool thread that runs the call. When every thread of the pool runs
such a call at the same moment (two independent batched solves on a 2-core machine, as in a
reverse-mode pass through the outputs on the save grid and the peak grid), nobody is left to run
the chunks and the process hangs with all threads idle (jax-ml/jax commit 859992407d,
2026-07-21, removed the fan-out from open-source builds; jax-ml/jax#36927). The pool has as many
threads as the process may use CPUs, read when JAX starts its CPU backend; with one CPU jaxlib
runs every batch inline and the hang cannot happen. ``docs/performance.md`` ("A deadlock in
batched LAPACK") has the stacks and what it means for users.

Used by the test processes (``tests/conftest.py``, one CPU per pytest-xdist worker) and by the
population's worker processes (one CPU each, which is also what a worker of a process pool
should use). Linux only (``os.sched_setaffinity``); elsewhere a no-op.
"""

from __future__ import annotations

import os
import sys


def backend_started() -> bool:
    """True once JAX has created a backend (its thread pool is then fixed for the process)."""
    xb = sys.modules.get("jax._src.xla_bridge")
    return bool(getattr(xb, "_backends", None))


def pin_to_one_cpu(slot: int) -> int | None:
    """Restrict this process to one of the CPUs it may use: the ``slot``-th (modulo their number).

    Call it before the first JAX computation. Returns the CPU, or None where nothing was changed:
    affinity cannot be set (not Linux) or JAX's backend has already started.
    """
    if not hasattr(os, "sched_setaffinity") or backend_started():
        return None
    cpus = sorted(os.sched_getaffinity(0))
    cpu = cpus[slot % len(cpus)]
    os.sched_setaffinity(0, {cpu})
    return cpu
