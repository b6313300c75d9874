"""Start-up: ``import neckjax`` loads jax and neckjax.core only; the heavy optional libraries come
with the functions that use them (issue #21, item 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

#: never imported by ``import neckjax`` (each costs 0.1-1 s of start-up)
HEAVY = ("matplotlib", "pandas", "pyarrow", "SALib", "optimistix", "diffrax", "scipy")

_PROBE = """
import json, sys
import neckjax
before = sorted(m for m in {heavy!r} if m in sys.modules)
neckjax.sagittal  # a lazily imported public name
after = sorted(m for m in {heavy!r} if m in sys.modules)
print(json.dumps([before, after, callable(neckjax.simulate), sorted(set(neckjax.__all__) - set(dir(neckjax)))]))
"""


def test_import_neckjax_leaves_the_heavy_libraries_alone():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", _PROBE.format(heavy=HEAVY)], check=True, env=env,
                         capture_output=True, text=True).stdout
    before, after, simulate_ok, missing = json.loads(out.strip().splitlines()[-1])
    assert before == [], f"import neckjax imported {before}"
    assert "matplotlib" not in after and "pandas" not in after and "SALib" not in after
    assert simulate_ok and missing == []


_SECOND = """
import atexit, json, sys
def report():
    print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)))
atexit.register(report)
sys.argv = ["neckjax", "simulate", "--case", "rear-32kmh", "--t-end", "0.05", "--no-plots",
            "--out", {out!r}]
from neckjax.cli.main import main
raise SystemExit(main())
"""


def test_a_second_simulate_process_loads_the_solve_without_diffrax(tmp_path):
    """The second ``neckjax simulate`` loads the compiled solve from the user's cache without
    importing diffrax, optimistix or matplotlib (~0.4 s of its start-up), and still writes its
    outputs and exit status when it ends without the interpreter's teardown."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("NECKJAX_COMPILE_CACHE", None)
    env.pop("NECKJAX_NO_COMPILE_CACHE", None)
    runs = []
    for k in range(2):
        out = tmp_path / f"out{k}"
        p = subprocess.run([sys.executable, "-c", _SECOND.format(heavy=HEAVY, out=str(out))],
                           env=env, capture_output=True, text=True, cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-2000:]
        assert "peak head x" in p.stdout and (out / "summary.json").is_file(), p.stdout
        runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    assert "diffrax" in runs[0]  # the first process traces and compiles the solve
    assert not {"diffrax", "optimistix", "matplotlib"} & set(runs[1]), runs[1]
    assert list((tmp_path / "cache").rglob("executables/_solve-*.bin"))
