"""Where a sweep's independent runs execute: the local process pool or a Dask cluster.

This is the one execution seam of ``gcs study``, ``gcs tune`` and ``gcs results``
(``--scheduler ADDRESS``). :func:`open_executor` is a context manager that yields

* ``None`` for the local default (``scheduler`` None or ``"local"``): the callers
  (:func:`gcs.studies.sweep.run_parallel`, :class:`gcs.studies.sweep.PoolMap`) then start their own
  local process pool, one BLAS thread per worker, as without this module;
* for an address (``tcp://host:8786``, or any address ``distributed.Client`` takes),
  the :class:`concurrent.futures.Executor` of a ``distributed.Client`` connected to
  that scheduler (``Client.get_executor()``), closed again on exit.

On a cluster, every worker must have ``gcs`` (the same version) importable: the
run functions are sent by reference, their arguments (missions, points) by value.
Every worker is limited to one BLAS thread (a worker plugin, so workers that join
later get it too), as the local pool's are. Tasks are submitted as impure (each
item runs once even when two items are equal) in the order given, which Dask keeps
as their priority, so the expensive-first ordering of the sweep still holds.

A scheduler that cannot be reached within ``timeout_s``, or that has no worker
within that time, is a :class:`SchedulerError` (the command line reports it as a usage error naming
``--scheduler``, exit 2).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager

from ..errors import GcsError
from .sweep import limit_blas_threads

LOCAL = "local"
"""The ``--scheduler`` value (or None) of the local process pool."""

DEFAULT_TIMEOUT_S = 10.0
"""Default wait, in seconds, for the scheduler to answer and for its first worker."""


class SchedulerError(GcsError):
    """A scheduler that cannot run the sweep; the message is ``ADDRESS: why``."""

    def __init__(self, address: str, why: str) -> None:
        super().__init__(f"{address}: {why}")
        self.address = address
        self.why = why


def _usage(address: str, why: str) -> SchedulerError:
    return SchedulerError(address, why)


def _blas_plugin():
    """A ``distributed`` WorkerPlugin that limits BLAS to one thread on each worker."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class OneBlasThread(WorkerPlugin):
        idempotent = True
        name = "gcs-one-blas-thread"

        def setup(self, worker) -> None:  # the plugin API passes the worker
            limit_blas_threads()

    return OneBlasThread()


@contextmanager
def open_executor(scheduler: str | None, timeout_s: float = DEFAULT_TIMEOUT_S) -> Iterator[Executor | None]:
    """Yield the executor of ``scheduler``: None (local process pool) or a Dask cluster's.

    ``timeout_s`` bounds both the connection and the wait for at least one worker.
    Raises :class:`SchedulerError` if ``distributed`` is
    not installed, the address is malformed or unreachable, or the cluster has no worker.
    """
    if scheduler is None or scheduler.strip().lower() == LOCAL:
        yield None
        return
    address = scheduler.strip()
    try:
        from distributed import Client
    except ImportError:
        raise _usage(address, "needs dask.distributed (pip install 'gcs[dask]')") from None
    if not address:
        raise _usage("''", "empty address (use 'local' for the local process pool)")
    try:  # a malformed address fails here, before any client exists (an empty one would start a cluster)
        from distributed.comm.addressing import parse_address, parse_host_port
        from distributed.comm.registry import get_backend

        scheme, location = parse_address(address)
        get_backend(scheme)
        if scheme in ("tcp", "tls", "ws", "wss") and not parse_host_port(location)[0]:
            raise ValueError(f"no host in {address!r}")
    except ValueError as err:
        raise _usage(address, f"not a Dask scheduler address ({err})") from None
    try:
        client = Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as err:
        raise _usage(
            address, f"cannot connect to a Dask scheduler within {timeout_s:g} s ({type(err).__name__}: {err})"
        ) from None
    try:
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (OSError, TimeoutError) as err:
            raise _usage(address, f"the scheduler has no worker after {timeout_s:g} s ({err})") from None
        client.register_plugin(_blas_plugin())
        yield client.get_executor(pure=False)
    finally:
        # The client's own shutdown chatter (e.g. a cancelled heartbeat) is not the operator's concern.
        logging.getLogger("distributed.client").setLevel(logging.ERROR)
        client.close()
