"""``neckjax data list|fetch NAME|info NAME``: the public experimental datasets.

``list`` shows the registered datasets and where files come from (mirror or cache); ``fetch``
downloads (or verifies in the mirror, ``NECKJAX_DATA_MIRROR``) every file of a dataset, hash-checked;
``info`` prints provenance, licence, units, frame and caveats.
"""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="list the registered datasets")
    for name, help_ in (("fetch", "download or verify every file of a dataset"),
                        ("info", "provenance, licence, units, frame and caveats of a dataset")):
        q = sub.add_parser(name, help=help_)
        q.add_argument("name", help="dataset name (see 'neckjax data list')")


def run(args) -> int:
    from neckjax.io import datasets as D

    if args.action == "list":
        mirror = D.mirror_dir()
        where = f"mirror {mirror}" if mirror else f"download cache {D.cache_dir()}"
        print(f"source: {where}")
        for d in D.DATASETS.values():
            print(f"{d.name:20s} {len(d.files):3d} files  {d.title}")
        return 0
    try:
        ds = D.dataset(args.name)
    except KeyError as err:
        raise ValueError(err.args[0]) from None
    if args.action == "info":
        print(ds.info())
        return 0
    paths = D.fetch_all(ds.name)  # raises DataHashError / DataNotFoundError with the file named
    for name, path in paths.items():
        print(f"ok  {name}  ->  {path}")
    print(f"{len(paths)} files of {ds.name} present and hash-checked")
    return 0
