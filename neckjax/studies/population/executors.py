"""Where the chunks of a population study run: this process, a process pool, or dask.distributed.

Every backend solves a chunk with the same :class:`~.batch.ChunkRunner` and hands the result
columns back to the calling process, which writes the chunk file (:func:`~.storage.write_chunk`), so
every backend writes the same files, bit for bit on the same machine. A chunk whose task raised (or
whose worker process died) is left unwritten, the other chunks go on, and the first error is raised
at the end: a rerun computes what is missing.

- :func:`run_serial`: every chunk in this process.
- :func:`run_processes`: a :class:`concurrent.futures.ProcessPoolExecutor` of ``spawn`` processes
  (fresh interpreters: no ``fork`` of a process holding JAX's threads). Its initializer
  (:func:`init_worker`) gives each worker one CPU of its own before JAX starts its backend there, so
  XLA runs one intra-op thread (a vmapped neck solve is many tiny kernels; the workers, one per
  usable CPU, are the parallelism; it also keeps jaxlib 0.10's batched-LAPACK deadlock out,
  :mod:`neckjax.core.threads`),
  switches on the compilation cache this process uses, and builds the study's compiled runner once
  per worker. Chunks are handed out in descending index (with grouping: the most expensive first),
  at most one per worker at a time.
- :func:`run_dask`: ``dask.distributed`` tasks on a ``LocalCluster`` or an existing scheduler.

``spawn`` starts the workers by importing the calling script's main module again: from a script,
call :func:`neckjax.studies.population.run` under ``if __name__ == "__main__":`` (notebooks and the
``neckjax`` command need nothing).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback

import numpy as np

from neckjax.studies.population.batch import ChunkRunner
from neckjax.studies.population.schema import PopulationConfig, config_hash
from neckjax.studies.population.writer import ChunkWriter

DASK_HINT = "pip install 'neckjax[dask]'"


class Progress:
    """A tqdm bar on a terminal; otherwise one plain line per finished chunk (stderr)."""

    def __init__(self, total: int, initial: int, backend: str, enabled: bool, stream=None):
        self.total, self.n, self.backend = total, initial, backend
        self.stream = sys.stderr if stream is None else stream
        self.t0, self.bar, self.enabled = time.perf_counter(), None, enabled
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="chunk", desc=f"population ({backend})",
                            file=self.stream)  # fmt: skip

    def update(self, k: int, members: int) -> None:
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


def default_workers() -> int:
    """Worker processes: the CPUs this process may use (``os.sched_getaffinity``, so ``taskset``
    and container CPU sets are honoured)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class MissingExtraError(ImportError):
    """An optional dependency (extra) of neckjax is not installed."""


def require_distributed() -> None:
    """A :class:`MissingExtraError` naming the extra when ``dask.distributed`` is not installed."""
    try:
        import distributed  # noqa: F401
    except ImportError as err:
        raise MissingExtraError(
            f"backend 'dask' needs dask.distributed, which is not installed: {DASK_HINT} "
            f"(the optional extra 'dask')"
        ) from err


def submission_order(todo: list[int]) -> list[int]:
    """Chunks in descending index: with grouping, the most expensive first (longest-first
    scheduling keeps the workers busy to the end); without, simply reversed."""
    return sorted(todo, reverse=True)


def _members_of(members, chunks, k):
    """The draws of chunk ``k``'s members (what a task carries: a few kB)."""
    return {name: v[chunks[k]] for name, v in members.items()}


def run_serial(cfg, out_dir, members, chunks, todo, bar) -> int:
    runner = None
    with ChunkWriter(out_dir, members, chunks) as writer:
        for k in todo:
            runner = runner or ChunkRunner(cfg)
            writer.put(k, runner.run_chunk(members, chunks[k]))
            bar.update(k, len(chunks[k]))
    return len(todo)


# ---- in a worker process (pool or dask) ----------------------------------------------------------
#: per worker process: one compiled runner per configuration hash
_RUNNERS: dict[str, ChunkRunner] = {}


def init_worker(cfg: PopulationConfig, compile_cache_dir: str | None, slots=None) -> None:
    """Initializer of a pool worker: one CPU of its own (the next of ``slots``, a shared counter;
    set before JAX starts its backend at the worker's first computation, so XLA runs
    single-threaded and clear of jaxlib 0.10's batched-LAPACK deadlock, neckjax.core.threads),
    the calling process's compilation cache folder, and the study's runner. Ctrl-C is the
    parent's to handle (it stops the workers): a worker ignores SIGINT, which a terminal sends to
    the whole process group, so that no worker prints its own KeyboardInterrupt traceback or
    "Exception ignored in atexit callback"."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if slots is not None:
        from neckjax.core.threads import pin_to_one_cpu

        with slots.get_lock():
            slot, slots.value = slots.value, slots.value + 1
        pin_to_one_cpu(slot)
    if compile_cache_dir:
        from neckjax.core import compile_cache

        compile_cache.enable(compile_cache_dir)
    _RUNNERS.setdefault(config_hash(cfg), ChunkRunner(cfg))


def chunk_task(cfg: PopulationConfig, sub) -> dict[str, np.ndarray]:
    """Task body (in a worker): the result columns of one chunk's members ``sub``."""
    h = config_hash(cfg)
    runner = _RUNNERS.get(h)
    if runner is None:
        runner = _RUNNERS[h] = ChunkRunner(cfg)
    return runner.run_chunk(sub, np.arange(len(sub["member"])))


# ---- backends ------------------------------------------------------------------------------------
def _compile_cache_dir() -> str | None:
    """The persistent compilation cache folder this process uses (None: none)."""
    import jax

    return jax.config.jax_compilation_cache_dir or None


def _stop_workers(pool) -> None:
    """Ctrl-C: end the pool's worker processes now instead of letting them finish their chunks.
    (``ProcessPoolExecutor.terminate_workers`` exists from Python 3.14; before, its processes.)"""
    terminate = getattr(pool, "terminate_workers", None)
    if terminate is not None:
        terminate()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


@contextlib.contextmanager
def sigint_ignored():
    """SIGINT ignored in this (main) thread's process for the block: a process spawned inside it
    inherits the ignored disposition and Python then installs no KeyboardInterrupt handler, so a
    terminal's Ctrl-C, sent to the whole process group, reaches only the parent (which stops the
    workers) even while a worker is still starting, before its initializer runs."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def run_processes(cfg, out_dir, members, chunks, todo, bar, n_workers) -> int:
    """Hand the chunks to a pool of ``n_workers`` spawned processes, at most one chunk per worker
    at a time; write each result as it arrives. A chunk whose task raised is recorded and the
    others go on. A worker that dies breaks the pool: the chunks that were running are handed to a
    fresh pool once more, and a chunk that was running in two broken pools is recorded as failed."""
    import multiprocessing

    if not todo:
        return 0
    n_workers = min(n_workers or default_workers(), len(todo))
    pending = submission_order(todo)
    breaks = dict.fromkeys(todo, 0)
    errors = []
    ctx = multiprocessing.get_context("spawn")
    with ChunkWriter(out_dir, members, chunks) as writer:
        computed = _pool_rounds(cfg, members, chunks, pending, breaks, errors, bar, n_workers, ctx,
                                writer)  # fmt: skip
    if errors:
        k, text = errors[0]
        raise RuntimeError(f"{len(errors)} chunk(s) failed in worker processes (first: chunk {k}); "
                           f"finished chunks are kept, rerun to compute the rest:\n{text}")  # fmt: skip
    return computed


def _pool_rounds(cfg, members, chunks, pending, breaks, errors, bar, n_workers, ctx, writer) -> int:
    """Pools until every chunk ran (a broken pool is replaced once per chunk, run_processes)."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    computed = 0
    slots = ctx.Value("i", 0)  # the workers' CPUs, one each in turn (init_worker)
    while pending:
        pool = ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=init_worker,
                                   initargs=(cfg, _compile_cache_dir(), slots))  # fmt: skip
        running, broken = {}, False
        try:
            while pending or running:
                while pending and not broken and len(running) < n_workers:
                    k = pending.pop(0)
                    with sigint_ignored():  # a worker spawned now starts with Ctrl-C ignored
                        fut = pool.submit(chunk_task, cfg, _members_of(members, chunks, k))
                    running[fut] = k
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    k = running.pop(fut)
                    try:
                        res = fut.result()
                    except BrokenProcessPool:
                        broken, breaks[k] = True, breaks[k] + 1
                        if breaks[k] < 2:
                            pending.insert(0, k)
                        else:
                            errors.append((k, f"a worker process died while chunk {k} was running "
                                              f"(twice)"))  # fmt: skip
                        continue
                    except Exception as err:  # recorded: the other chunks go on
                        errors.append((k, "".join(traceback.format_exception(err))))
                        continue
                    writer.put(k, res)
                    computed += 1
                    bar.update(k, len(chunks[k]))
        except BaseException:  # Ctrl-C: stop the workers now; finished chunks are written
            _stop_workers(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    return computed


def run_dask(cfg, out_dir, members, chunks, todo, bar, scheduler, n_workers) -> int:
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
        with ChunkWriter(out_dir, members, chunks) as writer:
            futures = {}
            for k in submission_order(todo):
                sub = _members_of(members, chunks, k)
                futures[client.submit(chunk_task, cfg, sub, pure=False, retries=1)] = k
            for fut in as_completed(futures):
                k = futures[fut]
                try:
                    res = fut.result()
                except Exception as err:  # a task error must not lose the other chunks
                    errors.append((k, err))
                    continue
                writer.put(k, res)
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
