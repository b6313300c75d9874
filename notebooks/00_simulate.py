# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 00 — Simulating the head-neck model
#
# The thesis' planar 8-link head-neck model (C7 ... C1, head), driven by the T1 acceleration, in
# the three impact directions; the 1-DOF (rotation) and 2-DOF (rotation + axial) variants; the two
# stiffness laws (`camacho`: the true moment-angle law, `thesis`: k(φ)·φ as printed in the thesis'
# appendix); the whiplash S-shape; and what a T1 rotation — which the thesis ignores — does.
#
# The built-in pulses are reconstructions (half-sines with the peak, duration or Δv the thesis
# states); the thesis' own FE-derived pulses are not published.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import neckjax as nj
from neckjax.metrics import peaks
from neckjax.figures import plots

SMOKE = os.environ.get("SMOKE", "0") == "1"  # SMOKE=1 (CI): fewer variants


def run(case_name, model="1dof", law="camacho", limits="smooth", pulse=None):
    case = nj.builtin(case_name)
    params = nj.with_head_mass(nj.default_params(case.plane), case.head_mass)
    return nj.simulate(
        params, case.pulse if pulse is None else pulse, model=model, law=law, limits=limits,
        t_end=case.t_end, max_steps=16384,
    )


# %% [markdown]
# ## Three impact directions, both models, both laws
# Peaks are over the primary excursion (up to the first rebound of the head rotation), as in the
# thesis tables.

# %%
cases = ["rear-32kmh", "frontal-15g", "lateral"]
variants = [("1dof", "camacho", "smooth"), ("1dof", "thesis", "stop")]
if not SMOKE:
    variants += [("2dof", "camacho", "smooth"), ("2dof", "thesis", "stop")]
results = {}
for c in cases:
    for v in variants:
        results[c, v] = run(c, *v)

print(f"{'case':12s} {'variant':24s} {'|x| mm':>7s} {'|z| mm':>7s} {'rot deg':>8s} {'t ms':>5s}")
for (c, v), r in results.items():
    pk = peaks.peak_summary(r)
    print(f"{c:12s} {'/'.join(v):24s} {1e3 * abs(pk['head_x_m']['peak']):7.1f} "
          f"{1e3 * abs(pk['head_z_m']['peak']):7.1f} {np.degrees(abs(pk['head_rot_rad']['peak'])):8.1f} "
          f"{1e3 * pk['head_rot_rad']['time_s']:5.0f}")

# %%
fig, axes = plt.subplots(2, 3, figsize=(15, 8))
for k, c in enumerate(cases):
    for v in variants:
        r = results[c, v]
        plots.trajectory(r, axes[0, k], label="/".join(v))
        axes[1, k].plot(1e3 * np.asarray(r.t), np.degrees(np.asarray(r.head_rot)), label="/".join(v))
    axes[0, k].set_title(c)
    axes[1, k].set(xlabel="t [ms]", ylabel="head rotation [deg]")
    axes[1, k].grid(alpha=0.3)
axes[0, 0].legend(fontsize=7)
fig.tight_layout()

# %% [markdown]
# ## The whiplash S-shape (rear impact)
# Early in a rear impact the torso moves forward under the head: the lower joints extend while the
# upper joints (C1-C2, C0-C1) flex — the S-shape that is associated with lower-cervical injury.

# %%
r = results["rear-32kmh", ("1dof", "camacho", "smooth")]
phi = np.degrees(np.asarray(r.phi))
i = int(np.argmax(np.minimum(phi[:, :5].sum(1), -phi[:, 6:].sum(1))))
print(f"S-shape at {1e3 * float(r.t[i]):.0f} ms: lower joints sum {phi[i, :5].sum():+.1f} deg (extension), "
      f"C1-C2 {phi[i, 6]:+.1f} deg, C0-C1 {phi[i, 7]:+.1f} deg")
fig, axes = plt.subplots(1, 2, figsize=(15, 4), gridspec_kw={"width_ratios": [2.2, 1]})
plots.stick_figure(r, plots.s_shape_times(r), ax=axes[0])
plots.joint_angles(r, axes[1])
fig.tight_layout()

# %% [markdown]
# ## T1 rotation (beyond the thesis)
# In sled tests T1 rotates (about 22° in the NBDL 15 g volunteers). Here the frontal pulse is run
# with and without a T1 flexion of 20° reached at 150 ms. The head motion is reported in lab axes
# (non-rotating) and in T1 axes.

# %%
case = nj.builtin("frontal-15g")
t = np.asarray(case.pulse.t)
beta = -np.deg2rad(20.0) * np.sin(0.5 * np.pi * np.clip(t / 0.15, 0.0, 1.0)) ** 2
r0 = run("frontal-15g")
r1 = run("frontal-15g", pulse=case.pulse.with_rotation(beta))
fig, axes = plt.subplots(1, 2, figsize=(12, 4))
for rr, lab in [(r0, "no T1 rotation"), (r1, "T1 rotates 20° (flexion)")]:
    axes[0].plot(1e3 * np.asarray(rr.t), np.degrees(np.asarray(rr.head_rot)), label=f"{lab}: lab axes")
    axes[0].plot(1e3 * np.asarray(rr.t), np.degrees(np.asarray(rr.head_rot_t1)), "--", label=f"{lab}: rel. T1")
    axes[1].plot(1e3 * np.asarray(rr.head_x), 1e3 * np.asarray(rr.head_z), label=lab)
axes[0].set(xlabel="t [ms]", ylabel="head rotation [deg]")
axes[1].set(xlabel="head x rel. T1 [mm]", ylabel="head z rel. T1 [mm]")
for a in axes:
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
fig.tight_layout()
print(f"peak head rotation: {np.degrees(float(np.min(r0.head_rot))):.1f} deg without, "
      f"{np.degrees(float(np.min(r1.head_rot))):.1f} deg with T1 rotation (lab axes)")
