"""Where the replay report's plots are drawn: other processes, so that matplotlib's import
and drawing leave the critical path of ``gcs replay``.

:class:`PlotServer` is forked at the start of ``gcs replay``, before the log is read: it
imports matplotlib and the plotting modules (about half a second of CPU) on the second
core while the parent reads the log and rebuilds the ticks, then waits for the plots'
data. The parent sends one pickled list of jobs (key, file, drawing, arguments; each
drawing a module-level function, its arguments arrays) through a pipe; the server draws
them on two processes (:func:`draw_on_two_processes`) and exits with status 0 when every
file was written. Any failure (no fork, a broken pipe, a server that dies or outlasts
:data:`PLOT_CHILD_TIMEOUT_S`) leaves the plots to the parent, which then draws them itself
so that an error surfaces there. Fork it before any thread starts (the child must not
inherit a held lock).
"""

from __future__ import annotations

import os
import pickle
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from ..sim.plot_process import fork_on_pipe

__all__ = ["PLOT_CHILD_TIMEOUT_S", "PlotJob", "PlotServer", "draw_on_two_processes", "run_jobs"]

PLOT_CHILD_TIMEOUT_S = 300.0
"""Longest wait for a plotting child before the parent draws its plots itself, s."""

PlotJob = tuple[str, Path, Callable[..., Path], tuple[Any, ...]]
"""(file key, file, drawing, arguments): ``drawing(*arguments, file)`` writes the file."""


def _wait(pid: int, timeout_s: float) -> bool:
    """Reap child ``pid``; True if it exited with status 0 within ``timeout_s`` (else it is killed)."""
    deadline = time.monotonic() + timeout_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status) == 0
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return False
        time.sleep(0.005)


def draw_on_two_processes(
    parent: list[tuple[str, Path, Callable[[Path], Path]]], child: list[tuple[str, Path, Callable[[Path], Path]]]
) -> dict[str, Path]:
    """Draw ``parent``'s plots (key, file, drawing) here and ``child``'s in a forked child at
    the same time (each figure is independent). Exit status 0: the child wrote all of its
    files. A child that cannot start, fails or takes longer than :data:`PLOT_CHILD_TIMEOUT_S`
    leaves them to this process, which then draws them itself (so that an error surfaces
    here)."""
    pid = -1
    if child and hasattr(os, "fork"):
        try:
            pid = os.fork()
        except OSError:
            pid = -1
        if pid == 0:  # the child: draws, and leaves without the parent's exit handlers
            status = 1
            try:
                for _, path, draw in child:
                    draw(path)
                status = 0
            except BaseException:  # noqa: BLE001 - reported by the exit status; the parent draws again
                pass
            finally:
                os._exit(status)
    files = {key: draw(path) for key, path, draw in parent}
    drawn = _wait(pid, PLOT_CHILD_TIMEOUT_S) if pid > 0 else False
    for key, path, draw in child:
        files[key] = path if drawn else draw(path)
    return files


def _bind(job: PlotJob) -> tuple[str, Path, Callable[[Path], Path]]:
    key, path, fn, args = job
    return key, path, lambda p: fn(*args, p)


def run_jobs(jobs: list[PlotJob]) -> dict[str, Path]:
    """Draw ``jobs`` on two processes: alternate jobs here and in a forked child (the list
    comes ordered so that both halves cost about the same)."""
    bound = [_bind(j) for j in jobs]
    return draw_on_two_processes(bound[0::2], bound[1::2])


class PlotServer:
    """The forked plotting process; see the module docstring."""

    def __init__(self, pid: int, pipe: int) -> None:
        self.pid = pid
        self._pipe: int | None = pipe
        self._done: bool | None = None

    @classmethod
    def start(cls, preload: tuple[str, ...] = ("gcs.replay.plots", "gcs.sim.plots")) -> PlotServer | None:
        """Fork the server, which imports the modules ``preload`` while it waits; None where
        there is no fork (then the parent plots)."""
        forked = fork_on_pipe(lambda r: _serve(r, preload))
        return None if forked is None else cls(*forked)

    def draw(self, jobs: list[PlotJob]) -> bool:
        """Have the server draw ``jobs`` and wait for it; True if it wrote every file (else
        the caller draws them)."""
        if self._pipe is None:
            return False
        try:
            data = pickle.dumps(jobs, protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(self._pipe, "wb") as f:
                self._pipe = None
                f.write(data)
        except (OSError, pickle.PicklingError, AttributeError, TypeError):
            self.close()
            return False
        self._done = _wait(self.pid, PLOT_CHILD_TIMEOUT_S)
        return self._done

    def close(self) -> None:
        """Tell the server there is nothing (more) to draw and reap it."""
        if self._pipe is not None:
            os.close(self._pipe)
            self._pipe = None
        if self._done is None:
            self._done = _wait(self.pid, PLOT_CHILD_TIMEOUT_S)


def _serve(r: int, preload: tuple[str, ...]) -> NoReturn:
    status = 1
    try:
        import importlib

        for name in preload:  # the imports are the point: matplotlib while the parent reads the log
            importlib.import_module(name)
        with os.fdopen(r, "rb") as f:
            data = f.read()
        if data:
            run_jobs(pickle.loads(data))
            status = 0
    except BaseException:  # noqa: BLE001 - reported by the exit status; the parent draws again
        pass
    finally:
        os._exit(status)
