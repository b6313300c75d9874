"""Static moment-angle tables of cervical functional spinal units (FSU).

* Nightingale et al. (2007) J Biomech 40:535-542, doi:10.1016/j.jbiomech.2006.02.015: O-C2, C4-C5,
  C6-C7 in flexion and extension, average (``A``) and upper/lower corridor (``U``/``L``), quasi-static
  pure moments to ±3.5 N·m. In the file flexion is positive and the extension values are negative.
* Panjabi et al. (2001) Spine 26:2692-2700: C0-C1 … C6-C7 in flexion-extension, lateral bending and
  axial rotation, to ±1 N·m, one curve per level running from +1 N·m to −1 N·m. The file does not
  state which sign is flexion; the flexion-extension curves are returned with the file's sign and
  ``convention="file"``.

Both are SAFER HBM semicolon CSVs (see :mod:`neckjax.io.safer`) with x = moment [N·m] and
y = rotation [deg] per pair. :class:`MomentAngle` holds moment [N·m] and angle [rad];
:meth:`MomentAngle.to_model` turns a flexion-positive table into the model's convention (+ extension,
``M(φ)`` with the sign of φ, ``docs/model.md`` §1).
"""

from __future__ import annotations

import dataclasses
import os
import re

import numpy as np

from neckjax.io.safer import read_safer_csv

__all__ = ["MomentAngle", "read_nightingale2007", "read_panjabi2001"]

_LEVEL = {"OC2": "O-C2", "C45": "C4-C5", "C67": "C6-C7"}
_STAT = {"A": "average", "U": "upper", "L": "lower"}


@dataclasses.dataclass(frozen=True)
class MomentAngle:
    """One moment-angle curve: moment [N·m] against rotation [rad]."""

    level: str  #: "C4-C5", "O-C2", "C0-C1", ...
    direction: str  #: "flexion", "extension", "flexion-extension", "lateral-bending", "axial-rotation"
    stat: str  #: "average", "upper", "lower" or "curve"
    moment: np.ndarray
    angle: np.ndarray
    convention: str  #: "flexion+" (file), "extension+" (model) or "file"
    source: str

    def to_model(self) -> "MomentAngle":
        """Same curve in the model's sagittal convention (+ extension for angle and moment)."""
        if self.convention == "extension+":
            return self
        if self.convention != "flexion+":
            raise ValueError(
                f"{self.source}: {self.level} {self.direction}: the file does not state the sign "
                "convention; cannot convert to the model frame"
            )
        return dataclasses.replace(self, moment=-self.moment, angle=-self.angle,
                                   convention="extension+")


def read_nightingale2007(path: str | os.PathLike) -> dict[tuple[str, str, str], MomentAngle]:
    """``{(level, "flexion"|"extension", stat): MomentAngle}`` (flexion +, as in the file)."""
    out = {}
    for key, s in read_safer_csv(path).items():
        m = re.fullmatch(r"(FLEX|EXT)/(OC2|C45|C67)([AUL])/R", key)
        if m is None:
            raise ValueError(f"{path}: unexpected column {key!r}; not the Nightingale 2007 layout")
        d = "flexion" if m.group(1) == "FLEX" else "extension"
        lv, st = _LEVEL[m.group(2)], _STAT[m.group(3)]
        out[(lv, d, st)] = MomentAngle(lv, d, st, s.x.copy(), np.deg2rad(s.y), "flexion+", str(path))
    return out


def read_panjabi2001(path: str | os.PathLike, direction: str) -> dict[str, MomentAngle]:
    """``{level: MomentAngle}`` for one Panjabi 2001 file (``direction`` names the test)."""
    direction = direction.replace("_", "-")
    if direction not in ("flexion-extension", "lateral-bending", "axial-rotation"):
        raise ValueError(f"unknown Panjabi 2001 direction {direction!r}")
    out = {}
    for key, s in read_safer_csv(path).items():
        m = re.fullmatch(r"C(\d)C(\d)/R", key)
        if m is None:
            raise ValueError(f"{path}: unexpected column {key!r}; not the Panjabi 2001 layout")
        lv = f"C{m.group(1)}-C{m.group(2)}"
        out[lv] = MomentAngle(lv, direction, "curve", s.x.copy(), np.deg2rad(s.y), "file", str(path))
    return out
