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
# # 04 — Gradient-based and variance-based sensitivity of the neck injury criteria
#
# The simulator is differentiable: reverse-mode derivatives of NIC, Nij, Nkm and IV-NIC with respect
# to all 107 numbers of the parameter set come from one backward pass each through the adaptive
# solve. Here, on the thesis' rear 32 km/h case (1-DOF, Camacho law, smooth limits):
#
# 1. the gradients at the nominal set, as normalised elasticities e = (∂C/∂p)·p/C, in a tornado plot;
# 2. a finite-difference check of one of them (NIC with respect to the damping) shown here;
# 3. variance-based Sobol' indices over a few physical factors (head mass, stiffness and damping
#    scales, Δv, pulse duration) with SALib driving the vmapped simulator.
#
# Maxima over time use the smooth log-sum-exp maximum (temperature 0.01 in each criterion's units)
# so the criteria are smooth functions of the parameters. With `SMOKE=1` (CI) the same code runs a
# shorter window, two criteria and a tiny Sobol' sample (whose indices are then only a smoke test:
# n = 4 is far too small to mean anything); the full run uses `studies/rear_sensitivity.toml`.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import neckjax as nj
from neckjax.core.resources import find_file
from neckjax.metrics import injury
from neckjax.studies import sensitivity as sens
from neckjax.cli.commands.sensitivity import load as load_sensitivity_config

SMOKE = os.environ.get("SMOKE", "0") == "1"  # SMOKE=1 (CI): short window, 2 criteria, tiny Sobol


study = load_sensitivity_config(find_file("studies/rear_sensitivity.toml"))
g_cfg, s_cfg = study["gradients"], study["sobol"]
case = nj.builtin(g_cfg["case"])
params = nj.with_head_mass(nj.sagittal(), case.head_mass)
T = g_cfg["temperature"]
CRITERIA = ("NIC", "Nij") if SMOKE else tuple(g_cfg["criteria"])
SIM = dict(t_end=0.12 if SMOKE else g_cfg["t_end"], max_steps=g_cfg.get("max_steps", 16384))
SIM["n_save"] = int(round(SIM["t_end"] * 1000)) + 1  # 1 ms output grid
print(f"case {case.name}: head mass {case.head_mass} kg; criteria {CRITERIA}; window 0..{SIM['t_end']} s")

# %% [markdown]
# ## Gradients at the nominal set
# `sensitivity.criterion_gradients` returns the criterion values and ∂C/∂p for every field of
# `NeckParams` (per joint or per link).

# %%
values, grads = sens.criterion_gradients(params, case.pulse, names=CRITERIA, temperature=T, **SIM)
table = sens.elasticity_table(values, grads, params)
for c in CRITERIA:
    print(f"{c} = {values[c]:.4g}")
    top = table[table.criterion == c].reindex(
        table[table.criterion == c].elasticity.abs().sort_values(ascending=False).index).head(6)
    for _, row in top.iterrows():
        print(f"   {row.field:9s} {row.joint:6s} p = {row.param:10.4g}  ∂C/∂p = {row.gradient:+10.4g}"
              f"  elasticity {row.elasticity:+.3f}")

# %% [markdown]
# ## Elasticity tornado
# The relative change of each criterion per relative change of one parameter (the 12 largest in
# magnitude). Red: raising the parameter raises the criterion.

# %%
fig, axes = plt.subplots(1, len(CRITERIA), figsize=(4.5 * len(CRITERIA), 4.5), squeeze=False)
for ax, c in zip(axes[0], CRITERIA):
    t = table[table.criterion == c].copy()
    t["label"] = t.field + " " + t.joint
    t = t.reindex(t.elasticity.abs().sort_values(ascending=False).index).head(12)[::-1]
    ax.barh(t.label, t.elasticity, color=np.where(t.elasticity > 0, "tab:red", "tab:blue"))
    ax.axvline(0, color="k", lw=0.5)
    ax.set(title=f"{c} = {values[c]:.3g}", xlabel="elasticity (∂C/∂p)·p/C")
fig.tight_layout()

# %% [markdown]
# ## Finite-difference check of one gradient
# The gradient of NIC with respect to the damping: scale every rotational damping c_rot by s.
# From the reverse pass, by the chain rule, dNIC/ds at s = 1 is Σ_j (∂NIC/∂c_rot_j)·c_rot_j.
# The central difference (NIC(1 + h) − NIC(1 − h)) / 2h comes from independent forward solves of
# the same case (the vmapped simulator that also drives the Sobol' sample below, with the same smooth
# maximum), for three step sizes: too large a step shows truncation error (O(h²)), too small a step
# the solver tolerance (rtol 1e-6) divided by h.

# %%
factors = dict(s_cfg["factors"])
if SMOKE:  # three factors; the same window as the gradients, so one compiled program serves both
    factors = {k: factors[k] for k in ("head_mass", "damping_scale", "delta_v")}
names = list(factors)
n_base = 4 if SMOKE else int(s_cfg["n"])
runs = n_base * (len(names) + 2)
batch = runs if SMOKE else int(s_cfg["batch_size"])
t_sobol = SIM["t_end"] if SMOKE else float(s_cfg["t_end"])
sobol_model = sens.neck_model(names, t_end=t_sobol, n_save=int(round(t_sobol * 1000)) + 1, temperature=T)
fd_model = sobol_model if t_sobol == SIM["t_end"] else sens.neck_model(
    names, t_end=SIM["t_end"], n_save=SIM["n_save"], temperature=T)


def at_nominal(**change):
    """Factor rows: the rear-32kmh case (4.7 kg, scales 1, Δv 5 m/s, 100 ms) with ``change``."""
    base = {"head_mass": case.head_mass, "stiffness_scale": 1.0, "damping_scale": 1.0, "delta_v": 5.0, "duration": 0.100}
    return np.array([[{**base, **change}[k] for k in names]])


steps = (1e-2, 1e-3, 1e-4)
rows = np.vstack([at_nominal()] + [at_nominal(damping_scale=1 + sg * h) for h in steps for sg in (1, -1)])
rows = np.vstack([rows, np.repeat(rows[-1:], batch - len(rows), axis=0)])  # pad: reuse the compiled batch
nic_rows = fd_model(rows)["NIC"]
ad = float(np.sum(grads["NIC"]["c_rot"] * np.asarray(params.c_rot)))
print(f"NIC at nominal: reverse pass {values['NIC']:.6f}, forward batch {nic_rows[0]:.6f} m²/s²")
print(f"reverse mode: dNIC/ds = Σ_j ∂NIC/∂c_rot_j · c_rot_j = {ad:.6g} m²/s²")
fd_rel = {}
for i, h in enumerate(steps):
    fd = (nic_rows[1 + 2 * i] - nic_rows[2 + 2 * i]) / (2 * h)
    fd_rel[h] = abs(fd - ad) / abs(ad)
    print(f"central difference h = {h:g}: {fd:.6g}   relative difference {fd_rel[h]:.2e}")
assert abs(nic_rows[0] - values["NIC"]) < 1e-4 * values["NIC"]  # the same function of the parameters
assert min(fd_rel.values()) < 2e-3, fd_rel  # the gradient is right (not merely of the right sign)

# %% [markdown]
# ## Sobol' indices over a few factors
# First-order (S1) and total (ST) indices from Saltelli sampling, n (D + 2) simulations, batched
# through one jitted, vmapped solve; bars show the 95 % bootstrap half-widths. The factors are
# uniform over the ranges in `studies/rear_sensitivity.toml`.

# %%
res = sens.sobol_indices(sobol_model, {"names": names, "bounds": [factors[k] for k in names]}, n_base,
                         seed=int(s_cfg["seed"]), batch_size=batch)
print(f"{runs} simulations of {t_sobol} s over {names}")
for c in sens.MAIN_CRITERIA:
    print(f"{c:6s} " + "  ".join(f"{k}: S1 {res[c]['S1'][i]:+.2f} ST {res[c]['ST'][i]:.2f}" for i, k in enumerate(names)))
print(f"P(NIC > 15) over the Sobol' sample: {np.mean(res['Y']['NIC'] > injury.NIC_THRESHOLD):.2f}")

fig, axes = plt.subplots(1, 4, figsize=(15, 3.6))
x = np.arange(len(names))
for ax, c in zip(axes, sens.MAIN_CRITERIA):
    ax.bar(x - 0.2, res[c]["S1"], 0.4, yerr=res[c]["S1_conf"], label="S1", capsize=2)
    ax.bar(x + 0.2, res[c]["ST"], 0.4, yerr=res[c]["ST_conf"], label="ST", capsize=2)
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_title(c)
    ax.axhline(0, color="k", lw=0.5)
axes[0].legend()
fig.tight_layout()
