"""``neckjax fit CONFIG --out DIR``: identify model parameters from experimental corridors.

CONFIG is a fit TOML file (see ``fits/``; every key is documented in ``fits/nbdl15g_frontal.toml``)
or the name of a shipped fit; without CONFIG the default problem, NBDL 15 g frontal, is fitted.
The outputs are listed in :mod:`neckjax.fit.run`; ``DIR/params.json`` is read by
``neckjax simulate --params``. An interrupted run resumes from ``DIR/checkpoint.json`` when started
again with the same CONFIG and options.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", default=None, metavar="CONFIG",
                   help="fit file (fits/*.toml) or the name of a shipped fit: nbdl15g_frontal "
                   "(default), stemper2004_rear, kang2018_lateral, fsu_static, synthetic_recovery")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--profile", action="append", default=[], metavar="NAME",
                   help="profile likelihood of a free parameter, e.g. 'A_flex[all]' (repeatable)")
    p.add_argument("--max-steps", type=int, metavar="N", help="override optimizer.max_steps")
    p.add_argument("--starts", type=int, metavar="N", help="override multistart.n")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from neckjax.fit.config import load_config
    from neckjax.fit.run import run_fit

    cfg = load_config(args.config)

    def log(msg):
        print(msg, file=sys.stderr)

    s = run_fit(cfg, args.out, profile=args.profile, progress=not args.no_progress, log=log,
                max_steps=args.max_steps, n_starts=args.starts)
    for d in s["parameters"]:
        print(f"{d['name']:>24s}  {d['nominal']:10.4g} -> {d['value']:10.4g} [{d['unit']}]")
    for e, c, b, a in s["rating"]["rows"]:
        print(f"{e:>18s} {c:>14s}  {s['rating']['metric']}: {b:.3f} -> {a:.3f}")
    print(f"loss {s['loss_nominal']:.5g} -> {s['loss_best']:.5g}; "
          f"{s['wall_s']['total']:.1f} s; outputs in {args.out}")
    return 0
