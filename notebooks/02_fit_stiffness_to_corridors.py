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
# # 02 — Fitting neck stiffness to the NBDL 15 g frontal corridors
#
# The main job of neckjax: identify model parameters from experimental corridors, and say how well
# each one is determined. The data are the NBDL 15 g frontal sled tests (7 volunteers, Ewing &
# Thomas 1972; ARCGen corridors of Hartlen & Cronin 2022): the head moves forward and down and
# flexes by ~85° while the T1 itself rotates. The fit problem is `fits/nbdl15g_frontal.toml`:
# the 1-DOF sagittal model driven by the measured mean T1 x/z acceleration **and** rotation, four
# free factors on the thesis values (Camacho flexion A and B, rotational damping, flexion limits),
# residuals in units of the corridor SD, optimistix Levenberg-Marquardt.
#
# With `SMOKE=1` (CI) the optimiser takes 2 steps and skips the per-subject check; the shipped run
# (`neckjax fit --out out/fit-nbdl15g`) takes up to 8.

# %%
import json
import os
import pathlib

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import neckjax as nj
from neckjax.experiments import catalog as experiments
from neckjax.experiments.corridor import plot_vs_corridor
from neckjax.fit.config import load_config, validate
from neckjax.fit.run import run_fit

SMOKE = os.environ.get("SMOKE", "0") == "1"
OUT = pathlib.Path("out/fit-nbdl15g-notebook")

# %% [markdown]
# ## The data and the thesis model
# The point-wise mean ± 1 SD corridors and the seven subjects; the thesis parameters (Tables
# 3.1-3.5) simulated on the mean T1 input.

# %%
exp = experiments.load("nbdl15g")
base = experiments.simulate_experiment(exp, nj.sagittal(), rtol=1e-5, atol=1e-7)
rating = experiments.rate(exp, base, ["head_x", "head_z", "head_rot"])
fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
for ax, name in zip(axes, ["head_x", "head_z", "head_rot"]):
    ch = exp.channel(name)
    plot_vs_corridor(ax, ch.corridor, [("thesis", *ch.model_curve(base))],
                     subjects=list(ch.subjects), title=ch.label, scale=ch.plot_scale,
                     ylabel=ch.plot_unit, scores={"thesis": rating[name]})
fig.tight_layout()

# %% [markdown]
# ## The fit
# `run_fit` is what `neckjax fit` runs: multistart LM (here one start, the thesis values), then
# the Gauss-Newton uncertainty analysis, ISO/TS 18571 before/after and the plots.

# %%
raw = load_config("nbdl15g_frontal").raw
if SMOKE:
    raw = {**raw, "optimizer": {**raw["optimizer"], "max_steps": 2},
           "validation": {"nbdl_subjects": False}}
cfg = validate(raw, "nbdl15g_frontal.toml")
summary = run_fit(cfg, OUT, progress=False)
pd.read_csv(OUT / "parameters.csv")

# %%
hist = pd.read_csv(OUT / "history.csv")
fig, ax = plt.subplots(figsize=(4.5, 3))
ax.semilogy(hist.step, hist.loss, "o-")
ax.set_xlabel("LM step")
ax.set_ylabel("loss ½Σr²")
pd.read_csv(OUT / "rating.csv")

# %% [markdown]
# Before (thesis, dashed in the legend order) and after (fitted):

# %%
from IPython.display import Image, display  # noqa: E402

display(Image(filename=str(OUT / "overlay_nbdl15g.png")))

# %% [markdown]
# ## How well are the parameters determined?
# The residuals are time series: neighbouring points are strongly correlated (lag-1
# autocorrelation near 1), so treating the ~300 points as independent would give standard errors
# that are far too small. The reported `se` inflates the variance by the AR(1) factor
# (1+ρ)/(1−ρ); `se_iid` is the naive value. The eigen-directions of the Fisher information with a
# large standard deviation are the parameter combinations that these data do not determine.

# %%
unc = json.loads((OUT / "uncertainty.json").read_text())
print(f"s² = {unc['s2']:.2f}, lag-1 autocorrelation {unc['lag1_autocorrelation']:.2f}, "
      f"variance inflation {unc['variance_inflation']:.1f}")
print("poorly determined:", unc["poorly_determined"])
for d in unc["poor_directions"]:
    print(f"  direction sd_z {d['sd_z']:.3g}:", d["loadings"])
display(Image(filename=str(OUT / "correlation.png")))

# %% [markdown]
# ## What the fitted stiffness means
# The Camacho law M = A(e^{B|φ°|} − 1) per joint, thesis vs fitted, for the flexion branch: the
# fit trades A against B (they are strongly anti-correlated), so compare the moment curves, not the
# coefficients.

# %%
from neckjax.model.stiffness import elastic_moment  # noqa: E402

thesis, fitted = nj.sagittal(), nj.load_params(OUT / "params.json")
phi = -np.deg2rad(np.linspace(0, 12, 100))  # flexion
fig, ax = plt.subplots(figsize=(5.5, 3.6))
for j, name in [(5, "C2-C3"), (3, "C4-C5"), (1, "C6-C7")]:
    P = np.stack([phi] * 8, axis=1)
    for p, style, lab in ((thesis, "--", "thesis"), (fitted, "-", "fitted")):
        M = np.asarray(elastic_moment(P, p, "camacho"))[:, j]
        ax.plot(-np.rad2deg(phi), -M, style, label=f"{name} {lab}")
ax.set_xlabel("flexion [deg]")
ax.set_ylabel("restoring moment [N m]")
ax.legend(fontsize=7)
pd.read_csv(OUT / "values.csv").head(12)

# %% [markdown]
# ## Does it generalise? Each volunteer's own T1 input
# The fit used the mean input. The shipped run (`[validation] nbdl_subjects = true`) also
# simulates each subject's own T1 acceleration and rotation and reports the fraction of the
# 0-200 ms samples inside the ±1 SD corridor (`subjects.csv`, `summary.json`).

# %%
if (OUT / "subjects.csv").exists():
    sub = pd.read_csv(OUT / "subjects.csv")
    display(sub.pivot_table(index="params", columns="channel", values="fraction_inside"))
else:
    print("per-subject check skipped (SMOKE)")

# %% [markdown]
# ## Passive vs active: the neck muscles
# The passive fit levels off far from the corridors: living volunteers brace and react, the thesis
# model cannot. `muscles="reflex"` (`neckjax.model.muscles`) adds a head-stabilisation reflex —
# vestibular feedback on the head angle and angular velocity in space and proprioceptive feedback
# on the neck angle, through a neural delay (a chain of first-order lags), first-order activation
# dynamics and saturation at the maximum flexor/extensor moments (Fice et al. 2014: 30 / 51 N m).
# Every gain, delay and time constant is a `NeckParams` leaf. `fits/nbdl15g_frontal_active.toml`
# fits the passive factors above together with the vestibular gains, the delay and the extensor
# strength (priors toward the literature values), the lower/upper neck flexion limits, and the
# volunteers' geometry: one factor on the link lengths and the initial angle of the head link
# (neck length and head posture are not in the data). Its residuals come from every volunteer's
# own T1 input against the corridor (`inputs = "subjects"`, one vmapped solve of 7): the corridor
# is the spread of the responses to the individual inputs, and for a nonlinear model the response
# to the mean input is not the mean response.
#
# With `SMOKE=1` only the literature defaults are simulated (one active solve); the full run fits
# (about 5 minutes on a 2-core CPU).

# %%
active0 = experiments.simulate_experiment(exp, nj.sagittal(), rtol=1e-5, atol=1e-7,
                                          muscles="reflex")
OUT_ACTIVE = pathlib.Path("out/fit-nbdl15g-active-notebook")
curves = {"passive (thesis)": base, "reflex (defaults)": active0}
if not SMOKE:
    cfg_a = load_config("nbdl15g_frontal_active")
    summary_a = run_fit(cfg_a, OUT_ACTIVE, progress=False)
    fitted_a = nj.load_params(OUT_ACTIVE / "params.json")
    curves["reflex (fitted)"] = experiments.simulate_experiment(
        exp, fitted_a, rtol=1e-5, atol=1e-7, muscles="reflex")
channels = ["head_x", "head_z", "head_rot_t1"]
fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
for ax, name in zip(axes, channels):
    ch = exp.channel(name)
    plot_vs_corridor(ax, ch.corridor, [(k, *ch.model_curve(r)) for k, r in curves.items()],
                     subjects=list(ch.subjects), title=ch.label, scale=ch.plot_scale,
                     ylabel=ch.plot_unit)
fig.tight_layout()
pd.DataFrame({k: {c: experiments.rate(exp, r, channels)[c].total for c in channels}
              for k, r in curves.items()})

# %% [markdown]
# The fitted gains and delay, with the bounds they may have hit (a parameter at a bound is flagged
# in `parameters.csv` and `report.md`), and how the optimiser stopped:

# %%
if not SMOKE:
    display(pd.read_csv(OUT_ACTIVE / "parameters.csv"))
    print("stopped:", summary_a["criterion"], "-", summary_a["message"])
    if (OUT_ACTIVE / "subjects.csv").exists():
        sub = pd.read_csv(OUT_ACTIVE / "subjects.csv")
        display(sub.pivot_table(index="params", columns="channel", values="fraction_inside"))
