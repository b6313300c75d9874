"""One declarative schema for every configuration table neckjax reads (TOML files, run records).

A table is described by :class:`Spec` entries (type, unit, bounds, choices, default); :func:`parse`
checks a parsed TOML table against them and returns plain Python values, and :func:`parse_into`
builds a frozen dataclass whose fields carry their spec in ``metadata["spec"]``. Every check fails
with one sentence of one form::

    FILE: section.key must be EXPECTED [UNIT], got VALUE

and an unknown key with ``FILE: unknown key 'k' in [section]; expected one of [...]``. Numbers are
finite; booleans are never numbers; integers are not floats (``n = 2.0`` is refused).

Why not a validation library (measured 2026-12-17 on the shared 2-CPU machine, 10 000 checks of
the 10-key run table, ``benchmarks/bench_schema.py``): ``jsonschema`` 4.26
(installed) 485 µs per table, and its error ``-1e-07 is less than or equal to the minimum of 0``
names neither the file, the key nor the unit; ``pydantic`` 2.14 (not a dependency) 22 µs, error
``rtol: Input should be greater than 0 [type=greater_than, ...]``, again without file or unit
unless every message is translated. This module: 35 µs (nothing next to one solve), the message
``f.toml: model.rtol must be a finite number > 0 and <= 0.1 [-], got -1e-07``, no new dependency.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["Spec", "REQUIRED", "SchemaError", "check", "parse", "parse_into", "spec_of",
           "defaults_of", "describe"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: marks a key without a default: leaving it out is an error
REQUIRED: Any = _Required()

#: type names a :class:`Spec` accepts
TYPES = ("float", "int", "bool", "str", "choice", "pair", "list[str]", "table")


class SchemaError(ValueError):
    """A configuration value that does not match its spec (a ``ValueError``)."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """What one key holds.

    ``type``: ``"float"`` (finite number; an int is accepted), ``"int"``, ``"bool"``, ``"str"``,
    ``"choice"`` (one of ``choices``), ``"pair"`` ([lo, hi] numbers, lo < hi), ``"list[str]"`` or
    ``"table"`` (any TOML table, checked by the caller). ``lo``/``hi``: inclusive bounds, exclusive
    with ``lo_open``/``hi_open``; for a pair they bound both ends. ``nullable``: ``None`` allowed
    (only from Python or JSON: TOML has no null). ``help``: one line for ``--help`` and the docs.
    """

    type: str
    unit: str = "-"
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None
    nullable: bool = False
    help: str = ""

    def __post_init__(self):
        if self.type not in TYPES:
            raise TypeError(f"Spec.type must be one of {TYPES}, got {self.type!r}")
        if self.type == "choice" and not self.choices:
            raise TypeError("a 'choice' Spec needs choices")

    def expected(self) -> str:
        """The expected value in words (``a number > 0``, ``one of ['a', 'b']``, ...)."""
        if self.type == "choice":
            return f"one of {list(self.choices)}"
        if self.type == "bool":
            return "true or false"
        if self.type == "str":
            return "a non-empty string"
        if self.type == "list[str]":
            return "a list of strings"
        if self.type == "table":
            return "a table"
        what = {"float": "a finite number", "int": "an integer",
                "pair": "a [min, max] pair"}[self.type]
        return what + _bounds_text(self)


def _bounds_text(s: Spec) -> str:
    parts = []
    if s.lo is not None:
        parts.append(f"{'>' if s.lo_open else '>='} {s.lo:g}")
    if s.hi is not None:
        parts.append(f"{'<' if s.hi_open else '<='} {s.hi:g}")
    return (" " + " and ".join(parts)) if parts else ""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _fail(where: str, s: Spec, v, what: str | None = None) -> SchemaError:
    unit = f" [{s.unit}]" if s.unit else ""
    return SchemaError(f"{where} must be {what or s.expected()}{unit}, got {v!r}")


def _in_bounds(s: Spec, x: float) -> bool:
    if s.lo is not None and (x <= s.lo if s.lo_open else x < s.lo):
        return False
    return not (s.hi is not None and (x >= s.hi if s.hi_open else x > s.hi))


def check(where: str, s: Spec, v) -> Any:
    """``v`` converted to the spec's Python type (float, int, tuple, ...) or a :class:`SchemaError`
    ``"{where} must be ... [unit], got v"``; ``where`` is ``"FILE: section.key"``."""
    if v is None and s.nullable:
        return None
    t = s.type
    if t == "float":
        if not _is_number(v) or not _in_bounds(s, v):
            raise _fail(where, s, v)
        return float(v)
    if t == "int":
        if not (_is_number(v) and isinstance(v, int)) or not _in_bounds(s, v):
            raise _fail(where, s, v)
        return int(v)
    if t == "bool":
        if not isinstance(v, bool):
            raise _fail(where, s, v)
        return v
    if t == "str":
        if not isinstance(v, str) or not v:
            raise _fail(where, s, v)
        return v
    if t == "choice":
        if isinstance(v, bool) or v not in s.choices:
            raise _fail(where, s, v)
        return v
    if t == "pair":
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(map(_is_number, v))):
            raise _fail(where, s, v)
        lo, hi = float(v[0]), float(v[1])
        if not lo < hi:
            raise _fail(where, s, v, "a [min, max] pair with min < max")
        if not (_in_bounds(s, lo) and _in_bounds(s, hi)):
            raise _fail(where, s, v)
        return lo, hi
    if t == "list[str]":
        if not (isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v)):
            raise _fail(where, s, v)
        return list(v)
    if not isinstance(v, dict):  # table
        raise _fail(where, s, v)
    return v


def parse(source: str, section: str, table, specs: dict[str, Spec], *,
          fill: bool = True) -> dict[str, Any]:
    """Check ``table`` (a parsed TOML table, ``section`` its dotted name, "" for the top level)
    against ``specs``: unknown keys, missing required keys and every value. Returns the converted
    values, with the defaults of the keys not given when ``fill`` (else only the given ones)."""
    where = f"[{section}]" if section else "the top level"
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise SchemaError(f"{source}: {where} must be a table, got {table!r}")
    unknown = sorted(set(table) - set(specs))
    if unknown:
        raise SchemaError(f"{source}: unknown key '{unknown[0]}' in {where}; expected one of "
                          f"{sorted(specs)}")
    out = {}
    for key, s in specs.items():
        dotted = f"{section}.{key}" if section else key
        if key in table:
            out[key] = check(f"{source}: {dotted}", s, table[key])
        elif s.default is REQUIRED:
            unit = f" [{s.unit}]" if s.unit else ""
            raise SchemaError(f"{source}: {dotted} is missing: expected {s.expected()}{unit}")
        elif fill:
            out[key] = s.default
    return out


def spec_of(f: dataclasses.Field) -> Spec:
    """The :class:`Spec` a dataclass field carries in ``metadata["spec"]``."""
    return f.metadata["spec"]


def field(spec: Spec, **kw) -> Any:
    """A dataclass field with ``spec`` attached and its default (``REQUIRED``: none)."""
    default = {} if spec.default is REQUIRED else {"default": spec.default}
    return dataclasses.field(metadata={"spec": spec}, **default, **kw)


def specs(cls) -> dict[str, Spec]:
    """``{name: Spec}`` of a dataclass whose fields were made with :func:`field`."""
    return {f.name: spec_of(f) for f in dataclasses.fields(cls) if "spec" in f.metadata}


def defaults_of(cls) -> dict[str, Any]:
    """The default of every spec'd field of ``cls``."""
    return {k: s.default for k, s in specs(cls).items()}


def parse_into(cls, source: str, section: str, table, **fixed):
    """A ``cls`` (frozen dataclass) from ``table``; ``fixed`` fills fields the table does not hold."""
    return cls(**parse(source, section, table, specs(cls)), **fixed)


def describe(specs_: dict[str, Spec]) -> str:
    """One line per key (``key = default  # expected [unit]: help``), for docs and comments."""
    lines = []
    for k, s in specs_.items():
        d = "(required)" if s.default is REQUIRED else repr(s.default)
        unit = f" [{s.unit}]" if s.unit else ""
        lines.append(f"{k} = {d}  # {s.expected()}{unit}" + (f": {s.help}" if s.help else ""))
    return "\n".join(lines)
