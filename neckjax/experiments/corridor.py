"""Response corridors (lower/upper bounds over time) and the one "model vs corridor" plot.

A :class:`Corridor` is a pair of bound curves on a time grid [s], with an optional centre curve
(the experimental mean, used as the ISO/TS 18571 reference). Three constructors:

* :meth:`Corridor.from_mean_sd`: mean ± k·SD (point-wise statistics, e.g. the NBDL ARCGen files);
* :meth:`Corridor.from_polygon`: a closed corridor outline digitised from a paper (SAFER CSVs),
  cut into lower/upper chains (:func:`neckjax.io.safer.polygon_bounds`); centre = mid-line;
* :meth:`Corridor.envelope`: the point-wise min/max of per-subject curves; centre = their mean.

:func:`plot_vs_corridor` draws a corridor, optional per-subject curves and any number of model
curves on one matplotlib axes; the CLI, the notebooks and fit reports all use it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Corridor", "plot_vs_corridor"]


@dataclasses.dataclass(frozen=True)
class Corridor:
    """Bounds ``lower <= upper`` over ``t`` [s] (SI values) with an optional centre curve."""

    t: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    center: np.ndarray | None = None
    kind: str = "bounds"  #: "mean_sd", "polygon", "envelope" or "bounds"
    k: float | None = None  #: SD multiplier for "mean_sd"

    def __post_init__(self):
        t, lo, hi = (np.asarray(a, float) for a in (self.t, self.lower, self.upper))
        if t.ndim != 1 or lo.shape != t.shape or hi.shape != t.shape or t.size < 2:
            raise ValueError("corridor t, lower and upper must be 1-D arrays of equal length >= 2")
        if np.any(np.diff(t) <= 0):
            raise ValueError("corridor t must be strictly increasing")
        if np.any(lo > hi + 1e-12 * (1 + np.abs(hi))):
            raise ValueError("corridor lower bound exceeds the upper bound")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        if self.center is not None:
            c = np.asarray(self.center, float)
            if c.shape != t.shape:
                raise ValueError("corridor centre must have the shape of t")
            object.__setattr__(self, "center", c)

    # -- constructors ------------------------------------------------------------------------------
    @classmethod
    def from_mean_sd(cls, t, mean, sd, k: float = 1.0) -> "Corridor":
        """mean ± k·SD."""
        mean, sd = np.asarray(mean, float), np.abs(np.asarray(sd, float))
        return cls(t, mean - k * sd, mean + k * sd, mean, "mean_sd", float(k))

    @classmethod
    def from_polygon(cls, x, y, *, t=None, n: int = 256) -> "Corridor":
        """A closed corridor outline ``(x = time [s], y)``; centre = mid-line of the bounds."""
        from neckjax.io.safer import polygon_bounds

        g, lo, hi = polygon_bounds(x, y, grid=t, n=n)
        return cls(g, lo, hi, 0.5 * (lo + hi), "polygon")

    @classmethod
    def envelope(cls, t, curves) -> "Corridor":
        """Point-wise min/max of per-subject curves ``(n_subjects, len(t))``; centre = mean."""
        c = np.atleast_2d(np.asarray(curves, float))
        if c.shape[1] != np.size(t):
            raise ValueError(f"curves must have shape (n_subjects, {np.size(t)}), got {c.shape}")
        return cls(t, c.min(0), c.max(0), c.mean(0), "envelope")

    # -- use ----------------------------------------------------------------------------------------
    @property
    def mid(self) -> np.ndarray:
        """The centre curve if given, else the mid-line of the bounds."""
        return self.center if self.center is not None else 0.5 * (self.lower + self.upper)

    def window(self, t0: float, t1: float) -> "Corridor":
        """The part of the corridor inside [t0, t1] [s]."""
        m = (self.t >= t0) & (self.t <= t1)
        if m.sum() < 2:
            raise ValueError(f"corridor has fewer than 2 samples in [{t0}, {t1}] s")
        return dataclasses.replace(
            self, t=self.t[m], lower=self.lower[m], upper=self.upper[m],
            center=None if self.center is None else self.center[m],
        )

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Bounds linearly interpolated at ``t`` [s] (NaN outside the corridor's time range)."""
        t = np.asarray(t, float)
        lo = np.interp(t, self.t, self.lower, left=np.nan, right=np.nan)
        hi = np.interp(t, self.t, self.upper, left=np.nan, right=np.nan)
        return lo, hi

    def fraction_inside(self, t, y) -> float:
        """Fraction of the samples ``(t, y)`` within the corridor's time range that lie inside it."""
        lo, hi = self.at(t)
        m = np.isfinite(lo)
        if not m.any():
            raise ValueError("no sample lies within the corridor's time range")
        y = np.asarray(y, float)[m]
        return float(np.mean((y >= lo[m]) & (y <= hi[m])))

    def scaled(self, factor: float) -> "Corridor":
        """The corridor in other units (``factor`` > 0), e.g. rad -> deg for plotting."""
        if factor <= 0:
            raise ValueError("scale factor must be positive")
        return dataclasses.replace(
            self, lower=self.lower * factor, upper=self.upper * factor,
            center=None if self.center is None else self.center * factor,
        )


def plot_vs_corridor(ax, corridor: Corridor | None, models=(), *, subjects=None, title=None,
                     ylabel=None, scale: float = 1.0, time_unit: str = "ms", scores=None,
                     color_corridor="0.6"):
    """Draw "model vs corridor" on a matplotlib axes.

    ``models`` is a sequence of ``(label, t [s], y [SI])``; ``subjects`` an optional
    ``(t [s], curves (n, len(t)))`` pair or a list of ``(t, y)`` curves; ``scale`` converts SI to
    the plotted unit (e.g. ``180/pi`` for degrees, ``1000`` for mm); ``scores`` an optional
    ``{label: Rating}`` written into the legend. Returns ``ax``.
    """
    ts = 1e3 if time_unit == "ms" else 1.0
    if corridor is not None:
        c = corridor.scaled(scale)
        names = {"polygon": "corridor", "envelope": "subject envelope"}
        if c.kind == "mean_sd":
            names["mean_sd"] = f"mean ± {c.k:g} SD"
        ax.fill_between(c.t * ts, c.lower, c.upper, color=color_corridor, alpha=0.35, lw=0,
                        label=names.get(c.kind, "corridor"))
        if c.center is not None:
            ax.plot(c.t * ts, c.center, color="k", lw=1.2, ls="--",
                    label="mean" if c.kind != "polygon" else "corridor mid-line")
    if subjects is not None:
        if isinstance(subjects, tuple) and len(subjects) == 2 and np.ndim(subjects[1]) == 2:
            st, sc = subjects
            curves = [(st, y) for y in sc]
        else:
            curves = list(subjects)
        for i, (st, y) in enumerate(curves):
            ax.plot(np.asarray(st) * ts, np.asarray(y) * scale, color="0.45", lw=0.6, alpha=0.7,
                    label="subjects" if i == 0 else None)
    for label, mt, my in models:
        lab = label
        if scores is not None and label in scores:
            s = scores[label]
            lab = f"{label} (ISO 18571 {getattr(s, 'total', s):.2f})"
        ax.plot(np.asarray(mt) * ts, np.asarray(my) * scale, lw=1.8, label=lab)
    ax.set_xlabel(f"time [{time_unit}]")
    if ylabel:
        ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return ax
