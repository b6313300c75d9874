"""Population study configuration: defaults, the typed :class:`PopulationConfig` and its validation.

A study file has the sections ``study``, ``model``, ``occupant`` (with ``[occupant.male]`` and
``[occupant.female]``), ``variability``, ``crash`` and ``solver`` (``studies/rear_population.toml``
documents every key). :func:`validate_config` merges a parsed TOML table over :data:`DEFAULTS` and
checks every key once; errors name the file and the key, and give the expected unit. The resolved
configuration is frozen; :func:`config_hash` identifies it (with the nominal parameter values) in a
run directory's ``config.json``. The run keys of ``[model]`` (model, law, limits, gravity,
muscles) and ``[solver]`` (solver, rtol, atol, dt0, max_steps, peak_dt) are those of
:class:`~neckjax.simulation.config.RunConfig`, checked by it (:attr:`PopulationConfig.run`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from neckjax.core import schema
from neckjax.core.schema import Spec
from neckjax.simulation.config import FORMAT_DEFAULTS, RunConfig, parse_table

#: The run configuration's fields (:class:`~neckjax.simulation.config.RunConfig`) and the table
#: each lives in; their defaults are ``FORMAT_DEFAULTS["population"]`` (rtol 1e-5, atol 1e-7).
_RUN = FORMAT_DEFAULTS["population"]
MODEL_RUN_KEYS = ("model", "law", "limits", "gravity", "muscles")
SOLVER_RUN_KEYS = ("solver", "rtol", "atol", "dt0", "max_steps", "peak_dt")
#: run keys added after run directories were first written: left out of the resolved dictionary
#: (and so of the hash) while at their default, so those directories keep their hash
_LATER_KEYS = {"model": ("gravity", "muscles"), "solver": ("solver", "dt0", "peak_dt")}

#: Defaults and the complete set of known keys (anything else is an error). The sex tables are
#: ``[occupant.male]`` / ``[occupant.female]`` in the TOML file and top-level ``male`` / ``female``
#: in the resolved dictionary (:meth:`PopulationConfig.to_dict`, ``config.json``).
DEFAULTS: dict[str, dict[str, Any]] = {
    "study": {"name": "population", "seed": 0, "n": 100, "chunk_size": 25, "group_by": "cost"},
    "model": {
        "nominal": "sagittal", **{k: getattr(_RUN, k) for k in MODEL_RUN_KEYS},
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
        **{k: getattr(_RUN, k) for k in SOLVER_RUN_KEYS},
        "retry_rtol_factor": 0.1, "retry_max_steps": 65536,
    },  # fmt: skip
    # an identified population (neckjax.studies.population.identified): "" = none
    "population": {"from": ""},
}
_TOP = ("study", "model", "occupant", "variability", "crash", "solver", "population")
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
    gravity: bool = _RUN.gravity
    muscles: str = _RUN.muscles  #: "none" | "reflex"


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
    solver: str  #: ``simulate(solver=...)`` by name (neckjax.solvers.choice.SOLVERS)
    rtol: float
    atol: float
    max_steps: int
    retry_rtol_factor: float  #: failed members are rerun at rtol, atol x this ...
    retry_max_steps: int  #: ... with this step budget
    dt0: float = _RUN.dt0  #: [s] first step
    peak_dt: float = _RUN.peak_dt  #: [s] peak grid of the criteria (0: the save times)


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
    population_from: str = ""  #: population file of a mixed-effects fit ("" = none)

    def to_dict(self) -> dict[str, Any]:
        """The resolved dictionary (the layout of :data:`DEFAULTS`, written to ``config.json``).
        The run keys added later (``model.gravity``, ``model.muscles``, ``solver.solver``,
        ``solver.dt0``, ``solver.peak_dt``) are left out while at their default, so run directories made before
        they existed keep their configuration hash."""
        d = {sec: dataclasses.asdict(getattr(self, sec)) for sec in _TOP if sec != "population"}
        if self.population_from:  # left out when unused, so earlier run directories keep their hash
            d["population"] = {"from": self.population_from}
        for sex in _SEX_SECTIONS:
            d[sex] = d["occupant"].pop(sex)
        for sec in d.values():
            for k, v in sec.items():
                if isinstance(v, tuple):
                    sec[k] = list(v)
        for sec, keys in _LATER_KEYS.items():
            for k in keys:
                if d[sec][k] == getattr(_RUN, k):
                    del d[sec][k]
        return d

    @property
    def run(self) -> RunConfig:
        """The run configuration of the members' solves (first pass; the retry tightens rtol,
        atol and max_steps, :class:`~neckjax.studies.population.batch.ChunkRunner`)."""
        m, so = self.model, self.solver
        return RunConfig(model=m.model, law=m.law, limits=m.limits, gravity=m.gravity,
                         muscles=m.muscles, solver=so.solver, rtol=so.rtol, atol=so.atol,
                         dt0=so.dt0, max_steps=so.max_steps, peak_dt=so.peak_dt)

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.to_dict()[section]

    def replace(self, source: str | None = None, **sections) -> PopulationConfig:
        """A validated copy with ``sections`` (e.g. ``study={"n": 8}``,
        ``occupant={"female": {"mass_sd": 5.0}}``) merged in."""
        return override(self, self.source if source is None else source, **sections)

    @property
    def hash(self) -> str:
        return config_hash(self)


def _number(src: str, key: str, v, unit: str, *, lo=None, hi=None, lo_open=False, integer=False):
    """``v`` as float (int if ``integer``), checked by :func:`neckjax.core.schema.check`."""
    return schema.check(f"{src}: {key}", Spec("int" if integer else "float", unit, lo=lo, hi=hi,
                                              lo_open=lo_open), v)


def _range(src: str, key: str, rng, lo_ok: float, hi_ok: float, unit: str) -> tuple[float, float]:
    """A [min, max] pair inside the plausible ``lo_ok``..``hi_ok``."""
    return schema.check(f"{src}: {key}", Spec("pair", unit, lo=lo_ok, hi=hi_ok), rng)


def _normal(src: str, where: str, sec: dict, name: str, lo_ok: float, hi_ok: float, unit: str):
    """(mean, sd, range) of a truncated normal ``name`` in table ``where``."""
    sd = _number(src, f"{where}.{name}_sd", sec[f"{name}_sd"], unit, lo=0)
    rng = _range(src, f"{where}.{name}_range", sec[f"{name}_range"], lo_ok, hi_ok, unit)
    mean = _number(src, f"{where}.{name}_mean", sec[f"{name}_mean"], unit)
    if not rng[0] <= mean <= rng[1]:
        raise ValueError(f"{src}: {where}.{name}_mean = {mean!r} [{unit}] is outside "
                         f"{where}.{name}_range {list(rng)}")  # fmt: skip
    return {f"{name}_mean": mean, f"{name}_sd": sd, f"{name}_range": rng}


def _choice(src: str, key: str, v, allowed) -> str:
    return schema.check(f"{src}: {key}", Spec("choice", "", choices=tuple(allowed)), v)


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
    for key, lo in (("n", 1), ("chunk_size", 1), ("seed", 0)):
        if st[key] < lo:
            raise ValueError(f"{src}: study.{key} must be an integer >= {lo}, got {st[key]!r}")
    study = StudyConfig(st["name"], st["seed"], st["n"], st["chunk_size"],
                        _choice(src, "study.group_by", st["group_by"], GROUP_BY))  # fmt: skip

    m = cfg["model"]
    if not isinstance(m["nominal"], str) or not m["nominal"]:
        raise ValueError(f"{src}: model.nominal must be 'sagittal', 'frontal' or a parameter JSON "
                         f"path, got {m['nominal']!r}")  # fmt: skip
    t_end = _number(src, "model.t_end", m["t_end"], "s", lo=0, lo_open=True, hi=2.0)
    n_save = _number(src, "model.n_save", m["n_save"], "-", lo=2, integer=True)
    run = parse_table(src, "model", m, base=_RUN, fields=MODEL_RUN_KEYS)
    run = parse_table(src, "solver", cfg["solver"], base=run, fields=SOLVER_RUN_KEYS)
    model = ModelConfig(m["nominal"], run.model, run.law, run.limits, t_end, n_save,
                        gravity=run.gravity, muscles=run.muscles)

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
    from neckjax.simulation.pulse import check_half_sines

    check_half_sines(dv["delta_v_range"], dur["duration_range"],
                     f"{src}: crash.delta_v_range / crash.duration_range: ")
    if dur["duration_range"][1] >= t_end:
        raise ValueError(f"{src}: crash.duration_range max must be below model.t_end = {t_end} s")
    crash = CrashConfig(**dv, **dur, rear_fraction=_number(src, "crash.rear_fraction",
                                                           cr["rear_fraction"], "-", lo=0, hi=1))

    so = cfg["solver"]
    solver = SolverConfig(
        run.solver, run.rtol, run.atol, run.max_steps,
        _number(src, "solver.retry_rtol_factor", so["retry_rtol_factor"], "-", lo=0, lo_open=True),
        _number(src, "solver.retry_max_steps", so["retry_max_steps"], "steps", lo=1, integer=True),
        dt0=run.dt0, peak_dt=run.peak_dt,
    )  # fmt: skip
    check_nominal_plane(src, m["nominal"])
    pf = cfg["population"]["from"]
    if not isinstance(pf, str):
        raise ValueError(f"{src}: population.from must be a path to a population.json, got {pf!r}")
    if pf:
        from neckjax.studies.population.identified import load_population

        pop = load_population(pf, src)
        if pop["run"].get("muscles") != model.muscles:
            raise ValueError(f"{src}: model.muscles = {model.muscles!r}, but the population in "
                             f"{pf} was identified with muscles = {pop['run'].get('muscles')!r}")
    return PopulationConfig(study, model, occupant, variability, crash, solver, source=str(source),
                            population_from=pf)


def check_nominal_plane(src: str, nominal: str) -> None:
    """A population study is sagittal (rear and frontal half-sine pulses along x): its nominal set
    must be a sagittal one, the rule ``neckjax simulate`` applies to a case and a ``--params`` set
    (:func:`neckjax.model.params.check_plane`)."""
    from neckjax.model.params import PARAMETER_SETS, check_plane, load_params

    if nominal in PARAMETER_SETS:
        plane, where = nominal, f"{src}: model.nominal = {nominal!r}"
    else:
        plane, where = load_params(nominal).plane, f"{src}: model.nominal {nominal}"
    check_plane(plane, "sagittal", where, what="a population study (rear and frontal impacts)")


def override(cfg: PopulationConfig | dict[str, Any], source: str | None = None,
             **sections) -> PopulationConfig:  # fmt: skip
    """A validated copy of ``cfg`` with ``sections`` (e.g. ``study={"n": 8}``) merged in; errors
    name ``source`` (default: the file ``cfg`` came from)."""
    if isinstance(cfg, PopulationConfig):
        source = cfg.source if source is None else source
        cfg = cfg.to_dict()
    source = "config" if source is None else source
    raw = {sec: dict(cfg.get(sec, DEFAULTS[sec])) for sec in _TOP}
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


def nominal_params(cfg: PopulationConfig):
    """The nominal ``NeckParams`` of the study: a named set (``model.nominal``) or a parameter JSON."""
    from neckjax.model.params import PARAMETER_SETS, load_params

    name = cfg.model.nominal
    if name in PARAMETER_SETS:
        return PARAMETER_SETS[name]()
    return load_params(name)


def config_hash(cfg: PopulationConfig) -> str:
    """SHA-256 of the resolved configuration (:meth:`PopulationConfig.to_dict`) and the nominal
    parameter values."""
    d = {"config": cfg.to_dict(), "nominal": nominal_params(cfg).to_dict()}
    if cfg.population_from:  # the identified population's content, not only its path
        d["population"] = hashlib.sha256(Path(cfg.population_from).read_bytes()).hexdigest()
    blob = json.dumps(d, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()

