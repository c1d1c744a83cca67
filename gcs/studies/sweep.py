"""Parallel map for studies and tuning: a process pool with a tqdm progress bar.

``run_parallel(fn, items, workers, executor=None)`` evaluates ``fn`` on every item
and returns the results in the order of ``items``. By default it starts a local
process pool with one worker per core (BLAS limited to one thread per worker: for
the small matrices of the games one thread is faster than two, docs/method.md §10). Any
:class:`concurrent.futures.Executor` can be passed instead, e.g. a Dask cluster's
``distributed.Client(...).get_executor()`` (what :func:`gcs.studies.executors.open_executor`
yields for ``--scheduler ADDRESS``); ``fn`` and the items must then be picklable, as
they must be for the local pool.

``costs`` (any unit, e.g. expected seconds) orders the submissions, most
expensive first, so that one long item does not start last and leave the other
workers idle (longest-processing-time-first scheduling).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """Number of cores this process may use (at least 1)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


def limit_blas_threads() -> None:
    """Limit BLAS/OpenMP to one thread in this process (pool initializer)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional at run time; the env variables still apply to new processes
        return
    threadpool_limits(1)


def make_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """A local process pool of ``workers`` processes (default: all cores), one BLAS thread each.

    Uses the ``fork`` start method where available (workers inherit the imported
    modules, so they start in milliseconds rather than seconds).
    """
    n = workers or default_workers()
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    return ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=limit_blas_threads)


def _order(n: int, costs: Sequence[float] | None) -> list[int]:
    """Submission order: by decreasing cost if costs are given, else as listed."""
    if costs is None:
        return list(range(n))
    if len(costs) != n:
        raise ValueError(f"costs has {len(costs)} entries for {n} items")
    return sorted(range(n), key=lambda i: -float(costs[i]))


def run_parallel(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int | None = None,
    executor: Executor | None = None,
    *,
    desc: str = "runs",
    costs: Sequence[float] | None = None,
    progress: bool = True,
) -> list[R]:
    """``[fn(item) for item in items]`` in parallel, in the order of ``items``.

    ``workers``: processes of the local pool (default all cores); 1 runs in this
    process without a pool. ``executor``: use this executor instead of a local pool
    (it is not shut down here). ``costs``: expected cost per item, to submit the
    expensive ones first. The progress bar goes to stderr. An exception raised by
    ``fn`` propagates (callers that want to record failures catch them inside ``fn``).
    """
    items = list(items)
    order = _order(len(items), costs)
    bar = tqdm(
        total=len(items), desc=desc, file=sys.stderr, disable=not progress or not items, dynamic_ncols=True, leave=True
    )
    out: list[Any] = [None] * len(items)
    try:
        if executor is None and (workers == 1 or len(items) <= 1):
            limit_blas_threads()
            for i in order:
                out[i] = fn(items[i])
                bar.update(1)
            return out
        own = executor is None
        ex = make_pool(min(workers or default_workers(), len(items))) if executor is None else executor
        try:
            futures: dict[Future, int] = {ex.submit(fn, items[i]): i for i in order}
            for fut in as_completed(futures):
                out[futures[fut]] = fut.result()
                bar.update(1)
        finally:
            if own:
                ex.shutdown(wait=True, cancel_futures=True)
        return out
    finally:
        bar.close()


class PoolMap:
    """A map-like callable ``pm(fn, items) -> list`` over one long-lived pool.

    For :func:`scipy.optimize.differential_evolution` (``workers=pm``), which maps
    each generation: the pool is started once and reused across generations. Use as
    a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        workers: int | None = None,
        executor: Executor | None = None,
        desc: str = "evaluations",
        progress: bool = True,
    ) -> None:
        self.workers = workers or default_workers()
        self._own = executor is None and self.workers > 1
        self.executor = make_pool(self.workers) if self._own else executor
        self.desc = desc
        self.progress = progress

    def __call__(self, fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
        return run_parallel(fn, items, self.workers, self.executor, desc=self.desc, progress=self.progress)

    def close(self) -> None:
        """Shut the pool down if this object started it."""
        if self._own and self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            self.executor = None

    def __enter__(self) -> PoolMap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
