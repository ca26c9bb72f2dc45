"""Parallel evaluation of fast-path runs: one ``map`` over local processes or a Dask cluster.

Every experiment (evolution, density scans, the delay study, pre-flight validation) turns
its work into a list of :class:`~traffic_algos.sim.fastpath.SimConfig` and hands it to an
evaluator's :meth:`map`, which returns one :class:`RunOutcome` per config, in order.  A
config fully determines its run (the seed is in it), so the results do not depend on
where or in which order they ran: ``--workers 1``, ``--workers 2`` and a Dask cluster give
identical numbers.
"""
from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

from logs.startup import one_thread_per_library
from traffic_algos.sim.fastpath import SimConfig, run_sim, warm_up

MAX_RESTARTS = 3   # a local pool that loses a worker is rebuilt this many times per map


@dataclass(frozen=True)
class RunOutcome:
    """The figures of one fast-path run that experiments aggregate."""

    fitness: float
    v_eff: float
    collision_risk: float
    collisions: int
    min_separation: float      # m; inf if no pair came within the grid cell
    jammed_share: float        # agents that reached no target in the whole run
    wall_s: float


def evaluate(cfg: SimConfig) -> RunOutcome:
    """Run one config on the fast path (top-level and picklable: this is what workers run)."""
    res = run_sim(cfg)
    m = res.metrics
    return RunOutcome(fitness=m.fitness, v_eff=m.v_eff, collision_risk=m.collision_risk,
                      collisions=m.collisions, min_separation=m.min_separation,
                      jammed_share=res.jammed_share, wall_s=res.wall_s)


class Evaluator(Protocol):
    workers: int

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list: ...

    def close(self) -> None: ...


PARENT_POLL_S = 1.0   # how often a worker checks that the process that started it lives


def _exit_with_parent(parent_pid: int) -> None:
    """A worker whose parent is gone exits.  The pool's queues keep their own write ends
    open in every worker, so a parent killed by SIGTERM or SIGKILL (not Ctrl-C, which
    reaches the whole process group) would leave its workers waiting for work forever."""
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent_pid:
            os._exit(0)


def _init_dask_worker() -> None:
    """One thread per numeric library and warm numba caches (a Dask worker is no child of
    ours and outlives the client, so it does not watch our pid)."""
    one_thread_per_library()
    warm_up()


def _init_worker(parent_pid: int) -> None:
    """A local pool worker: as a Dask worker, and it exits when ``parent_pid`` is gone."""
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()
    _init_dask_worker()


class LocalEvaluator:
    """``workers`` local processes (spawned, numba caches warmed once each); ``workers=1``
    runs in this process.  A worker that dies is replaced and its tasks run again."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker, initargs=(os.getpid(),))

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        if self.workers == 1:
            out = []
            for item in items:
                out.append(fn(item))
                if progress:
                    progress(len(out))
            return out
        results: dict[int, object] = {}
        for attempt in range(MAX_RESTARTS + 1):
            self._pool = self._pool or self._new_pool()
            pending = {self._pool.submit(fn, items[k]): k for k in range(len(items)) if k not in results}
            try:
                for fut in as_completed(pending):
                    results[pending[fut]] = fut.result()
                    if progress:
                        progress(len(results))
                return [results[k] for k in range(len(items))]
            except BrokenProcessPool:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
                for fut, k in pending.items():   # keep what finished before the loss
                    if k not in results and fut.done() and not fut.cancelled() and fut.exception() is None:
                        results[k] = fut.result()
        raise RuntimeError(f"local worker pool broke {MAX_RESTARTS + 1} times; giving up")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskEvaluator:
    """Tasks on a Dask distributed scheduler (``tcp://HOST:PORT``).  Dask reruns the tasks
    of a worker that dies; the cluster's workers need uavtraffic installed."""

    def __init__(self, address: str, timeout_s: float = 10.0) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise ValueError("--cluster needs Dask: pip install 'uavtraffic[dask]'") from None
        try:
            self._client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        self.workers = max(1, sum(self._client.nthreads().values()))
        self._client.run(_init_dask_worker)

    def map(self, fn: Callable, items: Sequence, progress: Callable[[int], None] | None = None) -> list:
        futures = self._client.map(fn, list(items), pure=False, retries=MAX_RESTARTS)
        out = []
        for fut in futures:          # in order: progress is approximate, results exact
            out.append(fut.result())
            if progress:
                progress(len(out))
        return out

    def close(self) -> None:
        self._client.close()


def make_evaluator(workers: int | None = None, cluster: str | None = None) -> Evaluator:
    """The evaluator the ``--workers W | --cluster ADDR`` flags name (default: all cores)."""
    if cluster:
        return DaskEvaluator(cluster)
    return LocalEvaluator(workers or os.cpu_count() or 1)
