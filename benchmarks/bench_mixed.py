"""The shipped NBDL mixed-effects fit as a user runs it, against issue #24's targets.

Runs ``python -m neckjax fit CONFIG --out TMP`` once as a fresh process with an empty cache folder
(``XDG_CACHE_HOME``: no compiled program or executable of an earlier run is reused), times it, and
writes from the run's own ``summary.json``, ``population.json`` and ``coverage.csv``:

- the wall time of the process, and the fit's and the checks' share (``wall_s``);
- convergence, OFV, iterations and batched Jacobians;
- per channel: the individual fit (``fit_within_sd``) mean, minimum and the number of volunteers
  at >= 70 %, the ISO/TS 18571 of the population mean on the mean input, and the fraction of the
  volunteers' samples inside the predictive 5-95 % band (with the residual error);
- the random effects' SDs.

    python benchmarks/bench_mixed.py --out benchmarks/results/mixed.md
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import fresh_process_env, git_revision, write_results  # noqa: E402  (benchmarks/)

PY = sys.executable


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "fits" / "nbdl15g_frontal_mixed.toml"))
    ap.add_argument("--out", type=Path, default=None, help="results markdown (default: stdout)")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="neckjax-bench-mixed-"))
    env = fresh_process_env(ROOT, work / "cache")
    out = work / "fit"
    t = time.perf_counter()
    rc = subprocess.run([PY, "-m", "neckjax", "fit", a.config, "--out", str(out)], env=env,
                        cwd=ROOT, stdout=subprocess.DEVNULL).returncode
    wall = time.perf_counter() - t
    if rc != 0:
        print(f"bench_mixed: the fit exited with {rc}", file=sys.stderr)
        return rc
    s = json.loads((out / "summary.json").read_text())
    pop = json.loads((out / "population.json").read_text())
    with open(out / "coverage.csv", newline="") as f:
        cov = list(csv.DictReader(f))
    load = os.getloadavg()
    channels = list(pop["coverage"])
    lines = [
        "# Mixed-effects fit: the shipped NBDL run (benchmarks/bench_mixed.py)", "",
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} at git {git_revision(ROOT)}: "
        f"`python -m neckjax fit {Path(a.config).name}` (config hash {s['config_hash']}), one "
        "fresh process with an empty cache folder.", "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; load "
        f"average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min).", "",
        "## Run", "",
        "| process wall [s] | fit [s] | checks [s] | converged | OFV | iterations | batched Jacobians | forward solves |",
        "|---:|---:|---:|---|---:|---:|---:|---:|",
        f"| {wall:.0f} | {s['wall_s']['fit']:.0f} | {s['wall_s']['checks']:.0f} | "
        f"{s['converged']} | {s['ofv']:.2f} | {s['iterations']} | {s['counts']['jacobians']} | "
        f"{s['counts']['forward_solves']} |", "",
        "## Targets", "",
        "Individual fit: each volunteer on their own input with their own EBEs, the fraction of "
        "their measured samples within ±1 corridor SD of the model. Band: the volunteers' samples "
        "inside the 5-95 % band of 1000 virtual subjects on the mean input, with the residual "
        "error.", "",
        "| channel | individual fit mean | min | volunteers >= 70 % | ISO/TS 18571 population mean | inside band |",
        "|---|---:|---:|---:|---:|---:|",
    ]  # fmt: skip
    band = pop["predictive_check"]["inside_band_with_residual"]
    for c in channels:
        v = [float(r["fit_within_sd"]) for r in cov if r["channel"] == c]
        n70 = sum(x >= 0.7 for x in v)
        lines.append(f"| {c} | {pop['coverage'][c]['fit_within_sd_mean']:.2f} | "
                     f"{pop['coverage'][c]['fit_within_sd_min']:.2f} | {n70}/{len(v)} | "
                     f"{pop['iso18571_population_mean'][c]:.3f} | {band[c]:.2f} |")
    lines += ["", "## Random effects", "", "| parameter | distribution | omega | SE | shrinkage |",
              "|---|---|---:|---:|---:|"]
    for r in pop["random_effects"]:
        lines.append(f"| {r['name']} | {r['distribution']} | {r['omega']:.3f} | "
                     f"{r['se_omega']:.3f} | {r['shrinkage']:.2f} |")
    write_results("\n".join(lines) + "\n", a.out)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
