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
# # 01 — Experimental data, corridors and the ISO/TS 18571 rating
#
# This notebook loads each public dataset through neckjax's registry (hash-checked; offline mirror
# via `NECKJAX_DATA_MIRROR`, else a download into the user cache), plots the T1 input pulses and the
# target corridors in the model frame (SI inside, x forward, z up, rotation + extension), and rates
# the thesis default model against them with ISO/TS 18571.
#
# `SMOKE=1` (the CI default) rates only the Kang frontal case, whose solve is the cheapest, to keep
# the run under 90 s; set `SMOKE=0` for all experiments and both laws.

# %%
import os
import time

import matplotlib.pyplot as plt
import numpy as np

import neckjax
from neckjax.experiments import catalog as E
from neckjax.experiments.corridor import plot_vs_corridor
from neckjax.io import datasets

SMOKE = os.environ.get("SMOKE", "1") != "0"
t_start = time.perf_counter()
print("data source:", datasets.mirror_dir() or datasets.cache_dir())
for d in datasets.DATASETS.values():
    print(f"  {d.name:20s} {len(d.files):2d} files  {d.licence[:40]}")

# %% [markdown]
# ## Experiments and their input pulses
# Each input is resampled to 10 kHz and filtered with the SAE J211 CFC 60 filter. NBDL also
# prescribes the measured T1 rotation (~22° flexion).

# %%
exps = {name: E.load(name) for name in E.NAMES}
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
for name, e in exps.items():
    t = np.asarray(e.pulse.t) * 1e3
    axes[0].plot(t, np.asarray(e.pulse.ax) / 9.80665, label=name)
    if e.pulse.has_rotation:
        axes[1].plot(t, np.rad2deg(np.asarray(e.pulse.theta)), label=f"{name} T1 rotation")
axes[0].set(xlabel="time [ms]", ylabel="T1 $a_x$ [g]", xlim=(0, 300), title="input pulses (model x)")
axes[1].set(xlabel="time [ms]", ylabel="T1 rotation [deg] (+ extension)", xlim=(0, 300))
for a in axes:
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
plt.show()
for name, e in exps.items():
    t, ax = np.asarray(e.pulse.t), np.asarray(e.pulse.ax)
    print(f"{name:18s} peak |a_x| {np.abs(ax).max() / 9.80665:5.1f} g, Δv {np.trapezoid(ax, t):6.2f} m/s,"
          f" window {e.window[0] * 1e3:.0f}-{e.window[1] * 1e3:.0f} ms, channels {list(e.channels)}")

# %% [markdown]
# ## Corridors
# NBDL: point-wise mean ± 1 SD of 7 volunteers (thin lines: subjects). Stemper and Kang frontal:
# digitised corridor polygons turned into lower/upper bounds. Kang lateral: envelope of 2 PMHS.

# %%
for name, e in exps.items():
    n = len(e.channels)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3), squeeze=False)
    for ax, ch in zip(axes[0], e.channels.values()):
        plot_vs_corridor(ax, ch.corridor, subjects=list(ch.subjects) or None, title=ch.label,
                         ylabel=f"[{ch.plot_unit}]", scale=ch.plot_scale)
        ax.set_xlim(e.window[0] * 1e3, e.window[1] * 1e3)
    fig.suptitle(e.title, fontsize=10)
    fig.tight_layout()
    plt.show()

# %% [markdown]
# ## The thesis default model against the data (ISO/TS 18571, "before fitting")
# The reference curve of each channel is the corridor's centre (mean, or the polygon's mid-line).

# %%
cases = [("kang2018-frontal", "thesis")] if SMOKE else [
    (n, law) for n in E.NAMES for law in ("camacho", "thesis")]
rows = []
for name, law in cases:
    e = exps[name]
    resp = E.simulate_experiment(e, law=law)
    scores = E.rate(e, resp)
    n = len(e.channels)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3), squeeze=False)
    for ax, (cname, ch) in zip(axes[0], e.channels.items()):
        t, y = ch.model_curve(resp)
        plot_vs_corridor(ax, ch.corridor, [(f"default/{law}", t, y)], title=ch.label,
                         ylabel=f"[{ch.plot_unit}]", scale=ch.plot_scale,
                         scores={f"default/{law}": scores[cname]})
        ax.set_xlim(e.window[0] * 1e3, e.window[1] * 1e3)
        rows.append((name, law, cname, scores[cname]))
    fig.suptitle(f"{e.title} — thesis default, {law} law", fontsize=10)
    fig.tight_layout()
    plt.show()

print(f"{'experiment':18s} {'law':8s} {'channel':12s} total   Z      E_p    E_M    E_S")
for name, law, cname, s in rows:
    print(f"{name:18s} {law:8s} {cname:12s} {s.total:.3f}  {s.corridor:.3f}  {s.phase:.3f}  "
          f"{s.magnitude:.3f}  {s.slope:.3f}")
print(f"notebook wall time {time.perf_counter() - t_start:.0f} s (neckjax {neckjax.__version__})")
