"""Guards against mislabelled experiment data: radians declared as degrees, and sled-relative
displacements declared relative to T1. Each raises an :class:`~.types.ExperimentFileError` naming
the data file, the channel and the expected unit or frame."""

from __future__ import annotations

import numpy as np

from neckjax.experiments.files.types import ExperimentFileError

#: below this peak, a history declared in degrees is taken for radians mislabelled [deg]
MIN_DEG_PEAK = 2.0
#: head CG reach from T1 in the thesis geometry: sum of the 8 link lengths, Table 3.1 [m]
HEAD_REACH = 0.2033


def check_plausible(y_file_units, quantity: str, unit: str, what: str, channel) -> None:
    """Reject values that cannot be in the declared unit/frame (ValueError naming file, channel
    and expected unit).

    * angle in ``deg`` whose whole history stays below :data:`MIN_DEG_PEAK` (2°) while it moves:
      a crash-test rotation that small is almost surely radians;
    * ``frame = "T1"`` displacements are checked in :func:`check_relative` (needs the frame).
    """
    y = np.asarray(y_file_units, float)
    if quantity == "angle" and str(unit).strip().lower() == "deg" and y.size:
        peak = float(np.nanmax(np.abs(y)))
        if 0.0 < peak < MIN_DEG_PEAK:
            raise ExperimentFileError(
                f"{what}: channel {channel}: declared unit 'deg' but the whole history stays "
                f"within ±{peak:.3g} (< {MIN_DEG_PEAK}°): these look like radians. Expected unit "
                f"'deg' for degrees; declare unit = 'rad' if the file holds radians.")


def check_relative(t, y, what: str, channel) -> None:
    """A head displacement relative to T1 cannot exceed twice the head's reach from T1."""
    peak = float(np.nanmax(np.abs(y))) if np.size(y) else 0.0
    if peak > 2 * HEAD_REACH:
        raise ExperimentFileError(
            f"{what}: channel {channel}: declared frame 'T1' (head relative to T1) but it reaches "
            f"{peak:.3g} m, more than twice the head's reach from T1 (2 x {HEAD_REACH} m): this "
            "looks like a displacement relative to the sled. Declare frame = 'sled' and give "
            "the T1 displacement relative to the sled as `subtract` (expected unit: a length, "
            "e.g. 'mm').")
