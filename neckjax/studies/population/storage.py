"""Population run directories: ``config.json``, one Parquet file per chunk, integrity checks.

``DIR/config.json`` holds the configuration and its hash (:func:`~.schema.config_hash`) and how
the chunks are computed (:func:`~.batch.program_record`: loop kernel or not, how the criteria are
taken); a run directory from a different configuration or program is refused. Each chunk is
written atomically to ``DIR/chunks/chunk_XXXXX.parquet`` (the members' inputs next to their
criteria); a rerun checks the
finished chunks (a damaged file is a :class:`CorruptChunkError` naming the file, with the advice to
delete it) and skips them. :func:`load_results` returns every finished member in member order.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from neckjax.studies.population.schema import PopulationConfig, config_hash, validate_config


def chunk_path(out_dir: Path, k: int) -> Path:
    return out_dir / "chunks" / f"chunk_{k:05d}.parquet"


def _member_columns(members, idx):
    cols = {"member": members["member"][idx], "female": members["female"][idx],
            "stature": members["stature"][idx], "mass": members["mass"][idx],
            "delta_v": members["delta_v"][idx], "duration": members["duration"][idx],
            "rear": members["rear"][idx]}  # fmt: skip
    if "draw" in members:  # identified population: the posterior draw each member came from
        cols["draw"] = members["draw"][idx]
    for j in range(8):
        cols[f"stiffness_factor_{j}"] = members["stiffness_factor"][idx, j]
        cols[f"damping_factor_{j}"] = members["damping_factor"][idx, j]
    return cols


def _write_parquet(path: Path, cols: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from neckjax.core.atomic import atomic_path

    table = pa.table({k: np.asarray(v) for k, v in cols.items()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


class CorruptChunkError(ValueError):
    """A chunk file of a run directory cannot be read or holds other members than expected."""


def _corrupt(path: Path, why: str) -> CorruptChunkError:
    return CorruptChunkError(f"{path}: {why}; delete this file and rerun the same command to "
                             f"recompute that chunk (the other chunks are kept)")  # fmt: skip


def read_chunk(path: Path, columns=None):
    """One chunk file as a pandas DataFrame, or :class:`CorruptChunkError` naming it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns).to_pandas()
    except (pa.ArrowException, OSError, ValueError) as err:
        raise _corrupt(path, f"unreadable or truncated chunk file ({type(err).__name__}: "
                             f"{str(err).splitlines()[0] if str(err) else ''})") from None  # fmt: skip


def check_chunk(path: Path, idx: np.ndarray, members) -> None:
    """A finished chunk file must be readable and hold exactly the members of its chunk."""
    got = read_chunk(path, columns=["member"])["member"].to_numpy()
    want = members["member"][idx]
    if got.shape != want.shape or not np.array_equal(got, want):
        raise _corrupt(path, f"holds {got.size} members other than the {want.size} expected")


_KERNEL_HINT = (", or set NECKJAX_LOOP_KERNELS to what the run used (1: one loop kernel, 0: not; "
                "neckjax.core.loop_kernels)")


def prepare_run_dir(cfg: PopulationConfig, out_dir: str | Path) -> Path:
    """Create ``out_dir`` with ``config.json``, or check that an existing one is for ``cfg``."""
    from neckjax.core.version import __version__
    from neckjax.core.atomic import write_json

    from neckjax.studies.population.batch import program_record

    cfg = validate_config(cfg)
    out_dir = Path(out_dir)
    digest = config_hash(cfg)
    program = program_record(cfg)
    meta = out_dir / "config.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except json.JSONDecodeError:
            raise ValueError(f"{meta}: unreadable run metadata; refusing to reuse {out_dir}") from None
        if old.get("hash") != digest:
            raise ValueError(
                f"{out_dir} holds a run of a different configuration (hash {str(old.get('hash'))[:12]} "
                f"!= {digest[:12]}); refusing to mix results: use a new --out directory"
            )
        was = old.get("program")
        if was != program:
            # only the loop-kernel mode differs: the environment variable restores it
            hint = _KERNEL_HINT if was and was.get("criteria") == program["criteria"] else ""
            raise ValueError(
                f"{meta}: its chunks were computed by another program "
                f"({was or 'not recorded: an older neckjax'}) than this process's ({program}); "
                f"refusing to mix results: use a new --out directory{hint}"
            )
    elif (out_dir / "chunks").exists() and any((out_dir / "chunks").iterdir()):
        raise ValueError(f"{out_dir} has chunks but no config.json; refusing to reuse it")
    else:
        import jax

        write_json(meta, {"format": "neckjax.studies.population/1", "hash": digest, "config": cfg.to_dict(),
                          "source": cfg.source, "neckjax": __version__, "program": program,
                          "jax_enable_x64": bool(jax.config.jax_enable_x64)})  # fmt: skip
    return out_dir



def write_chunk(out_dir, members, chunks, k, res) -> None:
    cols = _member_columns(members, chunks[k])
    cols.update(res)
    _write_parquet(chunk_path(out_dir, k), cols)



def load_results(out_dir: str | Path):
    """All finished chunks of a run directory as one pandas DataFrame, ordered by member. A
    damaged chunk file is a :class:`CorruptChunkError` naming the file to delete."""
    import pandas as pd

    files = sorted((Path(out_dir) / "chunks").glob("chunk_*.parquet"))
    if not files:
        raise FileNotFoundError(f"no finished chunks under {out_dir}")
    df = pd.concat([read_chunk(f) for f in files], ignore_index=True)
    return df.sort_values("member", kind="stable").reset_index(drop=True)

