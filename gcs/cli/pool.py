"""Where the runs of ``gcs study``, ``gcs tune`` and ``gcs results`` execute, as options:
``--workers`` (the local process pool) and ``--scheduler`` (a Dask cluster,
:mod:`gcs.studies.executors`)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from contextlib import ExitStack, contextmanager
from typing import Any

import click

from .params import FiniteRange

WORKERS = click.IntRange(1, 256)
"""``--workers``: local worker processes."""


def mapper(workers: int | None, progress: bool, desc: str, executor: Executor | None = None) -> Callable[..., list]:
    """The studies' ``mapper(fn, items, costs=None)`` over the pool (or ``executor``)."""
    from ..studies.sweep import run_parallel

    def run(fn: Callable[[Any], Any], items: list, costs: list[float] | None = None) -> list:
        return run_parallel(fn, items, workers, executor, desc=desc, costs=costs, progress=progress)

    return run


def scheduler_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``--scheduler`` and ``--scheduler-timeout`` (the execution seam of :mod:`gcs.studies.executors`)."""
    f = click.option(
        "--scheduler-timeout",
        type=FiniteRange(min=0.1, max=3600),
        default=10.0,
        show_default=True,
        help="Seconds to wait for the --scheduler to answer and to have a worker.",
    )(f)
    f = click.option(
        "--scheduler",
        "scheduler",
        metavar="ADDRESS",
        default=None,
        help="Run on the Dask distributed cluster of this scheduler (e.g. tcp://host:8786; "
        "every worker needs gcs installed) instead of the local process pool "
        "(the default, or 'local').",
    )(f)
    return f


@contextmanager
def executor(scheduler: str | None, workers: int | None, timeout_s: float) -> Iterator[Executor | None]:
    """The executor of ``--scheduler`` (None inside: the local pool); a scheduler that
    cannot run the sweep is a usage error naming ``--scheduler``."""
    from ..studies.executors import LOCAL, SchedulerError, open_executor

    if scheduler is not None and scheduler.strip().lower() != LOCAL and workers is not None:
        raise click.UsageError(
            "--workers sizes the local pool; with --scheduler the cluster's workers "
            "run the sweep (give one or the other)"
        )
    with ExitStack() as stack:
        try:
            ex = stack.enter_context(open_executor(scheduler, timeout_s))
        except SchedulerError as err:
            raise click.UsageError(f"--scheduler {err}") from None
        yield ex
