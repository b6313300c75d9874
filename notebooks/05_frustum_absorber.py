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
# # 05 · Foam-filled frustum energy absorber
#
# Kinematically admissible three-limb folding model of a foam-filled conical frustum under axial
# crushing, with shell-foam penetration and interfacial friction (thesis chapter 7; Yang et al.,
# *Int. J. Crashworthiness* 23 (2018) 581-592, doi:10.1080/13588265.2017.1359462). The equations
# are those of `docs/frustum.md`; every modelling choice there (§12) is a `CrushOptions` field.
#
# Everything is SI inside (m, N, Pa, rad); tables below print mm, kN and degrees.
# `SMOKE=1` shrinks the design sweep.

# %%
import math
import os

import equinox as eqx
import jax
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import neckjax  # noqa: E402,F401  (float64)
from neckjax.frustum import CrushOptions, table_7_1  # noqa: E402
from neckjax.frustum import report  # noqa: E402
from neckjax.frustum.crush import crush_history, fold_mean_force, history_curve  # noqa: E402
from neckjax.frustum.design import pareto_sweep  # noqa: E402
from neckjax.frustum.indicators import frustum_indicators  # noqa: E402

SMOKE = os.environ.get("SMOKE", "0") == "1"
opts = CrushOptions()
sample = table_7_1()  # α = 3°, R_top = 45 mm, L = 130 mm, t0 = 1.8 mm, σ = 125 MPa, foam 4 MPa

# %% [markdown]
# ## Energy-favourable first fold for friction 0-0.3 and the empty shell
# One vmapped (m, h) minimisation (grid start + optimistix BFGS) over the five cases.

# %%
rows = report.friction_table(sample, opts=opts)
print(report.markdown_table(rows, "first fold, Table 7.1 sample (forces in kN)"))
foam = [r for r in rows if r["case"] != "empty"]
empty = rows[-1]
assert all(a["F_shell"] + a["F_inter"] < b["F_shell"] + b["F_inter"] for a, b in zip(foam, foam[1:]))
assert all(a["m"] > b["m"] and a["h_over_h0"] > b["h_over_h0"] for a, b in zip(foam, foam[1:]))
assert empty["h_over_h0"] > max(r["h_over_h0"] for r in foam)
print("friction raises the mean force and lowers m* and h*; the empty shell folds longest")

# %% [markdown]
# ## Successive folds until the stroke is used (thesis Fig. 7.5)
# Radii are updated fold to fold (the next fold starts where the previous one ended) and (m, h)
# is re-optimised in every fold. The instantaneous force is capped at the squash load for the plot
# (it is singular where each later fold starts); mean forces use the uncapped work.

# %%
design = sample.replace(c_f=0.2)
history = eqx.filter_jit(crush_history)(design, opts)
u, force = eqx.filter_jit(history_curve)(design, history, opts)
for r in report.fold_rows(history):
    print(f"fold {r['fold']}: m* = {r['m']:.3f}, h2/h0 = {r['h_over_h0']:.3f}, "
          f"du = {r['du'] * 1e3:.1f} mm, mean force = {r['F_mean'] / 1e3:.2f} kN")  # fmt: skip
fig = report.plot_force_displacement(history, u, force, float(design.L))
plt.show()

# %% [markdown]
# ## Crashworthiness indicators (thesis §2.7.2)

# %%
ind = eqx.filter_jit(frustum_indicators)(design, opts, history)
print(f"TEA = {float(ind.TEA):.0f} J, mass = {float(ind.mass) * 1e3:.0f} g, "
      f"SEA = {float(ind.SEA) / 1e3:.2f} kJ/kg, F_mean = {float(ind.F_mean) / 1e3:.2f} kN, "
      f"F_peak = {float(ind.F_peak) / 1e3:.2f} kN, CFE = {float(ind.CFE):.3f}, SE = {float(ind.SE):.3f}")  # fmt: skip

# %% [markdown]
# ## Sensitivities of the optimal mean force
# At the optimum the cost is stationary in (m, h), so the total derivative of the optimal
# `F̄_shell + F̄_inter` equals its partial derivative at fixed (m*, h*) (envelope theorem).
# `neckjax.frustum.optimize.optimum_sensitivities` gives the full implicit derivative, also of
# m* and h*, and is checked against finite differences in `tests/test_frustum.py`.

# %%
opt_row = rows[2]  # c_f = 0.2


def cost_at_optimum(d):
    return fold_mean_force(d, opt_row["m"], opt_row["h2"], 1.0, d.R_top, opts).cost


g = eqx.filter_jit(jax.grad(cost_at_optimum))(design)
units = {"t0": ("kN/mm", 1e-6), "alpha": ("kN/deg", 1e-3 * math.pi / 180), "R_top": ("kN/mm", 1e-6),
         "sigma_y": ("kN/MPa", 1e3), "sigma_foam": ("kN/MPa", 1e3), "c_f": ("kN per unit c_f", 1e-3)}  # fmt: skip
for f, (unit, k) in units.items():
    print(f"dF̄*/d{f} = {float(getattr(g, f)) * k:9.4f} {unit}")

# %% [markdown]
# ## Taper angle: penetration and friction over fold 1 (thesis Fig. 7.10)
# m = 0.4, h2 = 0.8 h0, c_f = 0.2. The penetration force grows with the taper angle, as the
# thesis says; the friction force also grows here, whereas the thesis reports the opposite
# (docs/frustum.md §13 lists this as not reproduced).

# %%
d710 = report.fig710_data(sample, c_f=0.2, opts=opts)
for a, d in d710.items():
    print(f"α = {a:4.1f}°: mean F_ind = {d['mean_ind'] / 1e3:.2f} kN, mean F_fr = {d['mean_fr'] / 1e3:.2f} kN")
fig = report.plot_fig710(d710)
plt.show()

# %% [markdown]
# ## Design sweep: SEA against peak force
# Wall thickness × foam strength (the foam density follows σ_f ∝ ρ^1.5, calibrated on
# 4 MPa / 270 kg/m³), one vmapped batch; the Pareto front maximises SEA and minimises the peak.
# `neckjax.frustum.design.maximise_sea` adds a gradient-based search under a peak-force limit.

# %%
n = 2 if SMOKE else 3
sweep = pareto_sweep(
    design, {"t0": np.linspace(1.4e-3, 2.2e-3, n), "sigma_foam": np.linspace(1e6, 6e6, n)}
)
fig, ax = plt.subplots(figsize=(5, 4))
ok = sweep.complete
ax.scatter(sweep.indicators.F_peak[ok] / 1e3, sweep.indicators.SEA[ok] / 1e3, c="0.6", label="designs")
p = sweep.pareto
ax.plot(sweep.indicators.F_peak[p] / 1e3, sweep.indicators.SEA[p] / 1e3, "C3o-", label="Pareto front")
ax.set_xlabel("peak force [kN]")
ax.set_ylabel("SEA [kJ/kg]")
ax.legend()
plt.show()
for i in np.flatnonzero(p):
    print(f"t0 = {sweep.values['t0'][i] * 1e3:.2f} mm, σ_f = {sweep.values['sigma_foam'][i] / 1e6:.1f} MPa: "
          f"SEA = {sweep.indicators.SEA[i] / 1e3:.2f} kJ/kg, peak = {sweep.indicators.F_peak[i] / 1e3:.1f} kN")  # fmt: skip
