"""Experiment files: a sled test defined in TOML, read into an :class:`Experiment`.

An experiment file names its data files and declares, for every channel, the **time unit, value
unit, sign and frame** (no defaults for these: a missing one is an error naming the file and key).
The shipped files ``experiments/*.toml`` (``nbdl15g``, ``stemper2004-1.8``, ``kang2018-frontal``,
``kang2018-lateral``) are the reference: ``experiments/nbdl15g.toml`` documents every key. Sketch::

    [experiment]                      # name, title, plane ("sagittal"/"frontal"), reference, notes
    window = [0.0, 0.2]               # [s] trusted window, or [0.0, "corridors"]
    [rating]
    until = "window"                  # or "1.2 x reference peak" (1.2 x time of |ref.| max)
    reference = "center"              # ISO/TS 18571 reference curve: the corridor centre
    [input]                           # T1 input: resample (dt), CFC filter, zero offset
    dt = 1e-4
    cfc = 60                          # SAE J211 class, "none", or "header" (ISO-MME channel's)
    zero_offset = "first"             # "first": subtract the first filtered sample; "none"
    ax = { file = "...", format = "...", time_unit = "ms", unit = "g", sign = 1, frame = "lab" }
    [[channels]]                      # targets: response field, corridor, subject curves
    name = "head_x"; response = "head_x"; plot_unit = "mm"
    corridor = { kind = "mean_sd", k = 1.0, source = { file = ..., unit = "mm", ... } }
    subjects = { source = { ... }, subtract = { ... }, grid = { ... } }

A **source** is one table: ``file`` (relative to the experiment file, or
``"dataset:<dataset>/<file>"`` for a registered public file fetched through
:mod:`neckjax.io.datasets`), ``format`` and its selector, ``time_unit``, ``unit``, ``sign`` (+1/-1:
file axis -> model axis) and ``frame``. Formats:

========== ============================================= =========================================
format     file                                          selector
========== ============================================= =========================================
csv        comma/semicolon CSV, one header row           ``time_column``, ``column`` (or ``columns``
                                                         for subject curves)
lsdyna     ``*DEFINE_CURVE[_TITLE]`` keyword file        ``curve`` (id or title), ``apply_scale``
arcgen     ARCGen ``responseCurves`` ``.mat``            (per-subject curves)
arcgen-avg ARCGen ``*_PointWiseAvg.mat``                 (mean and mean ± SD)
safer      SAFER validation CSV (x/y column pairs)       ``series`` (e.g. ``"HT1/angle"``)
isomme     ISO/TS 13499 ``.mme`` test + channel files    ``channel`` (ISO code or channel name);
                                                         units and CFC may come from the header
========== ============================================= =========================================

Frames: inputs are T1 accelerations/rotation in lab axes (``frame = "lab"``). Targets compare with a
:class:`~neckjax.simulation.simulate.Response` field; ``head_x``/``head_z`` are relative to T1, so a displacement
source declares ``frame = "T1"`` or ``frame = "sled"`` **with** a ``subtract`` source (the T1
displacement relative to the sled, same subjects); ``head_rot_t1`` likewise takes ``frame = "T1"``
or ``"lab"`` with the T1 rotation subtracted. **Guards** (:func:`check_plausible`) reject a
"degrees" angle whose whole history stays below 2° (radians mislabelled) and a T1-relative head
displacement larger than twice the head's reach from T1 (a sled-relative one mislabelled).

Pulse preparation (:func:`prepare_pulse`): samples outside ``[drop_before, drop_after]`` are
dropped, every input is interpolated onto the ``ax`` time base, then onto a uniform grid of step
``dt`` from 0 to ``min(last sample, t_end)``, SAE J211 CFC filtered
(:func:`neckjax.experiments.signal.cfc_filter`)
and, with ``zero_offset = "first"``, shifted so that the filtered input is exactly 0 at t = 0.

Model: PEtab (Schmiester et al. 2021, PLoS Comput Biol 17:e1008646) separates the model from
measurement tables with explicit units and observables; here one TOML file plays the measurement
and condition tables for one sled test.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from neckjax.io import units

if TYPE_CHECKING:
    from neckjax.experiments.corridor import Corridor

__all__ = ["Channel", "Experiment", "ExperimentFileError", "Source", "check_plausible",
           "load_experiment_file", "prepare_pulse"]

DEG = math.pi / 180.0

#: Response field -> (quantity, frame the field is expressed in)
FIELDS = {
    "head_x": ("length", "T1"), "head_z": ("length", "T1"),
    "head_x_t1": ("length", "T1 axes"), "head_z_t1": ("length", "T1 axes"),
    "head_rot": ("angle", "lab"), "head_rot_t1": ("angle", "T1"), "t1_rot": ("angle", "lab"),
    "phi": ("angle", "joint"), "oc_fx": ("force", "head"), "oc_fz": ("force", "head"),
    "oc_my": ("moment", "head"),
}
_TABLES = {"time": units.TIME, "acceleration": units.ACCEL, "angle": units.ANGLE,
           "length": units.LENGTH, "force": units.FORCE, "moment": units.MOMENT}
#: plotted unit -> factor SI -> plotted
_PLOT = {"deg": 1 / DEG, "rad": 1.0, "mm": 1e3, "m": 1.0, "N m": 1.0, "N": 1.0, "kN": 1e-3,
         "g": 1 / units.G0, "m/s^2": 1.0}
_SOURCE_KEYS = {"file", "format", "time_unit", "unit", "sign", "frame", "column", "columns",
                "time_column", "curve", "apply_scale", "series", "channel", "delimiter"}
FORMATS = ("csv", "lsdyna", "arcgen", "arcgen-avg", "safer", "isomme")


# ---- the experiment types (re-exported by neckjax.experiments.catalog) -------------------------------
@dataclasses.dataclass(frozen=True)
class Channel:
    """One target channel: a Response field (and column), its corridor and subject curves (SI)."""

    name: str
    label: str
    response: str  #: :class:`~neckjax.simulation.simulate.Response` attribute
    index: int | None  #: column of a 2-D field (e.g. ``phi``), else None
    corridor: Corridor
    subjects: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    subject_ids: tuple[str, ...] = ()
    unit: str = ""  #: SI unit of the values
    plot_scale: float = 1.0  #: SI -> plotted unit
    plot_unit: str = ""
    note: str = ""

    def model_curve(self, response) -> tuple[np.ndarray, np.ndarray]:
        """``(t [s], y [SI])`` of this channel from a simulated Response."""
        y = np.asarray(getattr(response, self.response))
        if self.index is not None:
            y = y[:, self.index]
        return np.asarray(response.t), y


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    dataset: str
    plane: str  #: "sagittal" or "frontal" (parameter set / model plane)
    pulse: object  #: neckjax.simulation.pulse.Pulse
    window: tuple[float, float]  #: [s]
    channels: dict[str, Channel]
    reference: str
    notes: str = ""
    #: rating window end rule: None = the window; F = until F x time of the reference's |peak|
    rating_until: float | None = None
    source: str = ""  #: the experiment file it was read from

    def channel(self, name: str) -> Channel:
        if name not in self.channels:
            raise KeyError(f"experiment {self.name!r} has no channel {name!r}; "
                           f"{list(self.channels)}")
        return self.channels[name]


class ExperimentFileError(ValueError):
    """An experiment file (or a data file it names) is invalid; the message names file and key."""


def _err(src, where, msg) -> ExperimentFileError:
    return ExperimentFileError(f"{src}: {where}: {msg}")


# ---- sources ------------------------------------------------------------------------------------
class Source:
    """A validated source table; :meth:`read` returns SI data in the model's sign."""

    def __init__(self, spec: dict, *, src: str, where: str, base: Path, quantity: str,
                 frames: tuple[str, ...], need_values: bool = True, guard_deg: bool = False):
        if not isinstance(spec, dict):
            raise _err(src, where, f"expected a source table {{file, format, ...}}, got {spec!r}")
        extra = set(spec) - _SOURCE_KEYS
        if extra:
            raise _err(src, f"{where}.{sorted(extra)[0]}",
                       f"unknown key; known: {sorted(_SOURCE_KEYS)}")
        self.src, self.where, self.base, self.quantity = src, where, base, quantity
        self.spec, self.guard_deg = spec, guard_deg
        for k in ("file", "format"):
            if k not in spec:
                raise _err(src, f"{where}.{k}", "missing (no default)")
        self.format = spec["format"]
        if self.format not in FORMATS:
            raise _err(src, f"{where}.format", f"unknown format {self.format!r}; one of {FORMATS}")
        iso = self.format == "isomme"
        required = ("time_unit", "unit", "sign", "frame") if need_values else ("time_unit",)
        for k in required:
            if k not in spec and not (iso and k in ("time_unit", "unit")):
                raise _err(src, f"{where}.{k}", "missing: declare it explicitly (no default)"
                           + (f"; expected a {quantity} unit, one of {sorted(_TABLES[quantity])}"
                              if k == "unit" else ""))
        if "time_unit" in spec:
            self.ft = self._factor("time", spec["time_unit"], "time_unit")
        if need_values:
            if "unit" in spec:
                self.fy = self._factor(quantity, spec["unit"], "unit")
            if spec["sign"] not in (1, -1):
                raise _err(src, f"{where}.sign", f"+1 or -1 (file axis -> model axis), got "
                           f"{spec['sign']!r}")
            self.sign = float(spec["sign"])
            if spec["frame"] not in frames:
                raise _err(src, f"{where}.frame", f"{spec['frame']!r} is not allowed here; one "
                           f"of {list(frames)}")
            self.frame = spec["frame"]

    def _factor(self, quantity, unit, key):
        try:
            return units.factor(_TABLES[quantity], unit, quantity)
        except ValueError:
            raise _err(self.src, f"{self.where}.{key}", f"unknown {quantity} unit {unit!r}; "
                       f"expected one of {sorted(_TABLES[quantity])}") from None

    @property
    def label(self) -> str:
        return f"{self.path_text} ({self.where})"

    @property
    def path_text(self) -> str:
        return str(self.spec["file"])

    def path(self) -> Path:
        f = str(self.spec["file"])
        if f.startswith("dataset:"):
            from neckjax.io import datasets

            ds, _, name = f[len("dataset:"):].partition("/")
            try:
                return datasets.fetch(ds, name)
            except KeyError as err:
                raise _err(self.src, f"{self.where}.file", str(err).strip("'\"")) from None
        p = Path(f)
        p = p if p.is_absolute() else self.base / p
        if not (p.is_file() or (self.format == "isomme" and p.is_dir())):
            raise _err(self.src, f"{self.where}.file", f"data file not found: {p}")
        return p

    # -- readers: raw (t [file unit], y [file unit]) -------------------------------------------
    def _raw_curves(self):
        """``(ids, [t], [y])`` in the file's units (several curves for per-subject files)."""
        fmt, s, path = self.format, self.spec, self.path()
        if fmt == "arcgen":
            from neckjax.io.arcgen import read_response_curves

            c = read_response_curves(path, t_scale=1.0, y_scale=1.0)
            return list(c.ids), list(c.t), list(c.y)
        if fmt == "arcgen-avg":  # the point-wise mean as one curve
            from neckjax.io.arcgen import read_pointwise_avg

            st = read_pointwise_avg(path, t_scale=1.0, y_scale=1.0)
            return ["mean"], [st.t], [st.mean]
        if fmt == "lsdyna":
            from neckjax.io import lsdyna

            curves = lsdyna.read_key_curves(path)
            if not curves:
                raise _err(self.src, f"{self.where}.file", f"{path}: no *DEFINE_CURVE found")
            c = lsdyna.select_curve(curves, s.get("curve"), path)
            if not isinstance(s.get("apply_scale"), bool):
                raise _err(self.src, f"{self.where}.apply_scale", "true (units refer to the curve "
                           "after SFA/SFO/OFFA/OFFO) or false (to the tabulated numbers): "
                           "declare it")
            x, y = (c.x, c.y) if s["apply_scale"] else (c.a, c.o)
            self._lsdyna_curve = (c, path)
            return [str(c.lcid)], [np.asarray(x, float)], [np.asarray(y, float)]
        if fmt == "safer":
            from neckjax.io.safer import read_safer_csv

            series = read_safer_csv(path)
            keys = s.get("series")
            if keys is None:
                raise _err(self.src, f"{self.where}.series", f"missing; series of {path}: "
                           f"{sorted(series)}")
            keys = [keys] if isinstance(keys, str) else list(keys)
            for k in keys:
                if k not in series:
                    raise _err(self.src, f"{self.where}.series", f"{path} has no series {k!r}; "
                               f"series: {sorted(series)}")
            return keys, [series[k].x for k in keys], [series[k].y for k in keys]
        if fmt == "csv":
            return self._csv(path)
        if fmt == "isomme":
            return self._isomme(path)
        raise _err(self.src, f"{self.where}.format", f"{fmt!r} cannot be read as curves")

    def _csv(self, path):
        import csv

        s = self.spec
        text = [ln for ln in path.read_text(encoding="utf-8-sig").splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")]
        if not text:
            raise _err(self.src, f"{self.where}.file", f"{path}: no header row")
        delim = s.get("delimiter") or (";" if text[0].count(";") > text[0].count(",") else ",")
        rows = list(csv.reader(text, delimiter=delim))
        head = [h.strip() for h in rows[0]]
        tcol = s.get("time_column")
        cols = s.get("columns", [s["column"]] if "column" in s else None)
        if tcol is None or cols is None:
            raise _err(self.src, f"{self.where}.{'time_column' if tcol is None else 'column'}",
                       f"missing; the header of {path} has {head}")
        idx = []
        for c in [tcol, *cols]:
            if c not in head:
                raise _err(self.src, f"{self.where}.column", f"{path} has no column {c!r}; "
                           f"header: {head}")
            idx.append(head.index(c))
        try:
            data = np.array([[float(r[i]) for i in idx] for r in rows[1:]], float)
        except (ValueError, IndexError) as err:
            raise _err(self.src, f"{self.where}.file", f"{path}: malformed row ({err})") from None
        if data.shape[0] < 2:
            raise _err(self.src, f"{self.where}.file", f"{path}: fewer than 2 rows")
        return list(cols), [data[:, 0]] * len(cols), [data[:, j + 1] for j in range(len(cols))]

    def _isomme(self, path):
        from neckjax.io.isomme import read_mme

        test = read_mme(path)
        key = self.spec.get("channel")
        if key is None:
            raise _err(self.src, f"{self.where}.channel", "missing: an ISO code or channel name")
        keys = [key] if isinstance(key, str) else list(key)
        ts, ys = [], []
        for k in keys:
            try:
                ch = test.channel(k)
            except KeyError as err:
                raise _err(self.src, f"{self.where}.channel", str(err).strip("'\"")) from None
            self._check_isomme_units(ch)
            ts.append(ch.t)  # s
            ys.append(ch.y)
            self.cfc = ch.cfc
        if self.spec.get("time_unit", "s") != "s":
            raise _err(self.src, f"{self.where}.time_unit", "ISO-MME times are in s (the header's "
                       "sampling interval); leave time_unit out or say 's'")
        self.ft = 1.0
        return keys, ts, ys

    def _check_isomme_units(self, ch):
        """ISO-MME headers carry the unit: it must be a unit of the expected quantity and agree
        with a declared ``unit``; the code's physical dimension must be that quantity."""
        if ch.quantity != self.quantity:
            raise _err(self.src, f"{self.where}.channel", f"channel {ch.code!r} of {ch.source} "
                       f"measures {ch.dimension} ({ch.quantity or 'another quantity'}), expected "
                       f"a {self.quantity}")
        try:
            f = units.factor(_TABLES[self.quantity], ch.unit, self.quantity)
        except ValueError:
            raise _err(self.src, f"{self.where}.channel", f"channel {ch.code!r} of {ch.source} "
                       f"is in {ch.unit!r}, not a {self.quantity} unit (expected one of "
                       f"{sorted(_TABLES[self.quantity])})") from None
        if "unit" in self.spec and not math.isclose(f, self.fy):
            raise _err(self.src, f"{self.where}.unit", f"declared {self.spec['unit']!r} but "
                       f"channel {ch.code!r} of {ch.source} is in {ch.unit!r}")
        self.fy = f
        self.header_unit = ch.unit

    def curves(self):
        """``(ids, [t [s]], [y [SI, model sign]])``, guarded by :func:`check_plausible`."""
        ids, ts, ys = self._raw_curves()
        out_t = [t * self.ft for t in ts]
        out_y = [y * self.fy for y in ys]
        if self.format == "lsdyna":  # digitised curves may repeat a time: merge (mean), in SI
            from neckjax.io.lsdyna import merge_duplicates

            c, path = self._lsdyna_curve
            out_t[0], out_y[0] = merge_duplicates(out_t[0], out_y[0], "mean", c, path)
        out_y = [self.sign * y for y in out_y]
        if self.guard_deg:
            for i, y in zip(ids, ys):
                unit = self.spec.get("unit", getattr(self, "header_unit", ""))
                check_plausible(y, self.quantity, unit, self.label, i)
        return ids, out_t, out_y

    def curve(self):
        ids, ts, ys = self.curves()
        if len(ids) != 1:
            raise _err(self.src, self.where, f"{self.path_text} holds {len(ids)} curves; "
                       "select one")
        return ts[0], ys[0]

    def stats(self):
        """ARCGen point-wise average: ``(t [s], mean, sd)`` in SI and the model sign."""
        if self.format != "arcgen-avg":
            raise _err(self.src, f"{self.where}.format", "a mean ± SD corridor from a file needs "
                       f"format = 'arcgen-avg', got {self.format!r}")
        from neckjax.io.arcgen import read_pointwise_avg

        path = self.path()
        if self.guard_deg:
            raw = read_pointwise_avg(path, t_scale=1.0, y_scale=1.0)
            check_plausible(raw.mean, self.quantity, self.spec["unit"], self.label, "mean")
        st = read_pointwise_avg(path, t_scale=self.ft, y_scale=self.sign * self.fy)
        return st

    def time(self):
        """The time base of the file [s] (a grid source)."""
        if self.format == "arcgen-avg":
            from neckjax.io.arcgen import read_pointwise_avg

            return read_pointwise_avg(self.path(), t_scale=self.ft).t
        ids, ts, _ = self._raw_curves()
        return ts[0] * self.ft


# ---- guards -------------------------------------------------------------------------------------
#: below this peak, a history declared in degrees is taken for radians mislabelled [deg]
MIN_DEG_PEAK = 2.0
#: head CG reach from T1 in the thesis geometry: sum of the 8 link lengths, Table 3.1 [m]
HEAD_REACH = 0.2033


def check_plausible(y_file_units, quantity: str, unit: str, what: str, channel) -> None:
    """Reject values that cannot be in the declared unit/frame (ValueError naming file, channel
    and expected unit).

    * angle in ``deg`` whose whole history stays below :data:`MIN_DEG_PEAK` (2°) while it moves:
      a crash-test rotation that small is almost surely radians;
    * ``frame = "T1"`` displacements are checked in :func:`_check_relative` (needs the frame).
    """
    y = np.asarray(y_file_units, float)
    if quantity == "angle" and str(unit).strip().lower() == "deg" and y.size:
        peak = float(np.nanmax(np.abs(y)))
        if 0.0 < peak < MIN_DEG_PEAK:
            raise ExperimentFileError(
                f"{what}: channel {channel}: declared unit 'deg' but the whole history stays "
                f"within ±{peak:.3g} (< {MIN_DEG_PEAK}°): these look like radians. Expected unit "
                f"'deg' for degrees; declare unit = 'rad' if the file holds radians.")


def _check_relative(t, y, what: str, channel) -> None:
    """A head displacement relative to T1 cannot exceed twice the head's reach from T1."""
    peak = float(np.nanmax(np.abs(y))) if np.size(y) else 0.0
    if peak > 2 * HEAD_REACH:
        raise ExperimentFileError(
            f"{what}: channel {channel}: declared frame 'T1' (head relative to T1) but it reaches "
            f"{peak:.3g} m, more than twice the head's reach from T1 (2 x {HEAD_REACH} m): this "
            "looks like a displacement relative to the sled. Declare frame = 'sled' and give "
            "the T1 displacement relative to the sled as `subtract` (expected unit: a length, "
            "e.g. 'mm').")


# ---- pulse --------------------------------------------------------------------------------------
def prepare_pulse(t, ax, az=None, theta=None, *, name, source, dt=1e-4, cfc=60,
                  zero_offset="first", t_end=None):
    """Resample onto a ``dt`` grid from 0 [s] up to ``min(t[-1], t_end)``, CFC filter, shift to 0
    at t = 0 (``zero_offset="first"``), and build a :class:`~neckjax.simulation.pulse.Pulse`."""
    from neckjax.simulation.pulse import Pulse
    from neckjax.experiments.signal import cfc_filter

    t = np.asarray(t, float)
    t_stop = t[-1] if t_end is None else min(t[-1], t_end)
    grid = np.arange(int(np.floor(t_stop / dt + 1e-9)) + 1) * dt

    def prep(y):
        if y is None:
            return None
        y = np.interp(grid, t, y)
        return y if cfc in (None, "none") else cfc_filter(y, cfc, dt=dt)

    ax_f, az_f, th_f = prep(ax), prep(az), prep(theta)
    if zero_offset == "first":  # the data start at rest: the filtered input is exactly 0 at t = 0
        for a in (ax_f, az_f, th_f):
            if a is not None:
                a -= a[0]
    return Pulse.from_arrays(grid, ax_f, az_f, th_f, name=name, source=source)


_INPUT_KEYS = {"dt", "cfc", "zero_offset", "drop_before", "drop_after", "t_end", "ax", "az",
               "theta"}


def _pulse(raw, src, base, name):
    inp = raw.get("input")
    if not isinstance(inp, dict):
        raise _err(src, "input", "missing [input] section (the T1 input pulse)")
    extra = set(inp) - _INPUT_KEYS
    if extra:
        raise _err(src, f"input.{sorted(extra)[0]}", f"unknown key; known: {sorted(_INPUT_KEYS)}")
    for k in ("dt", "cfc", "zero_offset", "ax"):
        if k not in inp:
            raise _err(src, f"input.{k}", "missing (no default)")
    dt = inp["dt"]
    if not isinstance(dt, (int, float)) or not 0 < dt <= 1e-2:
        raise _err(src, "input.dt", f"resampling step in s, 0 < dt <= 0.01, got {dt!r}")
    if inp["cfc"] not in (60, 180, 600, 1000, "none", "header"):
        raise _err(src, "input.cfc", f"SAE J211 class 60, 180, 600, 1000, 'none' or 'header' "
                   f"(ISO-MME: the class in the ax channel's header), got {inp['cfc']!r}")
    if inp["zero_offset"] not in ("first", "none"):
        raise _err(src, "input.zero_offset", f"'first' or 'none', got {inp['zero_offset']!r}")
    q = {"ax": "acceleration", "az": "acceleration", "theta": "angle"}
    srcs = {k: Source(inp[k], src=src, where=f"input.{k}", base=base, quantity=q[k],
                      frames=("lab",), guard_deg=k == "theta") for k in q if k in inp}
    t, ax = srcs["ax"].curve()
    lo, hi = inp.get("drop_before"), inp.get("drop_after")
    keep = np.ones(t.shape, bool)
    if lo is not None:
        keep &= t >= lo
    if hi is not None:
        keep &= t <= hi
    t0 = t
    t = t[keep]
    chans = {"ax": ax[keep]}
    for k in ("az", "theta"):
        if k in srcs:
            tk, yk = srcs[k].curve()
            chans[k] = np.interp(t0, tk, yk)[keep] if not (
                tk.shape == t0.shape and np.array_equal(tk, t0)) else yk[keep]
    if t.size < 2:
        raise _err(src, "input", "fewer than 2 samples left after drop_before/drop_after")
    cfc = inp["cfc"]
    if cfc == "header":
        cfc = getattr(srcs["ax"], "cfc", None)
        if cfc not in (60, 180, 600, 1000):
            raise _err(src, "input.cfc", f"'header' needs an ISO-MME ax channel whose header "
                       f"states CFC 60/180/600/1000; got {cfc!r}")
    return prepare_pulse(t, chans["ax"], chans.get("az"), chans.get("theta"), name=name,
                         source=str(srcs["ax"].path()), dt=float(dt), cfc=cfc,
                         zero_offset=inp["zero_offset"], t_end=inp.get("t_end"))


# ---- channels -----------------------------------------------------------------------------------
#: fields whose "deg" histories are guarded (head rotations reach tens of degrees in a sled test;
#: segmental angles can legitimately stay below 2 deg)
_GUARDED = {"head_rot", "head_rot_t1"}
_CHANNEL_KEYS = {"name", "label", "response", "index", "plot_unit", "note", "corridor", "subjects"}


def _grid(spec, src, where, base):
    if isinstance(spec, dict) and "dt" in spec:
        extra = set(spec) - {"dt", "t_end"}
        if extra or "t_end" not in spec:
            raise _err(src, where, "a grid is {dt = [s], t_end = [s]} or a source (its time base)")
        return np.arange(0.0, spec["t_end"] + 1e-12, spec["dt"])
    return Source(spec, src=src, where=where, base=base, quantity="time", frames=(),
                  need_values=False).time()


def _channel(c, i, src, base):
    from neckjax.experiments.corridor import Corridor

    where = f"channels[{i}]"
    if not isinstance(c, dict):
        raise _err(src, where, "expected a [[channels]] table")
    extra = set(c) - _CHANNEL_KEYS
    if extra:
        raise _err(src, f"{where}.{sorted(extra)[0]}",
                   f"unknown key; known: {sorted(_CHANNEL_KEYS)}")
    for k in ("name", "response", "corridor", "plot_unit"):
        if k not in c:
            raise _err(src, f"{where}.{k}", "missing")
    name, field = c["name"], c["response"]
    where = f"channels[{i}] ({name})"
    if field not in FIELDS:
        raise _err(src, f"{where}.response",
                   f"unknown Response field {field!r}; one of {sorted(FIELDS)}")
    quantity, model_frame = FIELDS[field]
    index = c.get("index")
    if (field == "phi") != (index is not None):
        raise _err(src, f"{where}.index", "phi needs the joint index 0-7 (0 = C7-T1); other "
                   "fields take none")
    if c["plot_unit"] not in _PLOT:
        raise _err(src, f"{where}.plot_unit", f"one of {sorted(_PLOT)}")
    frames = (model_frame, "sled") if model_frame == "T1" and quantity == "length" else (
        (model_frame, "lab") if model_frame == "T1" else (model_frame,))

    def source(spec, w):
        return Source(spec, src=src, where=f"{where}.{w}", base=base, quantity=quantity,
                      frames=frames, guard_deg=field in _GUARDED)

    def subtract_if_needed(s: Source, sub_spec, w, ids, ts, ys, grid):
        if s.frame == model_frame:
            if sub_spec is not None:
                raise _err(src, f"{where}.{w}.subtract", f"frame is already {model_frame!r}")
            return ids, ts, ys
        if sub_spec is None:
            raise _err(src, f"{where}.{w}.subtract", f"frame {s.frame!r} needs the T1 "
                       f"{quantity} to subtract (the model field is relative to T1)")
        if grid is None:
            raise _err(src, f"{where}.{w}.grid", "subtracting curves needs a common grid")
        sub = source(sub_spec, f"{w}.subtract")
        sids, sts, sys_ = sub.curves()
        # pair by subject id (ARCGen specId) when every id is there, else in the listed order
        if all(i in sids for i in ids):
            order = [sids.index(i) for i in ids]
        elif len(sids) == len(ids):
            order = list(range(len(ids)))
        else:
            raise _err(src, f"{where}.{w}.subtract", f"{len(sids)} curves {sids} in "
                       f"{sub.path_text} for {len(ids)} subjects {ids}: ids differ and so do "
                       "counts")
        out = []
        for k, t, y in zip(order, ts, ys):
            out.append(np.interp(grid, t, y) - np.interp(grid, sts[k], sys_[k]))
        return ids, [grid] * len(ids), out

    # subject curves
    subjects, subject_ids = (), ()
    sj = c.get("subjects")
    sub_curves = None
    if sj is not None:
        extra = set(sj) - {"source", "subtract", "grid", "ids"}
        if extra or "source" not in sj:
            raise _err(src, f"{where}.subjects", "a table {source, subtract?, grid?, ids?}")
        s = source(sj["source"], "subjects.source")
        ids, ts, ys = s.curves()
        grid = _grid(sj["grid"], src, f"{where}.subjects.grid", base) if "grid" in sj else None
        ids, ts, ys = subtract_if_needed(s, sj.get("subtract"), "subjects", ids, ts, ys, grid)
        if grid is not None and not (len(ts) and ts[0] is grid):
            ts, ys = [grid] * len(ids), [np.interp(grid, t, y) for t, y in zip(ts, ys)]
        if model_frame == "T1" and quantity == "length":
            for sid, t, y in zip(ids, ts, ys):
                _check_relative(t, y, s.label, sid)
        if "ids" in sj:  # display names of the subjects, in file order
            if len(sj["ids"]) != len(ids):
                raise _err(src, f"{where}.subjects.ids", f"{len(ids)} curves, {len(sj['ids'])} ids")
            ids = [str(x) for x in sj["ids"]]
        subjects, subject_ids = tuple(zip(ts, ys)), tuple(ids)
        sub_curves = (grid, ys)

    # corridor
    co = c["corridor"]
    kind = co.get("kind") if isinstance(co, dict) else None
    if kind == "mean_sd":
        k = co.get("k")
        if not isinstance(k, (int, float)) or k <= 0:
            raise _err(src, f"{where}.corridor.k", f"SD multiplier > 0, got {k!r}")
        if "source" in co:
            s = source(co["source"], "corridor.source")
            if s.frame != model_frame:
                raise _err(src, f"{where}.corridor.source.frame", f"a mean ± SD file must be in "
                           f"the model frame {model_frame!r}")
            st = s.stats()
            if model_frame == "T1" and quantity == "length":
                _check_relative(st.t, st.mean, s.label, "mean")
            corr = Corridor.from_mean_sd(st.t, st.mean, st.sd, k=float(k))
        else:
            if sub_curves is None or sub_curves[0] is None:
                raise _err(src, f"{where}.corridor", "mean_sd without a source is computed from "
                           "the subjects: they need a grid")
            y = np.stack(sub_curves[1])
            corr = Corridor.from_mean_sd(sub_curves[0], y.mean(0), y.std(0, ddof=1), k=float(k))
    elif kind == "polygon":
        s = source(co.get("source"), "corridor.source")
        t, y = s.curve()
        corr = Corridor.from_polygon(t, y)
    elif kind == "envelope":
        if sub_curves is None or sub_curves[0] is None:
            raise _err(src, f"{where}.corridor", "an envelope needs subjects on a grid")
        corr = Corridor.envelope(sub_curves[0], np.stack(sub_curves[1]))
    else:
        raise _err(src, f"{where}.corridor.kind",
                   f"'mean_sd', 'polygon' or 'envelope', got {kind!r}")
    unit = {"length": "m", "angle": "rad", "force": "N", "moment": "N*m"}[quantity]
    return Channel(name, c.get("label", name), field, index, corr, subjects, subject_ids, unit,
                   _PLOT[c["plot_unit"]], c["plot_unit"], c.get("note", ""))


# ---- file ---------------------------------------------------------------------------------------
_SECTIONS = {"experiment", "rating", "input", "channels"}
_EXP_KEYS = {"name", "title", "plane", "dataset", "reference", "notes", "window"}


def load_experiment_file(path: str | Path):
    """Read an experiment TOML file into an :class:`~neckjax.experiments.catalog.Experiment`."""
    from neckjax.core.resources import read_toml

    path = Path(path)
    raw = read_toml(path, "experiment file")
    from neckjax.core.resources import resolve_shipped

    path = resolve_shipped(path)
    src, base = str(path), path.parent
    extra = set(raw) - _SECTIONS
    if extra:
        raise _err(src, sorted(extra)[0], f"unknown section; known: {sorted(_SECTIONS)}")
    e = raw.get("experiment")
    if not isinstance(e, dict):
        raise _err(src, "experiment", "missing [experiment] section")
    extra = set(e) - _EXP_KEYS
    if extra:
        raise _err(src, f"experiment.{sorted(extra)[0]}",
                   f"unknown key; known: {sorted(_EXP_KEYS)}")
    for k in ("name", "plane", "window"):
        if k not in e:
            raise _err(src, f"experiment.{k}", "missing")
    if e["plane"] not in ("sagittal", "frontal"):
        raise _err(src, "experiment.plane", f"'sagittal' or 'frontal', got {e['plane']!r}")
    w = e["window"]
    if not (isinstance(w, list) and len(w) == 2 and isinstance(w[0], (int, float))
            and (w[1] == "corridors" or isinstance(w[1], (int, float)))):
        raise _err(src, "experiment.window", f"[t0, t1] in s or [t0, 'corridors'], got {w!r}")
    if isinstance(w[1], (int, float)) and not 0 <= w[0] < w[1] <= 2.0:
        raise _err(src, "experiment.window",
                   f"need 0 <= t0 < t1 <= 2 s (seconds, not ms), got {w!r}")
    rating = _rating(raw.get("rating", {}), src)
    chans_raw = raw.get("channels")
    if not isinstance(chans_raw, list) or not chans_raw:
        raise _err(src, "channels", "at least one [[channels]] entry is required")
    pulse = _pulse(raw, src, base, e["name"])
    chans = {}
    for i, c in enumerate(chans_raw):
        ch = _channel(c, i, src, base)
        if ch.name in chans:
            raise _err(src, f"channels[{i}].name", f"repeated channel {ch.name!r}")
        chans[ch.name] = ch
    t1 = w[1] if w[1] != "corridors" else min(c.corridor.t[-1] for c in chans.values())
    return Experiment(e["name"], e.get("title", e["name"]), e.get("dataset", ""), e["plane"],
                      pulse, (float(w[0]), float(t1)), chans, e.get("reference", ""),
                      e.get("notes", ""), rating_until=rating, source=src)


def _rating(r, src) -> float | None:
    """``until = "window"`` -> None; ``until = "F x reference peak"`` -> F."""
    if not isinstance(r, dict):
        raise _err(src, "rating", "expected a [rating] table")
    extra = set(r) - {"until", "reference"}
    if extra:
        raise _err(src, f"rating.{sorted(extra)[0]}", "unknown key; known: ['reference', 'until']")
    if r.get("reference", "center") != "center":
        raise _err(src, "rating.reference",
                   "only 'center' (the corridor centre curve) is supported")
    u = r.get("until", "window")
    if u == "window":
        return None
    parts = str(u).split()
    if len(parts) == 4 and parts[1] == "x" and parts[2:] == ["reference", "peak"]:
        try:
            f = float(parts[0])
        except ValueError:
            f = -1.0
        if f > 0:
            return f
    raise _err(src, "rating.until", f"'window' or 'F x reference peak' (e.g. '1.2 x reference "
               f"peak'), got {u!r}")


