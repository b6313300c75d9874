"""Every notebook in notebooks/ (jupytext py:percent) executes (SMOKE=1) and, for 00-02, what it
computes is checked against an independent value (a check cell appended to the notebook); 07
checks its study against the population file it sampled from."""

import pathlib

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.py"))

# Code run in the notebook's kernel after its last cell, with the notebook's own variables.
CHECKS = {
    # thesis Table 4.5, lateral 1-DOF MBD: 86.7 mm, 26.4 mm, 43.2 deg (the notebook saves at
    # 0.67 ms, the README table at 0.5 ms: 86.6 mm, 43.2 deg); the whiplash S-shape exists
    "00_simulate": """
pk = peaks.peak_summary(results["lateral", ("1dof", "thesis", "stop")])
assert abs(1e3 * abs(pk["head_x_m"]["peak"]) - 86.7) < 1.0, pk
assert abs(np.degrees(abs(pk["head_rot_rad"]["peak"])) - 43.2) < 0.5, pk
assert phi[i, :5].sum() > 0 and phi[i, 7] < 0, (i, phi[i])
""",
    # every experiment loads; the scores are ISO/TS 18571 scores of one case per channel
    "01_data_and_corridors": """
assert sorted(exps) == sorted(E.NAMES)
assert len(rows) == len(exps["kang2018-frontal"].channels)
assert all(0.0 <= s.total <= 1.0 for *_, s in rows)
""",
    # the LM steps lower the loss, and the reported variance inflation is (1 + rho)/(1 - rho)
    "02_fit_stiffness_to_corridors": """
assert hist.loss.iloc[-1] < hist.loss.iloc[0], hist
rho = unc["lag1_autocorrelation"]
assert abs(unc["variance_inflation"] - (1 + rho) / (1 - rho)) < 1e-6 * unc["variance_inflation"]
""",
    # the study cycles through the population file's posterior draws; its P(NIC > 15) is the
    # members' exceedance fraction and lies inside its interval; the coverage table holds both
    # per-volunteer metrics, fractions in [0, 1], for every volunteer and channel
    "07_identified_population": """
K = len(population["draws"])
assert K == 8 and set(df["draw"]) <= set(range(K)), (K, sorted(set(df["draw"])))
ok = df[df["status"] != "failed"]
p = float((ok["NIC"] > 15.0).mean())
lo, hi = risk["P(NIC>15)_90pct"]
assert risk["P(NIC>15)"] == p and lo <= p <= hi, (p, lo, hi)
assert len(cov) == 7 * 4 and cov[["fit_within_sd", "measured_in_corridor"]].stack().between(0, 1).all()
""",
}


@pytest.mark.e2e
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_its_results_check(path, tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    import nbformat

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SMOKE", "1")  # notebooks shrink their sweeps; the full run is the same code
    nb = jupytext.read(path)
    if path.stem in CHECKS:
        nb.cells.append(nbformat.v4.new_code_cell(CHECKS[path.stem]))
    # kernel start-up gets 300 s (default 60): beside another test worker on 2 cores it can be slow
    client = nbclient.NotebookClient(nb, timeout=900, startup_timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
