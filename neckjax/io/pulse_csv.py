"""CSV reader for T1 pulses with the units in the header.

Layout: one header line of column names ``<quantity>_<unit>``, then one row per sample, commas
between fields. Lines starting with ``#`` (anywhere) are comments. Example::

    t_s,ax_m_s2,az_m_s2,theta_t1_rad
    0.000,0.0,0.0,0.0
    0.001,-3.1,0.2,0.0001

Quantities (model frame: x forward, z up, rotation + extension, see ``docs/api_contract.md``):

========== ======================================= ===================
quantity   meaning                                 units
========== ======================================= ===================
``t``      time (required, strictly increasing)    ``s``, ``ms``, ``us``
``ax``     T1 x acceleration, lab axes             ``m_s2``, ``mm_ms2``, ``mm_s2``, ``g``
``az``     T1 z acceleration, lab axes (optional)  same as ``ax``
``theta_t1`` T1 rotation, + extension (optional)   ``rad``, ``deg``
========== ======================================= ===================

``g`` is standard gravity, 9.80665 m/s². The unit may also be written in brackets, e.g. ``t [ms]``.
Every problem raises a ``ValueError`` that names the file and the field (and the line).
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

import numpy as np

from neckjax.io import units

__all__ = ["read_pulse_csv", "read_pulse_csv_arrays", "column_names", "MIN_ROWS"]

#: Minimum number of samples in a pulse file.
MIN_ROWS = 2

_QUANTITIES = {  # name -> unit table
    "theta_t1": (units.ANGLE, "angle"),
    "t": (units.TIME, "time"),
    "ax": (units.ACCEL, "acceleration"),
    "az": (units.ACCEL, "acceleration"),
}


def _parse_header_field(name: str, path: str) -> tuple[str, float]:
    raw = name.strip()
    m = re.fullmatch(r"(.+?)\s*[\[(]\s*([^\])]+?)\s*[\])]", raw)
    if m:
        qty, unit = m.group(1).strip().lower(), m.group(2)
    else:
        qty, unit = None, None
        for q in sorted(_QUANTITIES, key=len, reverse=True):
            if raw.lower() == q:
                raise ValueError(
                    f"{path}: column {raw!r} has no unit; write it as e.g. "
                    f"'{q}_{_example_unit(q)}' (units are required in the header)"
                )
            if raw.lower().startswith(q + "_"):
                qty, unit = q, raw[len(q) + 1 :]
                break
        if qty is None:
            raise ValueError(
                f"{path}: unknown column {raw!r}; expected t_<unit>, ax_<unit>, az_<unit>, "
                "theta_t1_<unit> (e.g. t_s, ax_m_s2, az_g, theta_t1_deg)"
            )
    if qty not in _QUANTITIES:
        raise ValueError(f"{path}: unknown column {raw!r} (quantity {qty!r})")
    table, what = _QUANTITIES[qty]
    try:
        f = units.factor(table, unit, what)
    except ValueError as err:
        raise ValueError(f"{path}: column {raw!r}: {err}") from None
    return qty, f


def _example_unit(q: str) -> str:
    return {"t": "s", "ax": "m_s2", "az": "m_s2", "theta_t1": "rad"}[q]


def read_pulse_csv_arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a pulse CSV into SI arrays ``{"t", "ax", "az", "theta_t1"}`` (absent ones omitted)."""
    path = Path(path)
    p = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(f"{p}: not a text CSV file ({err})") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.strip() == "" or line.lstrip().startswith("#"):
            continue
        rows.append((lineno, line))
    if not rows:
        raise ValueError(f"{p}: empty file (no header line)")
    header_line, header = rows[0]
    names = next(csv.reader(io.StringIO(header)))
    cols: dict[str, tuple[int, float, str]] = {}
    for j, name in enumerate(names):
        qty, f = _parse_header_field(name, p)
        if qty in cols:
            raise ValueError(f"{p}: quantity {qty!r} appears twice in the header ({name!r})")
        cols[qty] = (j, f, name.strip())
    if "t" not in cols:
        raise ValueError(f"{p}: no time column (t_s or t_ms) in the header")
    if "ax" not in cols and "az" not in cols:
        raise ValueError(f"{p}: no acceleration column (ax_<unit> and/or az_<unit>)")
    data = np.empty((len(rows) - 1, len(names)))
    for i, (lineno, line) in enumerate(rows[1:]):
        fields = next(csv.reader(io.StringIO(line)))
        if len(fields) != len(names):
            raise ValueError(
                f"{p}, line {lineno}: {len(fields)} fields but the header has {len(names)}"
            )
        for j, s in enumerate(fields):
            try:
                data[i, j] = float(s)
            except ValueError:
                raise ValueError(
                    f"{p}, line {lineno}, field {names[j].strip()!r}: malformed number {s!r}"
                ) from None
    if data.shape[0] < MIN_ROWS:
        raise ValueError(f"{p}: {data.shape[0]} data row(s); a pulse needs at least {MIN_ROWS}")
    out: dict[str, np.ndarray] = {}
    for qty, (j, f, name) in cols.items():
        col = data[:, j]
        bad = ~np.isfinite(col)
        if bad.any():
            lineno = rows[1 + int(np.argmax(bad))][0]
            raise ValueError(f"{p}, line {lineno}, field {name!r}: NaN or infinite value")
        out[qty] = col * f
    dt = np.diff(out["t"])
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        kind = "duplicate" if dt[k] == 0 else "unsorted"
        name = cols["t"][2]
        raise ValueError(
            f"{p}, line {rows[2 + k][0]}, field {name!r}: {kind} time "
            f"({data[k + 1, cols['t'][0]]:g} after {data[k, cols['t'][0]]:g}); "
            "times must be strictly increasing"
        )
    return out


def column_names(path: str | os.PathLike) -> dict[str, str]:
    """Header name of each quantity in a pulse CSV, e.g. ``{"t": "t_ms", "ax": "ax_g"}``."""
    p = str(path)
    for line in Path(path).read_text(encoding="utf-8-sig").splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            names = next(csv.reader(io.StringIO(line)))
            return {_parse_header_field(n, p)[0]: n.strip() for n in names}
    raise ValueError(f"{p}: empty file (no header line)")


def read_pulse_csv(path: str | os.PathLike, *, name: str | None = None):
    """Read a T1 pulse CSV (units in the header) into a :class:`neckjax.simulation.pulse.Pulse` (SI)."""
    arr = read_pulse_csv_arrays(path)
    from neckjax.simulation.pulse import Pulse

    n = arr["t"].shape[0]
    ax = arr.get("ax", np.zeros(n))
    return Pulse.from_arrays(
        arr["t"], ax, arr.get("az"), arr.get("theta_t1"),
        name=name or Path(path).stem, source=str(path),
    )
