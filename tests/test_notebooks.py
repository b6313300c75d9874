"""Every notebook in notebooks/ (jupytext py:percent) executes without error."""

import pathlib

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.py"))
#: notebooks whose SMOKE run alone takes over a minute on 2 cores (a fit; Sobol' + gradients): run
#: with the slow cases (plain `pytest`) to keep the CI suite near 10 minutes
SLOW = {"02_fit_stiffness_to_corridors", "04_gradient_sensitivity"}
CASES = [pytest.param(p, marks=pytest.mark.slow) if p.stem in SLOW else p for p in NOTEBOOKS]


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SMOKE", "1")  # notebooks shrink their sweeps; the full run is the same code
    nb = jupytext.read(path)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
