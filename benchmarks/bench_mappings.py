"""Memory mappings that compiled programs hold (neckjax.core.mappings, docs/performance.md).

In one fresh process, with neckjax's and JAX's persistent caches off (so every program is
compiled here), it counts the lines of ``/proc/self/maps`` after each of: the rear-32kmh solve
(Rodas5P, 0-50 ms) and its reverse-mode gradient (``RecursiveCheckpointAdjoint(checkpoints=4)``)
for the 1-DOF and the 2-DOF model, then after ``neckjax.core.mappings.release_compiled()``.
Linux only.

    python benchmarks/bench_mappings.py --out benchmarks/results/mappings.md
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_results  # noqa: E402  (benchmarks/)


def measure() -> list[tuple[str, int, int]]:
    """(step, mappings after it, added by it)."""
    os.environ["NECKJAX_COMPILE_CACHE"] = "0"
    import diffrax
    import jax
    import jax.numpy as jnp

    import neckjax as nj
    from neckjax.core import mappings

    case = nj.builtin("rear-32kmh")
    p0 = nj.default_params(case.plane)
    adjoint = diffrax.RecursiveCheckpointAdjoint(checkpoints=4)
    rows, last = [], mappings.mapped_regions()
    rows.append(("import neckjax", last, 0))

    def step(name, fn):
        nonlocal last
        jax.block_until_ready(fn())
        n = mappings.mapped_regions()
        rows.append((name, n, n - last))
        last = n

    for model in ("1dof", "2dof"):
        step(f"{model} solve", lambda m=model: nj.simulate(p0, case.pulse, t_end=0.05,
                                                           model=m).head_x)
        step(f"{model} reverse-mode gradient", lambda m=model: jax.grad(
            lambda p: jnp.sum(nj.simulate(p, case.pulse, t_end=0.05, n_save=11, model=m,
                                          adjoint=adjoint).head_x ** 2))(p0))
    step("release_compiled()", mappings.release_compiled)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="results markdown (default: stdout)")
    args = ap.parse_args(argv)
    if not os.path.exists("/proc/self/maps"):
        print("needs Linux (/proc/self/maps)", file=sys.stderr)
        return 2
    rows = measure()
    from neckjax.core import mappings

    lines = [
        "# Memory mappings of compiled programs (benchmarks/bench_mappings.py)", "",
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: "
        f"`python benchmarks/bench_mappings.py`; {platform.machine()}, {os.cpu_count()} CPUs, "
        f"vm.max_map_count = {mappings.map_limit()}. One process, persistent caches off.", "",
        "| step | mappings | added |", "|---|---:|---:|",
    ]
    lines += [f"| {name} | {n} | {d:+d} |" for name, n, d in rows]
    text = "\n".join(lines) + "\n"
    write_results(text, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
