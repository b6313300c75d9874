"""Readers that turn files into typed neckjax objects (NumPy is allowed here; SI out).

Sub-modules: ``lsdyna`` (keyword load curves), ``pulse_csv`` (pulse CSVs with units in the header),
``datasets`` (registry and fetching of the public experimental data), ``arcgen`` (ARCGen .mat
files), ``safer`` (SAFER semicolon CSVs with corridor polygons), ``fsu`` (moment-angle tables).
They are imported on use, so ``import neckjax.io`` stays cheap. Readers return
:class:`~neckjax.simulation.pulse.Pulse` objects; ``neckjax.simulation.pulse`` imports no reader (no import circle).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from neckjax.simulation.pulse import Pulse

__all__ = ["read_pulse"]


def read_pulse(path: str | Path, *, shift_time: bool = False, force: bool = False,
               notes: list | None = None, **units) -> Pulse:
    """Read a pulse file: ``.csv`` (units in the header) or LS-DYNA ``.key``/``.k``/``.dyn``.

    For keyword files, which carry no units, pass ``time_unit`` and ``accel_unit`` (and optionally
    ``curve``), see :func:`neckjax.io.lsdyna.read_key_pulse`.

    Two rules keep a file from giving a silently wrong answer (each raises :class:`PulseFileError`,
    a ``ValueError`` naming the file and column):

    * **Start at t = 0.** The model starts at rest at t = 0, so a record whose first sample is not
      at 0 (within :data:`T0_TOLERANCE`) is refused: starting later would hold the first value and
      let the solver step over the pulse, starting earlier would drop the samples before 0. A
      record that starts before 0 but is at rest (zero acceleration, constant rotation) until
      t = 0, as LS-DYNA curves often are (a leading point at −500 ms), loses nothing and is
      accepted. With ``shift_time=True`` the record is shifted so that its first sample is t = 0
      (output times then count from that sample) and a note is appended to ``notes``.
    * After a stretch of rest before the motion starts, the first :data:`ONSET_KINKS` samples of the
      motion become kinks (``Pulse.kinks``: steps end on them), so that the step-size control,
      which sees no error at rest and grows the step, cannot step over the pulse.
    * **Plausible units** (:func:`implausible`: duration, sample spacing, peak acceleration and
      rotation). ``force=True`` runs an implausible file anyway; the messages go to ``notes``.
    """
    import numpy as np

    from neckjax.simulation.pulse import (
        ONSET_KINKS, T0_TOLERANCE, Pulse, PulseFileError, at_rest_until, implausible, rest_end,
    )  # fmt: skip

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"pulse file not found: {path}")
    if path.is_dir():
        raise ValueError(f"pulse file {path}: is a folder; expected a .csv or .key file")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        from neckjax.io.pulse_csv import column_names, read_pulse_csv

        if units:
            raise ValueError(f"{path}: CSV pulses carry their units in the header; got {sorted(units)}")
        pulse = read_pulse_csv(path)
        names = column_names(path)
        columns = {q: names[q] for q in ("t", "ax", "az") if q in names}
        if "theta_t1" in names:
            columns["theta"] = names["theta_t1"]
    elif suffix in (".key", ".k", ".dyn"):
        from neckjax.io.lsdyna import read_key_pulse

        missing = [f for f, k in (("--pulse-time-unit (s, ms, us)", "time_unit"),
                                  ("--pulse-accel-unit (m/s^2, g, mm/ms^2, mm/s^2)", "accel_unit"))
                   if not units.get(k)]
        if missing:
            raise ValueError(f"{path}: LS-DYNA keyword files carry no units; pass "
                             + " and ".join(missing) + " (library: time_unit=, accel_unit=)")
        from neckjax.io import units as unit_tables

        for flag, key, table, what in (("--pulse-time-unit", "time_unit", unit_tables.TIME, "time"),
                                       ("--pulse-accel-unit", "accel_unit", unit_tables.ACCEL,
                                        "acceleration")):
            try:
                unit_tables.factor(table, units[key], what)
            except ValueError as err:
                raise ValueError(f"{path}: {flag} (library: {key}=): {err}") from None
        pulse = read_key_pulse(path, **units)
        d = units.get("direction", "x").strip().lower().lstrip("+-")
        columns = {"t": f"abscissa (time, {units['time_unit']})",
                   f"a{d}": f"ordinate (acceleration, {units['accel_unit']})"}
    else:
        raise ValueError(f"{path}: unsupported pulse file type '{suffix}' (expected .csv or .key)")
    smp = pulse.samples()
    t0 = float(smp["t"][0])
    if t0 < -T0_TOLERANCE and at_rest_until(smp, 0.0):
        t0 = 0.0  # LS-DYNA habit: a leading point at rest before 0; the model's rest state is exact
    if abs(t0) > T0_TOLERANCE:
        col = columns["t"]
        if not shift_time:
            why = (f"it would hold the first value from 0 to {t0:g} s and could step over the "
                   "pulse" if t0 > 0 else f"the samples before t = 0 ({int(np.sum(smp['t'] < 0))} of "
                   f"them, not at rest) would be dropped")
            raise PulseFileError(
                f"{path}: column {col!r}: the first sample is at t = {t0:g} s, not 0; the model starts "
                f"at rest at t = 0, so {why}. Shift the times so that the record starts at 0, or "
                "pass --shift-pulse (library: shift_time=True) to do it here")
        if notes is not None:
            notes.append(f"{path}: time shifted by {-t0:+g} s so that the first sample (t = {t0:g} s "
                         "in the file) is t = 0; output times count from it")
        smp = {**smp, "t": smp["t"] - t0}
    # Motion onset after a stretch of rest: the step-size control sees no error while at rest and
    # grows the step, so the next step could jump over a short pulse. The first samples of the
    # motion become kinks (they are slope discontinuities of the linear interpolation anyway):
    # steps end on each of them, so the first steps of the motion are one sample spacing long.
    onset = rest_end(smp)
    if pulse.t[0] != smp["t"][0] or onset > 0.0:
        tt = smp["t"]
        kinks = tt[(tt >= onset) & (tt > 0.0)][:ONSET_KINKS] if onset > 0.0 else None
        pulse = Pulse.from_arrays(tt, smp["ax"], smp["az"],
                                  smp["theta"] if pulse.has_rotation else None,
                                  name=pulse.name, source=str(path), kinks=kinks)
        smp = pulse.samples()
    check = {"t": smp["t"], "ax": smp["ax"], "az": smp["az"]}
    check = {k: v for k, v in check.items() if k == "t" or k in columns}
    if pulse.has_rotation:
        check["theta"] = smp["theta"]
    problems = implausible(check, columns, f"{path}: ")
    if problems and not force:
        raise PulseFileError("; ".join(problems)
                             + " (pass --force, library: force=True, to run it anyway)")
    if notes is not None:
        notes.extend(f"warning: {m} (running anyway: --force)" for m in problems)
    return pulse
