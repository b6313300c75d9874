"""Start-up and end-to-end command times, measured the way a user meets them (issue #21).

Each command runs as a fresh process (wall time around ``subprocess.run``, and the CPU time of the
child from ``resource.getrusage``), interleaved with a bare ``python -c "import jax"`` so that the
ratios come from the same minutes of a shared machine:

- ``import jax`` (bare interpreter) and ``import neckjax``;
- ``neckjax simulate --case rear-32kmh --no-plots``: a first process (fresh cache folder) and the
  second and later processes (the target: <= 1.5x ``import jax``);
- ``neckjax population studies/rear_population.toml`` cold (fresh cache) and warm (second run);
- ``neckjax fit`` (the default problem) and ``neckjax design`` (the shipped default), each with a
  fresh cache and then a second run on that cache.

Every tree given (``--tree DIR``, e.g. this checkout and a baseline checkout) gets its own cache
folders (``XDG_CACHE_HOME``) and its own output folders; the rounds alternate between the trees.

    python benchmarks/bench_startup.py --tree . --tree /path/to/baseline --repeat 3 \\
        --what simulate population --out benchmarks/results/startup.md
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import fresh_process_env, write_results  # noqa: E402  (benchmarks/)

PY = sys.executable


def timed(cmd, env, cwd) -> tuple[float, float, int]:
    """(wall s, child CPU s, exit status) of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    rc = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL).returncode  # fmt: skip
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, rc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, action="append", required=True,
                    help="a neckjax checkout (repeat for a baseline)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds of the short commands")
    ap.add_argument("--what", nargs="+", default=["simulate", "population", "fit", "design"])
    ap.add_argument("--population-n", type=int, default=None,
                    help="members of the population study (default: the file's 1000)")
    ap.add_argument("--out", type=Path, default=None, help="results markdown (default: stdout)")
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="neckjax-bench-startup-"))
    rows: list[tuple[str, str, float, float, int]] = []
    trees = [t.resolve() for t in a.tree]

    def run(label, tree, cmd, cache):
        wall, cpu, rc = timed(cmd, fresh_process_env(tree, cache), tree)
        rows.append((tree.name or str(tree), label, wall, cpu, rc))
        print(f"{tree}: {label}: {wall:.2f} s wall, {cpu:.2f} s CPU, rc {rc}", file=sys.stderr,
              flush=True)  # fmt: skip

    caches = {t: work / f"cache-{i}" for i, t in enumerate(trees)}
    if "simulate" in a.what:
        sim = [PY, "-m", "neckjax", "simulate", "--case", "rear-32kmh", "--no-plots", "--out"]
        for i, t in enumerate(trees):
            run("simulate, first process", t, [*sim, str(work / f"sim-{i}")], caches[t])
        for _ in range(a.repeat):
            for i, t in enumerate(trees):
                run("python -c 'import jax'", t, [PY, "-c", "import jax"], caches[t])
                run("python -c 'import neckjax'", t, [PY, "-c", "import neckjax"], caches[t])
                run("simulate, second process", t, [*sim, str(work / f"sim-{i}")], caches[t])
    if "population" in a.what:
        for phase in ("cold", "warm"):
            for i, t in enumerate(trees):
                cache = work / f"pop-cache-{i}"
                if phase == "cold":
                    shutil.rmtree(cache, ignore_errors=True)
                out = work / f"pop-{i}-{phase}"
                run(f"population {a.population_n or 1000}, {phase}", t, [PY, "-m", "neckjax", "population",
                    "studies/rear_population.toml", "--out", str(out), "--no-progress",
                    "--no-plots", *(["--n", str(a.population_n)] if a.population_n else [])],
                    cache)  # fmt: skip
                run("python -c 'import jax'", t, [PY, "-c", "import jax"], caches[t])
    for what, cmd in (("fit", ["fit", "--no-progress"]), ("design", ["design"])):
        if what not in a.what:
            continue
        for phase in ("fresh cache", "second run"):
            for i, t in enumerate(trees):
                cache = work / f"{what}-cache-{i}"
                if phase == "fresh cache":
                    shutil.rmtree(cache, ignore_errors=True)
                run(f"{what} (default), {phase}", t, [PY, "-m", "neckjax", cmd[0], "--out",
                    str(work / f"{what}-{i}-{phase[:5]}"), *cmd[1:]], cache)  # fmt: skip
                run("python -c 'import jax'", t, [PY, "-c", "import jax"], caches[t])
    load = os.getloadavg()
    lines = ["# Start-up and command times (benchmarks/bench_startup.py)", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; load "
             f"average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min): "
             "a shared machine, so compare rows of the same run only.", "",
             "| tree | command | wall [s] | CPU [s] | exit |", "|---|---|---:|---:|---:|"]  # fmt: skip
    for tree, label, wall, cpu, rc in rows:
        lines.append(f"| {tree} | {label} | {wall:.2f} | {cpu:.2f} | {rc} |")
    write_results("\n".join(lines) + "\n", a.out)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
