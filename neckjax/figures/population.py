"""Figures of a population study: criterion distributions and exceedance curves."""

from __future__ import annotations

import numpy as np


def plot_distributions(df):
    """Histograms of NIC, Nij, Nkm and IV-NIC (max) with their thresholds, and the exceedance
    curves P(criterion > x), for the members that did not fail."""
    import matplotlib.pyplot as plt

    from neckjax.metrics import injury

    ok = df[df["status"] != "failed"]
    crits = (("NIC", injury.NIC_THRESHOLD, "m²/s²"), ("Nij", injury.NIJ_THRESHOLD, "-"),
             ("Nkm", injury.NKM_THRESHOLD, "-"), ("IVNIC", 1.0, "-"))  # fmt: skip
    fig, axes = plt.subplots(2, 4, figsize=(14, 6))
    for j, (col, thr, unit) in enumerate(crits):
        v = np.sort(ok[col].to_numpy())
        ax = axes[0, j]
        ax.hist(v, bins=max(5, min(40, len(v) // 5)), color="0.6")
        ax.axvline(thr, color="tab:red", label=f"threshold {thr:g}")
        ax.set_xlabel(f"{col} [{unit}]"), ax.set_ylabel("members"), ax.legend(fontsize=8)
        ax = axes[1, j]
        p_exc = 1.0 - np.arange(1, len(v) + 1) / max(len(v), 1)
        ax.step(v, p_exc, where="post")
        ax.axvline(thr, color="tab:red")
        ax.set_xlabel(f"{col} [{unit}]"), ax.set_ylabel("P(> x)"), ax.set_ylim(0, 1)
        ax.set_title(f"P({col} > {thr:g}) = {np.mean(v > thr):.2f}", fontsize=9)
    fig.suptitle(f"{len(ok)} members ({int((df['status'] == 'failed').sum())} failed)")
    fig.tight_layout()
    return fig
