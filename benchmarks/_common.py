"""Helpers the benchmarks share: timing one jitted program from a cold start, the environment of
a command run as a fresh process, the git revision, and writing a results file."""

from __future__ import annotations

import os
import statistics
import subprocess
import time
from pathlib import Path


def time_jit(fn, arg, compiler_options: dict | None = None):
    """(output, trace s, compile s, run s) of ``jax.jit(fn, compiler_options=...)(arg)``, from a
    cold start: every compiled program and cached trace of the process is dropped first, so no
    row reuses another's trace. Run = median of 5 calls after a first one."""
    import jax

    from neckjax.core.mappings import release_compiled

    release_compiled()
    t = time.perf_counter()
    low = jax.jit(fn, compiler_options=compiler_options).lower(arg)
    t_lower = time.perf_counter() - t
    t = time.perf_counter()
    comp = low.compile()
    t_compile = time.perf_counter() - t
    out = jax.block_until_ready(comp(arg))
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(comp(arg))
        runs.append(time.perf_counter() - t)
    return out, t_lower, t_compile, statistics.median(runs)


def write_results(text: str, out: Path | None) -> None:
    """``text`` to stdout (``out`` None) or atomically to the file ``out``."""
    if out is None:
        print(text)
    else:
        from neckjax.core.atomic import write_text

        write_text(out, text)


def fresh_process_env(tree: Path, cache: Path) -> dict:
    """Environment for ``python -m neckjax ...`` from the checkout ``tree`` with its own cache
    folder ``cache`` (``XDG_CACHE_HOME``: compiled programs and executables of other runs are not
    reused) and no plot window."""
    env = dict(os.environ, PYTHONPATH=str(tree), XDG_CACHE_HOME=str(cache), MPLBACKEND="Agg")
    for k in ("NECKJAX_COMPILE_CACHE", "NECKJAX_NO_COMPILE_CACHE"):
        env.pop(k, None)
    return env


def git_revision(where: Path) -> str:
    """Short commit of the checkout at ``where`` ("unknown" outside git)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=where, text=True,
                              capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
