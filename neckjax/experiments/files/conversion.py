"""Units, signs and frames of experiment data: file units to SI, plotted units, and the frame each
:class:`~neckjax.simulation.simulate.Response` field is expressed in.

A source declares its time unit and value unit (factors to SI from :mod:`neckjax.io.units`), a sign
(+1/-1: file axis -> model axis) and a frame. A target field relative to T1 (``head_x``/``head_z``)
also accepts ``frame = "sled"`` data, and ``head_rot_t1`` ``frame = "lab"`` data, each with the T1
curve subtracted (:mod:`.channels`).
"""

from __future__ import annotations

import math

from neckjax.io import units

DEG = math.pi / 180.0

#: Response field -> (quantity, frame the field is expressed in)
FIELDS = {
    "head_x": ("length", "T1"), "head_z": ("length", "T1"),
    "head_x_t1": ("length", "T1 axes"), "head_z_t1": ("length", "T1 axes"),
    "head_rot": ("angle", "lab"), "head_rot_t1": ("angle", "T1"), "t1_rot": ("angle", "lab"),
    "phi": ("angle", "joint"), "oc_fx": ("force", "head"), "oc_fz": ("force", "head"),
    "oc_my": ("moment", "head"),
}  # fmt: skip
#: quantity -> table of its units (name -> factor to SI)
TABLES = {"time": units.TIME, "acceleration": units.ACCEL, "angle": units.ANGLE,
          "length": units.LENGTH, "force": units.FORCE, "moment": units.MOMENT}  # fmt: skip
#: plotted unit -> factor SI -> plotted
PLOT = {"deg": 1 / DEG, "rad": 1.0, "mm": 1e3, "m": 1.0, "N m": 1.0, "N": 1.0, "kN": 1e-3,
        "g": 1 / units.G0, "m/s^2": 1.0}  # fmt: skip
#: quantity of a target field -> the SI unit its values are stored in
SI_UNIT = {"length": "m", "angle": "rad", "force": "N", "moment": "N*m"}


def factor(quantity: str, unit: str) -> float:
    """Factor from ``unit`` to SI for a ``quantity`` of :data:`TABLES` (``ValueError`` if
    unknown)."""
    return units.factor(TABLES[quantity], unit, quantity)


def frames_for(field: str) -> tuple[str, ...]:
    """Frames a target source of ``field`` may declare: the field's own frame, and for the fields
    relative to T1 the sled (displacements) or the lab (rotation) with T1 subtracted."""
    quantity, model_frame = FIELDS[field]
    if model_frame == "T1":
        return (model_frame, "sled") if quantity == "length" else (model_frame, "lab")
    return (model_frame,)
