"""LS-DYNA keyword reader for load curves (``*DEFINE_CURVE``, ``*DEFINE_CURVE_TITLE``).

Crash engineers keep sled and T1 pulses as LS-DYNA load curves. This module reads them without
LS-DYNA:

* fixed-width cards (card 1: eight 10-character fields ``LCID SIDR SFA SFO OFFA OFFO DATTYP LCINT``;
  point cards: two 20-character fields ``A1 O1``), the long format (``*KEYWORD LONG=Y`` or a
  keyword ending in ``+``: fields twice as wide), and comma-separated free format on any card;
* ``*DEFINE_CURVE_TITLE`` (a title line before card 1);
* scale and offset fields, applied as LS-DYNA does:
  ``abscissa = SFA · (A + OFFA)``, ``ordinate = SFO · (O + OFFO)``; ``SFA = 0`` / ``SFO = 0`` mean 1;
* ``*PARAMETER`` (``R``/``I``/``C`` type prefix in the first column of the name field, e.g.
  ``R Offsetc 0``) and ``&name`` / ``-&name`` references in numeric fields;
* comments (``$`` lines), ``*KEYWORD`` and ``*END`` (nothing after ``*END`` is read).

Other keywords are skipped. Keyword files carry no units: :func:`read_key_pulse` therefore requires
``time_unit`` and ``accel_unit`` (of the curve *as LS-DYNA evaluates it*, i.e. after SFA/SFO/OFFA/OFFO,
unless ``apply_scale=False``).

Example (the Stemper 2004 pulse, ms vs mm/ms²)::

    pulse = read_key_pulse("acceleration_pulse_1.8-nooff.key", time_unit="ms", accel_unit="mm/ms^2")

Reference: LS-DYNA Keyword User's Manual, Vol. I, ``*DEFINE_CURVE`` and ``*PARAMETER``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from neckjax.io import units

__all__ = ["Curve", "read_key_curves", "read_key_pulse"]


@dataclass(frozen=True)
class Curve:
    """One load curve as written in the file (raw points) with its scale and offset fields."""

    lcid: int
    a: np.ndarray  #: raw abscissa values as tabulated
    o: np.ndarray  #: raw ordinate values as tabulated
    title: str | None = None
    sidr: int = 0
    sfa: float = 1.0
    sfo: float = 1.0
    offa: float = 0.0
    offo: float = 0.0
    dattyp: int = 0
    source: str | None = None
    line: int = 0  #: 1-based line of the keyword in the file
    extra: dict = field(default_factory=dict)

    @property
    def x(self) -> np.ndarray:
        """Abscissa as LS-DYNA evaluates it: ``SFA · (A + OFFA)``."""
        return self.sfa * (self.a + self.offa)

    @property
    def y(self) -> np.ndarray:
        """Ordinate as LS-DYNA evaluates it: ``SFO · (O + OFFO)``."""
        return self.sfo * (self.o + self.offo)


_NUM_FORTRAN_D = re.compile(r"(?<=[0-9.])[dD](?=[+-]?[0-9])")


class _Parser:
    def __init__(self, text: str, source: str):
        self.source = source
        self.params: dict[str, float | str] = {}
        self.lines = text.splitlines()

    # -- errors ------------------------------------------------------------------------------
    def error(self, lineno: int, msg: str) -> ValueError:
        return ValueError(f"{self.source}, line {lineno}: {msg}")

    # -- field handling ----------------------------------------------------------------------
    @staticmethod
    def split(line: str, width: int, nfields: int) -> list[str]:
        if "," in line:
            parts = [p.strip() for p in line.split(",")]
        else:
            parts = [line[i * width : (i + 1) * width].strip() for i in range(nfields)]
            rest = line[nfields * width :].strip()
            if rest:
                parts.append(rest)  # too long for the card: reported by the caller
        return parts

    def number(self, s: str, lineno: int, what: str, default: float | None = None) -> float:
        s = s.strip()
        if s == "":
            if default is None:
                raise self.error(lineno, f"{what} is empty")
            return default
        sign = 1.0
        ref = s
        if ref.startswith("-&"):
            sign, ref = -1.0, ref[1:]
        if ref.startswith("&"):
            name = ref[1:].strip()
            val = self.lookup(name, lineno, what)
            return sign * val
        try:
            return float(_NUM_FORTRAN_D.sub("e", s))
        except ValueError:
            raise self.error(lineno, f"{what}: cannot read {s!r} as a number") from None

    def lookup(self, name: str, lineno: int, what: str) -> float:
        if name in self.params:
            val = self.params[name]
        else:
            low = {k.lower(): v for k, v in self.params.items()}
            if name.lower() not in low:
                raise self.error(
                    lineno,
                    f"{what} refers to &{name}, which no *PARAMETER above defines "
                    f"(defined: {sorted(self.params) or 'none'})",
                )
            val = low[name.lower()]
        if isinstance(val, str):
            raise self.error(lineno, f"{what} refers to &{name}, a character parameter")
        return float(val)

    # -- keyword blocks ----------------------------------------------------------------------
    def blocks(self):
        """Yield ``(keyword, keyword_lineno, [(lineno, data_line), ...])``."""
        kw, kw_line, data = None, 0, []
        for i, raw in enumerate(self.lines, start=1):
            line = raw.rstrip("\r\n")
            if line.startswith("$"):
                continue
            if line.startswith("*"):
                if kw is not None:
                    yield kw, kw_line, data
                kw, kw_line, data = line[1:].strip(), i, []
                if kw.upper().split()[0:1] == ["END"]:
                    return
                continue
            if kw is None:
                if line.strip():
                    raise self.error(i, "data line before the first keyword")
                continue
            data.append((i, line))
        if kw is not None:
            yield kw, kw_line, data

    def parse(self) -> list[Curve]:
        curves: list[Curve] = []
        long_format = False
        for kw, kw_line, data in self.blocks():
            name = kw.split()[0].upper() if kw.split() else ""
            if name == "KEYWORD":
                long_format = bool(re.search(r"LONG\s*=\s*Y", kw, re.IGNORECASE))
                continue
            if name.startswith("PARAMETER"):
                if name not in ("PARAMETER", "PARAMETER_LOCAL", "PARAMETER_GLOBAL"):
                    continue  # *PARAMETER_EXPRESSION etc. are not evaluated
                self.parse_parameter(data, long_format or kw.rstrip().endswith("+"))
                continue
            base = name.rstrip("+").rstrip("%")
            if base in ("DEFINE_CURVE", "DEFINE_CURVE_TITLE"):
                wide = long_format or kw.rstrip().endswith("+")
                curves.append(self.parse_curve(base, kw_line, data, wide))
        return curves

    def parse_parameter(self, data, wide: bool):
        w = 20 if wide else 10
        for lineno, line in data:
            if not line.strip():
                continue
            parts = self.split(line, w, 8)
            if "," in line:
                # free format may also separate the type letter: "R,name,value"
                merged, k = [], 0
                while k < len(parts):
                    if parts[k].upper() in ("R", "I", "C") and k + 1 < len(parts):
                        merged.append(f"{parts[k]} {parts[k + 1]}")
                        k += 2
                    else:
                        merged.append(parts[k])
                        k += 1
                parts = merged
            if len(parts) % 2:
                parts.append("")
            for k in range(0, len(parts), 2):
                prm, val = parts[k], parts[k + 1]
                if not prm:
                    continue
                m = re.fullmatch(r"([RIC])\s+(\S+)", prm, re.IGNORECASE)
                if m is None:
                    # a name without type prefix is taken as real
                    kind, pname = "R", prm
                else:
                    kind, pname = m.group(1).upper(), m.group(2)
                if kind == "C":
                    self.params[pname] = val
                else:
                    v = self.number(val, lineno, f"*PARAMETER {pname}")
                    self.params[pname] = float(int(v)) if kind == "I" else v

    def parse_curve(self, base: str, kw_line: int, data, wide: bool) -> Curve:
        lines = [(n, ln) for n, ln in data if ln.strip()]
        title = None
        if base == "DEFINE_CURVE_TITLE":
            if not data:
                raise self.error(kw_line, f"*{base} has no title line")
            title = data[0][1].strip()
            lines = [(n, ln) for n, ln in data[1:] if ln.strip()]
        if not lines:
            raise self.error(kw_line, f"*{base} has no card 1 (LCID SIDR SFA SFO OFFA OFFO ...)")
        w1, wp = (20, 40) if wide else (10, 20)
        n1, c1 = lines[0]
        f = self.split(c1, w1, 8)
        if len(f) > 8:
            raise self.error(n1, f"card 1 of *{base} has more than 8 fields")
        f += [""] * (8 - len(f))
        lcid_v = self.number(f[0], n1, "LCID")
        if lcid_v != int(lcid_v):
            raise self.error(n1, f"LCID must be an integer, got {f[0]!r}")
        sfa = self.number(f[2], n1, "SFA", 1.0) or 1.0
        sfo = self.number(f[3], n1, "SFO", 1.0) or 1.0
        offa = self.number(f[4], n1, "OFFA", 0.0)
        offo = self.number(f[5], n1, "OFFO", 0.0)
        a, o = [], []
        for n, ln in lines[1:]:
            p = self.split(ln, wp, 2)
            if len(p) > 2 or (len(p) == 2 and (p[0] == "" or p[1] == "")):
                raise self.error(n, f"a point card of *{base} needs exactly two values (A, O)")
            a.append(self.number(p[0], n, "abscissa"))
            o.append(self.number(p[1], n, "ordinate"))
        if len(a) < 2:
            raise self.error(kw_line, f"curve {int(lcid_v)} has {len(a)} point(s); need at least 2")
        return Curve(
            lcid=int(lcid_v), a=np.asarray(a), o=np.asarray(o), title=title,
            sidr=int(self.number(f[1], n1, "SIDR", 0.0)), sfa=sfa, sfo=sfo, offa=offa, offo=offo,
            dattyp=int(self.number(f[6], n1, "DATTYP", 0.0)), source=self.source, line=kw_line,
        )


def read_key_curves(path: str | os.PathLike) -> dict[int, Curve]:
    """Read every ``*DEFINE_CURVE`` / ``*DEFINE_CURVE_TITLE`` of a keyword file.

    Returns a dict ``lcid -> Curve`` in file order. Raises ``ValueError`` naming the file and line
    for malformed cards, unknown ``&parameters`` and duplicate curve ids.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    curves: dict[int, Curve] = {}
    for c in _Parser(text, str(path)).parse():
        if c.lcid in curves:
            raise ValueError(f"{path}, line {c.line}: curve id {c.lcid} is defined twice")
        curves[c.lcid] = c
    return curves


def read_key_pulse(path: str | os.PathLike, *, time_unit: str, accel_unit: str,
                   curve: int | str | None = None, direction: str = "x",
                   apply_scale: bool = True, duplicate_times: str = "mean",
                   name: str | None = None):
    """Read a T1 acceleration pulse from an LS-DYNA load curve into a :class:`neckjax.simulation.pulse.Pulse`.

    Parameters
    ----------
    path : path-like
        Keyword file (``.key``, ``.k``, ``.dyn``).
    time_unit : str
        Unit of the abscissa: ``"s"``, ``"ms"`` or ``"us"``. Required: keyword files carry no units.
    accel_unit : str
        Unit of the ordinate: ``"m/s^2"``, ``"mm/ms^2"`` (= 1000 m/s²), ``"mm/s^2"`` or ``"g"``
        (9.80665 m/s²).
    curve : int or str, optional
        Curve id (LCID) or title. Required when the file holds more than one curve.
    direction : {"x", "-x", "z", "-z"}
        Model axis the curve acts along (x forward, z up; ``"-x"`` flips the sign, as a ``-1``
        scale factor on ``*BOUNDARY_PRESCRIBED_MOTION`` would). The other component is zero.
    apply_scale : bool
        If True (default) the units refer to the curve after LS-DYNA's SFA/SFO/OFFA/OFFO;
        if False they refer to the raw tabulated numbers (the scale and offset fields are ignored).
    duplicate_times : {"mean", "error"}
        Digitised curves sometimes repeat an abscissa (the Kang 2018 pulse does, at 2.752 ms). A
        :class:`~neckjax.simulation.pulse.Pulse` needs strictly increasing times, so with ``"mean"`` (default)
        consecutive points with equal abscissa are merged into one point at the mean ordinate;
        ``"error"`` raises instead. A *decreasing* abscissa is always an error.

    Returns
    -------
    neckjax.simulation.pulse.Pulse
        Times in [s], accelerations in [m/s²], no T1 rotation.
    """
    curves = read_key_curves(path)
    if not curves:
        raise ValueError(f"{path}: no *DEFINE_CURVE or *DEFINE_CURVE_TITLE found")
    c = select_curve(curves, curve, path)
    ft = units.factor(units.TIME, time_unit, "time")
    fa = units.factor(units.ACCEL, accel_unit, "acceleration")
    x, y = (c.x, c.y) if apply_scale else (c.a, c.o)
    t, acc = merge_duplicates(x * ft, y * fa, duplicate_times, c, path)
    d = direction.strip().lower()
    if d not in ("x", "+x", "-x", "z", "+z", "-z"):
        raise ValueError(f"direction must be one of 'x', '-x', 'z', '-z', got {direction!r}")
    if d.startswith("-"):
        acc = -acc
    zeros = np.zeros_like(acc)
    ax, az = (acc, zeros) if d.endswith("x") else (zeros, acc)
    from neckjax.simulation.pulse import Pulse

    label = name or (c.title or f"{Path(path).stem}:{c.lcid}")
    return Pulse.from_arrays(t, ax, az, None, name=label, source=str(path))


def merge_duplicates(t, y, mode, c: Curve, path):
    """``(t, y)`` of curve ``c`` with repeated abscissae averaged (``mode="mean"``), else a
    ``ValueError`` naming ``path`` and the point; decreasing abscissae are always an error."""
    d = np.diff(t)
    if np.any(d < 0):
        i = int(np.flatnonzero(d < 0)[0])
        raise ValueError(
            f"{path}: curve {c.lcid}: abscissa decreases at point {i + 2} "
            f"({c.a[i + 1]:g} after {c.a[i]:g}); a pulse needs increasing times"
        )
    if not np.any(d == 0):
        return t, y
    if mode != "mean":
        i = int(np.flatnonzero(d == 0)[0])
        raise ValueError(
            f"{path}: curve {c.lcid}: abscissa {c.a[i]:g} repeats at point {i + 2}; "
            "pass duplicate_times='mean' to merge repeated points"
        )
    group = np.concatenate([[0], np.cumsum(d > 0)])
    n = group[-1] + 1
    counts = np.bincount(group, minlength=n)
    return np.bincount(group, t, n) / counts, np.bincount(group, y, n) / counts


def select_curve(curves: dict[int, Curve], curve, path) -> Curve:
    """The curve of ``curves`` (``*DEFINE_CURVE`` id -> curve) named by ``curve`` (an id or a
    title); the only curve when ``curve`` is None; a ``ValueError`` listing them otherwise."""
    if curve is None:
        if len(curves) > 1:
            listing = ", ".join(f"{k} ({c.title!r})" if c.title else str(k) for k, c in curves.items())
            raise ValueError(
                f"{path} holds {len(curves)} curves ({listing}); choose one with --pulse-curve ID "
                "(library: curve=<id or title>)"
            )
        return next(iter(curves.values()))
    if isinstance(curve, (int, np.integer)) or (isinstance(curve, str) and curve.strip().isdigit()):
        lcid = int(curve)
        if lcid not in curves:
            raise ValueError(f"{path}: no curve with id {lcid} (ids: {sorted(curves)})")
        return curves[lcid]
    hits = [c for c in curves.values() if c.title is not None and c.title.strip() == str(curve).strip()]
    if len(hits) != 1:
        raise ValueError(
            f"{path}: {'no' if not hits else 'several'} curve(s) titled {curve!r} "
            f"(titles: {[c.title for c in curves.values()]})"
        )
    return hits[0]
