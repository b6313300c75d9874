"""The published thresholds the injury criteria divide by: Nij / Nkm intercepts and the IV-NIC
physiological ranges, read from the shipped tables ``data/nij_intercepts.csv`` and
``data/iv_nic_ranges.csv`` (each row with its citation; ``neckjax/_data`` in a wheel).
:mod:`neckjax.metrics.injury` re-exports every public name here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

_DEG = math.pi / 180.0


class NijIntercepts(NamedTuple):
    """Critical intercepts (positive magnitudes) of an Nij-type criterion [N, N, N·m, N·m]."""

    tension: float  # [N]  Fz > 0   (Nkm: anterior shear, Fx > 0)
    compression: float  # [N]  Fz < 0   (Nkm: posterior shear, Fx < 0)
    flexion: float  # [N m] My > 0
    extension: float  # [N m] My < 0


def _data_rows(name: str) -> list[dict[str, str]]:
    """Rows of the shipped table ``data/<name>`` (CSV, ``#`` lines are its citations)."""
    import csv

    from neckjax.core.resources import shipped_dir

    d = shipped_dir("data")
    path = None if d is None else d / name
    if path is None or not path.is_file():
        raise FileNotFoundError(f"data/{name} not found (an installation without neckjax/_data?)")
    lines = path.read_text(encoding="utf-8").splitlines()
    return list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))


def _intercept_table() -> dict[str, NijIntercepts]:
    """``data/nij_intercepts.csv`` (with citations; ``neckjax/_data`` in a wheel)."""
    return {r["name"]: NijIntercepts(float(r["tension_N"]), float(r["compression_N"]),
                                     float(r["flexion_Nm"]), float(r["extension_Nm"]))
            for r in _data_rows("nij_intercepts.csv")}


_TABLE = _intercept_table()
#: Intercepts used in the thesis (§6, after Eppinger et al. 1999): 4500 N, 310 / 125 N·m.
NIJ_THESIS = _TABLE["thesis"]
#: Hybrid III 50th percentile male, in-position, FMVSS No. 208 S6.6 (49 CFR 571.208, 2000 rule).
NIJ_HYBRID_III_50M = _TABLE["hybrid3-50m"]
#: Nkm intercepts, Schmitt et al. (2002): shear ±845 N, flexion 88.1 N·m, extension 47.5 N·m.
NKM_SCHMITT_2002 = _TABLE["nkm-schmitt2002"]

NIJ_INTERCEPTS = {"thesis": NIJ_THESIS, "hybrid3-50m": NIJ_HYBRID_III_50M}

#: Nij combinations in the order of :func:`quadrants`: (axial sign, moment sign).
NIJ_NAMES = ("NTE", "NTF", "NCE", "NCF")
#: Nkm combinations: flexion/extension x anterior/posterior shear.
NKM_NAMES = ("NEA", "NFA", "NEP", "NFP")


def _range_table() -> dict[tuple[str, str], tuple[tuple[float, ...], tuple[float, ...]]]:
    """``data/iv_nic_ranges.csv`` -> {(set, plane): (neg, pos)} [rad], joint order C7-T1 ... C0-C1.

    ``neg`` bounds phi < 0 (flexion), ``pos`` phi > 0 (extension). Frontal sets are made symmetric
    (the frontal model bends either way with the same law): both get the mean of the two sides.
    """
    from neckjax.model.params import JOINT_NAMES

    got: dict[tuple[str, str], dict[str, tuple[float, float]]] = {}
    for r in _data_rows("iv_nic_ranges.csv"):
        got.setdefault((r["set"], r["plane"]), {})[r["level"]] = (float(r["neg_deg"]),
                                                                   float(r["pos_deg"]))
    out = {}
    for key, levels in got.items():
        if set(levels) != set(JOINT_NAMES):
            raise ValueError(f"data/iv_nic_ranges.csv: set {key[0]!r} ({key[1]}) lacks levels "
                             f"{sorted(set(JOINT_NAMES) - set(levels))}")
        neg = [levels[j][0] * _DEG for j in JOINT_NAMES]
        pos = [levels[j][1] * _DEG for j in JOINT_NAMES]
        if key[1] == "frontal":
            neg = pos = [0.5 * (a + b) for a, b in zip(neg, pos)]
        out[key] = (tuple(neg), tuple(pos))
    return out


#: IV-NIC physiological ranges [rad], {(set, plane): (flexion / phi < 0, extension / phi > 0)},
#: joint order C7-T1 ... C0-C1 (``data/iv_nic_ranges.csv``, with citations).
IV_NIC_RANGES = _range_table()
#: the set IV-NIC uses by default in each plane
IV_NIC_DEFAULT_SET = {"sagittal": "panjabi2001-1Nm", "frontal": "thesis-4.4"}
#: sagittal default [rad]: Panjabi et al. (2001) at 1.0 N·m (C7-T1 = C6-C7)
IV_NIC_RANGE_FLEX, IV_NIC_RANGE_EXT = IV_NIC_RANGES[("panjabi2001-1Nm", "sagittal")]


def iv_nic_ranges(plane: str = "sagittal", name: str | None = None):
    """(flexion, extension) physiological ranges [rad], (8,) each, C7-T1 ... C0-C1, of the set
    ``name`` (default :data:`IV_NIC_DEFAULT_SET` of ``plane``)."""
    if plane not in IV_NIC_DEFAULT_SET:
        raise ValueError(f"plane must be 'sagittal' or 'frontal', got {plane!r}")
    key = (IV_NIC_DEFAULT_SET[plane] if name is None else name, plane)
    if key not in IV_NIC_RANGES:
        known = sorted(n for n, pl in IV_NIC_RANGES if pl == plane)
        raise ValueError(f"unknown IV-NIC range set {key[0]!r} for the {plane} plane; expected "
                         f"one of {known} (data/iv_nic_ranges.csv)")
    return IV_NIC_RANGES[key]


def check_intercepts(intercepts) -> NijIntercepts:
    """A :class:`NijIntercepts` from one, a 4-sequence, or a name of :data:`NIJ_INTERCEPTS`;
    ``ValueError`` for an unknown name or a value that is not > 0."""
    if isinstance(intercepts, str):
        try:
            return NIJ_INTERCEPTS[intercepts]
        except KeyError:
            raise ValueError(
                f"unknown intercept set {intercepts!r}; expected one of {sorted(NIJ_INTERCEPTS)}"
            ) from None
    intercepts = NijIntercepts(*intercepts)
    for name, v in intercepts._asdict().items():
        if not float(v) > 0:
            raise ValueError(f"intercept '{name}' must be > 0, got {v}")
    return intercepts
