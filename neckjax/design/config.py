"""TOML configuration of ``neckjax design`` (engineering units at the boundary, SI inside).

Format (``neckjax/design/default.toml`` is the shipped default; every section but ``[vehicle]``
and ``[absorber]`` is optional, every key has the default shown)::

    [vehicle]
    case = "rear-32kmh"      # built-in case whose pulse is the vehicle (sled) x acceleration, or
    # pulse = "sled.csv"     # a pulse file (CSV with units in the header, path relative to this file)
    # shift_time = false     # true: shift a pulse file that does not start at t = 0 (--shift-pulse)
    # force = false          # true: run a pulse file that fails the plausibility checks (--force)

    [seat]
    mass = 75.0              # seat + occupant [kg]
    stroke_available = 100.0 # seat travel available for crushing [mm]
    stroke_efficiency = 0.75 # usable stroke / absorber length before bottoming-out [-]
    k_bottom = 20000.0       # stiffness of a bottomed-out absorber [N/mm]

    [absorber]               # start design and fixed fields, units of neckjax.frustum.io
    t0 = 0.9                 # [mm]
    alpha = 2.0              # [deg]
    R_top = 20.0             # [mm]
    L = 140.0                # [mm]
    sigma_y = 125.0          # [MPa]
    sigma_foam = 0.0         # [MPa] (foam density follows sigma_foam, Gibson-Ashby)
    c_f = 0.0                # [-]
    n_absorbers = 1          # absorbers in parallel (integer >= 1)
    mass_budget = 1.0        # all absorbers together [kg]
    force_model = "mean"     # "mean" (fold-mean force) or "cells" (fold-resolved)

    [bounds]                 # design variables: [lo, hi] in the units above
    t0 = [0.5, 1.5]
    alpha = [0.0, 6.0]
    R_top = [12.0, 30.0]
    L = [100.0, 200.0]

    [objective]              # weights of criterion / rigid-seat value, and the penalty factor
    NIC = 1.0
    Nij = 0.0
    Nkm = 0.0
    penalty = 100.0

    [optimiser]
    n_start = 6              # Sobol' starts (plus the [absorber] design)
    n_local = 1              # best starts refined by Adam
    steps = 15               # Adam steps per refined start
    learning_rate = 0.1      # on the unconstrained (sigmoid) coordinates
    seed = 0

    [neck]
    params = "sagittal"      # or a params.json written by `neckjax simulate`/`fit`; its "run"
                             # block is the neck's run configuration unless a key below is given
    t_end = 0.15             # [s]
    # the RunConfig keys (neckjax.simulation.config): model, law, limits, gravity, muscles,
    # solver, rtol, atol, dt0, max_steps; defaults FORMAT_DEFAULTS["design"]:
    rtol = 1e-4
    atol = 1e-6
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import jax.numpy as jnp

from neckjax.core import schema
from neckjax.core.resources import read_toml
from neckjax.design.chain import ChainOptions
from neckjax.design.optimize import DESIGN_VARIABLES, DesignSpace
from neckjax.frustum.design import foam_density
from neckjax.frustum.params import ENGINEERING_UNITS, FrustumDesign
from neckjax.simulation.config import FIELDS as RUN_FIELDS
from neckjax.simulation.config import FORMAT_DEFAULTS, RunConfig, parse_table

__all__ = ["DesignConfig", "load_config", "DEFAULT_CONFIG"]

DEFAULT_CONFIG = Path(__file__).with_name("default.toml")

_SECTIONS = ("vehicle", "seat", "absorber", "bounds", "objective", "optimiser", "neck")
_SEAT = {"mass": ("kg", 75.0), "stroke_available": ("mm", 100.0),
         "stroke_efficiency": ("-", 0.75), "k_bottom": ("N/mm", 20000.0)}  # fmt: skip
_ABSORBER_EXTRA = {"n_absorbers": 1, "mass_budget": 1.0, "force_model": "mean"}
_OBJECTIVE = {"NIC": 1.0, "Nij": 0.0, "Nkm": 0.0, "penalty": 100.0}
_OPTIMISER = {"n_start": 6, "n_local": 1, "steps": 15, "learning_rate": 0.1, "seed": 0}
_NECK = {"params": "sagittal", "t_end": 0.15}  # + the RunConfig fields


@dataclasses.dataclass(frozen=True)
class DesignConfig:
    """A validated configuration (SI values)."""

    source: str
    vehicle_name: str
    vehicle: Any  # Pulse
    params_name: str
    params: Any  # NeckParams
    seat_mass: float  # [kg]
    stroke_available: float  # [m]
    stroke_efficiency: float  # [-]
    k_bottom: float  # [N/m]
    start: FrustumDesign
    n_absorbers: int
    mass_budget: float  # [kg]
    bounds: dict  # {name: (lo, hi)} SI
    weights: dict
    penalty: float
    optimiser: dict
    options: ChainOptions
    raw: dict  # the TOML as read

    def space(self) -> DesignSpace:
        names = tuple(self.bounds)
        return DesignSpace(
            self.start, names,
            jnp.asarray([self.bounds[n][0] for n in names]),
            jnp.asarray([self.bounds[n][1] for n in names]),
        )  # fmt: skip


def _num(path, sec, key, v, unit, *, integer=False, positive=True, lo=None, hi=None):
    """``v`` checked by :func:`neckjax.core.schema.check` (``positive``: > 0), named
    ``FILE: [sec].key``."""
    lo_open = False
    if positive and (lo is None or lo <= 0):
        lo, lo_open = 0.0, True
    spec = schema.Spec("int" if integer else "float", unit, lo=lo, hi=hi, lo_open=lo_open)
    return schema.check(f"{path}: [{sec}].{key}", spec, v)


def _table(path, data, sec, allowed):
    t = data.get(sec, {})
    if not isinstance(t, dict):
        raise ValueError(f"{path}: [{sec}] must be a table")
    bad = sorted(set(t) - set(allowed))
    if bad:
        raise ValueError(f"{path}: [{sec}] unknown key(s) {bad}; allowed: {list(allowed)}")
    return t


def load_config(path: str | Path) -> DesignConfig:
    """Read and validate a design configuration.

    Raises:
        FileNotFoundError: if ``path`` (or the pulse/params file it names) does not exist.
        ValueError: naming the file, the section and key, and the expected unit, for unknown
            sections or keys, missing required keys, wrong types and non-physical values.
    """
    from neckjax.io import read_pulse
    from neckjax.model.params import load_params, sagittal
    from neckjax.simulation.cases import CASE_NAMES, builtin

    path = Path(path)
    data = read_toml(path, "design config")
    bad = sorted(set(data) - set(_SECTIONS))
    if bad:
        raise ValueError(f"{path}: unknown section(s) {bad}; expected {list(_SECTIONS)}")
    for sec in ("vehicle", "absorber"):
        if sec not in data:
            raise ValueError(f"{path}: missing [{sec}] table")

    veh = _table(path, data, "vehicle", ("case", "pulse", "shift_time", "force"))
    if ("case" in veh) == ("pulse" in veh):
        raise ValueError(f"{path}: [vehicle] needs exactly one of 'case' (built-in) or 'pulse' (file)")
    if "case" in veh:
        if veh["case"] not in CASE_NAMES:
            raise ValueError(
                f"{path}: [vehicle].case must be one of {list(CASE_NAMES)}, got {veh['case']!r}"
            )
        vehicle, vname = builtin(veh["case"]).pulse, f"builtin:{veh['case']}"
    else:
        if not isinstance(veh["pulse"], str):
            raise ValueError(f"{path}: [vehicle].pulse must be a file name (string)")
        f = (path.parent / veh["pulse"]).resolve()
        if not f.exists():
            raise FileNotFoundError(f"{path}: [vehicle].pulse file not found: {f}")
        flags = {k: schema.check(f"{path}: [vehicle].{k}", schema.Spec("bool"), veh.get(k, False))
                 for k in ("shift_time", "force")}
        notes: list[str] = []
        vehicle = read_pulse(f, **flags, notes=notes, hints={
            "shift_hint": f"set [vehicle].shift_time = true in {path} to shift it",
            "force_hint": f"set [vehicle].force = true in {path} to run it anyway"})
        for n in notes:
            print(f"neckjax design: {n}", file=sys.stderr)
        vname = str(f)

    seat = _table(path, data, "seat", _SEAT)
    sv = {k: _num(path, "seat", k, seat.get(k, d), u) for k, (u, d) in _SEAT.items()}
    if sv["stroke_efficiency"] > 1.0:
        raise ValueError(f"{path}: [seat].stroke_efficiency must be <= 1 [-], got {sv['stroke_efficiency']}")

    ab = _table(path, data, "absorber", list(ENGINEERING_UNITS) + list(_ABSORBER_EXTRA))
    eng = {k: v for k, v in ab.items() if k in ENGINEERING_UNITS}
    for k in ("t0", "alpha", "R_top", "L", "sigma_y"):
        if k not in eng:
            raise ValueError(f"{path}: [absorber] missing required key {k} [{ENGINEERING_UNITS[k][0]}]")
    for k, v in eng.items():
        _num(path, "absorber", k, v, ENGINEERING_UNITS[k][0], positive=False)
    eng.setdefault("sigma_foam", 0.0)
    from neckjax.frustum.io import check_wall

    check_wall(path, eng, "absorber")
    n_abs = _num(path, "absorber", "n_absorbers", ab.get("n_absorbers", 1), "-", integer=True)
    budget = _num(path, "absorber", "mass_budget", ab.get("mass_budget", 1.0), "kg")
    fm = ab.get("force_model", "mean")
    if fm not in ("mean", "cells"):
        raise ValueError(f"{path}: [absorber].force_model must be 'mean' or 'cells', got {fm!r}")
    eng.setdefault("rho_foam", float(foam_density(eng["sigma_foam"] * 1e6)))
    try:
        start = FrustumDesign.from_engineering(**eng)
    except ValueError as err:
        raise ValueError(f"{path}: [absorber]: {err}") from None

    bt = _table(path, data, "bounds", DESIGN_VARIABLES)
    if not bt:
        raise ValueError(f"{path}: [bounds] needs at least one of {list(DESIGN_VARIABLES)}")
    bounds = {}
    for k, v in bt.items():
        unit, f = DESIGN_VARIABLES[k]
        if not (isinstance(v, list) and len(v) == 2):
            raise ValueError(f"{path}: [bounds].{k} must be [lo, hi] [{unit}], got {v!r}")
        lo, hi = (_num(path, "bounds", k, x, unit, positive=False) for x in v)
        if not lo < hi:
            raise ValueError(f"{path}: [bounds].{k} must satisfy lo < hi [{unit}], got {v}")
        s = float(eng[k]) if k in eng else None
        if s is not None and not lo <= s <= hi:
            raise ValueError(f"{path}: [absorber].{k} = {s} [{unit}] lies outside [bounds].{k} = {v}")
        try:  # the corners must be physical designs
            start.replace(**{k: lo * f}), start.replace(**{k: hi * f})
        except ValueError as err:
            raise ValueError(f"{path}: [bounds].{k} = {v} [{unit}]: {err}") from None
        bounds[k] = (lo * f, hi * f)
    if "t0" in bounds or "R_top" in bounds:
        t_hi = bounds.get("t0", (0, float(start.t0)))[1]
        r_lo = bounds.get("R_top", (float(start.R_top), 0))[0]
        if not t_hi < r_lo:
            raise ValueError(f"{path}: [bounds] allow t0 >= R_top (largest t0 {t_hi * 1e3:g} mm, "
                             f"smallest R_top {r_lo * 1e3:g} mm)")  # fmt: skip

    ob = _table(path, data, "objective", _OBJECTIVE)
    w = {c: _num(path, "objective", c, ob.get(c, _OBJECTIVE[c]), "-", positive=False, lo=0.0)
         for c in ("NIC", "Nij", "Nkm")}  # fmt: skip
    w = {c: v for c, v in w.items() if v > 0}
    if not w:
        raise ValueError(f"{path}: [objective] needs a positive weight on NIC, Nij or Nkm")
    penalty = _num(path, "objective", "penalty", ob.get("penalty", 100.0), "-")

    op = _table(path, data, "optimiser", _OPTIMISER)
    ov = {}
    for k, d in _OPTIMISER.items():
        integer = k != "learning_rate"
        ov[k] = _num(path, "optimiser", k, op.get(k, d), "-", integer=integer,
                     positive=k not in ("seed", "steps"), lo=0 if integer else None)  # fmt: skip
    if ov["n_local"] > ov["n_start"] + 1:
        raise ValueError(f"{path}: [optimiser].n_local must be <= n_start + 1, got {ov['n_local']}")

    nk = _table(path, data, "neck", list(_NECK) + list(RUN_FIELDS))
    pname = nk.get("params", "sagittal")
    if not isinstance(pname, str):
        raise ValueError(f"{path}: [neck].params must be 'sagittal' or a params.json file name")
    if pname == "sagittal":
        params = sagittal()
    else:
        pf = (path.parent / pname).resolve()
        if not pf.exists():
            raise FileNotFoundError(f"{path}: [neck].params file not found: {pf}")
        params = load_params(pf)
        from neckjax.model.params import check_plane

        check_plane(params.plane, "sagittal", f"{path}: [neck].params {pf}",
                    what="a seat design (fore-aft vehicle pulse)")
    t_end = _num(path, "neck", "t_end", nk.get("t_end", 0.15), "s")
    if t_end > float(vehicle.t_last) + 1e-12:
        raise ValueError(f"{path}: [neck].t_end = {t_end} s is after the last pulse sample "
                         f"({float(vehicle.t_last):g} s)")  # fmt: skip
    base = FORMAT_DEFAULTS["design"]
    if pname != "sagittal":  # a parameter set written by neckjax carries its run configuration
        from neckjax.simulation.config import read_record

        notes: list[str] = []
        rec = read_record(pf)
        if rec:
            base = RunConfig.from_record(rec, str(pf), base=base, notes=notes)
        for n in notes:  # an older file: the fields it lacks, and the value used instead
            print(f"neckjax design: note: {n}", file=sys.stderr)
    run = parse_table(str(path), "neck", nk, base=base)
    opts = ChainOptions(
        force_model=fm, t_end=t_end, n_save=round(t_end / 5e-4) + 1,
        nic_window=(0.0, min(0.150, t_end)), run=run,
    )  # fmt: skip
    return DesignConfig(
        str(path), vname, vehicle, pname, params, sv["mass"], sv["stroke_available"] * 1e-3,
        sv["stroke_efficiency"], sv["k_bottom"] * 1e3, start, n_abs, budget, bounds, w, penalty,
        ov, opts, data,
    )  # fmt: skip
