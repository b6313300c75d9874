"""The compilation caches: the solver executable has no host callback, so it is written to the user's
cache (neckjax.core.executables, beside JAX's persistent cache) and a second process loads it
instead of tracing and compiling (issues #10 item 6, #21 item 2)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SNIPPET = """
import json, sys
import numpy as np
import neckjax as nj
from neckjax.core import executables
r = nj.simulate(nj.sagittal(), nj.builtin("rear-32kmh").pulse, t_end=0.01, n_save=3)
assert bool(r.ok)
f = r.fine()  # the peak grid's outputs: a kept program too (op by op it took seconds)
print(json.dumps({"counts": executables.COUNTS.get("_solve"),
                  "fine": executables.COUNTS.get("_fine_response"),
                  "head_x": np.asarray(r.head_x).tobytes().hex(),
                  "fine_x": np.asarray(f.head_x).tobytes().hex()}))
"""


def _run_snippet(env):
    import json

    out = subprocess.run([sys.executable, "-c", SNIPPET], check=True, env=env, capture_output=True,
                         text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.e2e  # three fresh interpreters, two of which compile the solver (~1-2 min on 2 cores)
def test_second_process_loads_the_executable_and_gets_the_same_bits(tmp_path):
    """Process 1 compiles the solve and the peak-grid outputs and writes their executables;
    process 2 loads them (no compile); both give the bits of a process that compiles with every
    cache off."""
    env = dict(os.environ, NECKJAX_COMPILE_CACHE=str(tmp_path), JAX_PLATFORMS="cpu")
    env.pop("NECKJAX_NO_COMPILE_CACHE", None)
    first = _run_snippet(env)
    assert first["counts"] == first["fine"] == {"compiled": 1, "loaded": 0}
    names = [p.name for p in (tmp_path / "executables").iterdir()]
    assert any(n.startswith("_solve-") and n.endswith(".bin") for n in names), names
    second = _run_snippet(env)
    assert second["counts"] == second["fine"] == {"compiled": 0, "loaded": 1}
    fresh = _run_snippet(dict(env, NECKJAX_COMPILE_CACHE="0"))
    assert fresh["counts"] == fresh["fine"] == {"compiled": 1, "loaded": 0}  # memory only
    assert first["head_x"] == second["head_x"] == fresh["head_x"]
    assert first["fine_x"] == second["fine_x"] == fresh["fine_x"]


def test_opt_out(tmp_path, monkeypatch):
    from neckjax.core import compile_cache

    monkeypatch.setenv("NECKJAX_NO_COMPILE_CACHE", "1")
    assert compile_cache.enable(tmp_path / "x") is None
    assert not (tmp_path / "x").exists()


_PROBE = """
import jax
before = (jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir)
import neckjax
after = (jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir)
print(repr((before, after)))
"""


def _import_effects(tmp_path, **env_vars):
    import ast

    env = {k: v for k, v in os.environ.items()
           if k not in ("NECKJAX_NO_X64", "NECKJAX_COMPILE_CACHE", "NECKJAX_NO_COMPILE_CACHE",
                        "JAX_ENABLE_X64", "JAX_COMPILATION_CACHE_DIR")}
    env.update(JAX_PLATFORMS="cpu", XDG_CACHE_HOME=str(tmp_path), **env_vars)
    out = subprocess.run([sys.executable, "-c", _PROBE], check=True, env=env, capture_output=True,
                         text=True).stdout
    return ast.literal_eval(out.strip().splitlines()[-1])


@pytest.mark.e2e  # five fresh interpreters importing neckjax (~30 s)
def test_import_turns_on_float64_and_the_cache_and_both_can_be_refused(tmp_path):
    """What `import neckjax` changes in the process (the package docstring), and the opt-outs."""
    before, after = _import_effects(tmp_path)
    assert before == (False, None)
    assert after == (True, str(tmp_path / "neckjax" / "jax"))
    assert _import_effects(tmp_path, NECKJAX_NO_X64="1")[1] == (False, str(tmp_path / "neckjax" / "jax"))
    assert _import_effects(tmp_path, NECKJAX_COMPILE_CACHE="0")[1] == (True, None)
    assert _import_effects(tmp_path, NECKJAX_NO_X64="1", NECKJAX_NO_COMPILE_CACHE="1")[1] == (
        False, None)
