"""SAE J211-1 channel frequency class (CFC) filters, NumPy/SciPy.

The J211-1 (Appendix C) filter is a 2-pole low-pass Butterworth designed with the bilinear transform
and run once forward and once backward over the data, which gives a phaseless 4-pole response.
With sample period ``T`` [s] and channel class ``CFC`` (the standard's corner formulas):

    ω_d = 2π · CFC · 2.0775,   ω_a = sin(ω_d T/2) / cos(ω_d T/2)
    a0 = ω_a² / (1 + √2 ω_a + ω_a²),   a1 = 2 a0,   a2 = a0
    b1 = −2 (ω_a² − 1) / (1 + √2 ω_a + ω_a²),   b2 = (−1 + √2 ω_a − ω_a²) / (1 + √2 ω_a + ω_a²)
    Y[t] = a0 X[t] + a1 X[t−1] + a2 X[t−2] + b1 Y[t−1] + b2 Y[t−2]

The factor 2.0775 puts the −3 dB point of the combined (forward + backward) response at
F_N = 1.667·CFC (100 Hz for CFC 60, 300 Hz for CFC 180, 1000 Hz for CFC 600, 1650 Hz for CFC 1000),
and the gain at F_H = CFC is −0.45 dB, inside the J211 passband corridor (+0.5/−1 dB).

The exact discrete response of the forward-backward filter is
``|H(f)|² = 1 / (1 + (tan(π f T) / ω_a)⁴)`` (see :func:`cfc_gain`).

Start-up: J211 asks for data before and after the interval of interest so that the recursive filter
settles. Here both ends are extended by an odd reflection about the end values (``pad_s`` seconds,
10 ms by default), as ``scipy.signal.filtfilt`` does; the padding is removed afterwards.

Reference: SAE J211-1 (1995/2014) Instrumentation for Impact Test — Part 1: Electronic
Instrumentation, Appendix C. ISO 6487 uses the same filter.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter, lfilter_zi

#: Channel frequency classes of SAE J211-1 and their −3 dB frequencies F_N [Hz].
CFC_CLASSES: dict[int, float] = {60: 100.0, 180: 300.0, 600: 1000.0, 1000: 1650.0}

#: Minimum number of samples accepted by :func:`cfc_filter`.
MIN_SAMPLES = 8


def j211_coefficients(cfc: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(b, a)`` of one J211 2-pole pass in ``scipy.signal.lfilter`` form.

    ``cfc`` is the channel frequency class [Hz], ``dt`` the sample period [s].
    """
    cfc = float(cfc)
    dt = float(dt)
    if not (np.isfinite(cfc) and cfc > 0):
        raise ValueError(f"CFC must be a positive number, got {cfc!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"sample period must be positive, got {dt!r} s")
    wd = 2.0 * np.pi * cfc * 2.0775
    # The design frequency 2.0775·CFC must lie below Nyquist, otherwise ω_a is meaningless.
    if wd * dt / 2.0 >= np.pi / 2.0:
        raise ValueError(
            f"CFC {cfc:g} needs a sampling rate above {2 * 2.0775 * cfc:.0f} Hz "
            f"(2 x 2.0775 x CFC); the data are sampled at {1 / dt:.0f} Hz"
        )
    wa = np.sin(wd * dt / 2.0) / np.cos(wd * dt / 2.0)
    den = 1.0 + np.sqrt(2.0) * wa + wa**2
    a0 = wa**2 / den
    a1 = 2.0 * a0
    a2 = a0
    b1 = -2.0 * (wa**2 - 1.0) / den
    b2 = (-1.0 + np.sqrt(2.0) * wa - wa**2) / den
    # lfilter: a[0] y[n] = b·x - a[1] y[n-1] - a[2] y[n-2]
    return np.array([a0, a1, a2]), np.array([1.0, -b1, -b2])


def cfc_gain(f, cfc: float, dt: float) -> np.ndarray:
    """Exact amplitude gain [-] of the forward-backward J211 filter at frequencies ``f`` [Hz]."""
    wd = 2.0 * np.pi * float(cfc) * 2.0775
    wa = np.tan(wd * float(dt) / 2.0)
    r = np.tan(np.pi * np.asarray(f, dtype=float) * float(dt)) / wa
    return 1.0 / (1.0 + r**4)


def sample_period(t, *, rtol: float = 1e-6, name: str = "t") -> float:
    """Return the constant sample period of ``t`` [s]; raise if sampling is not uniform."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"{name} must be a 1-D array with at least 2 samples")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} contains NaN or infinite values")
    d = np.diff(t)
    dt = float(np.median(d))
    if dt <= 0:
        raise ValueError(f"{name} must be strictly increasing")
    if np.max(np.abs(d - dt)) > rtol * max(abs(dt), 1e-300) + 1e-12 * np.max(np.abs(t)):
        i = int(np.argmax(np.abs(d - dt)))
        raise ValueError(
            f"{name} is not uniformly sampled: step {d[i]:.6g} at index {i} vs median {dt:.6g}; "
            "resample first (e.g. neckjax.experiments.signal.resample_uniform)"
        )
    return dt


def cfc_filter(x, cfc: float, *, dt: float | None = None, t=None, pad_s: float = 0.01,
               axis: int = -1) -> np.ndarray:
    """Filter ``x`` with the SAE J211-1 phaseless CFC filter.

    Parameters
    ----------
    x : array_like
        Signal(s), any units; filtered along ``axis``.
    cfc : float
        Channel frequency class [Hz], usually 60, 180, 600 or 1000.
    dt : float, optional
        Sample period [s]. Give either ``dt`` or ``t``.
    t : array_like, optional
        Sample times [s]; must be uniformly spaced (checked).
    pad_s : float
        Length [s] of the odd-reflection padding at each end (start-up, J211 App. C).

    Returns
    -------
    numpy.ndarray
        The filtered signal, same shape as ``x``.
    """
    x = np.asarray(x, dtype=float)
    if (dt is None) == (t is None):
        raise ValueError("give exactly one of dt= or t=")
    if t is not None:
        dt = sample_period(t)
        if np.shape(t)[0] != x.shape[axis]:
            raise ValueError(f"t has {np.shape(t)[0]} samples but x has {x.shape[axis]}")
    if x.ndim == 0:
        raise ValueError("x must be an array of samples")
    n = x.shape[axis]
    if n < MIN_SAMPLES:
        raise ValueError(f"CFC filtering needs at least {MIN_SAMPLES} samples, got {n}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x contains NaN or infinite values")
    b, a = j211_coefficients(cfc, dt)
    x = np.moveaxis(x, axis, -1)
    npad = int(min(n - 1, max(2, round(pad_s / dt))))
    first, last = x[..., :1], x[..., -1:]
    pre = 2.0 * first - x[..., npad:0:-1]
    post = 2.0 * last - x[..., -2 : -npad - 2 : -1]
    xp = np.concatenate([pre, x, post], axis=-1)
    y = _pass(b, a, xp)
    y = _pass(b, a, y[..., ::-1])[..., ::-1]
    return np.moveaxis(y[..., npad : npad + n], -1, axis)


def _pass(b, a, x):
    # Start the recursion at rest at the first (padded) value: Y[-1] = Y[-2] = X[0].
    zi = lfilter_zi(b, a)
    y, _ = lfilter(b, a, x, axis=-1, zi=zi * x[..., :1])
    return y


def resample_uniform(t, x, dt: float, *, t0: float | None = None, t1: float | None = None):
    """Linearly resample ``x(t)`` onto a uniform grid of step ``dt`` [s] from ``t0`` to ``t1``."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    t0 = t[0] if t0 is None else t0
    t1 = t[-1] if t1 is None else t1
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    tu = t0 + dt * np.arange(n)
    return tu, np.interp(tu, t, x)
