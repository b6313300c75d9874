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
# # 07 — Volunteers → identified population → injury risk
#
# The NBDL 15 g frontal sled set has seven volunteers, each with their own T1 input and their own
# head response. A corridor fit finds one parameter set for their spread; a **mixed-effects fit**
# (`fits/nbdl15g_frontal_mixed.toml`, `docs/mixed_effects.md`) finds the population they come
# from: population values (fixed effects), between-subject SDs of a few parameters (random
# effects), residual SDs per channel, and each volunteer's own values (EBEs), by FOCE
# (Lindstrom-Bates). A population study then draws occupants from what was identified and
# reports injury probabilities whose intervals include the identification uncertainty.
#
# **Reduced fit under `SMOKE=1` (CI).** The shipped fit (13 fixed effects, several
# Lindstrom-Bates iterations, 1000 virtual subjects in the predictive check; `neckjax fit
# fits/nbdl15g_frontal_mixed.toml --out out/fit-mixed`) takes minutes to tens of minutes on two
# cores. With `SMOKE=1` this notebook runs a **reduced** fit of the same model and data: only the
# two random-effect parameters and two reflex parameters free (the others at their nominal
# values), a 10 ms observation grid, one iteration, 20 virtual subjects, and a 16-member study.
# Its numbers show that the chain runs; they are **not** the identified population. Without
# `SMOKE`, the notebook uses the shipped fit's outputs in `out/fit-mixed` (computed there if
# absent) and a 200-member study.

# %%
import json
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from neckjax.experiments import catalog
from neckjax.core.resources import find_file
from neckjax.fit.mixed_problem import load_mixed
from neckjax.fit.mixed_run import run_mixed
from neckjax.studies import population as pop

SMOKE = os.environ.get("SMOKE", "0") == "1"
REDUCED_FREE = ("k_vest", "M_ext_max", "length", "theta0")  # free parameters of the reduced fit


def reduce(raw):
    """The reduced (SMOKE) fit: fewer free parameters, a coarser grid, one iteration."""
    raw["parameters"] = [p for p in raw["parameters"] if p["name"] in REDUCED_FREE]
    raw["loss"]["dt"] = 0.01
    raw["mixed"].update(max_outer=1, pnls_steps=2, vpc_subjects=20, posterior_draws=8)


FIT_FILE = find_file("fits/nbdl15g_frontal_mixed.toml")
cfg = load_mixed(FIT_FILE, edit=reduce if SMOKE else None)
FIT_DIR = (Path(tempfile.mkdtemp(prefix="neckjax_mixed_smoke_")) if SMOKE
           else FIT_FILE.parent.parent / "out" / "fit-mixed")
print(f"{'REDUCED ' if SMOKE else ''}fit {cfg.name}: {len(cfg.fit['parameters'])} parameter "
      f"groups, random effects {cfg.mixed['random']}, outputs in {FIT_DIR}")

# %% [markdown]
# ## The volunteers
# Each volunteer's measured head x, head z and head rotation against the ±1 SD corridor of the
# seven. The corridor is what a corridor fit aims at; the mixed fit aims at each curve with that
# volunteer's own input.

# %%
exp = catalog.load("nbdl15g")
chans = ["head_x", "head_z", "head_rot", "head_rot_t1"]
fig, axes = plt.subplots(1, 4, figsize=(16, 3.4))
for ax, name in zip(axes, chans):
    ch = exp.channel(name)
    for k, (t, y) in enumerate(ch.subjects):
        ax.plot(t * 1e3, y, lw=0.8, label=str(ch.subject_ids[k]))
    c = ch.corridor
    ax.fill_between(c.t * 1e3, c.lower, c.upper, color="0.8", label="±1 SD corridor")
    ax.set(xlim=(0, 200), xlabel="t [ms]", title=name)
axes[0].legend(fontsize=6)
fig.tight_layout()
print(f"{len(exp.channel('head_x').subjects)} volunteers")

# %% [markdown]
# ## The identified population
# `run_mixed` writes `population.json`, `report.md`, `coverage.csv`, `ebes.csv` and `vpc.png`
# into the output folder (the same as `neckjax fit FILE --out DIR`). An existing result of the
# same configuration (hash) is reused.

# %%
pj = FIT_DIR / "population.json"
if not (pj.exists() and json.loads(pj.read_text()).get("config_hash") == cfg.hash):
    summary = run_mixed(cfg, FIT_DIR, log=print)
population = json.loads(pj.read_text())
print(f"converged: {population['converged']}, OFV {population['ofv']:.1f}")
for p in population["fixed_effects"]:
    flag = "  ON A BOUND" if p["at_bound"] else ""
    print(f"{p['name']:40s} {p['value']:9.4g} ± {p['se']:.2g} {p['unit']}{flag}")
for r in population["random_effects"]:
    print(f"random effect {r['name']}: {r['distribution']}, omega {r['omega']:.3g}, shrinkage "
          f"{r['shrinkage']:.2f}, supported: {r['supported']} {r['flag']}")
print("dropped:", [d["name"] for d in population["dropped_random_effects"]])

# %% [markdown]
# ## How well each volunteer is reproduced
# Two per-volunteer metrics, each volunteer on their own input with their own EBEs
# (`coverage.csv`): the **individual fit** — fraction of the measured samples within ±1 corridor
# SD of the model (|y_model − y_measured| ≤ SD(t)) — and **model in corridor** — fraction of the
# model's samples inside the corridor. The baseline of both is the volunteers' own curves inside
# the corridor (~70 %): what the corridor mean achieves as everyone's prediction.

# %%
import pandas as pd  # noqa: E402

cov = pd.read_csv(FIT_DIR / "coverage.csv")
print(cov.groupby("channel")[["fit_within_sd", "model_in_corridor", "measured_in_corridor"]]
      .agg(["mean", "min"]).round(2))
print("ISO/TS 18571 of the population mean on the mean input:",
      {k: round(v, 3) for k, v in population["iso18571_population_mean"].items()})
vpc = population["predictive_check"]
print(f"predictive check ({vpc['n']} virtual subjects): volunteers' samples inside the 5-95 % band",
      {k: round(v, 2) for k, v in vpc["inside_band_with_residual"].items()})
img = plt.imread(FIT_DIR / "vpc.png")
fig, ax = plt.subplots(figsize=(16, 3.6))
ax.imshow(img)
ax.axis("off")

# %% [markdown]
# ## An injury-risk study of the identified population
# `[population] from = ".../population.json"`: member m uses posterior draw m mod K of the
# population parameters, draws its own random effects from that draw's Ω, and is scaled to its
# own stature and mass. Frontal half-sine pulses (the fit's direction), reflex muscles as in the
# fit. P(NIC > 15) etc. come with a 90 % interval that includes the between-draw
# (identification) variance.

# %%
study = pop.load_config(find_file("studies/rear_population.toml"))
n_members = 16 if SMOKE else 200
study = pop.override(study, study.source, study={"name": "identified_frontal", "n": n_members,
                                                 "chunk_size": 8 if SMOKE else 50},
                     model={"muscles": "reflex", "t_end": 0.2, "n_save": 101},
                     crash={"rear_fraction": 0.0}, population={"from": str(pj)})
RUN_DIR = Path(tempfile.mkdtemp(prefix="neckjax_idpop_"))
state = pop.run(study, RUN_DIR, progress=False)
df = pop.load_results(RUN_DIR)
risk = pop.summarise(df)  # as the CLI's summary.json
for k in ("NIC>15", "Nij>1", "Nkm>1"):
    lo, hi = risk[f"P({k})_90pct"]
    print(f"P({k}) = {risk[f'P({k})']:.3f}, 90 % interval incl. identification [{lo:.3f}, {hi:.3f}]")
fig = pop.plot_distributions(df)
