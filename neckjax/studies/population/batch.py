"""The batched solve of a population chunk, with retries, and the assignment of members to chunks.

Each chunk is one jitted ``vmap`` of ``simulate(..., throw=False)`` plus the injury criteria,
returning only the per-member criteria (a few numbers per member, never the histories). Members
whose solve failed are rerun with tighter settings (``retry_rtol_factor``, ``retry_max_steps``);
members that still fail are recorded with ``status="failed"`` and NaN criteria, never aborting the
batch. ``NIC`` is computed with Boström's rear-impact sign for every member; ``NIC_front`` (the
sign flipped) is stored too, for frontal members (``rear == False``).

A vmapped adaptive solve takes as many steps as its slowest member, so by default
(``group_by = "cost"``) members are sorted by a cheap cost predictor (:func:`predicted_cost`) before
chunking, and members of similar cost share a chunk. A member's numbers can differ at the
solver-tolerance level between batch compositions, so the chunking is part of the configuration.
"""

from __future__ import annotations

import functools

import numpy as np

from neckjax.simulation.config import RunConfig
from neckjax.studies.population.sampling import member_params, member_pulses
from neckjax.studies.population.schema import PopulationConfig, nominal_params, validate_config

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


def chunk_fn(cfg: PopulationConfig, rtol, atol, max_steps):
    """A jitted vmapped function (params, pulses) -> dict of per-member criteria and solver stats,
    for the study's run configuration with these tolerances and step budget."""
    m = cfg.model
    run = cfg.run.replace(rtol=float(rtol), atol=float(atol), max_steps=int(max_steps))
    return compiled_chunk_fn(run, float(m.t_end), int(m.n_save))


@functools.lru_cache(maxsize=16)
def compiled_chunk_fn(run: RunConfig, t_end, n_save, temperature=None):
    """``fn(params, pulses)``: :func:`member_criteria` of a batch, compiled once per settings and
    batch shape and kept on disk (:mod:`neckjax.core.executables`: a worker process or a second run
    loads the executable instead of tracing the solve). Cached on the static settings (a RunConfig
    is frozen and hashable). ``temperature``: smooth maxima in the criteria (None: exact; the
    population runs use None)."""
    from neckjax.core import executables, loop_kernels

    def fn(params, pulses):
        with loop_kernels.kernel_trace(run.model):  # one kernel for the whole chunk, where on
            return executables.call(member_criteria, params, pulses, run=run, t_end=t_end,
                                    n_save=n_save, temperature=temperature,
                                    compiler_options=loop_kernels.compiler_options())  # fmt: skip

    return fn


def member_criteria(params, pulses, *, run: RunConfig, t_end, n_save, temperature=None):
    """Per-member criteria and solver stats of a batch (leading axis of ``params``/``pulses``): the
    vmapped ``simulate(..., throw=False)`` and the criteria of its peak grid, with the exact loads
    evaluated around their peaks only (:mod:`neckjax.metrics.peak_windows`; with a
    ``temperature``, :func:`neckjax.metrics.injury.criteria` on every sample). Traced
    under :func:`neckjax.core.loop_kernels.kernel_trace`, the members are solved one after the
    other (``lax.map``) instead: the whole chunk is then one kernel, ~2× faster per member on a
    CPU than the vmapped batch (benchmarks/results/loop_kernels.md)."""
    import jax
    import jax.numpy as jnp

    from neckjax.core import loop_kernels
    from neckjax.metrics import injury, peak_windows
    from neckjax.simulation.simulate import simulate

    def one(p, pulse):
        r = simulate(p, pulse, config=run, t_end=t_end, n_save=n_save, throw=False)
        if temperature is None and r.fine_t is not None:  # loads only around their peaks
            fine, refine = peak_windows.state_samples(r), True
            out = peak_windows.criteria(r, params=p, nic_directions=("rear", "front"), states=fine)
        else:  # smooth maxima need every sample
            fine, refine = injury.peak_source(r)  # criteria and peaks from the peak grid
            out = injury.criteria(fine, params=p, temperature=temperature)
            out["NIC_front"] = injury.nic(fine, direction="front", temperature=temperature)
        out["head_rot_t1_max"] = injury.peak_max(fine.head_rot_t1, refine=refine)
        out["head_rot_t1_min"] = -injury.peak_max(-fine.head_rot_t1, refine=refine)
        out["head_x_t1_min"] = -injury.peak_max(-fine.head_x_t1, refine=refine)
        out["result"] = jnp.asarray(r.result_code, dtype=jnp.int32)
        out["num_steps"] = r.num_steps
        return out

    if loop_kernels.in_graph():
        return jax.lax.map(lambda a: one(*a), (params, pulses))
    return jax.vmap(one)(params, pulses)


def program_record(cfg: PopulationConfig) -> dict:
    """How this process computes a chunk, beyond the configuration: whether the solve is one
    loop kernel (:mod:`neckjax.core.loop_kernels`; the members are then solved one after the
    other, not vmapped, and their steps can differ at round-off) and how the criteria are taken.
    Recorded in a run directory; a resumed run must match it (:func:`~.storage.prepare_run_dir`)."""
    from neckjax.core import loop_kernels
    from neckjax.metrics import peak_windows

    kernel = loop_kernels.active() and cfg.model.model in loop_kernels.MODELS
    return {"loop_kernel": bool(kernel),
            "criteria": f"peak windows (per_series {peak_windows.PER_SERIES}, half {peak_windows.HALF})"}


class ChunkRunner:
    """The two compiled passes of a study (first try, and retry with tighter settings) and its
    nominal parameters; :meth:`run_chunk` solves one chunk of members."""

    def __init__(self, cfg: PopulationConfig):
        self.cfg = cfg
        so = cfg.solver
        self.first = chunk_fn(cfg, so.rtol, so.atol, so.max_steps)
        f = so.retry_rtol_factor
        self.retry = chunk_fn(cfg, so.rtol * f, so.atol * f, so.retry_max_steps)
        self.nominal = nominal_params(cfg)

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
