"""The experiment-file loader: the TOML sections ``[experiment]``, ``[rating]``, ``[input]`` and
``[[channels]]`` checked key by key (errors name the file and the key) and read into an
:class:`~.types.Experiment`."""

from __future__ import annotations

from pathlib import Path

from neckjax.experiments.files.channels import read_channel
from neckjax.experiments.files.conditioning import read_input
from neckjax.core.schema import Spec
from neckjax.experiments.files.types import Experiment, check_table, checked, file_error

SECTIONS = {"experiment", "rating", "input", "channels"}
PLANE = Spec("choice", choices=("sagittal", "frontal"), help="parameter plane")
EXPERIMENT_KEYS = {"name", "title", "plane", "dataset", "reference", "notes", "window"}


def load_experiment_file(path: str | Path) -> Experiment:
    """Read an experiment TOML file into an :class:`~.types.Experiment`."""
    from neckjax.core.resources import read_toml, resolve_shipped

    path = Path(path)
    raw = read_toml(path, "experiment file")
    path = resolve_shipped(path)
    src, base = str(path), path.parent
    extra = set(raw) - SECTIONS
    if extra:
        raise file_error(src, sorted(extra)[0], f"unknown section; known: {sorted(SECTIONS)}")
    e = raw.get("experiment")
    check_table(src, "experiment", e, EXPERIMENT_KEYS, ("name", "plane", "window"),
                not_table="missing [experiment] section")
    checked(src, "experiment.plane", PLANE, e["plane"])
    w = e["window"]
    if not (isinstance(w, list) and len(w) == 2 and isinstance(w[0], (int, float))
            and (w[1] == "corridors" or isinstance(w[1], (int, float)))):
        raise file_error(src, "experiment.window", f"[t0, t1] in s or [t0, 'corridors'], got {w!r}")
    if isinstance(w[1], (int, float)) and not 0 <= w[0] < w[1] <= 2.0:
        raise file_error(src, "experiment.window",
                         f"need 0 <= t0 < t1 <= 2 s (seconds, not ms), got {w!r}")
    rating = read_rating(raw.get("rating", {}), src)
    chans_raw = raw.get("channels")
    if not isinstance(chans_raw, list) or not chans_raw:
        raise file_error(src, "channels", "at least one [[channels]] entry is required")
    pulse = read_input(raw, src, base, e["name"])
    chans = {}
    for i, c in enumerate(chans_raw):
        ch = read_channel(c, i, src, base)
        if ch.name in chans:
            raise file_error(src, f"channels[{i}].name", f"repeated channel {ch.name!r}")
        chans[ch.name] = ch
    t1 = w[1] if w[1] != "corridors" else min(c.corridor.t[-1] for c in chans.values())
    return Experiment(e["name"], e.get("title", e["name"]), e.get("dataset", ""), e["plane"],
                      pulse, (float(w[0]), float(t1)), chans, e.get("reference", ""),
                      e.get("notes", ""), rating_until=rating, source=src)


def read_rating(r, src) -> float | None:
    """``until = "window"`` -> None; ``until = "F x reference peak"`` -> F."""
    if not isinstance(r, dict):
        raise file_error(src, "rating", "expected a [rating] table")
    extra = set(r) - {"until", "reference"}
    if extra:
        raise file_error(src, f"rating.{sorted(extra)[0]}",
                         "unknown key; known: ['reference', 'until']")
    if r.get("reference", "center") != "center":
        raise file_error(src, "rating.reference",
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
    raise file_error(src, "rating.until", f"'window' or 'F x reference peak' (e.g. '1.2 x "
                     f"reference peak'), got {u!r}")
