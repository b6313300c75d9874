"""Reading configuration files (TOML) with errors that name the file, and the shipped files.

The repository's top-level folders ``fits/``, ``studies/``, ``experiments/`` and ``data/`` travel
inside the wheel as ``neckjax/_fits``, ``neckjax/_studies``, ``neckjax/_experiments`` and
``neckjax/_data`` (pyproject ``force-include``). :func:`shipped_dir` finds either layout, so
``neckjax population studies/rear_population.toml`` works from any directory after a plain
``pip install .``: a path that does not exist but names a shipped file (``studies/NAME.toml``) is
read from the package (:func:`resolve_shipped`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

#: repository folder -> folder inside the installed package
SHIPPED = {"fits": "_fits", "studies": "_studies", "experiments": "_experiments", "data": "_data"}


def shipped_dir(kind: str) -> Path | None:
    """The folder of shipped ``kind`` files (``fits``, ``studies``, ``experiments``, ``data``):
    ``neckjax/_<kind>`` in an installed wheel, else ``<repository>/<kind>``; None if neither."""
    if kind not in SHIPPED:
        raise ValueError(f"unknown shipped folder {kind!r}; known: {', '.join(SHIPPED)}")
    here = Path(__file__).resolve().parents[1]  # the neckjax package folder (this file is core/)
    for d in (here / SHIPPED[kind], here.parent / kind):
        if d.is_dir():
            return d
    return None


def resolve_shipped(path: str | Path) -> Path:
    """``path`` itself if it exists; else, when it reads ``<kind>/<file>`` (``studies/x.toml``,
    ``fits/x.toml``, ``experiments/x.toml``, ``data/...``) and neckjax ships that file, the shipped
    copy; else ``path`` unchanged (the caller's open then fails with the path the user gave)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    parts = p.parts
    for i, part in enumerate(parts[:-1]):
        if part in SHIPPED:
            d = shipped_dir(part)
            if d is not None and (d.joinpath(*parts[i + 1:])).is_file():
                return d.joinpath(*parts[i + 1:])
    return p


def find_file(name: str | Path) -> Path:
    """A repository file such as ``studies/rear_population.toml`` (notebooks, scripts): from the
    working directory, from its parent (a notebook runs in ``notebooks/``), else the copy shipped
    with neckjax (:func:`resolve_shipped`); ``FileNotFoundError`` if none exists."""
    for base in (Path.cwd(), Path.cwd().parent):
        if (base / name).exists():
            return (base / name).resolve()
    shipped = resolve_shipped(name)
    if shipped.exists():
        return shipped.resolve()
    raise FileNotFoundError(f"{name} not found from {Path.cwd()} nor in the installed package")


def read_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Parse ``path`` as TOML; ``FileNotFoundError``/``ValueError`` name the file (``what``: which).

    A relative ``studies/…``/``fits/…``/``experiments/…`` path that does not exist is read from the
    files shipped with neckjax (:func:`resolve_shipped`).
    """
    given = Path(path)
    path = resolve_shipped(given)
    if path.is_dir():
        raise ValueError(f"{what} {path}: is a folder; expected a TOML file")
    try:
        return tomllib.loads(path.read_text())
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (UTF-8) TOML file") from None
    except FileNotFoundError:
        d = shipped_dir(given.parts[0]) if given.parts and given.parts[0] in SHIPPED else None
        hint = f" (shipped: {', '.join(sorted(q.name for q in d.glob('*.toml')))})" if d else ""
        raise FileNotFoundError(f"{what} not found: {given}{hint}") from None
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML ({err})") from None
