"""The persistent compilation cache: the solver executable has no host callback, so JAX writes it to
the cache and a second process loads it instead of compiling (issue #10, item 6)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SNIPPET = """
import neckjax as nj
r = nj.simulate(nj.sagittal(), nj.builtin("rear-32kmh").pulse, t_end=0.01, n_save=3)
assert bool(r.ok)
"""


@pytest.mark.e2e
def test_simulate_executable_is_written_to_the_cache(tmp_path):
    env = dict(os.environ, NECKJAX_COMPILE_CACHE=str(tmp_path), JAX_PLATFORMS="cpu")
    env.pop("NECKJAX_NO_COMPILE_CACHE", None)
    subprocess.run([sys.executable, "-c", SNIPPET], check=True, env=env)
    names = [p.name for p in tmp_path.iterdir()]
    assert any(n.startswith("jit__solve") for n in names), names


def test_opt_out(tmp_path, monkeypatch):
    from neckjax.core import compile_cache

    monkeypatch.setenv("NECKJAX_NO_COMPILE_CACHE", "1")
    assert compile_cache.enable(tmp_path / "x") is None
    assert not (tmp_path / "x").exists()
