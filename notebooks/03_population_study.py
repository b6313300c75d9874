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
# # 03 — A rear-impact occupant population
#
# Occupants are drawn from `studies/rear_population.toml`: sex, stature and body mass (NHANES
# 2015-2018 adults, truncated normals), per-joint log-normal stiffness and damping factors, and a
# half-sine T1 pulse of random Δv and duration. Each occupant's head-neck model is the thesis set
# scaled geometrically to his or her size (Mertz 1984: lengths ∝ stature, masses ∝ body mass,
# inertia ∝ m L², moments ∝ L³). The population runs in chunks of one jitted, vmapped solve each,
# written to Parquet per chunk (a rerun resumes), and the neck injury criteria NIC, Nij and Nkm
# are computed for every member.
#
# The full study is 1 000 members (`neckjax population studies/rear_population.toml --out
# out/rear_population` runs the same thing from the command line). With `SMOKE=1` (CI) the same
# code runs 16 members over 200 ms with pulses of at most 150 ms: the numbers printed then are
# those of that small sample, not of the study.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from neckjax.core.resources import find_file
from neckjax.metrics import injury
from neckjax.studies import population as pop

SMOKE = os.environ.get("SMOKE", "0") == "1"  # SMOKE=1 (CI): 16 members, 200 ms


CONFIG = find_file("studies/rear_population.toml")
cfg = pop.load_config(CONFIG)
if SMOKE:
    cfg = pop.override(cfg, str(CONFIG), study={"n": 16, "chunk_size": 8}, model={"t_end": 0.2, "n_save": 101})
    RUN_DIR = Path(tempfile.mkdtemp(prefix="neckjax_pop_smoke_"))  # always computed afresh
else:
    # the CLI's run directory: a study already run by `neckjax population ... --out out/rear_population`
    # (same configuration hash) is loaded, not recomputed; an unfinished one is resumed
    RUN_DIR = CONFIG.parent.parent / "out" / cfg["study"]["name"]
print(f"{CONFIG.name}: {cfg['study']['n']} members, chunks of {cfg['study']['chunk_size']}, "
      f"seed {cfg['study']['seed']}, t_end {cfg['model']['t_end']} s, rtol {cfg['solver']['rtol']:g}")
print(f"run directory: {RUN_DIR}")

# %% [markdown]
# ## The sample
# Drawn from one seed with `jax.random` (the same configuration gives bit-identical members).

# %%
members = pop.sample(cfg)
female = members["female"]
fig, axes = plt.subplots(1, 4, figsize=(16, 3.5))
for sel, lab in ((~female, "male"), (female, "female")):
    axes[0].hist(members["stature"][sel], bins=20, alpha=0.6, label=lab)
    axes[1].hist(members["mass"][sel], bins=20, alpha=0.6, label=lab)
axes[0].set(xlabel="stature [m]", ylabel="members")
axes[1].set(xlabel="body mass [kg]")
axes[2].hist(members["delta_v"], bins=20, color="0.5")
axes[2].set(xlabel="Δv [m/s]")
axes[3].hist(members["damping_factor"].ravel(), bins=30, color="0.5", label="damping")
axes[3].hist(members["stiffness_factor"].ravel(), bins=30, alpha=0.6, label="stiffness")
axes[3].set(xlabel="per-joint factor (log-normal, median 1)")
axes[0].legend(), axes[3].legend()
fig.tight_layout()
print(f"{female.sum()} female, {(~female).sum()} male; Δv {members['delta_v'].min():.2f}..{members['delta_v'].max():.2f} m/s, "
      f"pulse {1e3 * members['duration'].min():.0f}..{1e3 * members['duration'].max():.0f} ms")

# %% [markdown]
# ## Run (resumable)
# Finished chunks already in the run directory are skipped, so rerunning this cell after an
# interruption computes only what is missing. Members whose solve fails are retried at a tighter
# tolerance and reported with `status`; they never abort the batch.

# %%
state = pop.run(cfg, RUN_DIR, progress=not SMOKE)
print(state)
df = pop.load_results(RUN_DIR)
summary = pop.summarise(df)
print({k: summary[k] for k in ("members", "n_ok", "n_retried", "n_failed")})
ok = df[df["status"] != "failed"]
print(f"solver steps per member: median {ok['num_steps'].median():.0f}, max {ok['num_steps'].max()}")

# %% [markdown]
# ## Distributions of NIC, Nij, Nkm (and IV-NIC)
# Histograms with the thresholds (NIC 15 m²/s², Nij 1, Nkm 1, IV-NIC 1) and exceedance curves.
# IV-NIC divides each level's peak rotation by its physiological range (Panjabi et al. 2001 at
# 1 N·m, `docs/injury_criteria.md`); LIMFRAC, the fraction of the model's rotational limits
# reached, is a diagnostic of the model state (~1 once a joint is at its stop), not IV-NIC.

# %%
fig = pop.plot_distributions(df)
for col in ("NIC", "Nij", "Nkm", "IVNIC", "LIMFRAC"):
    q = np.percentile(ok[col], [5, 50, 95])
    print(f"{col:6s} 5% {q[0]:7.3f}   median {q[1]:7.3f}   95% {q[2]:7.3f}")

# %% [markdown]
# ## P(NIC > 15) with a confidence interval
# Each member exceeds or not: the count is binomial, so the 95 % interval is the exact
# (Clopper-Pearson) interval of the proportion; the Wilson interval is shown beside it. This is
# the sampling uncertainty of the estimate for this population model only, not the uncertainty of
# the model itself.

# %%
exceed = {}
for col, thr in (("NIC", injury.NIC_THRESHOLD), ("Nij", injury.NIJ_THRESHOLD), ("Nkm", injury.NKM_THRESHOLD)):
    k, n = int((ok[col] > thr).sum()), len(ok)
    test = stats.binomtest(k, n)
    cp, wi = test.proportion_ci(0.95, method="exact"), test.proportion_ci(0.95, method="wilson")
    exceed[col] = (k / n, cp.low, cp.high)
    print(f"P({col} > {thr:g}) = {k}/{n} = {k / n:.3f}   95% CI exact [{cp.low:.3f}, {cp.high:.3f}], "
          f"Wilson [{wi.low:.3f}, {wi.high:.3f}]")
assert summary["P(NIC>15)"] == exceed["NIC"][0]  # the same number as the CLI's summary.json

# %% [markdown]
# ## NIC against crash severity and occupant size
# NIC is driven by the T1 pulse (Δv and its duration set the acceleration) and modulated by the
# occupant: a longer, heavier neck has lower natural frequencies. Spearman's rank correlation per
# factor, and a least-squares fit of log NIC on standardised Δv, pulse duration, stature and mass
# (coefficients: relative change of NIC per standard deviation of the factor).

# %%
factors = {"delta_v": "Δv [m/s]", "duration": "pulse duration [s]", "stature": "stature [m]", "mass": "body mass [kg]"}
for f in factors:
    rho, pval = stats.spearmanr(ok[f], ok["NIC"])
    print(f"Spearman ρ(NIC, {f:8s}) = {rho:+.2f}  (p = {pval:.2g})")
X = np.column_stack([(ok[f] - ok[f].mean()) / ok[f].std() for f in factors])
X = np.column_stack([np.ones(len(ok)), X])
assert np.all(ok["NIC"] > 0)  # rear impacts: NIC > 0 for every member (log-linear fit below)
coef, *_ = np.linalg.lstsq(X, np.log(ok["NIC"].to_numpy()), rcond=None)
fit = X @ coef
r2 = 1 - np.sum((np.log(ok["NIC"]) - fit) ** 2) / np.sum((np.log(ok["NIC"]) - np.log(ok["NIC"]).mean()) ** 2)
print("log NIC ≈ " + f"{coef[0]:.2f} " + " ".join(f"{c:+.3f}·z({f})" for c, f in zip(coef[1:], factors))
      + f"   (R² = {r2:.2f})")

fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
fem = ok["female"].to_numpy()
for sel, lab, mk in ((~fem, "male", "o"), (fem, "female", "^")):
    axes[0].scatter(ok["delta_v"][sel], ok["NIC"][sel], s=12, marker=mk, alpha=0.6, label=lab)
sc = axes[1].scatter(ok["stature"], ok["NIC"], c=ok["delta_v"], s=12, cmap="viridis")
fig.colorbar(sc, ax=axes[1], label="Δv [m/s]")
for a, f in zip(axes[:2], ("delta_v", "stature")):
    a.axhline(injury.NIC_THRESHOLD, color="tab:red", lw=1, label="NIC 15")
    a.set(xlabel=factors[f], ylabel="NIC [m²/s²]")
    a.grid(alpha=0.3)
axes[0].legend(fontsize=8)
# exceedance by Δv bin (with the exact 95 % interval per bin)
n_bins = 4 if SMOKE else 8
edges = np.quantile(ok["delta_v"], np.linspace(0, 1, n_bins + 1))
which = np.clip(np.searchsorted(edges, ok["delta_v"], side="right") - 1, 0, n_bins - 1)
centres, p, lo, hi = [], [], [], []
for j, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
    sel = which == j
    k, n = int((ok["NIC"][sel] > injury.NIC_THRESHOLD).sum()), int(sel.sum())
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    centres.append(0.5 * (a + b)), p.append(k / n), lo.append(ci.low), hi.append(ci.high)
p, lo, hi = map(np.asarray, (p, lo, hi))
axes[2].errorbar(centres, p, yerr=[p - lo, hi - p], fmt="o-", capsize=3)
axes[2].set(xlabel="Δv [m/s] (bin centre, equal-count bins)", ylabel="P(NIC > 15)", ylim=(-0.02, 1.02))
axes[2].grid(alpha=0.3)
fig.tight_layout()
