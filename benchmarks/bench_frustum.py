"""Benchmark: (m, h) minimisation of the frustum fold model, JAX (optimistix BFGS, jit/vmap)
against the NumPy/SciPy implementation (``minimize`` + ``quad``) in ``frustum_scipy.py``.

    python benchmarks/bench_frustum.py [--n 10000] [--n-scipy 40] [--full-scipy]

Prints and writes ``benchmarks/results/frustum.md``. The SciPy time for the whole batch is
extrapolated from ``--n-scipy`` designs unless ``--full-scipy`` is given (it takes ~0.15 s per
design). Targets (not tests): <= 50 ms per design alone, <= 30 s for 10 000 designs on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import frustum_scipy  # noqa: E402

import neckjax  # noqa: E402,F401  (float64)
from neckjax.core.atomic import write_text  # noqa: E402
from neckjax.frustum import CrushOptions, FrustumDesign  # noqa: E402
from neckjax.frustum.optimize import optimal_fold, optimise_designs  # noqa: E402


def random_designs(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Designs around the Table 7.1 sample (SI): t0 1-3 mm, α 0-12°, R 30-60 mm, σ_y 80-300 MPa,
    σ_f 0.5-8 MPa, c_f 0-0.3."""
    rng = np.random.default_rng(seed)
    return dict(
        t0=rng.uniform(1e-3, 3e-3, n),
        alpha=np.radians(rng.uniform(0.0, 12.0, n)),
        R_top=rng.uniform(30e-3, 60e-3, n),
        L=np.full(n, 0.13),
        sigma_y=rng.uniform(80e6, 300e6, n),
        sigma_foam=rng.uniform(0.5e6, 8e6, n),
        c_f=rng.uniform(0.0, 0.3, n),
        r=np.ones(n),
        rho_shell=np.full(n, 2700.0),
        rho_foam=np.full(n, 270.0),
    )


def _one(arrs, i):
    return {k: float(v[i]) for k, v in arrs.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--n-scipy", type=int, default=40)
    ap.add_argument("--full-scipy", action="store_true")
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "frustum.md")
    a = ap.parse_args(argv)
    opts = CrushOptions()
    arrs = random_designs(a.n)

    # --- JAX, one design at a time (after compile)
    single = eqx.filter_jit(lambda d: optimal_fold(d, jnp.asarray(1.0), d.R_top, opts))
    d0 = FrustumDesign(**_one(arrs, 0))
    t = time.perf_counter()
    jax.block_until_ready(single(d0))
    t_compile_single = time.perf_counter() - t
    times = []
    for i in range(a.repeat):
        d = FrustumDesign(**_one(arrs, i))
        t = time.perf_counter()
        jax.block_until_ready(single(d))
        times.append(time.perf_counter() - t)
    t_single = float(np.median(times))

    # --- JAX, n designs vmapped
    batch = FrustumDesign(**{k: jnp.asarray(v) for k, v in arrs.items()})
    t = time.perf_counter()
    out = jax.block_until_ready(optimise_designs(batch, 1.0, opts))
    t_first_batch = time.perf_counter() - t
    t = time.perf_counter()
    out = jax.block_until_ready(optimise_designs(batch, 1.0, opts))
    t_batch = time.perf_counter() - t
    conv = float(np.mean(np.asarray(out.converged)))

    # --- SciPy
    ns = a.n if a.full_scipy else min(a.n_scipy, a.n)
    ts, rel = [], []
    for i in range(ns):
        t = time.perf_counter()
        r = frustum_scipy.optimal_fold(_one(arrs, i))
        ts.append(time.perf_counter() - t)
        rel.append(abs(r["cost"] - float(out.force.cost[i])) / float(out.force.cost[i]))
    t_sp_single = float(np.median(ts))
    t_sp_batch = float(np.sum(ts)) * (a.n / ns)
    sp_label = "measured" if ns == a.n else f"extrapolated from {ns} designs"

    cpu = os.cpu_count()
    rows = [
        ("one (m, h) minimisation, after compile", f"{t_single * 1e3:.2f} ms", f"{t_sp_single * 1e3:.1f} ms",
         f"{t_sp_single / t_single:.0f}x"),
        (f"{a.n} designs, vmapped (after compile)", f"{t_batch:.2f} s", f"{t_sp_batch:.0f} s ({sp_label})",
         f"{t_sp_batch / t_batch:.0f}x"),
        (f"per design in the batch", f"{t_batch / a.n * 1e3:.3f} ms", f"{t_sp_batch / a.n * 1e3:.1f} ms", ""),
        ("compile, single / batch (first call incl. run)", f"{t_compile_single:.1f} s / {t_first_batch:.1f} s",
         "-", ""),
    ]  # fmt: skip
    md = [
        "# Frustum (m, h) minimisation benchmark",
        "",
        f"`python benchmarks/bench_frustum.py --n {a.n} --n-scipy {ns}`; {platform.processor() or platform.machine()}, "
        f"{cpu} CPU cores visible (shared with other jobs), JAX {jax.__version__} on "
        f"{jax.devices()[0].platform}, float64.",
        "",
        "JAX: grid start (10 x 12) + optimistix BFGS, 64-node Gauss-Legendre interaction work, "
        "implicit adjoint. SciPy: same model (`benchmarks/frustum_scipy.py`), grid start + "
        "`minimize(Nelder-Mead, bounds)` + `quad` (tol 1e-10). Designs: t0 1-3 mm, α 0-12°, "
        "R_top 30-60 mm, σ_y 80-300 MPa, σ_f 0.5-8 MPa, c_f 0-0.3; first fold.",
        "",
        "| case | JAX | SciPy | SciPy / JAX |",
        "|---|---|---|---|",
        *[f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} |" for r in rows],
        "",
        f"JAX BFGS converged for {conv * 100:.2f} % of the batch; optimal F̄_shell+F̄_inter of JAX and "
        f"SciPy agree to max relative difference {max(rel):.1e} over the {ns} SciPy designs.",
        "",
        f"Targets: <= 50 ms per design alone ({'met' if t_single <= 0.05 else 'NOT met'}), "
        f"<= 30 s for 10 000 designs ({'met' if t_batch <= 30 and a.n >= 10_000 else 'n/a or NOT met'}).",
        "",
    ]
    text = "\n".join(md)
    print(text)
    write_text(a.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
