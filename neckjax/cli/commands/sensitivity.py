"""``neckjax sensitivity CONFIG --out DIR``: gradients/elasticities at nominal and Sobol' indices.

CONFIG (TOML, see ``studies/rear_sensitivity.toml``)::

    [gradients]            # optional: d criterion / d every parameter at the nominal set
    case = "rear-32kmh"    # built-in case (pulse, head mass)
    t_end = 0.15           # [s]
    criteria = ["NIC", "Nij", "Nkm", "IVNIC"]
    temperature = 0.01     # smooth-max temperature of the criteria
    [sobol]                # optional: variance-based indices over a few factors
    n = 64                 # base sample (power of 2): n (D + 2) simulations
    seed = 0
    batch_size = 32
    t_end = 0.3
    [sobol.factors]        # name = [low, high], uniform; see neckjax.studies.sensitivity.NECK_FACTORS
    head_mass = [3.5, 6.0]

Writes ``DIR/elasticities.csv``, ``DIR/tornado.png``, ``DIR/sobol.csv``, ``DIR/sobol.png`` and
``DIR/summary.json`` atomically; ``summary.json`` lists them (``manifest``), and a rerun into the same
folder removes the files an earlier ``sensitivity`` listed there and did not write again.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

_KEYS = {
    "gradients": {"case", "t_end", "criteria", "temperature", "max_steps"},
    "sobol": {"n", "seed", "batch_size", "t_end", "factors"},
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, metavar="CONFIG.toml",
                   help="sensitivity study (TOML; see studies/rear_sensitivity.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output folder, created if needed (required); files of an earlier "
                        "sensitivity run there that this run does not write are removed")  # fmt: skip
    p.add_argument("--no-plots", action="store_true",
                   help="write no tornado.png / sobol.png (default: write them)")


def load(path: Path) -> dict:
    from neckjax.core.resources import read_toml

    cfg = read_toml(path, "sensitivity config")
    bad = sorted(set(cfg) - set(_KEYS))
    if bad or not cfg:
        raise ValueError(f"{path}: expected sections {sorted(_KEYS)}, got unknown {bad}")
    for sec, keys in _KEYS.items():
        extra = sorted(set(cfg.get(sec, {})) - keys)
        if extra:
            raise ValueError(f"{path}: unknown key(s) in [{sec}]: {extra}; expected {sorted(keys)}")
    if "sobol" in cfg:
        from neckjax.studies.sensitivity import NECK_FACTORS

        f = cfg["sobol"].get("factors", {})
        if not f:
            raise ValueError(f"{path}: [sobol.factors] needs at least one factor")
        for name, b in f.items():
            if name not in NECK_FACTORS:
                raise ValueError(f"{path}: unknown factor {name!r}; expected {sorted(NECK_FACTORS)}")
            if not (isinstance(b, list) and len(b) == 2 and b[0] < b[1]):
                raise ValueError(f"{path}: factor {name!r} needs [low, high] with low < high")
    return cfg


def run(args) -> int:
    import pandas as pd

    from neckjax.core.atomic import Outputs, check_out_dir
    from neckjax.core.version import __version__
    from neckjax.model.params import sagittal, with_head_mass
    from neckjax.simulation.cases import builtin
    from neckjax.studies import sensitivity as sens

    check_out_dir(args.out)
    cfg = load(args.config)
    out: Path = args.out
    files = Outputs(out, "sensitivity")
    atomic_path, savefig = files.atomic, files.savefig
    summary: dict = {"config": cfg, "neckjax": __version__}
    if "gradients" in cfg:
        g = cfg["gradients"]
        case = builtin(g.get("case", "rear-32kmh"))
        params = with_head_mass(sagittal(), case.head_mass)
        values, grads = sens.criterion_gradients(
            params, case.pulse, names=tuple(g.get("criteria", sens.MAIN_CRITERIA)),
            temperature=g.get("temperature", 0.01), t_end=g.get("t_end", case.t_end),
            max_steps=g.get("max_steps", 16384),
        )  # fmt: skip
        table = sens.elasticity_table(values, grads, params)
        with atomic_path("elasticities.csv") as tmp:
            table.to_csv(tmp, index=False)
        summary["values_at_nominal"] = values
        if not args.no_plots:
            savefig(_tornado(table), "tornado.png", dpi=120)
    if "sobol" in cfg:
        s = cfg["sobol"]
        names = list(s["factors"])
        problem = {"names": names, "bounds": [s["factors"][k] for k in names]}
        model = sens.neck_model(names, t_end=s.get("t_end", 0.3))
        res = sens.sobol_indices(model, problem, int(s.get("n", 64)), seed=int(s.get("seed", 0)),
                                 batch_size=int(s.get("batch_size", 32)))  # fmt: skip
        rows = []
        for crit in sens.MAIN_CRITERIA:
            for i, name in enumerate(names):
                rows.append({"criterion": crit, "factor": name,
                             **{k: float(res[crit][k][i]) for k in ("S1", "S1_conf", "ST", "ST_conf")}})  # fmt: skip
        df = pd.DataFrame(rows)
        with atomic_path("sobol.csv") as tmp:
            df.to_csv(tmp, index=False)
        summary["sobol_runs"] = int(res["X"].shape[0])
        summary["P(NIC>15) over the Sobol sample"] = float(np.mean(res["Y"]["NIC"] > 15.0))
        if not args.no_plots:
            savefig(_sobol_bars(df), "sobol.png", dpi=120)
    for name in files.finish(summary, "summary.json"):
        print(f"removed {out / name} (written by an earlier run, not by this one)")
    print(f"wrote {out}")
    return 0


def _tornado(table, top: int = 12):
    import matplotlib.pyplot as plt

    crits = list(dict.fromkeys(table["criterion"]))
    fig, axes = plt.subplots(1, len(crits), figsize=(4 * len(crits), 4.5), squeeze=False)
    for ax, c in zip(axes[0], crits):
        t = table[table.criterion == c].copy()
        t["label"] = t.field + " " + t.joint
        t = t.reindex(t.elasticity.abs().sort_values(ascending=False).index).head(top)[::-1]
        ax.barh(t.label, t.elasticity, color=np.where(t.elasticity > 0, "tab:red", "tab:blue"))
        ax.set_title(f"{c}: elasticity"), ax.axvline(0, color="k", lw=0.5)
    fig.tight_layout()
    return fig


def _sobol_bars(df):
    import matplotlib.pyplot as plt

    crits = list(dict.fromkeys(df["criterion"]))
    fig, axes = plt.subplots(1, len(crits), figsize=(3.5 * len(crits), 3.5), squeeze=False)
    for ax, c in zip(axes[0], crits):
        t = df[df.criterion == c]
        x = np.arange(len(t))
        ax.bar(x - 0.2, t.S1, 0.4, yerr=t.S1_conf, label="S1")
        ax.bar(x + 0.2, t.ST, 0.4, yerr=t.ST_conf, label="ST")
        ax.set_xticks(x, t.factor, rotation=30, ha="right"), ax.set_title(c)
    axes[0][0].legend()
    fig.tight_layout()
    return fig

