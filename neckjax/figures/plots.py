"""Matplotlib figures of a :class:`~neckjax.simulation.simulate.Response` (head trajectory, angles, stick figure).

Plots use mm, ms and degrees for readability; the data stay in SI.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from neckjax.model.params import JOINT_NAMES  # noqa: E402


def _ms(resp):
    return 1e3 * np.asarray(resp.t)


def trajectory(resp, ax=None, label=None):
    """Head CG path relative to T1 (non-rotating axes, mm)."""
    ax = ax or plt.subplots(figsize=(4.5, 4.5))[1]
    ax.plot(1e3 * np.asarray(resp.head_x), 1e3 * np.asarray(resp.head_z), label=label)
    ax.set(xlabel="head x rel. T1 [mm] (+ forward)", ylabel="head z rel. T1 [mm] (+ up)",
           title="Head CG trajectory")  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    return ax


def rotation(resp, ax=None, label=None):
    ax = ax or plt.subplots(figsize=(6, 3.5))[1]
    t = _ms(resp)
    ax.plot(t, np.degrees(np.asarray(resp.head_rot)), label=label or "head (lab axes)")
    if np.any(np.asarray(resp.t1_rot)):
        ax.plot(t, np.degrees(np.asarray(resp.head_rot_t1)), "--", label="head rel. T1")
        ax.plot(t, np.degrees(np.asarray(resp.t1_rot)), ":", label="T1")
    ax.set(xlabel="t [ms]", ylabel="rotation [deg] (+ extension)", title="Head rotation")
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


def joint_angles(resp, ax=None):
    ax = ax or plt.subplots(figsize=(6, 3.5))[1]
    t = _ms(resp)
    phi = np.degrees(np.asarray(resp.phi))
    for j, name in enumerate(JOINT_NAMES):
        ax.plot(t, phi[:, j], label=name, color=plt.cm.viridis(j / 7))
    ax.set(xlabel="t [ms]", ylabel="φ [deg] (+ extension)", title="Joint angles")
    ax.grid(alpha=0.3)
    ax.legend(ncol=2, fontsize=7)
    return ax


def stick_figure(resp, times=None, ax=None, spacing: float | None = None):
    """Neck chain (T1, vertebral IARs, head CG) at several instants, drawn side by side.

    Each posture is shifted right by ``spacing`` [m] per instant so the shapes do not overlap; the
    lower joints extending while C1-C2/C0-C1 flex (the whiplash S-shape) shows as a reversed
    curvature of the upper chain in rear cases. ``spacing`` defaults to the chain's horizontal
    range over the record plus 4 cm.
    """
    t = np.asarray(resp.t)
    if times is None:
        times = np.linspace(t[0], t[-1], 6)
    pts = np.asarray(resp.points)
    if spacing is None:
        spacing = float(np.ptp(pts[..., 0])) + 0.04
    ax = ax or plt.subplots(figsize=(2 + 2.2 * len(times), 4.2))[1]
    z_top = float(pts[..., 1].max()) + 0.02
    for k, tk in enumerate(times):
        i = int(np.argmin(np.abs(t - tk)))
        x = pts[i, :, 0] + k * spacing
        z = pts[i, :, 1]
        ax.plot(x[:-1], z[:-1], "-o", ms=3, color="C0")
        ax.plot(x[-2:], z[-2:], "-", color="C3")
        ax.plot(x[-1], z[-1], "o", ms=10, color="C3", alpha=0.6)
        ax.plot(pts[0, :, 0] + k * spacing, pts[0, :, 1], color="0.7", lw=0.8, zorder=0)
        ax.annotate(f"{1e3 * t[i]:.0f} ms", (k * spacing, z_top), ha="center", fontsize=8)
    ax.set_aspect("equal")
    ax.set_ylim(top=z_top + 0.02)
    ax.set(xlabel="x [m] (+ forward; postures offset)", ylabel="z [m]",
           title="Neck posture (grey: initial)")  # fmt: skip
    ax.grid(alpha=0.3)
    return ax


def s_shape_times(resp) -> np.ndarray:
    """Instants for a stick figure: start, the S-shape instant (max curvature reversal), peaks, end."""
    t = np.asarray(resp.t)
    phi = np.asarray(resp.phi)
    lower = phi[:, :5].sum(1)
    upper = phi[:, 6:].sum(1)
    s = np.where(lower * upper < 0, np.minimum(np.abs(lower), np.abs(upper)), 0.0)
    i_peak = int(np.argmax(np.abs(np.asarray(resp.head_rot))))
    s[i_peak:] = 0.0  # the S-shape precedes the peak rotation (not the rebound)
    i_s = int(np.argmax(s)) if s.max() > 0 else max(i_peak // 3, 1)
    picks = sorted({0, i_s // 2, i_s, (i_s + i_peak) // 2, i_peak, len(t) - 1})
    return t[picks]


def overview(resp, title: str = ""):
    """Figure with trajectory, rotation and joint angles."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    trajectory(resp, axes[0])
    rotation(resp, axes[1])
    joint_angles(resp, axes[2])
    fig.suptitle(title)
    fig.tight_layout()
    return fig
