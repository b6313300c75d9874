"""Cost and accuracy of a reverse-mode gradient through the default solver (docs/performance.md).

The loss touches what fits and criteria use (head x, head rotation, occipital moment) on the
rear-32kmh case, 0-100 ms, 51 save times, Rodas5P at rtol 1e-6 / atol 1e-8, for the 1-DOF and
2-DOF models. Each way of taking the gradient is jitted, then timed in three parts: tracing
(``jit(...).lower``), compiling (``.compile()``) and running (median of 5 calls). Persistent
caches are off and the in-memory ones are dropped before each row, so every row traces and
compiles its own program from nothing.

- ``stored steps``: neckjax's reverse mode, the default (``neckjax.solvers.stored_steps``);
- ``diffrax checkpointed``: ``diffrax.diffeqsolve`` of the same field and solver under
  ``RecursiveCheckpointAdjoint(checkpoints=4)``, which recomputes steps (what neckjax did before
  the fix; its gradients drift, ``docs/validation.md``);
- ``forward mode``: ``jax.jacfwd`` over every parameter leaf (``diffrax.ForwardMode``), the exact
  derivative of the same discrete map and the reference of the accuracy column;
- ``the solve alone``: the loss without a derivative, for scale.

    python benchmarks/bench_gradient.py --out benchmarks/results/gradient.md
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

T_END, N_SAVE, RTOL, ATOL = 0.1, 51, 1e-6, 1e-8


def _setup(model):
    import diffrax
    import jax.numpy as jnp

    import neckjax as nj
    from neckjax.model.dynamics import HeadNeck, initial_state, n_coords
    from neckjax.solvers.choice import make_controller, make_solver

    case = nj.builtin("rear-32kmh")
    p0 = nj.default_params(case.plane)

    def weigh(r):
        return jnp.sum(r.head_x**2) * 1e2 + jnp.sum(r.head_rot**2) + jnp.sum(r.oc_my**2) * 1e-4

    def loss_neckjax(p, adjoint):
        r = nj.simulate(p, case.pulse, t_end=T_END, n_save=N_SAVE, rtol=RTOL, atol=ATOL,
                        model=model, adjoint=adjoint)  # fmt: skip
        return weigh(r)

    def loss_diffrax(p):
        field = HeadNeck(p, case.pulse, model=model)
        kinks = jnp.where(case.pulse.kinks > 0, case.pulse.kinks, -1.0)  # as simulate
        ts = jnp.linspace(0.0, T_END, N_SAVE)
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field), make_solver("rodas5p", n_coords(model)), 0.0, T_END, 1e-5,
            initial_state(model), saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=make_controller("rodas5p", RTOL, ATOL, kinks),
            adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=4), max_steps=16384,
        )  # fmt: skip
        out = __import__("jax").vmap(field.outputs)(ts, sol.ys)
        head = out["points"][:, -1, :]
        return (jnp.sum((head[:, 0] - head[0, 0]) ** 2) * 1e2 + jnp.sum(out["head_rot"] ** 2)
                + jnp.sum(out["oc_my"] ** 2) * 1e-4)  # fmt: skip

    return p0, loss_neckjax, loss_diffrax



def measure():
    os.environ["NECKJAX_COMPILE_CACHE"] = "0"
    import diffrax
    import jax
    import numpy as np

    rows = []
    for model in ("1dof", "2dof"):
        p0, loss_nj, loss_dx = _setup(model)
        ways = [
            ("stored steps", jax.grad(lambda p: loss_nj(p, None))),
            ("diffrax checkpointed", jax.grad(loss_dx)),
            ("forward mode", jax.jacfwd(lambda p: loss_nj(p, diffrax.ForwardMode()))),
        ]
        got = {}
        for name, fn in ways:
            g, tl, tc, tr = time_jit(fn, p0)
            got[name] = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g)])
            rows.append([model, name, tl, tc, tr])
        ref = got["forward mode"]
        for r in rows[-3:]:
            r.append(float(np.max(np.abs(got[r[1]] - ref)) / np.max(np.abs(ref))))
        n_params = len(ref)
        _, tl, tc, tr = time_jit(lambda p: loss_nj(p, None), p0)
        rows.append([model, "the solve alone", tl, tc, tr, None])
    return rows, n_params


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="results markdown (default: stdout)")
    args = ap.parse_args(argv)
    rows, n_params = measure()
    import jax

    lines = [
        "# Reverse-mode gradient: trace, compile, run (benchmarks/bench_gradient.py)", "",
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: "
        f"`python benchmarks/bench_gradient.py`; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, jax {jax.__version__}. rear-32kmh, 0-{T_END * 1e3:.0f} ms, "
        f"{N_SAVE} save times, Rodas5P, rtol {RTOL:g}, atol {ATOL:g}; one process, persistent "
        "caches off, in-memory caches dropped before each row; run = median of 5. Error: "
        f"max |g - g_forward| / max |g_forward| over the {n_params} parameter components.", "",
        "| model | gradient | trace [s] | compile [s] | run [ms] | error vs forward mode |",
        "|---|---|---:|---:|---:|---:|",
    ]
    lines += [f"| {m} | {n} | {tl:.1f} | {tc:.1f} | {tr * 1e3:.0f} | "
              + ("–" if e is None else f"{e:.1e}") + " |" for m, n, tl, tc, tr, e in rows]
    text = "\n".join(lines) + "\n"
    write_results(text, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
