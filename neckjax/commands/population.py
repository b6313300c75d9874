"""``neckjax population CONFIG --out DIR``: run (or resume) an occupant population study.

Reads a TOML study (see ``studies/rear_population.toml``), writes ``DIR/config.json`` (configuration
hash, version), one Parquet file per finished chunk under ``DIR/chunks/``, and at the end
``DIR/results.parquet`` (all members), ``DIR/summary.json`` (status counts, P(NIC > 15), ...) and
``DIR/distributions.png`` (histograms and exceedance curves). Rerunning with the same CONFIG and DIR resumes; a DIR from another configuration is refused.

``--backend dask`` runs the chunks as ``dask.distributed`` tasks (``pip install 'neckjax[dask]'``):
on a LocalCluster of ``--workers`` single-threaded processes by default, or on the cluster at
``--scheduler ADDRESS``. The files written are those of the serial backend.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, metavar="CONFIG.toml", help="population study configuration")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="run directory")
    p.add_argument("--n", type=int, metavar="N", help="override study.n (members)")
    p.add_argument("--max-chunks", type=int, metavar="K",
                   help="stop after computing K new chunks (resume later)")  # fmt: skip
    p.add_argument("--backend", choices=("serial", "dask"), default=None,
                   help="serial (default) or dask.distributed tasks (extra 'neckjax[dask]')")  # fmt: skip
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="dask scheduler of an existing cluster, e.g. tcp://host:8786 "
                        "(implies --backend dask)")  # fmt: skip
    p.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster worker processes (1 thread each; "
                        "default: usable CPUs, at most 4)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="no distributions.png")


def run(args) -> int:
    from neckjax import population as pop
    from neckjax._atomic import write_json

    raw_cfg = pop.load_config(args.config)
    if args.n is not None:
        raw_cfg = pop.override(raw_cfg, str(args.config), study={"n": args.n})
    backend = args.backend or ("dask" if args.scheduler else "serial")
    if backend == "serial" and (args.scheduler or args.workers is not None):
        raise ValueError("--scheduler and --workers need --backend dask")
    try:
        state = pop.run(raw_cfg, args.out, progress=not args.no_progress, max_chunks=args.max_chunks,
                        backend=backend, scheduler=args.scheduler, n_workers=args.workers)  # fmt: skip
    except pop.MissingExtraError as err:  # the optional extra is missing: one clear line
        print(f"neckjax population: error: {err}", file=sys.stderr)
        return 2
    print(f"chunks: {state['done']}/{state['chunks']} done ({state['computed']} computed now)")
    if not state["complete"]:
        return 0
    df = pop.load_results(args.out)
    from neckjax._atomic import atomic_path

    with atomic_path(args.out / "results.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    summary = pop.summarise(df)
    write_json(args.out / "summary.json", summary)
    if not args.no_plots:
        from neckjax._atomic import savefig

        savefig(pop.plot_distributions(df), args.out / "distributions.png", dpi=110)
    for k, v in summary.items():
        print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")
    return 0
