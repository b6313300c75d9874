"""The run configuration: every option that changes a simulated curve, in one frozen object.

A parameter set alone does not reproduce a curve (or its injury criteria): the model (1-DOF/2-DOF), moment-angle law, joint
limits, gravity, muscles, ODE solver, tolerances, first step and step budget matter as much (a fit
at rtol 1e-5 re-simulated at 1e-6 moves the curves; an active-muscle fit re-run as a passive neck
loses a third of its ISO/TS 18571 score). :class:`RunConfig` holds exactly those options, with the
one set of defaults and one validation (:mod:`neckjax.core.schema`):

==========  ==========  =========================================================================
field       default     meaning
==========  ==========  =========================================================================
model       "1dof"      one rotation per joint (8 coordinates); "2dof" adds axial stretch (16)
law         "camacho"   joint moment A(e^{Bψ}−1); "thesis": k(φ)·φ as printed in the thesis
limits      "smooth"    range-of-motion limits: C² penalty, "stop" (stiff linear stop), "none"
gravity     False       add g = 9.80665 m/s² (the thesis has none)
muscles     "none"      passive neck; "reflex": closed-loop active muscles (neckjax.model.muscles)
solver      "rodas5p"   ODE solver by name (neckjax.solvers.choice.SOLVERS)
rtol        1e-6        relative tolerance [-]
atol        1e-8        absolute tolerance [rad, rad/s, m, m/s]
dt0         1e-5        first step [s]
max_steps   16384       solver step budget [steps]
peak_dt     2e-5        largest spacing of the peak grid the criteria and peaks come from [s]
                        (neckjax.simulation.simulate); 0: none, they come from the save times
==========  ==========  =========================================================================

The time grid (``t_end``, ``n_save``/``ts``) is not part of it: the solution at a time does not
depend on where else it is saved, and each command records its own grid next to the run block.

Where it is used: :func:`neckjax.simulate` (its keywords default from here, ``config=`` passes a
whole one); every command's flags (:func:`add_arguments` generates ``--model`` ... ``--max-steps``
from the fields); the ``[model]`` table of fit files, the ``[model]``/``[solver]`` tables of
population studies, the ``[model]`` table of sensitivity studies and the ``[neck]`` table of design
files (:func:`parse_table`). Batch formats, where one study repeats a solve thousands of times,
loosen the tolerances; their defaults are :data:`FORMAT_DEFAULTS`, in this module only.

Every result records the whole configuration (:meth:`RunConfig.to_record`, the ``"run"`` block of
``params.json`` and ``summary.json``); ``--params FILE`` applies it again (:func:`resolve`), flags
override it and each override is reported on stderr. A record written before a field existed loads
with the defaults for the fields it lacks and one note on stderr naming the file, those fields
and the values used.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from neckjax.core import schema
from neckjax.core.schema import Spec
from neckjax.model.dynamics import MODELS
from neckjax.model.muscles import MUSCLES
from neckjax.model.stiffness import LAWS, LIMITS
from neckjax.solvers.choice import DEFAULT_SOLVER, SOLVERS

__all__ = ["RunConfig", "PEAK_DT", "FORMAT_DEFAULTS", "add_arguments", "from_args", "resolve", "parse_table",
           "read_record", "FIELDS"]

_f = schema.field
#: [s] largest spacing of the peak grid: the criteria of rear-32kmh and frontal-15g are within 2.2e-5
#: of a 2.3 us grid at it, 3.1e-4 at 3.7e-5 s (stop contacts are short; tests/test_peak_grid.py)
PEAK_DT = 2e-5


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Every option that changes a simulated curve (module docstring); frozen, validated.

    ``RunConfig(rtol=1e-5)`` checks each value (``ValueError`` naming the field, expected type and
    unit); :meth:`replace` derives a variant, :meth:`to_record` / :meth:`from_record` write and
    read the JSON run block, :meth:`simulate_kwargs` gives the keywords of ``neckjax.simulate``.
    """

    model: str = _f(Spec("choice", "", "1dof", choices=MODELS,
                         help="1dof: one rotation per joint (8 coordinates); 2dof: + axial stretch"))
    law: str = _f(Spec("choice", "", "camacho", choices=LAWS,
                       help="joint moment law: camacho A(e^{Bψ}-1), thesis k(φ)·φ as printed"))
    limits: str = _f(Spec("choice", "", "smooth", choices=LIMITS,
                          help="range-of-motion limits: smooth (C² penalty), stop (stiff linear "
                               "stop) or none"))
    gravity: bool = _f(Spec("bool", "", False, help="add gravity, 9.80665 m/s² (the thesis has none)"))
    muscles: str = _f(Spec("choice", "", "none", choices=MUSCLES,
                           help="none: passive neck; reflex: closed-loop active neck muscles"))
    solver: str = _f(Spec("choice", "", DEFAULT_SOLVER, choices=SOLVERS,
                          help=f"ODE solver ({DEFAULT_SOLVER}: Rosenbrock Rodas5P; kvaerno5: "
                               "diffrax's ESDIRK with a tuned Newton test)"))
    rtol: float = _f(Spec("float", "-", 1e-6, lo=0.0, lo_open=True, hi=0.1,
                          help="relative tolerance of the ODE solver"))
    atol: float = _f(Spec("float", "rad, rad/s, m, m/s", 1e-8, lo=0.0, lo_open=True,
                          help="absolute tolerance of the ODE solver"))
    dt0: float = _f(Spec("float", "s", 1e-5, lo=0.0, lo_open=True, hi=0.1,
                         help="first solver step"))
    max_steps: int = _f(Spec("int", "steps", 16384, lo=1,
                             help="most solver steps before giving up"))
    peak_dt: float = _f(Spec("float", "s", PEAK_DT, lo=0.0, hi=0.01,
                             help="largest spacing of the peak grid the criteria and peaks come "
                                  "from (0: none, they come from the save times)"))

    def __post_init__(self):
        for k, s in schema.specs(type(self)).items():
            object.__setattr__(self, k, schema.check(f"RunConfig.{k}", s, getattr(self, k)))

    # ---- derived forms ----------------------------------------------------------------------
    def replace(self, **changes) -> RunConfig:
        """A validated copy with ``changes``."""
        return dataclasses.replace(self, **changes)

    def to_record(self) -> dict[str, Any]:
        """Every field, JSON-ready (the ``"run"`` block of ``params.json`` / ``summary.json``)."""
        return dataclasses.asdict(self)

    def simulate_kwargs(self) -> dict[str, Any]:
        """The keywords of :func:`neckjax.simulate` (all fields)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_record(cls, run: dict, source: str, *, base: RunConfig | None = None,
                    notes: list[str] | None = None, given=()) -> RunConfig:
        """The configuration of a run block (extra keys such as ``command``, ``plane`` ignored).

        Fields the block lacks (written before they existed) take ``base``'s value (default: the
        defaults); unless they are in ``given`` (set otherwise, e.g. by a flag), one line goes to
        ``notes``: ``"SOURCE: run block has no 'muscles', 'dt0' (an older file); using
        muscles = 'none', dt0 = 1e-05"``. Values are checked: errors name
        ``source``."""
        base = cls() if base is None else base
        known = {k: run[k] for k in FIELDS if k in run}
        checked = schema.parse(source, "run", known, SPECS, fill=False)
        missing = [k for k in FIELDS if k not in run and k not in given]
        if missing and notes is not None:
            notes.append(f"{source}: run block has no {', '.join(repr(k) for k in missing)} "
                         "(an older file); using "
                         + ", ".join(f"{k} = {getattr(base, k)!r}" for k in missing))
        return base.replace(**checked)


SPECS: dict[str, Spec] = schema.specs(RunConfig)
#: the field names, in order
FIELDS: tuple[str, ...] = tuple(SPECS)

#: Defaults of the file formats, the only other place a run option gets a default. Fits, studies
#: and designs repeat a solve hundreds to thousands of times: rtol 1e-5 keeps NIC, Nij, Nkm and
#: IV-NIC within 6e-6 relative of an rtol 1e-9 reference over ``studies/rear_population.toml``
#: (``benchmarks/results/population.md``) and the fit residuals' ODE noise far below the corridor
#: width; the design search screens absorbers at 1e-4 and reports the chosen one's criteria.
FORMAT_DEFAULTS: dict[str, RunConfig] = {
    "simulate": RunConfig(),
    "fit": RunConfig(rtol=1e-5, atol=1e-7),
    "population": RunConfig(rtol=1e-5, atol=1e-7),
    "sensitivity": RunConfig(),
    "design": RunConfig(rtol=1e-4, atol=1e-6),
}


def parse_table(source: str, section: str, table: dict, *, base: RunConfig | None = None,
                fields=FIELDS) -> RunConfig:
    """A :class:`RunConfig` from the run keys ``fields`` of a TOML table (other keys are left to
    the caller); missing keys take ``base`` (default :class:`RunConfig()`). Errors read
    ``SOURCE: section.key must be ... [unit], got ...``."""
    base = RunConfig() if base is None else base
    given = {k: table[k] for k in fields if k in table}
    return base.replace(**schema.parse(source, section, given, {k: SPECS[k] for k in fields},
                                       fill=False))


# ---- command line -----------------------------------------------------------------------------
def _flag(name: str, rename: dict) -> str:
    return rename.get(name, "--" + name.replace("_", "-"))


def add_arguments(p: argparse.ArgumentParser, *, defaults: RunConfig | None = None,
                  rename: dict[str, str] | None = None, exclude=()) -> None:
    """One flag per :class:`RunConfig` field (``--model`` ... ``--max-steps``), generated from the
    field specs; unset flags are ``None`` (then ``--params``'s run block, else ``defaults``).
    ``rename`` maps a field to another flag where the command already uses its name."""
    d = RunConfig() if defaults is None else defaults
    rename = rename or {}
    g = p.add_argument_group("run configuration (recorded in every result; --params re-applies "
                             "it, these flags override it)")
    for k, s in SPECS.items():
        if k in exclude:
            continue
        flag, dest = _flag(k, rename), f"run_{k}"
        unit = f" [{s.unit}]" if s.unit and s.unit != "-" else ""
        help_ = f"{s.help}{unit} (default {getattr(d, k)})"
        if s.type == "bool":
            g.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None,
                           help=help_)
        elif s.type == "choice":
            g.add_argument(flag, dest=dest, choices=s.choices, default=None, help=help_)
        else:
            g.add_argument(flag, dest=dest, type=_argtype(s), default=None,
                           metavar="N" if s.type == "int" else "X", help=help_)


def _argtype(s: Spec):
    """argparse type of a numeric spec: the same check and words as the files."""

    def parse(text: str):
        try:
            v = int(text) if s.type == "int" else float(text)
            return schema.check("value", s, v)
        except ValueError:
            unit = f" [{s.unit}]" if s.unit else ""
            raise argparse.ArgumentTypeError(f"expected {s.expected()}{unit}, got {text!r}") from None

    parse.__name__ = s.type  # argparse names the type in its messages
    return parse


def from_args(args) -> dict[str, Any]:
    """``{field: value}`` of the run flags given on the command line (unset ones left out)."""
    return {k: getattr(args, f"run_{k}") for k in FIELDS
            if getattr(args, f"run_{k}", None) is not None}


def read_record(path: str | Path) -> dict[str, Any]:
    """The ``"run"`` block of a ``params.json`` (or a ``summary.json`` that embeds one); {} if the
    file has none. An unreadable file raises (``OSError`` / ``ValueError`` naming it)."""
    try:
        d = json.loads(Path(path).read_text())
    except ValueError as err:
        raise ValueError(f"{path}: not a JSON parameter file ({err})") from None
    run = d.get("run") if isinstance(d, dict) else None
    return run if isinstance(run, dict) else {}


def resolve(args, params_path: str | Path | None, *, command: str,
            base: RunConfig | None = None, rename: dict[str, str] | None = None,
            stream=None) -> RunConfig:
    """The run configuration of a command: a flag wins, else the run block of ``params_path``,
    else ``base`` (default :class:`RunConfig()`). Writes to stderr one line saying which settings
    came from the file, one per flag that overrides it, and one per field an old file lacks."""
    stream = sys.stderr if stream is None else stream
    base = RunConfig() if base is None else base
    rename = rename or {}
    flags = from_args(args)
    run = read_record(params_path) if params_path is not None else {}
    notes: list[str] = []
    cfg = base
    if run:
        cfg = RunConfig.from_record(run, str(params_path), base=base, notes=notes, given=flags)
        used = [f"{k}={run[k]}" for k in FIELDS if k in run and k not in flags]
        if used:
            print(f"neckjax {command}: using the run settings of {params_path}: {', '.join(used)}",
                  file=stream)
    elif params_path is not None:
        notes.append(f"{params_path}: no run block (a bare parameter set); using the defaults "
                     "for what no flag sets")
    for n in notes:
        print(f"neckjax {command}: note: {n}", file=stream)
    for k, v in flags.items():
        if k in run and run[k] != v:
            print(f"neckjax {command}: {_flag(k, rename)} {v} overrides {params_path} "
                  f"({k} = {run[k]!r})", file=stream)
    return cfg.replace(**flags)
