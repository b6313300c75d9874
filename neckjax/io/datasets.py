"""Registry of the public experimental datasets and their fetching (pooch, hash-checked).

Every file is pinned to its public origin at a fixed commit, with its SHA-256, in the registry
file ``data/datasets.toml`` (origin URL, sha256, licence, units, frames, caveats; shipped in the
wheel as ``neckjax/_data/datasets.toml``). Files are

* read from an **offline mirror** when the environment variable ``NECKJAX_DATA_MIRROR`` names a
  folder laid out as ``<dataset>/raw/<file>`` (tests and CI use ``../shared/data``); the mirror is
  read in place and every file is hash-checked, or
* otherwise downloaded on first use with :mod:`pooch` into the user cache
  (``pooch.os_cache("neckjax")``, or ``NECKJAX_CACHE``), under ``<cache>/<dataset>/raw/<file>``.
  pooch downloads into a temporary file beside the target and only moves it into place once the
  hash matches, so a failed or corrupted download leaves nothing under the final name.

The data files themselves are never part of the neckjax repository: they belong to their publishers.

Errors say which file failed and how to provide it: :class:`DataHashError` (a file whose SHA-256
does not match), :class:`DataNotFoundError` (a mirror without the file, or a file that could not be
downloaded).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path

__all__ = [
    "DATASETS", "Dataset", "DataFile", "DataHashError", "DataNotFoundError", "fetch",
    "fetch_all", "dataset", "mirror_dir", "cache_dir", "sha256",
]

MIRROR_ENV = "NECKJAX_DATA_MIRROR"
CACHE_ENV = "NECKJAX_CACHE"


class DataHashError(ValueError):
    """A data file's SHA-256 does not match the registry."""


class DataNotFoundError(FileNotFoundError):
    """A data file is neither in the mirror nor could it be downloaded."""


@dataclasses.dataclass(frozen=True)
class DataFile:
    name: str  #: file name under ``<dataset>/raw/``
    url: str  #: origin at the pinned commit
    sha256: str


@dataclasses.dataclass(frozen=True)
class Dataset:
    name: str
    title: str
    origin: str  #: repository and commit
    licence: str
    reference: str
    units: str
    frame: str
    caveats: str
    files: tuple[DataFile, ...]

    def file(self, name: str) -> DataFile:
        for f in self.files:
            if f.name == name:
                return f
        raise KeyError(
            f"dataset {self.name!r} has no file {name!r}; files: {[f.name for f in self.files]}"
        )

    def info(self) -> str:
        """Human-readable provenance, licence, units, frame and caveats."""
        lines = [
            f"{self.name}: {self.title}",
            f"  origin:    {self.origin}",
            f"  licence:   {self.licence}",
            f"  reference: {self.reference}",
            f"  units:     {self.units}",
            f"  frame:     {self.frame}",
            f"  caveats:   {self.caveats}",
            f"  files ({len(self.files)}):",
        ]
        lines += [f"    {f.name}  sha256 {f.sha256[:16]}…" for f in self.files]
        return "\n".join(lines)


def _load_registry() -> dict[str, Dataset]:
    """Read the registry file ``data/datasets.toml`` (``neckjax/_data`` in a wheel)."""
    import tomllib

    from neckjax.core.resources import shipped_dir

    d = shipped_dir("data")
    path = None if d is None else d / "datasets.toml"
    if path is None or not path.is_file():
        raise FileNotFoundError("dataset registry data/datasets.toml not found (an installation "
                                "without neckjax/_data?)")
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    out = {}
    for i, e in enumerate(raw.get("datasets", [])):
        try:
            files = tuple(DataFile(f["name"], f["url"], f["sha256"]) for f in e["files"])
            ds = Dataset(e["name"], e["title"], e["origin"], e["licence"], e["reference"],
                         e["units"], e["frame"], e["caveats"], files)
        except (KeyError, TypeError) as err:
            raise ValueError(f"{path}: datasets[{i}]: missing or malformed key {err}") from None
        out[ds.name] = ds
    return out


#: ``{name: Dataset}``, read from ``data/datasets.toml``
DATASETS: dict[str, Dataset] = _load_registry()


def dataset(name: str) -> Dataset:
    """The registry entry of dataset ``name``."""
    if name not in DATASETS:
        raise KeyError(f"unknown dataset {name!r}; known: {', '.join(DATASETS)}")
    return DATASETS[name]


def sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def mirror_dir() -> Path | None:
    """The offline mirror named by ``NECKJAX_DATA_MIRROR``, or None."""
    m = os.environ.get(MIRROR_ENV, "").strip()
    return Path(m).expanduser() if m else None


def cache_dir() -> Path:
    """The download cache (``NECKJAX_CACHE`` or pooch's per-user cache for neckjax)."""
    c = os.environ.get(CACHE_ENV, "").strip()
    if c:
        return Path(c).expanduser()
    import pooch

    return Path(pooch.os_cache("neckjax"))


def _how_to_provide(ds: Dataset, f: DataFile) -> str:
    return (
        f"Provide it by (a) connecting to the internet (it is downloaded from {f.url}), or "
        f"(b) setting {MIRROR_ENV} to a folder holding '{ds.name}/raw/{f.name}' "
        f"(sha256 {f.sha256}), or (c) placing that file at "
        f"{cache_dir() / ds.name / 'raw' / f.name}."
    )


def fetch(dataset_name: str, filename: str, *, downloader=None) -> Path:
    """Local path of one registered data file, hash-checked; downloaded into the cache if needed.

    ``downloader`` is passed to :func:`pooch.retrieve` (tests use it to simulate failures).
    """
    ds = dataset(dataset_name)
    f = ds.file(filename)
    mirror = mirror_dir()
    if mirror is not None:
        path = mirror / ds.name / "raw" / f.name
        if not path.is_file():
            raise DataNotFoundError(
                f"data file '{ds.name}/raw/{f.name}' is missing from the mirror {mirror} "
                f"({MIRROR_ENV}). " + _how_to_provide(ds, f)
            )
        got = sha256(path)
        if got != f.sha256:
            raise DataHashError(
                f"data file {path} does not match the registry: sha256 {got}, expected "
                f"{f.sha256}. The mirror copy is corrupted or a different version; replace it "
                f"with the file from {f.url}."
            )
        return path
    return _download(ds, f, downloader)


def _download(ds: Dataset, f: DataFile, downloader) -> Path:
    import pooch

    target_dir = cache_dir() / ds.name / "raw"
    target = target_dir / f.name
    if target.is_file() and sha256(target) == f.sha256:
        return target
    try:
        path = pooch.retrieve(
            f.url, known_hash=f"sha256:{f.sha256}", fname=f.name, path=target_dir,
            downloader=downloader, progressbar=False,
        )
    except ValueError as err:  # pooch's hash mismatch (the temporary download is deleted)
        if "hash" in str(err).lower():
            raise DataHashError(
                f"downloaded data file '{ds.name}/raw/{f.name}' from {f.url} does not match the "
                f"registry hash sha256 {f.sha256}; nothing was stored in the cache. The origin "
                f"may have changed or the download was corrupted. " + _how_to_provide(ds, f)
            ) from err
        raise
    except Exception as err:  # network errors of any kind (requests, urllib3, OSError)
        raise DataNotFoundError(
            f"could not download data file '{ds.name}/raw/{f.name}' "
            f"({type(err).__name__}: {err}). " + _how_to_provide(ds, f)
        ) from err
    return Path(path)


def fetch_all(dataset_name: str, *, downloader=None) -> dict[str, Path]:
    """Fetch (or verify in the mirror) every file of a dataset; ``{file name: path}``."""
    ds = dataset(dataset_name)
    return {f.name: fetch(ds.name, f.name, downloader=downloader) for f in ds.files}
