"""The "Results against the thesis" table of README.md, pinned two ways.

1. Against the thesis' *published* numbers (an independent reference: Tables 3.7, 4.5 and 5.2 of
   the thesis, and its ch. 5 text for the sled rotation, copied here by hand from the thesis) with
   the agreement the README stated for the thesis-faithful variant (``law="thesis"``,
   ``limits="stop"``; per case in docs/validation.md): within 3 % in peak |x| and 7 % in peak
   rotation, and 13 % in peak |z| (lateral 2-DOF: -12.1 %; not the 2-DOF rear z, +33 %), for the
   32 km/h rear, 15 g frontal and lateral cases; the lateral 1-DOF case to 0.1 mm and 0.1°; the
   ch. 5 sled case 17 % low in x (its measured pulse rebounds, the built-in half-sine does not).
2. The README's model columns against today's simulation, to their printed precision, so that the
   table cannot go stale (a regression check: it only proves the table is today's output).

Peaks are over the primary excursion (``neckjax.metrics.peaks``), with the built-in cases sampled
at 2 kHz exactly as ``benchmarks/thesis_tables.py`` writes the table.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

import numpy as np
import pytest

import neckjax as nj
from neckjax.metrics import peaks

README = Path(__file__).parent.parent / "README.md"  # its table is generated from benchmarks/results

# (peak |x| mm, peak |z| mm, peak rot deg, time of peak ms) of the MBD models in the thesis
THESIS = {
    ("rear-32kmh", "1dof"): (122.5, 34.9, 62.3, 143),  # Table 3.7
    ("rear-32kmh", "2dof"): (127.2, 27.5, 60.0, 145),  # Table 3.7
    ("frontal-15g", "1dof"): (140.3, 123.6, 90.2, 120),  # Table 4.5, frontal
    ("frontal-15g", "2dof"): (155.9, 128.9, 90.9, 127),  # Table 4.5, frontal
    ("lateral", "1dof"): (86.7, 26.4, 43.2, 87),  # Table 4.5, lateral
    ("lateral", "2dof"): (91.7, 23.2, 42.4, 87),  # Table 4.5, lateral
    ("rear-sled", "1dof"): (121.0, 33.0, 59.4, 217),  # Table 5.2 (rotation: ch. 5 text)
}
CASES = list(THESIS)


@functools.lru_cache(maxsize=None)
def _model_peaks(case_name: str, model: str) -> tuple[float, float, float, float]:
    """(|x| mm, |z| mm, rot deg, t(rot) ms) of the thesis-faithful variant on a built-in case."""
    case = nj.builtin(case_name)
    params = nj.with_head_mass(nj.default_params(case.plane), case.head_mass)
    r = nj.simulate(params, case.pulse, model=model, law="thesis", limits="stop", t_end=case.t_end,
                    n_save=int(round(case.t_end * 2000)) + 1)
    pk = peaks.peak_summary(r)
    return (1e3 * abs(pk["head_x_m"]["peak"]), 1e3 * abs(pk["head_z_m"]["peak"]),
            float(np.degrees(abs(pk["head_rot_rad"]["peak"]))), 1e3 * pk["head_rot_rad"]["time_s"])


def _readme_rows() -> dict[tuple[str, str], tuple[float, float, float, float]]:
    """The thesis/stop rows of README.md's table: (case, model) -> (x, z, rot, t)."""
    rows = {}
    for line in README.read_text(encoding="utf-8").splitlines():
        m = re.match(r"\|\s*([\w-]+)\s*\|\s*(\wdof)\s*\|\s*thesis/stop\s*\|"
                     r"\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|", line)
        if m:
            rows[m[1], m[2]] = tuple(float(v) for v in m.groups()[2:])
    return rows


def test_readme_table_has_every_thesis_case():
    assert set(_readme_rows()) == set(CASES)


@pytest.mark.slow
@pytest.mark.parametrize("case_name, model", CASES, ids=[f"{c}-{m}" for c, m in CASES])
def test_thesis_variant_matches_the_thesis_tables(case_name, model):
    x, z, rot, _ = _model_peaks(case_name, model)
    tx, tz, trot, _ = THESIS[case_name, model]
    if case_name == "rear-sled":  # measured pulse rebounds in the thesis, ours does not
        assert 0.82 < x / tx < 0.85, x
        return
    assert abs(x / tx - 1) < 0.03, (x, tx)
    assert abs(rot / trot - 1) < 0.07, (rot, trot)
    if (case_name, model) != ("rear-32kmh", "2dof"):  # 36.7 vs 27.5 mm
        assert abs(z / tz - 1) < 0.13, (z, tz)
    if (case_name, model) == ("lateral", "1dof"):
        assert abs(x - tx) < 0.15 and abs(z - tz) < 0.15 and abs(rot - trot) < 0.15


@pytest.mark.slow
@pytest.mark.parametrize("case_name, model", CASES, ids=[f"{c}-{m}" for c, m in CASES])
def test_readme_table_is_todays_output(case_name, model):
    """Regression check: the README's numbers are what the code computes (to the printed digit;
    the peak time is on the 0.5 ms save grid)."""
    got = _model_peaks(case_name, model)
    want = _readme_rows()[case_name, model]
    np.testing.assert_allclose(got[:3], want[:3], rtol=0, atol=0.051)
    assert abs(got[3] - want[3]) <= 1.0
