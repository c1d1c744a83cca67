"""A plotting process forked at the start of ``gcs sim``: it imports matplotlib (about a
third of a second of CPU, a quarter of the command's) on the second core while the parent
plans and simulates, then draws the run's plots (:func:`gcs.results.render_plots`, itself on
two processes) while the parent writes the trajectories.

The parent sends one pickled tuple (the plots' arguments) through a pipe and reads the
child's exit status: 0 when every plot was written. Any failure (no fork, a broken pipe, a
child that dies) leaves the plots to the parent, which then draws them itself so that an
error surfaces there. Fork it before any thread starts (the child must not inherit a held
lock).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from typing import Any, NoReturn


def fork_on_pipe(child: Callable[[int], NoReturn]) -> tuple[int, int] | None:
    """Fork a child that runs ``child(read_fd)`` and never returns; the parent gets
    ``(pid, write_fd)`` of the pipe to it, or None where there is no fork (or it failed)."""
    if not hasattr(os, "fork"):
        return None
    r, w = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(r)
        os.close(w)
        return None
    if pid == 0:  # the child: never returns
        os.close(w)
        child(r)
    os.close(r)
    return pid, w


class PlotProcess:
    """The forked plotter; see the module docstring."""

    def __init__(self, pid: int, pipe: int) -> None:
        self.pid = pid
        self._pipe: int | None = pipe
        self._status: int | None = None

    @classmethod
    def start(cls) -> PlotProcess | None:
        """Fork the plotter; None where there is no fork (then the parent plots)."""
        forked = fork_on_pipe(_child)
        return None if forked is None else cls(*forked)

    def send(self, args: tuple[Any, ...]) -> bool:
        """Hand the plots' arguments to the child (:func:`gcs.results.render_plots`); False
        if it cannot take them (the parent then plots)."""
        if self._pipe is None:
            return False
        try:
            data = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(self._pipe, "wb") as f:
                self._pipe = None
                f.write(data)
            return True
        except (OSError, pickle.PicklingError):
            return False

    def wait(self) -> bool:
        """Wait for the child; True if it drew every plot."""
        self.close()
        return self._status == 0

    def close(self) -> None:
        """Tell the child there is nothing (more) to draw and reap it."""
        if self._pipe is not None:
            os.close(self._pipe)
            self._pipe = None
        if self._status is None:
            _, status = os.waitpid(self.pid, 0)
            self._status = os.waitstatus_to_exitcode(status)


def _child(r: int) -> NoReturn:
    status = 1
    try:
        from . import plots  # noqa: F401 - the import is the point: matplotlib while the parent works
        from .results import render_plots

        with os.fdopen(r, "rb") as f:
            data = f.read()
        if data:
            render_plots(*pickle.loads(data))
            status = 0
    except BaseException:  # noqa: BLE001 - reported by the exit status; the parent plots again
        pass
    finally:
        os._exit(status)
