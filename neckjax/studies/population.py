"""Occupant populations: seeded sampling, scaled parameter sets and resumable chunked batch runs.

**Sampling** (:func:`sample`). Each member has a sex (Bernoulli ``female_fraction``), a stature H [m]
and a body mass M [kg] (independent normals truncated to the configured ranges, per sex), per-joint
log-normal factors (median 1) on the stiffness and on the damping, and a crash: Δv [m/s], pulse
duration T [s] (truncated normals) and a direction (rear with probability ``rear_fraction``, else
frontal). The T1 pulse is a half-sine of peak π Δv / (2T), as the built-in cases. Draws use
``jax.random`` (threefry) from one seed, each quantity from its own ``fold_in`` stream, in float64:
the same configuration gives bit-identical members, and bit-identical results on the same machine and
JAX version (a member's numbers can differ at the solver-tolerance level between batch compositions,
so chunking is part of the configuration).

**Scaling law** (:func:`member_params`). Dimensional analysis with independent length and mass
ratios, after Mertz H.J. (1984), "A procedure for normalizing impact response data", SAE 840884,
and Eppinger R.H. et al. (1984), SAE 840885, with equal elastic modulus:

    λ_L = H / H_ref,  λ_m = M / M_ref
    link lengths ∝ λ_L;  segment and head masses ∝ λ_m;  inertias ∝ λ_m λ_L²
    moments (Camacho A) ∝ λ_L³;  exponent B, angles, limits unchanged
    rotational damping ∝ √(k I) ∝ λ_L^2.5 λ_m^0.5  (time scale √(I/k) kept consistent)
    axial stiffness ∝ λ_L;  axial damping ∝ √(λ_L λ_m)

``H_ref``, ``M_ref`` are the size the nominal set represents (the thesis model is a 50th percentile
male: 1.75 m, 78 kg, the Hybrid III 50th male nominal). The stiffness and damping factors are applied
after scaling.

**Configuration** (:func:`load_config`, :func:`validate_config`): a frozen, typed
:class:`PopulationConfig` (sections ``study``, ``model``, ``occupant`` with ``male``/``female``,
``variability``, ``crash``, ``solver``); every key is checked once, and errors name the file and the
key. ``solver.solver`` (optional) names the ODE solver passed to ``simulate(solver=NAME)``;
without it ``simulate`` uses its default, so the study follows the project's default solver.

**Execution** (:func:`run`). Members are split into chunks of ``chunk_size``; each chunk is one
jitted ``vmap`` of ``simulate(..., throw=False)`` plus the injury criteria, returning only the
per-member criteria (a few numbers per member, never the histories), written as one Parquet file.
A vmapped adaptive solve takes as many steps as its slowest member, so by default
(``group_by = "cost"``) members are sorted by a cheap cost predictor (:func:`predicted_cost`: Δv,
pulse duration, stature and damping) before chunking, and members of similar cost share a chunk; results carry
their member number and :func:`load_results` returns them in member order. Members whose solve
failed are rerun with tighter settings (``retry_rtol_factor``, ``retry_max_steps``); members that
still fail are recorded with ``status="failed"`` and NaN criteria, never aborting the batch. Each
chunk is written atomically to ``DIR/chunks/chunk_XXXXX.parquet``; a rerun checks the finished chunks
(a damaged file is named, with the advice to delete it) and skips them. ``DIR`` holds
``config.json`` with the configuration hash, and a run directory from a different configuration is
refused. By default the chunks run in one worker process per usable CPU (``os.sched_getaffinity``),
each pinned to its CPU with single-threaded XLA, the most expensive chunks first; the calling
process writes the files, which are identical to those of the serial backend. ``backend="dask"``
runs them as ``dask.distributed`` tasks instead.

``NIC`` is computed with Boström's rear-impact sign for every member; ``NIC_front`` (the sign flipped)
is stored too for frontal members (``rear == False``).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

# ---- configuration -------------------------------------------------------------------------
#: Defaults and the complete set of known keys (anything else is an error). The sex tables are
#: ``[occupant.male]`` / ``[occupant.female]`` in the TOML file and top-level ``male`` / ``female``
#: in the resolved dictionary (:meth:`PopulationConfig.to_dict`, ``config.json``).
DEFAULTS: dict[str, dict[str, Any]] = {
    "study": {"name": "population", "seed": 0, "n": 100, "chunk_size": 25, "group_by": "cost"},
    "model": {
        "nominal": "sagittal", "model": "1dof", "law": "camacho", "limits": "smooth",
        "t_end": 0.3, "n_save": 151,
    },  # fmt: skip
    "occupant": {
        "female_fraction": 0.5, "reference_stature": 1.75, "reference_mass": 78.0,
    },  # fmt: skip
    "male": {
        "stature_mean": 1.754, "stature_sd": 0.076, "stature_range": [1.50, 2.05],
        "mass_mean": 90.6, "mass_sd": 19.0, "mass_range": [45.0, 160.0],
    },  # fmt: skip
    "female": {
        "stature_mean": 1.617, "stature_sd": 0.070, "stature_range": [1.40, 1.90],
        "mass_mean": 77.5, "mass_sd": 19.0, "mass_range": [38.0, 150.0],
    },  # fmt: skip
    "variability": {"stiffness_log_sd": 0.2, "damping_log_sd": 0.3},
    "crash": {
        "delta_v_mean": 4.0, "delta_v_sd": 1.0, "delta_v_range": [1.0, 8.0],
        "duration_mean": 0.100, "duration_sd": 0.015, "duration_range": [0.06, 0.15],
        "rear_fraction": 1.0,
    },  # fmt: skip
    "solver": {
        "solver": None, "rtol": 1e-5, "atol": 1e-7, "max_steps": 16384,
        "retry_rtol_factor": 0.1, "retry_max_steps": 65536,
    },  # fmt: skip
}
_TOP = ("study", "model", "occupant", "variability", "crash", "solver")
_SEX_SECTIONS = ("male", "female")  # nested under [occupant]
#: Chunk assignment: in member order, sorted by Δv, or sorted by the predicted solver cost
#: (:func:`predicted_cost`). A vmapped adaptive solve runs as many steps as its slowest member, so
#: members of similar cost should share a chunk.
GROUP_BY = ("none", "delta_v", "cost")
#: Default tolerances (rtol 1e-5, atol 1e-7): on members spread over ``studies/rear_population.toml``
#: NIC, Nij, Nkm and IV-NIC stay within 6e-6 relative of an rtol 1e-9 reference with Kvaerno5 and
#: with Rodas5P (at rtol 1e-4: 6e-6 and 2.3e-4; at 1e-3: 1.7e-4 and 1.2e-3), a wide margin on the
#: 1e-3 target (``benchmarks/results/population.md``).
#: Plausible bounds for an adult occupant (reject configurations outside them).
MASS_BOUNDS = (30.0, 250.0)  # [kg]
STATURE_BOUNDS = (1.20, 2.30)  # [m]


@dataclasses.dataclass(frozen=True)
class SexConfig:
    """Stature [m] and body mass [kg] of one sex: truncated normals (mean, sd, [min, max])."""

    stature_mean: float
    stature_sd: float
    stature_range: tuple[float, float]
    mass_mean: float
    mass_sd: float
    mass_range: tuple[float, float]


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    name: str
    seed: int
    n: int  #: members
    chunk_size: int  #: members per vmapped solve and per Parquet file
    group_by: str  #: one of :data:`GROUP_BY`


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    nominal: str  #: "sagittal", "frontal" or a parameter JSON written by neckjax
    model: str  #: "1dof" | "2dof"
    law: str  #: "camacho" | "thesis"
    limits: str  #: "smooth" | "stop" | "none"
    t_end: float  #: [s]
    n_save: int  #: save points over [0, t_end]


@dataclasses.dataclass(frozen=True)
class OccupantConfig:
    female_fraction: float  #: P(female)
    reference_stature: float  #: [m] size the nominal set represents
    reference_mass: float  #: [kg]
    male: SexConfig
    female: SexConfig


@dataclasses.dataclass(frozen=True)
class VariabilityConfig:
    stiffness_log_sd: float  #: log-sd of the per-joint factor on Camacho A (median 1)
    damping_log_sd: float  #: log-sd of the per-joint factor on the dampings (median 1)


@dataclasses.dataclass(frozen=True)
class CrashConfig:
    delta_v_mean: float  #: [m/s]
    delta_v_sd: float
    delta_v_range: tuple[float, float]
    duration_mean: float  #: [s] half-sine duration
    duration_sd: float
    duration_range: tuple[float, float]
    rear_fraction: float  #: P(rear); the rest are frontal


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    solver: str | None  #: ``simulate(solver=...)`` by name; None: simulate's default
    rtol: float
    atol: float
    max_steps: int
    retry_rtol_factor: float  #: failed members are rerun at rtol, atol x this ...
    retry_max_steps: int  #: ... with this step budget


@dataclasses.dataclass(frozen=True)
class PopulationConfig:
    """A validated population study (see ``studies/rear_population.toml``); build it with
    :func:`load_config` or :func:`validate_config`. Frozen: derive variants with :meth:`replace`.
    ``cfg["study"]["n"]`` (the resolved dictionary) still works for older scripts."""

    study: StudyConfig
    model: ModelConfig
    occupant: OccupantConfig
    variability: VariabilityConfig
    crash: CrashConfig
    solver: SolverConfig
    source: str = "config"  #: the file (or "config") errors name

    def to_dict(self) -> dict[str, Any]:
        """The resolved dictionary (the layout of :data:`DEFAULTS`, written to ``config.json``).
        ``solver.solver`` is left out while it is None, so run directories made before the key
        existed keep their configuration hash."""
        d = {sec: dataclasses.asdict(getattr(self, sec)) for sec in _TOP}
        for sex in _SEX_SECTIONS:
            d[sex] = d["occupant"].pop(sex)
        for sec in d.values():
            for k, v in sec.items():
                if isinstance(v, tuple):
                    sec[k] = list(v)
        if d["solver"]["solver"] is None:
            del d["solver"]["solver"]
        return d

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.to_dict()[section]

    def replace(self, source: str | None = None, **sections) -> PopulationConfig:
        """A validated copy with ``sections`` (e.g. ``study={"n": 8}``,
        ``occupant={"female": {"mass_sd": 5.0}}``) merged in."""
        return override(self, self.source if source is None else source, **sections)

    @property
    def hash(self) -> str:
        return config_hash(self)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _number(src: str, key: str, v, unit: str, *, lo=None, hi=None, lo_open=False, integer=False):
    """``v`` as float (int if ``integer``) or a ``ValueError`` naming ``src`` and ``key``."""
    what = "an integer" if integer else "a finite number"
    if not _is_number(v) or (integer and not isinstance(v, int)):
        raise ValueError(f"{src}: {key} must be {what} [{unit}], got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{src}: {key} must be {'>' if lo_open else '>='} {lo} [{unit}], got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{src}: {key} must be <= {hi} [{unit}], got {v!r}")
    return int(v) if integer else float(v)


def _range(src: str, key: str, rng, lo_ok: float, hi_ok: float, unit: str) -> tuple[float, float]:
    if not (isinstance(rng, (list, tuple)) and len(rng) == 2 and all(map(_is_number, rng))):
        raise ValueError(f"{src}: {key} must be a [min, max] pair [{unit}], got {rng!r}")
    lo, hi = float(rng[0]), float(rng[1])
    if not lo < hi:
        raise ValueError(f"{src}: {key} must have min < max [{unit}], got {rng!r}")
    if lo < lo_ok or hi > hi_ok:
        raise ValueError(f"{src}: {key} = {rng!r} [{unit}] is outside the plausible {lo_ok}..{hi_ok}")
    return lo, hi


def _normal(src: str, where: str, sec: dict, name: str, lo_ok: float, hi_ok: float, unit: str):
    """(mean, sd, range) of a truncated normal ``name`` in table ``where``."""
    sd = sec[f"{name}_sd"]
    if not (_is_number(sd) and sd >= 0):
        raise ValueError(f"{src}: {where}.{name}_sd must be a finite number >= 0 [{unit}], got {sd!r}")
    rng = _range(src, f"{where}.{name}_range", sec[f"{name}_range"], lo_ok, hi_ok, unit)
    mean = sec[f"{name}_mean"]
    if not (_is_number(mean) and rng[0] <= mean <= rng[1]):
        raise ValueError(f"{src}: {where}.{name}_mean = {mean!r} [{unit}] is outside "
                         f"{where}.{name}_range {list(rng)}")  # fmt: skip
    return {f"{name}_mean": float(mean), f"{name}_sd": float(sd), f"{name}_range": rng}


def _choice(src: str, key: str, v, allowed) -> str:
    if v not in allowed:
        raise ValueError(f"{src}: {key} must be one of {list(allowed)}, got {v!r}")
    return v


def _solver_names():
    """Solver names ``simulate`` accepts, when the installed neckjax publishes them (else None)."""
    try:
        from neckjax.solvers.choice import SOLVERS
    except ImportError:  # a neckjax without named solvers: simulate checks the name itself
        return None
    return tuple(SOLVERS)


def validate_config(raw: dict[str, Any] | PopulationConfig, source: str = "config") -> PopulationConfig:
    """Merge ``raw`` (parsed TOML) over :data:`DEFAULTS` and check every key; returns a
    :class:`PopulationConfig`. A ``ValueError`` names ``source`` and the key for unknown keys, wrong
    types, negative spreads and impossible ranges."""
    if isinstance(raw, PopulationConfig):
        return raw
    src = source
    if not isinstance(raw, dict):
        raise ValueError(f"{src}: expected a table of sections")
    unknown = sorted(set(raw) - set(_TOP))
    if unknown:
        raise ValueError(f"{src}: unknown section(s) {unknown}; expected {list(_TOP)}")
    cfg = copy.deepcopy(DEFAULTS)
    for sec, values in raw.items():
        if not isinstance(values, dict):
            raise ValueError(f"{src}: [{sec}] must be a table")
        for key, v in values.items():
            if sec == "occupant" and key in _SEX_SECTIONS:
                if not isinstance(v, dict):
                    raise ValueError(f"{src}: [occupant.{key}] must be a table")
                bad = sorted(set(v) - set(DEFAULTS[key]))
                if bad:
                    raise ValueError(f"{src}: unknown key(s) in [occupant.{key}]: {bad}; expected "
                                     f"{sorted(DEFAULTS[key])}")  # fmt: skip
                cfg[key].update(v)
                continue
            if key not in DEFAULTS[sec]:
                raise ValueError(
                    f"{src}: unknown key '{key}' in [{sec}]; expected one of {sorted(DEFAULTS[sec])}"
                )
            cfg[sec][key] = v

    st = cfg["study"]
    if not isinstance(st["name"], str) or not st["name"]:
        raise ValueError(f"{src}: study.name must be a non-empty string, got {st['name']!r}")
    for key in ("seed", "n", "chunk_size"):
        if not isinstance(st[key], int) or isinstance(st[key], bool):
            raise ValueError(f"{src}: study.{key} must be an integer, got {st[key]!r}")
    if st["n"] < 1 or st["chunk_size"] < 1 or st["seed"] < 0:
        raise ValueError(f"{src}: study.n and study.chunk_size must be >= 1 and study.seed >= 0")
    study = StudyConfig(st["name"], st["seed"], st["n"], st["chunk_size"],
                        _choice(src, "study.group_by", st["group_by"], GROUP_BY))  # fmt: skip

    m = cfg["model"]
    if not isinstance(m["nominal"], str) or not m["nominal"]:
        raise ValueError(f"{src}: model.nominal must be 'sagittal', 'frontal' or a parameter JSON "
                         f"path, got {m['nominal']!r}")  # fmt: skip
    t_end = _number(src, "model.t_end", m["t_end"], "s", lo=0, lo_open=True, hi=2.0)
    n_save = _number(src, "model.n_save", m["n_save"], "-", lo=2, integer=True)
    model = ModelConfig(m["nominal"], _choice(src, "model.model", m["model"], ("1dof", "2dof")),
                        _choice(src, "model.law", m["law"], ("camacho", "thesis")),
                        _choice(src, "model.limits", m["limits"], ("smooth", "stop", "none")),
                        t_end, n_save)  # fmt: skip

    o = cfg["occupant"]
    sexes = {}
    for sex in _SEX_SECTIONS:
        where = f"occupant.{sex}"
        sexes[sex] = SexConfig(**_normal(src, where, cfg[sex], "stature", *STATURE_BOUNDS, "m"),
                               **_normal(src, where, cfg[sex], "mass", *MASS_BOUNDS, "kg"))  # fmt: skip
    occupant = OccupantConfig(
        _number(src, "occupant.female_fraction", o["female_fraction"], "-", lo=0, hi=1),
        _number(src, "occupant.reference_stature", o["reference_stature"], "m", lo=STATURE_BOUNDS[0],
                hi=STATURE_BOUNDS[1]),
        _number(src, "occupant.reference_mass", o["reference_mass"], "kg", lo=MASS_BOUNDS[0],
                hi=MASS_BOUNDS[1]),
        sexes["male"], sexes["female"],
    )  # fmt: skip

    va = cfg["variability"]
    variability = VariabilityConfig(*(
        _number(src, f"variability.{k}", va[k], "log-sd", lo=0, hi=2)
        for k in ("stiffness_log_sd", "damping_log_sd")))  # fmt: skip

    cr = cfg["crash"]
    dv = _normal(src, "crash", cr, "delta_v", 0.0, 30.0, "m/s")
    dur = _normal(src, "crash", cr, "duration", 0.005, 0.5, "s")
    if dv["delta_v_range"][0] <= 0:
        raise ValueError(f"{src}: crash.delta_v_range must be > 0 m/s (direction is rear_fraction)")
    if dur["duration_range"][1] >= t_end:
        raise ValueError(f"{src}: crash.duration_range max must be below model.t_end = {t_end} s")
    crash = CrashConfig(**dv, **dur, rear_fraction=_number(src, "crash.rear_fraction",
                                                           cr["rear_fraction"], "-", lo=0, hi=1))

    so = cfg["solver"]
    name = so["solver"]
    if name is not None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"{src}: solver.solver must be a solver name such as 'kvaerno5', "
                             f"got {name!r}")  # fmt: skip
        names = _solver_names()
        if names is not None and name not in names:
            raise ValueError(f"{src}: solver.solver must be one of {list(names)}, got {name!r}")
    solver = SolverConfig(
        name,
        _number(src, "solver.rtol", so["rtol"], "-", lo=0, lo_open=True, hi=0.1),
        _number(src, "solver.atol", so["atol"], "state units", lo=0, lo_open=True),
        _number(src, "solver.max_steps", so["max_steps"], "steps", lo=1, integer=True),
        _number(src, "solver.retry_rtol_factor", so["retry_rtol_factor"], "-", lo=0, lo_open=True),
        _number(src, "solver.retry_max_steps", so["retry_max_steps"], "steps", lo=1, integer=True),
    )  # fmt: skip
    return PopulationConfig(study, model, occupant, variability, crash, solver, source=str(source))


def override(cfg: PopulationConfig | dict[str, Any], source: str | None = None,
             **sections) -> PopulationConfig:  # fmt: skip
    """A validated copy of ``cfg`` with ``sections`` (e.g. ``study={"n": 8}``) merged in; errors
    name ``source`` (default: the file ``cfg`` came from)."""
    if isinstance(cfg, PopulationConfig):
        source = cfg.source if source is None else source
        cfg = cfg.to_dict()
    source = "config" if source is None else source
    raw = {sec: dict(cfg[sec]) for sec in _TOP}
    raw["occupant"].update({sex: dict(cfg[sex]) for sex in _SEX_SECTIONS})
    for sec, values in sections.items():
        if sec not in raw:
            raise ValueError(f"{source}: unknown section {sec!r}")
        for key, v in values.items():
            if isinstance(v, dict) and isinstance(raw[sec].get(key), dict):
                raw[sec][key] = {**raw[sec][key], **v}  # [occupant.male] etc.: merge, keep the rest
            else:
                raw[sec][key] = v
    return validate_config(raw, source=source)


def load_config(path: str | Path) -> PopulationConfig:
    """Read and validate a population TOML file (see ``studies/rear_population.toml``)."""
    from neckjax.core.resources import read_toml

    return validate_config(read_toml(path, "population config"), source=str(path))


def _nominal(cfg: PopulationConfig):
    from neckjax.model.params import PARAMETER_SETS, load_params

    name = cfg.model.nominal
    if name in PARAMETER_SETS:
        return PARAMETER_SETS[name]()
    return load_params(name)


def config_hash(cfg: PopulationConfig) -> str:
    """SHA-256 of the resolved configuration (:meth:`PopulationConfig.to_dict`) and the nominal
    parameter values."""
    blob = json.dumps({"config": cfg.to_dict(), "nominal": _nominal(cfg).to_dict()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


# ---- sampling ------------------------------------------------------------------------------
def _truncnorm(key, mean, sd, rng, n):
    import jax

    if sd == 0:
        return np.full(n, float(mean))
    lo, hi = (rng[0] - mean) / sd, (rng[1] - mean) / sd
    z = jax.random.truncated_normal(key, lo, hi, (n,), dtype=np.float64)
    return float(mean) + float(sd) * np.asarray(z)


def sample(cfg: PopulationConfig) -> dict[str, np.ndarray]:
    """Draw all members of the study: a dict of NumPy arrays (length n, or (n, 8) for factors)."""
    import jax

    cfg = validate_config(cfg)
    n = cfg.study.n
    key = jax.random.PRNGKey(cfg.study.seed)
    k = {name: jax.random.fold_in(key, i) for i, name in enumerate(
        ("sex", "stature_m", "stature_f", "mass_m", "mass_f", "stiff", "damp", "dv", "dur", "dir"))}  # fmt: skip
    female = np.asarray(jax.random.uniform(k["sex"], (n,), dtype=np.float64)) < cfg.occupant.female_fraction
    out: dict[str, np.ndarray] = {"member": np.arange(n), "female": female}
    for q in ("stature", "mass"):
        vals = {}
        for sex, tag in (("male", "m"), ("female", "f")):
            s = getattr(cfg.occupant, sex)
            vals[sex] = _truncnorm(k[f"{q}_{tag}"], getattr(s, f"{q}_mean"), getattr(s, f"{q}_sd"),
                                   getattr(s, f"{q}_range"), n)  # fmt: skip
        out[q] = np.where(female, vals["female"], vals["male"])
    var = cfg.variability
    out["stiffness_factor"] = np.exp(var.stiffness_log_sd * np.asarray(
        jax.random.normal(k["stiff"], (n, 8), dtype=np.float64)))  # fmt: skip
    out["damping_factor"] = np.exp(var.damping_log_sd * np.asarray(
        jax.random.normal(k["damp"], (n, 8), dtype=np.float64)))  # fmt: skip
    cr = cfg.crash
    out["delta_v"] = _truncnorm(k["dv"], cr.delta_v_mean, cr.delta_v_sd, cr.delta_v_range, n)
    out["duration"] = _truncnorm(k["dur"], cr.duration_mean, cr.duration_sd, cr.duration_range, n)
    out["rear"] = np.asarray(jax.random.uniform(k["dir"], (n,), dtype=np.float64)) < cr.rear_fraction
    return out


def member_params(nominal, members: dict[str, np.ndarray], cfg: PopulationConfig, idx=None):
    """Batched ``NeckParams`` for the members ``idx`` (all by default) by the scaling law above."""
    from neckjax.model.params import _MUSCLE_FIELDS, NeckParams

    idx = np.arange(len(members["member"])) if idx is None else np.asarray(idx)
    cfg = validate_config(cfg)
    lam_l = (members["stature"][idx] / cfg.occupant.reference_stature)[:, None]
    lam_m = (members["mass"][idx] / cfg.occupant.reference_mass)[:, None]
    kf, cf = members["stiffness_factor"][idx], members["damping_factor"][idx]
    nom = {f: np.asarray(getattr(nominal, f), float) for f in (
        "length", "theta0", "mass", "inertia", "A_flex", "B_flex", "A_ext", "B_ext", "c_rot",
        "k_axial", "c_axial", "lim_flex", "lim_ext", "k_lim", "delta_lim", "c_lim")}  # fmt: skip
    n = idx.size
    tile = lambda a: np.broadcast_to(a, (n,) + np.shape(a)).copy()  # noqa: E731
    return NeckParams(
        length=nom["length"] * lam_l,
        theta0=tile(nom["theta0"]),
        mass=nom["mass"] * lam_m,
        inertia=nom["inertia"] * lam_m * lam_l**2,
        A_flex=nom["A_flex"] * lam_l**3 * kf,
        B_flex=tile(nom["B_flex"]),
        A_ext=nom["A_ext"] * lam_l**3 * kf,
        B_ext=tile(nom["B_ext"]),
        c_rot=nom["c_rot"] * lam_l**2.5 * np.sqrt(lam_m) * cf,
        k_axial=nom["k_axial"] * lam_l,
        c_axial=nom["c_axial"] * np.sqrt(lam_l * lam_m) * cf,
        lim_flex=tile(nom["lim_flex"]),
        lim_ext=tile(nom["lim_ext"]),
        k_lim=tile(nom["k_lim"]),
        delta_lim=tile(nom["delta_lim"]),
        c_lim=tile(nom["c_lim"]),
        **{f: tile(np.asarray(getattr(nominal, f), float)) for f in _MUSCLE_FIELDS},  # unscaled
        plane=nominal.plane,
    )


def member_pulses(members: dict[str, np.ndarray], cfg: PopulationConfig, idx=None):
    """Batched half-sine ``Pulse`` (peak π Δv / 2T, + forward for rear impacts) for ``idx``."""
    from neckjax.simulation.pulse import Pulse, stack_pulses

    idx = np.arange(len(members["member"])) if idx is None else np.asarray(idx)
    t_end = validate_config(cfg).model.t_end
    pulses = []
    for i in idx:
        dv, dur = float(members["delta_v"][i]), float(members["duration"][i])
        sign = 1.0 if members["rear"][i] else -1.0
        pulses.append(Pulse.half_sine(sign * math.pi * dv / (2 * dur), dur, t_end=t_end, name="population"))
    return stack_pulses(pulses)


# ---- execution -----------------------------------------------------------------------------
STATUS = ("ok", "retried", "failed")


def predicted_cost(members: dict[str, np.ndarray]) -> np.ndarray:
    """A cheap predictor of a member's solver cost (steps), used to group chunks
    (``group_by = "cost"``); only the order matters (:func:`chunk_members`):

        log cost = 0.75 log Δv - 0.25 log T - log H - 0.5 mean_j log f_c,j

    (Δv [m/s], pulse duration T [s], stature H [m], per-joint damping factors f_c). The exponents
    are a rounded least-squares fit of log(steps) over the 1000 members of
    ``studies/rear_population.toml`` (Kvaerno5, rtol 1e-4; Pearson r 0.87 in and out of sample,
    against 0.82 for Δv alone). On those members' measured steps, chunks of 50 sorted by it do 0.79
    of the work of their slowest members (1 = nobody waits), against 0.72 sorted by Δv, 0.69 by the
    peak acceleration and 0.47 unsorted; with Rodas5P on the same members 0.77 against 0.64 by Δv
    (``benchmarks/results/population.md``)."""
    log_c = np.log(np.asarray(members["damping_factor"], float)).mean(axis=-1)
    return (0.75 * np.log(members["delta_v"]) - 0.25 * np.log(members["duration"])
            - np.log(members["stature"]) - 0.5 * log_c)  # fmt: skip


def _chunk_fn(cfg: PopulationConfig, rtol, atol, max_steps):
    """A jitted vmapped function (params, pulses) -> dict of per-member criteria and solver stats."""
    m = cfg.model
    return _compiled_chunk_fn(m.model, m.law, m.limits, float(m.t_end), int(m.n_save), float(rtol),
                              float(atol), int(max_steps), None, cfg.solver.solver)  # fmt: skip


@functools.lru_cache(maxsize=16)
def _compiled_chunk_fn(model, law, limits, t_end, n_save, rtol, atol, max_steps, temperature=None,
                       solver=None):
    # Cached on the static settings: a fresh closure would be a fresh jit cache (a recompile per
    # run and per retry set-up). ``temperature``: smooth maxima in the criteria (None: exact; the
    # population runs use None). ``solver``: passed to ``simulate(solver=...)`` when not None (a
    # name such as "kvaerno5" / "rodas5p", or a diffrax solver); None: simulate's default.
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from neckjax.metrics import injury
    from neckjax.simulation.simulate import simulate

    extra = {} if solver is None else {"solver": solver}

    def one(p, pulse):
        r = simulate(p, pulse, model=model, law=law, limits=limits, t_end=t_end, n_save=n_save,
                     rtol=rtol, atol=atol, max_steps=max_steps, throw=False, **extra)  # fmt: skip
        out = injury.criteria(r, temperature=temperature)
        out["NIC_front"] = injury.nic(r, direction="front", temperature=temperature)
        out["head_rot_t1_max"] = jnp.max(r.head_rot_t1)
        out["head_rot_t1_min"] = jnp.min(r.head_rot_t1)
        out["head_x_t1_min"] = jnp.min(r.head_x_t1)
        out["result"] = jnp.asarray(r.result._value, dtype=jnp.int32)
        out["num_steps"] = r.num_steps
        return out

    return eqx.filter_jit(jax.vmap(one))


class _Runner:
    def __init__(self, cfg: PopulationConfig):
        self.cfg = cfg
        so = cfg.solver
        self.first = _chunk_fn(cfg, so.rtol, so.atol, so.max_steps)
        f = so.retry_rtol_factor
        self.retry = _chunk_fn(cfg, so.rtol * f, so.atol * f, so.retry_max_steps)
        self.nominal = _nominal(cfg)

    def run_chunk(self, members, idx):
        """Results of the members ``idx`` as a dict of NumPy columns (padded to chunk_size inside)."""
        size = self.cfg.study.chunk_size
        n = len(idx)
        padded = np.concatenate([idx, np.full(size - n, idx[-1])]) if n < size else np.asarray(idx)
        out = self._call(self.first, members, padded)
        ok = out["result"] == 0
        status = np.where(ok, "ok", "failed").astype(object)
        if not np.all(ok[:n]):
            bad = np.flatnonzero(~ok[:n])
            redo = np.concatenate([bad, np.full(size - bad.size, bad[-1])])
            again = self._call(self.retry, members, padded[redo])
            good = again["result"][: bad.size] == 0
            for k in out:
                out[k][bad] = again[k][: bad.size]
            status[bad] = np.where(good, "retried", "failed")
        res = {k: v[:n] for k, v in out.items()}
        failed = status[:n] == "failed"
        for k, v in res.items():
            if k not in ("result", "num_steps"):
                res[k] = np.where(failed, np.nan, v)
        res["status"] = status[:n].astype(str)
        return res

    def _call(self, fn, members, idx):
        params = member_params(self.nominal, members, self.cfg, idx)
        pulses = member_pulses(members, self.cfg, idx)
        out = fn(params, pulses)
        return {k: np.array(v) for k, v in out.items()}


def _chunk_path(out_dir: Path, k: int) -> Path:
    return out_dir / "chunks" / f"chunk_{k:05d}.parquet"


def _member_columns(members, idx):
    cols = {"member": members["member"][idx], "female": members["female"][idx],
            "stature": members["stature"][idx], "mass": members["mass"][idx],
            "delta_v": members["delta_v"][idx], "duration": members["duration"][idx],
            "rear": members["rear"][idx]}  # fmt: skip
    for j in range(8):
        cols[f"stiffness_factor_{j}"] = members["stiffness_factor"][idx, j]
        cols[f"damping_factor_{j}"] = members["damping_factor"][idx, j]
    return cols


def _write_parquet(path: Path, cols: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from neckjax.core.atomic import atomic_path

    table = pa.table({k: np.asarray(v) for k, v in cols.items()})
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


class CorruptChunkError(ValueError):
    """A chunk file of a run directory cannot be read or holds other members than expected."""


def _corrupt(path: Path, why: str) -> CorruptChunkError:
    return CorruptChunkError(f"{path}: {why}; delete this file and rerun the same command to "
                             f"recompute that chunk (the other chunks are kept)")  # fmt: skip


def _read_chunk(path: Path, columns=None):
    """One chunk file as a pandas DataFrame, or :class:`CorruptChunkError` naming it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns).to_pandas()
    except (pa.ArrowException, OSError, ValueError) as err:
        raise _corrupt(path, f"unreadable or truncated chunk file ({type(err).__name__}: "
                             f"{str(err).splitlines()[0] if str(err) else ''})") from None  # fmt: skip


def _check_chunk(path: Path, idx: np.ndarray, members) -> None:
    """A finished chunk file must be readable and hold exactly the members of its chunk."""
    got = _read_chunk(path, columns=["member"])["member"].to_numpy()
    want = members["member"][idx]
    if got.shape != want.shape or not np.array_equal(got, want):
        raise _corrupt(path, f"holds {got.size} members other than the {want.size} expected")


def prepare_run_dir(cfg: PopulationConfig, out_dir: str | Path) -> Path:
    """Create ``out_dir`` with ``config.json``, or check that an existing one is for ``cfg``."""
    from neckjax import __version__
    from neckjax.core.atomic import write_json

    cfg = validate_config(cfg)
    out_dir = Path(out_dir)
    digest = config_hash(cfg)
    meta = out_dir / "config.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except json.JSONDecodeError:
            raise ValueError(f"{meta}: unreadable run metadata; refusing to reuse {out_dir}") from None
        if old.get("hash") != digest:
            raise ValueError(
                f"{out_dir} holds a run of a different configuration (hash {str(old.get('hash'))[:12]} "
                f"!= {digest[:12]}); refusing to mix results: use a new --out directory"
            )
    elif (out_dir / "chunks").exists() and any((out_dir / "chunks").iterdir()):
        raise ValueError(f"{out_dir} has chunks but no config.json; refusing to reuse it")
    else:
        import jax

        write_json(meta, {"format": "neckjax.studies.population/1", "hash": digest, "config": cfg.to_dict(),
                          "source": cfg.source, "neckjax": __version__,
                          "jax_enable_x64": bool(jax.config.jax_enable_x64)})  # fmt: skip
    return out_dir


def chunk_members(cfg: PopulationConfig, members: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Member indices of each chunk (deterministic; see :data:`GROUP_BY`). With grouping, chunk k
    holds the k-th block of members in ascending Δv or :func:`predicted_cost` (ties by member), so
    the chunks run in ascending predicted cost; results are stored with their member numbers and
    :func:`load_results` returns them in member order."""
    cfg = validate_config(cfg)
    n, size = cfg.study.n, cfg.study.chunk_size
    if cfg.study.group_by == "delta_v":
        order = np.lexsort((members["member"], members["delta_v"]))
    elif cfg.study.group_by == "cost":
        order = np.lexsort((members["member"], predicted_cost(members)))
    else:
        order = np.arange(n)
    return [order[s : s + size] for s in range(0, n, size)]


BACKENDS = ("auto", "serial", "processes", "dask")
_DASK_HINT = "pip install 'neckjax[dask]'"


def run(cfg: PopulationConfig, out_dir: str | Path, *, progress: bool = True,
        max_chunks: int | None = None, backend: str = "auto", scheduler: str | None = None,
        n_workers: int | None = None) -> dict[str, Any]:  # fmt: skip
    """Run (or resume) the study ``cfg`` into ``out_dir``; returns a summary dict.

    Finished chunks on disk are skipped (after checking that each is readable and holds its
    members: a damaged file is a :class:`CorruptChunkError` naming the file to delete).
    ``max_chunks`` stops after computing that many new chunks (to split a long study over sessions;
    used by the resumability test). ``progress``: a bar on a terminal, else one line per chunk on
    stderr (log files stay readable).

    Backends (every one writes the same files, bit for bit on the same machine):

    - ``"auto"`` (default): ``"processes"`` on all usable CPUs (:func:`default_workers`) when more
      than one CPU is usable and more than one chunk is left, else ``"serial"``.
    - ``"serial"``: every chunk in this process.
    - ``"processes"``: ``n_workers`` worker processes (default :func:`default_workers`), each
      pinned to one usable CPU with single-threaded XLA, so workers do not oversubscribe the
      cores. The chunks are handed out in descending predicted cost (the longest first, so the last
      chunks to finish are short ones); this process writes each chunk atomically as it arrives.
      Workers are fresh ``python`` processes importing this neckjax (no ``fork``, no re-import of
      the calling script, so it also works from notebooks and scripts without a main guard).
    - ``"dask"``: ``dask.distributed`` tasks (the optional extra ``neckjax[dask]``) on the cluster
      at ``scheduler`` (an address such as ``tcp://host:8786``), or on a ``LocalCluster`` of
      ``n_workers`` single-threaded worker processes. The LocalCluster starts its workers with
      ``spawn``: from a script, call this under ``if __name__ == "__main__":``.

    A chunk whose worker raised or died is left unwritten (a rerun computes it) and the first error
    is raised at the end, after every other chunk is written.
    """
    cfg = validate_config(cfg)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if scheduler is not None and backend not in ("dask", "auto"):
        raise ValueError("scheduler needs backend='dask'")
    if backend == "serial" and n_workers is not None:
        raise ValueError("n_workers needs backend='processes' or 'dask'")
    if scheduler is not None and n_workers is not None:
        raise ValueError("n_workers is for the default LocalCluster; a scheduler brings its own workers")
    if n_workers is not None and not (isinstance(n_workers, int) and n_workers >= 1):
        raise ValueError(f"n_workers must be an integer >= 1, got {n_workers!r}")
    if backend == "auto" and scheduler is not None:
        backend = "dask"
    if backend == "dask":
        _require_distributed()
    out_dir = prepare_run_dir(cfg, out_dir)
    members = sample(cfg)
    chunks = chunk_members(cfg, members)
    left = []
    for k, idx in enumerate(chunks):
        path = _chunk_path(out_dir, k)
        if path.exists():
            _check_chunk(path, idx, members)
        else:
            left.append(k)
    todo = left if max_chunks is None else left[: max(max_chunks, 0)]
    if backend == "auto":
        workers = n_workers or default_workers()
        backend = "processes" if workers > 1 and len(todo) > 1 else "serial"
    bar = _Progress(len(chunks), len(chunks) - len(left), backend, progress)
    try:
        if backend == "dask":
            computed = _run_dask(cfg, out_dir, members, chunks, todo, bar, scheduler, n_workers)
        elif backend == "processes":
            computed = _run_processes(cfg, out_dir, members, chunks, todo, bar, n_workers)
        else:
            computed = _run_serial(cfg, out_dir, members, chunks, todo, bar)
    finally:
        bar.close()
    done = sum(_chunk_path(out_dir, k).exists() for k in range(len(chunks)))
    return {"chunks": len(chunks), "done": done, "computed": computed, "complete": done == len(chunks)}


class _Progress:
    """A tqdm bar on a terminal; otherwise one plain line per finished chunk (stderr)."""

    def __init__(self, total: int, initial: int, backend: str, enabled: bool, stream=None):
        import sys
        import time

        self.total, self.n, self.backend = total, initial, backend
        self.stream = sys.stderr if stream is None else stream
        self.t0, self.bar, self.enabled = time.perf_counter(), None, enabled
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="chunk", desc=f"population ({backend})",
                            file=self.stream)  # fmt: skip

    def update(self, k: int, members: int) -> None:
        import time

        self.n += 1
        if self.bar is not None:
            self.bar.update(1)
        elif self.enabled:
            dt = time.perf_counter() - self.t0
            print(f"population ({self.backend}): chunk {k} done ({members} members), "
                  f"{self.n}/{self.total} chunks, {dt:.0f} s", file=self.stream, flush=True)  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _write_chunk(out_dir, members, chunks, k, res) -> None:
    cols = _member_columns(members, chunks[k])
    cols.update(res)
    _write_parquet(_chunk_path(out_dir, k), cols)


def _run_serial(cfg, out_dir, members, chunks, todo, bar) -> int:
    runner = None
    for k in todo:
        runner = runner or _Runner(cfg)
        _write_chunk(out_dir, members, chunks, k, runner.run_chunk(members, chunks[k]))
        bar.update(k, len(chunks[k]))
    return len(todo)


def default_workers() -> int:
    """Worker processes: the CPUs this process may use (``os.sched_getaffinity``, so ``taskset``
    and container CPU sets are honoured)."""
    return max(1, len(_usable_cpus()))


def _usable_cpus() -> list[int]:
    import os

    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return list(range(os.cpu_count() or 1))


class MissingExtraError(ImportError):
    """An optional dependency (extra) of neckjax is not installed."""


def _require_distributed():
    try:
        import distributed  # noqa: F401
    except ImportError as err:
        raise MissingExtraError(
            f"backend 'dask' needs dask.distributed, which is not installed: {_DASK_HINT} "
            f"(the optional extra 'dask')"
        ) from err


def _submission_order(todo: list[int]) -> list[int]:
    """Chunks in descending index: with grouping, the most expensive first (longest-first
    scheduling keeps the workers busy to the end); without, simply reversed."""
    return sorted(todo, reverse=True)


# ---- worker processes ----------------------------------------------------------------------
#: XLA flags for a worker: one intra-op thread (a vmapped neck solve is many tiny kernels; the
#: workers, one per core, are the parallelism).
_WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _worker_env(cpu: int | None) -> dict[str, str]:
    import os

    import neckjax

    env = dict(os.environ)
    env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {_WORKER_XLA_FLAGS}".strip()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    # import the same neckjax as this process (a source tree, an editable or a regular install)
    root = str(Path(neckjax.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["NECKJAX_WORKER_CPU"] = "" if cpu is None else str(cpu)
    # the workers use the persistent compilation cache when this process does (the CLI switches
    # it on), so a second run, or the second worker, loads the compiled chunk instead of compiling
    try:
        from neckjax.core import compile_cache

        env["NECKJAX_WORKER_COMPILE_CACHE"] = compile_cache._ENABLED[0] if compile_cache._ENABLED else ""
    except ImportError:  # a neckjax without the cache module
        env["NECKJAX_WORKER_COMPILE_CACHE"] = ""
    return env


def _worker_main() -> None:
    """Body of a worker process: read pickled ``(cfg, members)`` tasks from stdin, answer each with
    a pickled ``("ok", columns)`` or ``("error", text)`` on stdout; stop at end of input."""
    import os
    import pickle
    import sys
    import traceback

    cpu = os.environ.get("NECKJAX_WORKER_CPU", "")
    if cpu and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {int(cpu)})  # before JAX starts its thread pools
    if os.environ.get("NECKJAX_WORKER_COMPILE_CACHE"):
        from neckjax.core import compile_cache

        compile_cache.enable(os.environ["NECKJAX_WORKER_COMPILE_CACHE"])
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # stray prints must not corrupt the answers
    runners: dict[str, _Runner] = {}
    while True:
        try:
            cfg, sub = pickle.load(inp)
        except EOFError:
            return
        try:
            h = config_hash(cfg)
            runner = runners.get(h) or runners.setdefault(h, _Runner(cfg))
            reply = ("ok", runner.run_chunk(sub, np.arange(len(sub["member"]))))
        except Exception:  # sent back: the parent records it and goes on with other chunks
            reply = ("error", traceback.format_exc())
        pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()


class _Worker:
    def __init__(self, cpu: int | None):
        import subprocess
        import sys

        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from neckjax.studies.population import _worker_main; _worker_main()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=_worker_env(cpu),
        )  # fmt: skip

    def ask(self, task):
        """Send one task, wait for its answer; ``("died", text)`` if the process ended."""
        import pickle

        try:
            pickle.dump(task, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()
            return pickle.load(self.proc.stdout)
        except (EOFError, BrokenPipeError, pickle.UnpicklingError, OSError) as err:
            self.proc.wait()
            return ("died", f"worker process {self.proc.pid} ended (exit status "
                            f"{self.proc.returncode}): {type(err).__name__}")  # fmt: skip

    def close(self, kill: bool = False) -> None:
        import subprocess

        if self.proc.poll() is None:
            if kill:
                self.proc.kill()
            else:
                try:
                    self.proc.stdin.close()
                    self.proc.wait(timeout=30)
                except (OSError, subprocess.TimeoutExpired):
                    self.proc.kill()
        self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except OSError:
                pass


def _run_processes(cfg, out_dir, members, chunks, todo, bar, n_workers) -> int:
    """Hand the chunks to ``n_workers`` worker processes (one thread each feeds one worker); write
    each answer as it arrives. A worker that died is replaced for the next chunk."""
    import queue
    import threading

    if not todo:
        return 0
    cpus = _usable_cpus()
    n_workers = min(n_workers or default_workers(), len(todo))
    pending = queue.SimpleQueue()
    for k in _submission_order(todo):
        pending.put(k)
    answers = queue.SimpleQueue()
    workers: list[_Worker] = []
    stop = threading.Event()

    def feed(slot: int):
        cpu = cpus[slot] if n_workers <= len(cpus) else None  # pin only when there is a CPU each
        w = None
        while not stop.is_set():
            try:
                k = pending.get_nowait()
            except queue.Empty:
                break
            if w is None:
                w = _Worker(cpu)
                workers.append(w)
            sub = {name: v[chunks[k]] for name, v in members.items()}
            kind, payload = w.ask((cfg, sub))
            answers.put((k, kind, payload))
            if kind == "died":
                w = None
        answers.put(None)  # this feeder is done

    threads = [threading.Thread(target=feed, args=(i,), daemon=True) for i in range(n_workers)]
    computed, errors, finished = 0, [], 0
    try:
        for t in threads:
            t.start()
        while finished < len(threads):
            item = answers.get()
            if item is None:
                finished += 1
                continue
            k, kind, payload = item
            if kind == "ok":
                _write_chunk(out_dir, members, chunks, k, payload)
                computed += 1
                bar.update(k, len(chunks[k]))
            else:
                errors.append((k, payload))
    except BaseException:  # Ctrl-C: stop the workers now; finished chunks are on disk
        stop.set()
        for w in list(workers):
            w.close(kill=True)
        raise
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=60)
        for w in list(workers):
            w.close()
    if errors:
        k, text = errors[0]
        raise RuntimeError(f"{len(errors)} chunk(s) failed in worker processes (first: chunk {k}); "
                           f"finished chunks are kept, rerun to compute the rest:\n{text}")  # fmt: skip
    return computed


def _run_dask(cfg, out_dir, members, chunks, todo, bar, scheduler, n_workers) -> int:
    """Submit one task per chunk; write each result as it completes. Chunks whose task raised
    are left unwritten (a rerun computes them) and the first error is raised at the end."""
    if not todo:
        return 0
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_workers or default_workers(), threads_per_worker=1,
                               processes=True, dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(scheduler)
    computed, errors = 0, []
    try:
        futures = {}
        for k in _submission_order(todo):  # each task carries its members' draws (a few kB)
            sub = {name: v[chunks[k]] for name, v in members.items()}
            futures[client.submit(_dask_chunk, cfg, sub, pure=False, retries=1)] = k
        for fut in as_completed(futures):
            k = futures[fut]
            try:
                res = fut.result()
            except Exception as err:  # a task error must not lose the other chunks
                errors.append((k, err))
                continue
            _write_chunk(out_dir, members, chunks, k, res)
            computed += 1
            bar.update(k, len(chunks[k]))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if errors:
        k, err = errors[0]
        raise RuntimeError(f"{len(errors)} chunk task(s) raised (first: chunk {k}); finished chunks "
                           f"are kept, rerun to compute the rest") from err  # fmt: skip
    return computed


#: per worker process: one compiled runner per configuration hash
_WORKER_RUNNERS: dict[str, _Runner] = {}


def _dask_chunk(cfg, sub):
    """Task body (runs on a dask worker): the result columns of one chunk's members ``sub``."""
    h = config_hash(cfg)
    runner = _WORKER_RUNNERS.get(h)
    if runner is None:
        runner = _WORKER_RUNNERS[h] = _Runner(cfg)
    return runner.run_chunk(sub, np.arange(len(sub["member"])))


def load_results(out_dir: str | Path):
    """All finished chunks of a run directory as one pandas DataFrame, ordered by member. A
    damaged chunk file is a :class:`CorruptChunkError` naming the file to delete."""
    import pandas as pd

    files = sorted((Path(out_dir) / "chunks").glob("chunk_*.parquet"))
    if not files:
        raise FileNotFoundError(f"no finished chunks under {out_dir}")
    df = pd.concat([_read_chunk(f) for f in files], ignore_index=True)
    return df.sort_values("member", kind="stable").reset_index(drop=True)


def summarise(df) -> dict[str, Any]:
    """Counts per status and exceedance probabilities P(NIC > 15), P(Nij > 1), P(Nkm > 1)."""
    from neckjax.metrics import injury

    ok = df[df["status"] != "failed"]
    out = {"members": int(len(df)), **{f"n_{s}": int((df["status"] == s).sum()) for s in STATUS}}
    for col, thr in (("NIC", injury.NIC_THRESHOLD), ("Nij", injury.NIJ_THRESHOLD),
                     ("Nkm", injury.NKM_THRESHOLD), ("IVNIC", 1.0)):  # fmt: skip
        if len(ok):
            out[f"P({col}>{thr:g})"] = float((ok[col] > thr).mean())
            out[f"{col}_median"] = float(ok[col].median())
    return out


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
