"""Peaks of the built-in cases next to the thesis' Tables 3.7, 4.5 and 5.2.

    python benchmarks/thesis_tables.py   # writes benchmarks/results/thesis_tables.md

Peaks are over the primary excursion (``neckjax.metrics.peaks``). The thesis drove the model with FE-derived
T1 pulses (ch. 3/4) and a measured sled pulse (ch. 5) that are not published; the built-in cases are
half-sine reconstructions, so agreement in magnitude, not in time history, is what can be expected.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

import neckjax as nj
from neckjax.metrics import peaks
from neckjax.core.atomic import write_text

# Thesis values (|x| mm, |z| mm, rot deg, time ms) for the MBD models.
THESIS = {
    ("rear-32kmh", "1dof"): ("Table 3.7", 122.5, 34.9, 62.3, 143),
    ("rear-32kmh", "2dof"): ("Table 3.7", 127.2, 27.5, 60.0, 145),
    ("frontal-15g", "1dof"): ("Table 4.5", 140.3, 123.6, 90.2, 120),
    ("frontal-15g", "2dof"): ("Table 4.5", 155.9, 128.9, 90.9, 127),
    ("lateral", "1dof"): ("Table 4.5", 86.7, 26.4, 43.2, 87),
    ("lateral", "2dof"): ("Table 4.5", 91.7, 23.2, 42.4, 87),
    ("rear-sled", "1dof"): ("Table 5.2", 121.0, 33.0, 59.4, 217),
}
VARIANTS = [("thesis", "stop"), ("camacho", "smooth")]


def main() -> None:
    rows = []
    for (case_name, model), ref in THESIS.items():
        case = nj.builtin(case_name)
        params = nj.with_head_mass(nj.default_params(case.plane), case.head_mass)
        for law, limits in VARIANTS:
            t0 = time.perf_counter()
            r = nj.simulate(params, case.pulse, model=model, law=law, limits=limits, t_end=case.t_end,
                            n_save=int(round(case.t_end * 2000)) + 1)  # fmt: skip
            pk = peaks.peak_summary(r)
            rows.append((case_name, model, f"{law}/{limits}",
                         1e3 * abs(pk["head_x_m"]["peak"]), 1e3 * abs(pk["head_z_m"]["peak"]),
                         np.degrees(abs(pk["head_rot_rad"]["peak"])), 1e3 * pk["head_rot_rad"]["time_s"],
                         ref, time.perf_counter() - t0))  # fmt: skip
            print(rows[-1][:7], flush=True)
    lines = [
        "| case | model | law/limits | peak \\|x\\| mm | peak \\|z\\| mm | peak rot ° | t(rot) ms | thesis (x, z, rot, t) |",
        "|---|---|---|---:|---:|---:|---:|---|",
    ]
    for c, m, v, x, z, rot, t, ref, _ in rows:
        lines.append(f"| {c} | {m} | {v} | {x:.1f} | {z:.1f} | {rot:.1f} | {t:.0f} | "
                     f"{ref[0]}: {ref[1]}, {ref[2]}, {ref[3]}, {ref[4]} |")  # fmt: skip
    out = pathlib.Path(__file__).parent / "results" / "thesis_tables.md"
    write_text(out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
