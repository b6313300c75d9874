"""Compile and run time under XLA:CPU's two loop emitters (docs/performance.md).

``--xla_cpu_use_fusion_emitters=false`` (or ``compiler_options={"xla_cpu_use_fusion_emitters":
False}``) brings back XLA:CPU's classic loop emitters instead of the default MLIR fusion emitters.
neckjax uses XLA's defaults; this measures what the option would change, on the same programs in
one process:

- ``1dof solve`` and ``2dof solve``: rear-32kmh, 0-300 ms, 301 save times, Rodas5P at rtol 1e-6 /
  atol 1e-8 (the headline solve of ``bench_simulate.py``);
- ``1dof gradient`` and ``2dof gradient``: the reverse-mode gradient of ``bench_gradient.py``
  (0-100 ms, 51 save times, every parameter component).

Each program is jitted with the given ``compiler_options`` and timed in three parts: tracing
(``jit(...).lower``), compiling (``.compile()``) and running (median of 5 calls). Persistent
caches are off and the in-memory ones are dropped before each row. The difference column is the
largest difference from the XLA-defaults row relative to the largest value (head x for a solve,
the gradient's components for the gradient).

    python benchmarks/bench_compile_options.py --out benchmarks/results/compile_options.md
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import time_jit, write_results  # noqa: E402  (benchmarks/)

RTOL, ATOL = 1e-6, 1e-8
WAYS = (("XLA defaults", {"xla_cpu_use_fusion_emitters": True}),
        ("classic emitters", {"xla_cpu_use_fusion_emitters": False}))


def _programs():
    import jax
    import jax.numpy as jnp

    import neckjax as nj

    case = nj.builtin("rear-32kmh")
    p0 = nj.default_params(case.plane)

    def solve(model):
        def f(p):
            r = nj.simulate(p, case.pulse, model=model, t_end=0.3, n_save=301, rtol=RTOL,
                            atol=ATOL)  # fmt: skip
            return r.head_x
        return f

    def loss(model):
        def f(p):
            r = nj.simulate(p, case.pulse, model=model, t_end=0.1, n_save=51, rtol=RTOL,
                            atol=ATOL)  # fmt: skip
            return (jnp.sum(r.head_x**2) * 1e2 + jnp.sum(r.head_rot**2)
                    + jnp.sum(r.oc_my**2) * 1e-4)  # fmt: skip
        return f

    return p0, [("1dof solve", solve("1dof")), ("2dof solve", solve("2dof")),
                ("1dof gradient", jax.grad(loss("1dof"))),
                ("2dof gradient", jax.grad(loss("2dof")))]



def measure():
    os.environ["NECKJAX_COMPILE_CACHE"] = "0"
    import jax
    import numpy as np

    p0, programs = _programs()
    rows = []
    for name, fn in programs:
        ref = None
        for way, options in WAYS:
            out, tl, tc, tr = time_jit(fn, p0, options)
            v = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(out)])
            diff = None if ref is None else float(np.max(np.abs(v - ref)) / np.max(np.abs(ref)))
            ref = v if ref is None else ref
            rows.append([name, way, tl, tc, tr, diff])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="results markdown (default: stdout)")
    args = ap.parse_args(argv)
    rows = measure()
    import jax

    lines = [
        "# Compile and run time under XLA:CPU's two loop emitters "
        "(benchmarks/bench_compile_options.py)", "",
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: "
        f"`python benchmarks/bench_compile_options.py`; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, jax "
        f"{jax.__version__}. rear-32kmh, Rodas5P, rtol {RTOL:g}, atol {ATOL:g}; one process, "
        "persistent caches off, in-memory caches dropped before each row; run = median of 5. "
        "Difference: max |y - y_defaults| / max |y_defaults|.", "",
        "| program | emitters | trace [s] | compile [s] | run [ms] | difference |",
        "|---|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {n} | {w} | {tl:.1f} | {tc:.1f} | {tr * 1e3:.0f} | "
              + ("–" if d is None else f"{d:.1e}") + " |" for n, w, tl, tc, tr, d in rows]
    text = "\n".join(lines) + "\n"
    write_results(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
