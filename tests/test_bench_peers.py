"""The benchmark peers (CasADi CVODES, numba) are optional: without their packages the benchmark
modules still import and the peers' rows say why they are skipped (no solve is run here)."""

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture
def no_peers(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    for name in ("casadi", "numba"):
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    for mod in ("casadi_model", "numba_model", "bench_simulate"):
        monkeypatch.delitem(sys.modules, mod, raising=False)
    yield
    for mod in ("casadi_model", "numba_model", "bench_simulate"):
        sys.modules.pop(mod, None)


def test_peers_skip_cleanly_without_packages(no_peers):
    bench = importlib.import_module("bench_simulate")
    from neckjax.simulation.cases import builtin

    ts = np.linspace(0.0, 0.3, 301)
    runners = bench.peer_runners(
        ["numba", "casadi", "casadi-sens"], "1dof", 1e-3, 1e-5, ts, builtin("rear-32kmh").pulse,
        bench.SENS_PARAMS,
    )
    for r in runners:
        r.prepare()
        assert r.result() is None
        assert "not installed" in r.error and "neckjax[bench]" in r.error
    versions = bench.peer_versions()
    assert versions["casadi"] == versions["numba"] == "not installed"


def test_peer_models_raise_clear_import_errors(no_peers):
    from neckjax.model.params import sagittal

    casadi_model = importlib.import_module("casadi_model")
    numba_model = importlib.import_module("numba_model")
    with pytest.raises(ImportError, match="casadi is not installed"):
        casadi_model.CasadiNeck(sagittal(), [0.0, 1.0], [0.0, 0.0], ts=np.linspace(0.0, 1.0, 3))
    with pytest.raises(ImportError, match="numba is not installed"):
        numba_model.NumbaNeck(sagittal(), [0.0, 1.0], [0.0, 0.0])
