"""Reader for ISO-MME (ISO/TS 13499) crash-test data: a ``.mme`` test file and its channel files.

Layout (ISO/TS 13499 "Road vehicles — multimedia data exchange format for impact tests")::

    <TEST>/<TEST>.mme              test description, one ``Key name   :value`` per line
    <TEST>/Channel/<TEST>.chn      channel list: ``Number of channels :n``,
                                   ``Name of channel 001 :<16-char code> / <name>`` ...
    <TEST>/Channel/<TEST>.001 ...  one file per channel: header lines ``Key :value``
                                   (``Channel code``, ``Unit``, ``Time of first sample`` [s],
                                   ``Sampling interval`` [s], ``Number of samples``,
                                   ``Channel frequency class``, ...), then one value per line

The 16-character channel code reads (positions 1-16): test object (1), position (2), main location
(3-6, e.g. ``HEAD``, ``NECK``, ``THSP`` thoracic spine, ``SLED``), fine locations 1-3 (7-12,
e.g. ``UP`` upper), physical dimension (13-14: ``AC`` acceleration, ``AV`` angular velocity,
``AA`` angular acceleration, ``AN`` angle, ``DS`` displacement, ``VE`` velocity, ``FO`` force,
``MO`` moment), direction (15: ``X``, ``Y``, ``Z``, ``R`` resultant, ``0`` none) and filter class
(16: ``A`` CFC 1000, ``B`` CFC 600, ``C`` CFC 180, ``D`` CFC 60, ``0`` unfiltered, ``X`` other).
The ``Channel frequency class`` header line, where present, wins over the code's letter.

Values are returned in the file's unit (``Channel.unit``) and the SAE J211 / ISO 6487 axes of the
test (x forward, y right, z down): converting to SI and to the model frame (z up) is the job of the
experiment file, which declares the sign (:mod:`neckjax.experiments.files`). Errors name the file
and the line.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

__all__ = ["CFC_LETTERS", "DIMENSIONS", "Channel", "MMETest", "parse_code", "read_channel",
           "read_mme"]

DIMENSIONS = {"AC": "acceleration", "AV": "angular velocity", "AA": "angular acceleration",
              "AN": "angle", "DS": "displacement", "VE": "velocity", "FO": "force", "MO": "moment"}
CFC_LETTERS = {"A": 1000, "B": 600, "C": 180, "D": 60, "0": None}
#: ISO-MME dimension -> experiment-file quantity
QUANTITY = {"AC": "acceleration", "AN": "angle", "DS": "length", "FO": "force", "MO": "moment"}


@dataclasses.dataclass(frozen=True)
class Channel:
    """One channel: time ``t`` [s], values ``y`` in ``unit`` (the file's), and its metadata."""

    number: int
    code: str
    name: str
    unit: str
    t: np.ndarray
    y: np.ndarray
    cfc: int | None  #: SAE J211 / ISO 6487 channel frequency class (None: unfiltered/unknown)
    dimension: str  #: two-letter physical dimension (``AC``, ``AN``, ...)
    direction: str
    header: dict
    source: str

    @property
    def quantity(self) -> str | None:
        """The experiment-file quantity of the physical dimension (None if not one of them)."""
        return QUANTITY.get(self.dimension)


@dataclasses.dataclass(frozen=True)
class MMETest:
    """A test: the ``.mme`` description and its channels."""

    info: dict
    channels: tuple[Channel, ...]
    source: str

    def channel(self, key: str) -> Channel:
        """A channel by its 16-character code (``?`` matches any character) or its name
        (case-insensitive); KeyError listing the channels otherwise."""
        k = key.strip().upper()
        if len(k) == 16:
            pat = re.compile(k.replace("?", ".") + r"\Z")
            hits = [c for c in self.channels if pat.match(c.code.upper())]
        else:
            hits = [c for c in self.channels if c.name.strip().upper() == k]
        if len(hits) == 1:
            return hits[0]
        listing = ", ".join(f"{c.code} ({c.name})" for c in self.channels)
        what = "several channels match" if hits else "no channel"
        raise KeyError(f"{self.source}: {what} {key!r}; channels: {listing}")


def parse_code(code: str, where: str = "channel code") -> dict:
    """Split a 16-character ISO-MME channel code into its fields (ValueError if malformed)."""
    c = code.strip()
    if not re.fullmatch(r"[A-Za-z0-9?]{16}", c):
        raise ValueError(f"{where}: {code!r} is not a 16-character ISO-MME channel code")
    c = c.upper()
    return {"test_object": c[0], "position": c[1], "main_location": c[2:6],
            "fine_location": (c[6:8], c[8:10], c[10:12]), "dimension": c[12:14],
            "direction": c[14], "filter": c[15]}


def _key_values(lines, path):
    """``{key: value}`` of ``Key :value`` lines, and the index of the first line that is not one."""
    out, i = {}, 0
    for i, line in enumerate(lines):
        if ":" not in line:
            return out, i
        k, _, v = line.partition(":")
        k = k.strip()
        if not k or re.fullmatch(r"[-+0-9.eE ]+", k):  # a data line (no key) ends the header
            return out, i
        out[k] = v.strip()
    return out, len(lines)


def _float(v, path, key):
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: header {key!r}: expected a number, got {v!r}") from None


def read_channel(path: str | Path, number: int = 0) -> Channel:
    """Read one ISO-MME channel file (``<TEST>.001`` ...)."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="latin-1").splitlines()
    except FileNotFoundError:
        raise FileNotFoundError(f"ISO-MME channel file not found: {path}") from None
    head, start = _key_values(lines, path)
    for k in ("Channel code", "Unit", "Sampling interval", "Number of samples"):
        if k not in head:
            raise ValueError(f"{path}: header line {k!r} missing (ISO/TS 13499 channel file)")
    code = head["Channel code"]
    parts = parse_code(code, f"{path}: 'Channel code'")
    dt = _float(head["Sampling interval"], path, "Sampling interval")
    n = int(_float(head["Number of samples"], path, "Number of samples"))
    t0 = _float(head.get("Time of first sample", "0"), path, "Time of first sample")
    if dt <= 0:
        raise ValueError(f"{path}: 'Sampling interval' must be > 0 s, got {dt}")
    vals = []
    for j, line in enumerate(lines[start:], start + 1):
        s = line.strip()
        if not s:
            continue
        try:
            vals.append(float(s))
        except ValueError:
            raise ValueError(f"{path}, line {j}: expected a number, got {s!r}") from None
    if len(vals) != n:
        raise ValueError(f"{path}: 'Number of samples' says {n}, the file holds {len(vals)} values")
    cfc_txt = head.get("Channel frequency class", "").strip()
    if cfc_txt and cfc_txt.upper() not in ("NOVALUE", "0"):
        cfc = int(_float(cfc_txt, path, "Channel frequency class"))
    else:
        cfc = CFC_LETTERS.get(parts["filter"])
    unit = head["Unit"].replace("**", "^").strip()
    return Channel(number, code.strip().upper(), head.get("Name of the channel", "").strip(), unit,
                   t0 + dt * np.arange(n), np.asarray(vals, float), cfc, parts["dimension"],
                   parts["direction"], head, str(path))


def read_mme(path: str | Path) -> MMETest:
    """Read an ISO-MME test: ``path`` is the ``.mme`` file or the test folder holding it."""
    path = Path(path)
    if path.is_dir():
        mmes = sorted(path.glob("*.mme")) + sorted(path.glob("*.MME"))
        if len(mmes) != 1:
            raise ValueError(f"{path}: expected one .mme file in the test folder, found "
                             f"{[m.name for m in mmes]}")
        path = mmes[0]
    if not path.is_file():
        raise FileNotFoundError(f"ISO-MME test file not found: {path}")
    info, _ = _key_values(path.read_text(encoding="latin-1").splitlines(), path)
    chdirs = [d for d in path.parent.iterdir() if d.is_dir() and d.name.lower() == "channel"]
    if not chdirs:
        raise ValueError(f"{path}: no Channel/ folder beside the .mme file")
    chdir = chdirs[0]
    chn = [f for f in chdir.iterdir() if f.suffix.lower() == ".chn"]
    if len(chn) != 1:
        raise ValueError(f"{chdir}: expected one .chn channel list, found {[f.name for f in chn]}")
    lst, _ = _key_values(chn[0].read_text(encoding="latin-1").splitlines(), chn[0])
    if "Number of channels" not in lst:
        raise ValueError(f"{chn[0]}: 'Number of channels' missing")
    n = int(_float(lst["Number of channels"], chn[0], "Number of channels"))
    channels = []
    for i in range(1, n + 1):
        f = chdir / f"{chn[0].stem}.{i:03d}"
        ch = read_channel(f, i)
        listed = lst.get(f"Name of channel {i:03d}", "")
        if listed and listed.split("/")[0].strip().upper() != ch.code:
            raise ValueError(f"{chn[0]}: channel {i:03d} is listed as {listed.split('/')[0]!r} "
                             f"but {f.name} holds {ch.code!r}")
        channels.append(ch)
    return MMETest(info, tuple(channels), str(path))
