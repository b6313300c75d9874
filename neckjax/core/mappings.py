"""Memory mappings held by compiled XLA:CPU programs, and releasing them before the kernel's cap.

Why: XLA:CPU (jaxlib 0.10) keeps the machine code of every kernel of a compiled program in
memory mappings of its own: about a thousand for one compiled solve, a few thousand for a
reverse-mode solve (``benchmarks/results/mappings.md``). Linux caps the mappings of a process
at ``vm.max_map_count`` (65530 by default), and when a compile or a serialization cannot map
more, XLA aborts the process or it segfaults; nothing is raised. A process that compiles many
distinct programs and keeps them (a long test run, a notebook kernel trying many models,
solvers and tolerances) reaches the cap after a few dozen. ``jax.clear_caches()`` plus
forgetting neckjax's in-memory executables frees them.

:func:`release_if_crowded` does that when the process holds more than a fraction of the cap;
the test processes call it between tests (``tests/conftest.py``). ``docs/performance.md``
("Memory mappings of compiled programs") says what it means for users. Linux only (elsewhere
the count is unknown and nothing is released).
"""

from __future__ import annotations

import gc
import sys

#: the kernel's default ``vm.max_map_count``, used where /proc cannot be read
DEFAULT_MAP_LIMIT = 65530


def mapped_regions() -> int | None:
    """The number of memory mappings of this process (lines of ``/proc/self/maps``); None off Linux."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def map_limit() -> int:
    """``vm.max_map_count``: the most mappings a process may hold."""
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return DEFAULT_MAP_LIMIT


def release_compiled() -> None:
    """Drop every compiled program this process holds (JAX's caches and neckjax's executables).

    Results are unchanged; the next call of each program compiles it again, or reads it from the
    persistent caches (:mod:`neckjax.core.compile_cache`, :mod:`neckjax.core.executables`).
    """
    if "jax" in sys.modules:
        import jax

        jax.clear_caches()
    executables = sys.modules.get("neckjax.core.executables")
    if executables is not None:
        executables.clear_memory()
    gc.collect()


def release_if_crowded(fraction: float = 0.5) -> bool:
    """:func:`release_compiled` when this process holds more than ``fraction`` of the mapping cap.

    Returns True when it released. ``fraction`` leaves the rest of the cap for what the process
    compiles next (one reverse-mode solve needs a few thousand mappings).
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must be in (0, 1), got {fraction!r}")
    n = mapped_regions()
    if n is None or n <= fraction * map_limit():
        return False
    release_compiled()
    return True
