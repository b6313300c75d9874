"""The run settings a parameter set belongs to: written into ``params.json``/``summary.json``, and
applied again by ``neckjax simulate --params`` / ``neckjax rate --params``.

A parameter set alone does not reproduce a curve: the model (1-DOF/2-DOF), moment-angle law, limit
model, gravity, ODE solver and tolerances matter as much (a fit run at rtol 1e-5 and re-simulated at
the CLI default 1e-6 moves the curves). ``params.json`` therefore carries a ``"run"`` block::

    "run": {"command": "fit", "source": "fits/nbdl15g_frontal.toml", "plane": "sagittal",
            "model": "1dof", "law": "camacho", "limits": "smooth", "gravity": false,
            "solver": "rodas5p", "rtol": 1e-05, "atol": 1e-07, "max_steps": 16384}

:func:`apply` fills every option the user did not give on the command line from that block and
says on stderr which flags override it. ``NeckParams.from_dict`` ignores the block.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

#: options a run block records, with the CLI defaults used when neither a flag nor a block says
def _default_solver() -> str:
    from neckjax.solvers.choice import DEFAULT_SOLVER

    return DEFAULT_SOLVER


DEFAULT_SOLVER = _default_solver()
OPTIONS: dict[str, Any] = {"model": "1dof", "law": "camacho", "limits": "smooth",
                           "gravity": False, "rtol": 1e-6, "atol": 1e-8, "max_steps": 16384,
                           "solver": DEFAULT_SOLVER}


def solver_name(solver) -> str:
    """A name for the solver option: ``None`` -> the default (``solvers.choice.DEFAULT_SOLVER``),
    a name as given, a diffrax solver instance -> its class name."""
    if solver is None:
        return DEFAULT_SOLVER
    return solver if isinstance(solver, str) else type(solver).__name__


def block(*, command: str, source: str | None, plane: str, model: str, law: str, limits: str,
          gravity: bool, rtol: float, atol: float, max_steps: int, solver=None,
          **extra) -> dict[str, Any]:
    """The ``"run"`` block of a parameter set (JSON-ready)."""
    return {"command": command, "source": source, "plane": plane, "model": model, "law": law,
            "limits": limits, "gravity": bool(gravity), "solver": solver_name(solver),
            "rtol": float(rtol), "atol": float(atol), "max_steps": int(max_steps), **extra}


def read(path: str | Path) -> dict[str, Any]:
    """The run block of a ``params.json`` (or of a ``summary.json`` that embeds one); {} if none."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    run = d.get("run") if isinstance(d, dict) else None
    return run if isinstance(run, dict) else {}


def apply(args, params_path: str | Path | None, *, command: str) -> dict[str, Any]:
    """Resolve the run options of ``args`` (argparse; unset flags are None): an explicit flag wins,
    else the run block of ``params_path``, else :data:`OPTIONS`. Writes one stderr line per flag
    that overrides the file and one saying the file's settings are used. The resolved options are
    set on ``args`` and returned."""
    run = read(params_path) if params_path is not None else {}
    out, overrides, used = {}, [], []
    for k, default in OPTIONS.items():
        flag = getattr(args, k, None)
        if flag is not None:
            out[k] = flag
            if k in run and run[k] != flag and not (k == "solver" and solver_name(flag) == run[k]):
                overrides.append(f"--{k.replace('_', '-')} {flag} (params: {run[k]})")
        elif k in run:
            out[k] = run[k]
            used.append(f"{k}={run[k]}")
        else:
            out[k] = default
    if used:
        print(f"neckjax {command}: using the run settings of {params_path}: {', '.join(used)}",
              file=sys.stderr)
    for o in overrides:
        print(f"neckjax {command}: {o} overrides {params_path}", file=sys.stderr)
    for k, v in out.items():  # the command reads the resolved options from args
        setattr(args, k, v)
    return out
