"""The run record stored with every result: the ``"run"`` block of ``params.json`` and
``summary.json``, written by every command and applied again by ``--params``.

The block is the whole :class:`~neckjax.simulation.config.RunConfig` plus where it came from::

    "run": {"command": "fit", "source": "fits/nbdl15g_frontal_active.toml", "plane": "sagittal",
            "model": "1dof", "law": "camacho", "limits": "smooth", "gravity": false,
            "muscles": "reflex", "solver": "rodas5p", "rtol": 1e-05, "atol": 1e-07,
            "dt0": 1e-05, "max_steps": 16384}

``plane`` is the parameter set's (``NeckParams.plane``), recorded so that a reader can tell
which set the block belongs to; ``NeckParams.from_dict`` ignores the block. :func:`apply` resolves
a command's configuration: a flag wins, else the block of ``--params``, else the defaults, and
stderr says which settings came from the file, which flags override it and which fields an older
file lacks (:func:`neckjax.simulation.config.resolve`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from neckjax.simulation.config import RunConfig, read_record, resolve

__all__ = ["block", "read", "apply"]


def block(*, command: str, source: str | None, plane: str, config: RunConfig,
          **extra) -> dict[str, Any]:
    """The ``"run"`` block of a result (JSON-ready): ``command``, ``source`` (the file the
    configuration came from, or None), ``plane``, every :class:`RunConfig` field, then ``extra``."""
    if not isinstance(config, RunConfig):
        raise TypeError(f"config must be a RunConfig, got {type(config).__name__}")
    return {"command": command, "source": source, "plane": plane, **config.to_record(), **extra}


def read(path: str | Path) -> dict[str, Any]:
    """The run block of a ``params.json`` (or of a ``summary.json`` that embeds one); {} if none."""
    return read_record(path)


def apply(args, params_path: str | Path | None, *, command: str, base: RunConfig | None = None,
          rename: dict[str, str] | None = None) -> RunConfig:
    """The :class:`RunConfig` of a command's ``args`` (flags from
    :func:`neckjax.simulation.config.add_arguments`): flag > run block of ``params_path`` >
    ``base`` (default ``RunConfig()``), reported on stderr."""
    return resolve(args, params_path, command=command, base=base, rename=rename)
