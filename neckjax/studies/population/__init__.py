"""Occupant populations: seeded sampling, scaled parameter sets and resumable chunked batch runs.

A study (``studies/rear_population.toml``) is read and checked into a frozen
:class:`PopulationConfig` (:mod:`.schema`: :func:`load_config`, :func:`validate_config`,
:func:`override`). :func:`sample` draws its members from one seed (:mod:`.sampling`); each member's
parameter set is the nominal one scaled to its stature and mass (:mod:`neckjax.model.scaling`) with
per-joint stiffness and damping factors, and its T1 pulse a half-sine of its Δv and duration.

:func:`run` splits the members into chunks of ``chunk_size`` (grouped by predicted solver cost by
default) and solves each chunk as one jitted ``vmap``, retrying failed members with tighter
settings and recording those that still fail as ``status="failed"`` (:mod:`.batch`). Each chunk is
one Parquet file under ``DIR/chunks/``; a rerun checks and skips the finished ones, and
``DIR/config.json`` refuses a run directory from another configuration (:mod:`.storage`,
:func:`load_results`). The
chunks run in this process, in a pool of worker processes (one per usable CPU, single-threaded XLA,
the default on a multi-core machine) or as ``dask.distributed`` tasks (:mod:`.executors`); every
backend writes the same files. :func:`summarise` and :func:`plot_distributions` report the
criteria.
"""

from neckjax.figures.population import plot_distributions
from neckjax.studies.population.batch import (
    STATUS,
    ChunkRunner,
    chunk_members,
    compiled_chunk_fn,
    predicted_cost,
)
from neckjax.studies.population.executors import (
    MissingExtraError,
    Progress,
    default_workers,
    submission_order,
)
from neckjax.studies.population.sampling import member_params, member_pulses, sample
from neckjax.studies.population.schema import (
    DEFAULTS,
    GROUP_BY,
    MASS_BOUNDS,
    MODEL_RUN_KEYS,
    SOLVER_RUN_KEYS,
    STATURE_BOUNDS,
    CrashConfig,
    ModelConfig,
    OccupantConfig,
    PopulationConfig,
    SexConfig,
    SolverConfig,
    StudyConfig,
    VariabilityConfig,
    config_hash,
    load_config,
    nominal_params,
    override,
    validate_config,
)
from neckjax.studies.population.storage import CorruptChunkError, load_results, prepare_run_dir
from neckjax.studies.population.study import BACKENDS, run, summarise

__all__ = [
    "BACKENDS", "DEFAULTS", "GROUP_BY", "MASS_BOUNDS", "MODEL_RUN_KEYS", "SOLVER_RUN_KEYS",
    "STATURE_BOUNDS", "STATUS", "ChunkRunner",
    "CorruptChunkError", "CrashConfig", "MissingExtraError", "ModelConfig", "OccupantConfig",
    "PopulationConfig", "Progress", "SexConfig", "SolverConfig", "StudyConfig",
    "VariabilityConfig", "chunk_members", "compiled_chunk_fn", "config_hash",
    "default_workers", "load_config", "load_results", "member_params", "member_pulses",
    "nominal_params", "override", "plot_distributions", "predicted_cost", "prepare_run_dir", "run",
    "sample", "submission_order", "summarise", "validate_config",
]  # fmt: skip
