"""Tables and figures of the frustum model (thesis Figs 7.5, 7.8, 7.10), shared by CLI and notebook.

Functions return plain NumPy data (engineering units only in labels: kN, mm, degrees) and
matplotlib figures; nothing is written here (the CLI writes atomically).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from neckjax.frustum.crush import History, fold_mean_force, instantaneous_force
from neckjax.frustum.geometry import fold_geometry, h0, theta_final
from neckjax.frustum.optimize import optimise_designs, profile_over_m
from neckjax.frustum.params import CrushOptions, FrustumDesign

__all__ = [
    "stack",
    "friction_cases",
    "friction_table",
    "fig78_data",
    "fig710_data",
    "fold_rows",
    "plot_force_displacement",
    "plot_fig78",
    "plot_fig710",
    "markdown_table",
]

_DEFAULT = CrushOptions()
FRICTIONS = (0.0, 0.1, 0.2, 0.3)


def stack(designs: list[FrustumDesign]) -> FrustumDesign:
    """A batched design (leaves of shape ``(n,)``) from a list of designs."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *designs)


def friction_cases(design: FrustumDesign, frictions=FRICTIONS) -> dict[str, FrustumDesign]:
    """``{"c_f=0.1": design with that friction, ..., "empty": design.empty()}``."""
    cases = {f"c_f={cf:g}": design.replace(c_f=cf) for cf in frictions}
    cases["empty"] = design.empty()
    return cases


def friction_table(
    design: FrustumDesign, frictions=FRICTIONS, a1: float = 1.0, opts: CrushOptions = _DEFAULT
) -> list[dict[str, float | str | bool]]:
    """Energy-favourable fold for each friction coefficient and the empty shell (one vmapped
    minimisation). Forces in N, lengths in m; ``h_over_h0`` with ``h0 = sqrt(2 R_top t0)``."""
    cases = friction_cases(design, frictions)
    opt = optimise_designs(stack(list(cases.values())), a1=a1, opts=opts)
    rows = []
    for i, name in enumerate(cases):
        f = jax.tree_util.tree_map(lambda x: float(np.asarray(x)[i]), opt.force)
        rows.append(
            dict(
                case=name,
                c_f=float(np.asarray(stack(list(cases.values())).c_f)[i]),
                m=float(opt.m[i]),
                h_over_h0=float(opt.h_over_h0[i]),
                h2=float(opt.h2[i]),
                F_bend=f.bend,
                F_hoop=f.hoop,
                F_shell=f.shell,
                F_ind=f.ind,
                F_fr=f.fr,
                F_inter=f.inter,
                F_foam=f.foam,
                F_total=f.total,
                cost_over_N=(f.shell + f.inter) / f.N,
                converged=bool(opt.converged[i]),
            )
        )
    return rows


def markdown_table(rows: list[dict], title: str = "") -> str:
    """The friction table as markdown (kN)."""
    head = "| case | m* | h2*/h0 | F̄_bend | F̄_hoop | F̄_ind | F̄_fr | F̄_foam | F̄ total | (F̄_shell+F̄_inter)/N |"
    out = ([f"**{title}**", ""] if title else []) + [head, "|" + "---|" * 10]
    for r in rows:
        out.append(
            f"| {r['case']} | {r['m']:.3f} | {r['h_over_h0']:.3f} | {r['F_bend'] / 1e3:.2f} | "
            f"{r['F_hoop'] / 1e3:.2f} | {r['F_ind'] / 1e3:.2f} | {r['F_fr'] / 1e3:.2f} | "
            f"{r['F_foam'] / 1e3:.2f} | {r['F_total'] / 1e3:.2f} | {r['cost_over_N']:.4f} |"
        )
    return "\n".join(out) + "\n"


@eqx.filter_jit
def _profiles(designs, ms, a1, opts):
    return jax.vmap(lambda d: profile_over_m(d, ms, a1, opts))(designs)


def fig78_data(
    design: FrustumDesign,
    frictions=FRICTIONS,
    ms: np.ndarray | None = None,
    a1: float = 1.0,
    opts: CrushOptions = _DEFAULT,
) -> dict[str, dict[str, np.ndarray]]:
    """Fig 7.8: ``(F̄_shell + F̄_inter)/N`` and ``h2*/h0`` versus m (h optimised at each m) for
    each friction coefficient and the empty shell; fold 1 by default (docs/frustum.md §12)."""
    ms = np.linspace(0.05, 0.95, 37) if ms is None else np.asarray(ms, dtype=float)
    cases = friction_cases(design, frictions)
    p = _profiles(stack(list(cases.values())), jnp.asarray(ms), jnp.asarray(a1, dtype=float), opts)
    out = {}
    for i, name in enumerate(cases):
        f = p.force
        out[name] = dict(
            m=ms,
            h_over_h0=np.asarray(p.h_over_h0[i]),
            F_norm=np.asarray((f.shell[i] + f.inter[i]) / f.N[i]),
            F_shell=np.asarray(f.shell[i]),
            F_inter=np.asarray(f.inter[i]),
        )
    return out


@eqx.filter_jit
def _fig710(designs, m, h_ratio, n, opts):
    def one(d):
        h2 = h_ratio * h0(d.R_top, d.t0)
        fold = fold_geometry(d, m, h2, jnp.asarray(1.0), d.R_top)
        th = theta_final(d.alpha) * jnp.arange(1, n + 1) / n
        f = instantaneous_force(d, fold, th, opts)
        mean = fold_mean_force(d, m, h2, 1.0, d.R_top, opts)
        return f.u, f.ind, f.fr, mean.ind, mean.fr

    return jax.vmap(one)(designs)


def fig710_data(
    design: FrustumDesign,
    alphas_deg=(0.0, 3.0, 6.0, 9.0, 12.0),
    m: float = 0.4,
    h_ratio: float = 0.8,
    c_f: float | None = None,
    n: int = 200,
    opts: CrushOptions = _DEFAULT,
) -> dict[float, dict[str, np.ndarray | float]]:
    """Fig 7.10: penetration and friction force versus crushing distance over fold 1 for several
    taper angles at ``m = 0.4``, ``h2 = 0.8 h0`` (the thesis' Fig 7.7 case). ``c_f`` defaults to
    the design's friction coefficient."""
    cf = design.c_f if c_f is None else c_f
    ds = [design.replace(alpha=math.radians(a), c_f=cf) for a in alphas_deg]
    u, ind, fr, mi, mf = _fig710(stack(ds), jnp.asarray(m), jnp.asarray(h_ratio), n, opts)
    return {
        a: dict(u=np.asarray(u[i]), F_ind=np.asarray(ind[i]), F_fr=np.asarray(fr[i]),
                mean_ind=float(mi[i]), mean_fr=float(mf[i]))  # fmt: skip
        for i, a in enumerate(alphas_deg)
    }


def fold_rows(history: History) -> list[dict[str, float | int | bool]]:
    """One row per active fold (SI units)."""
    f = jax.tree_util.tree_map(np.asarray, history.fold)
    rows = []
    for i in np.flatnonzero(np.asarray(history.active)):
        rows.append(
            dict(
                fold=int(i + 1), a1=float(f.a1[i]), m=float(f.m[i]), h2=float(f.h2[i]),
                h1=float(f.h1[i]), h_over_h0=float(f.h2[i] / f.h0[i]), R_b=float(f.R_b[i]),
                R_f=float(f.R_f[i]), u0=float(np.asarray(history.u0)[i]), du=float(f.du[i]),
                F_bend=float(f.bend[i]), F_hoop=float(f.hoop[i]), F_ind=float(f.ind[i]),
                F_fr=float(f.fr[i]), F_foam=float(f.foam[i]), F_mean=float(f.total[i]),
                running_mean=float(np.asarray(history.running_mean)[i]),
                converged=bool(np.asarray(history.converged)[i]),
            )  # fmt: skip
        )
    return rows


def plot_force_displacement(history: History, u: np.ndarray, force, stroke: float):
    """F(u) over the folds (capped instantaneous force), mean force per fold and running mean."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    act = np.asarray(history.active)
    u, F = np.asarray(u), np.asarray(force.capped)
    u0, du = np.asarray(history.u0), np.asarray(history.fold.du)
    mean, run = np.asarray(history.fold.total), np.asarray(history.running_mean)
    for i in np.flatnonzero(act):
        ax.plot(np.r_[u0[i], u[i]] * 1e3, np.r_[F[i, 0], F[i]] / 1e3, "C0", lw=1.2,
                label="instantaneous F (capped at squash load)" if i == 0 else None)  # fmt: skip
        ax.hlines(mean[i] / 1e3, u0[i] * 1e3, (u0[i] + du[i]) * 1e3, colors="C1",
                  label="mean force per fold" if i == 0 else None)  # fmt: skip
    ends = (u0 + du)[act]
    ax.step(np.r_[0.0, ends] * 1e3, np.r_[run[act][0], run[act]] / 1e3, "C2--", where="pre",
            label="running mean")  # fmt: skip
    ax.axvline(stroke * 1e3, color="k", lw=0.8, ls=":", label="length L")
    ax.set_xlabel("crushing distance u [mm]")
    ax.set_ylabel("force [kN]")
    ax.set_ylim(0, 1.1 * float(np.max(F[act])) / 1e3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_fig78(data: dict[str, dict[str, np.ndarray]]):
    """Fig 7.8 (a) normalised mean force vs m, (b) optimal fold length vs m."""
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for name, d in data.items():
        ls = "k--" if name == "empty" else "-"
        a.plot(d["m"], d["F_norm"], ls, label=name)
        b.plot(d["m"], d["h_over_h0"], ls, label=name)
        i = int(np.argmin(d["F_norm"]))
        a.plot(d["m"][i], d["F_norm"][i], "o", color=a.lines[-1].get_color(), ms=4)
    a.set_xlabel("folding parameter m")
    a.set_ylabel(r"$(\bar F_{shell}+\bar F_{inter})/N$")
    a.set_title("(a) mean crushing force")
    b.set_xlabel("folding parameter m")
    b.set_ylabel(r"$h_2^*/h_0$")
    b.set_title("(b) energy-favourable fold length")
    a.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_fig710(data: dict[float, dict]):
    """Fig 7.10: (a) penetration and (b) friction force over fold 1 for several taper angles."""
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for alpha, d in data.items():
        a.plot(d["u"] * 1e3, d["F_ind"] / 1e3, label=f"α = {alpha:g}°")
        b.plot(d["u"] * 1e3, d["F_fr"] / 1e3, label=f"α = {alpha:g}°")
    for ax, t in ((a, "(a) penetration of foam by shell"), (b, "(b) shell-foam friction")):
        ax.set_xlabel("crushing distance u [mm]")
        ax.set_ylabel("force [kN]")
        ax.set_title(t)
        ax.legend(fontsize=8)
    lim = max(float(np.percentile(d["F_ind"], 95)) for d in data.values()) / 1e3
    a.set_ylim(min(0.0, a.get_ylim()[0]), 1.3 * lim)
    fig.tight_layout()
    return fig
