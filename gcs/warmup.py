"""Compile the planner's numba kernels before the first plan needs them.

A fresh install has an empty numba cache: the first plan of a process compiles the sampled
Riccati kernels of the horizontal (k = 3) and vertical/heading (k = 2) modes and the
predictor, about 10 s of CPU, one kernel after the other (numba compiles under one lock per
process). :func:`start` compiles them in a background thread, with an eager signature each
(the exact types :mod:`gcs.lq` and :mod:`gcs.predictor` call them with) and, when another core
is idle, hands about half of the work to a child process (``python -m gcs.warmup NAME...``)
that fills the same cache on that core; the thread then loads the child's kernels from the
cache. With the cache
already filled it only loads them (milliseconds) and starts no child.

Nothing it does changes a result: a kernel compiled for the same signature is the same
machine code whoever compiles it first, and the plan calls the same dispatchers. Whatever
fails (no second core, a child that dies, a compile error) is logged and left to the plan,
which then compiles lazily as it always did; :meth:`Warmup.wait` never raises.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("gcs.warmup")

WAIT_S = 180.0
"""Longest a command waits for the warm-up before it plans anyway, s."""

CHILD_TIMEOUT_S = 120.0
"""Longest wait for the child process's compilation, s (then it is killed and the thread
compiles what is left itself)."""

# Argument codes of the kernels' signatures: "a<d>" a C-contiguous float64 array of d
# dimensions, "i1" a C-contiguous int64 vector, "f" float64, "i" int64, "b" boolean.
_SAMPLED = "a3 a3 a3 a3 a3 a3 a3 a3 i1 a3 a1 a2 i1 f a2 f a3 a3 a3 a3 i1"
_CONTINUOUS = "a3 a3 a3 a3 a3 a3 a3 a1 a2 i1 f a3 a3 a2 f a3 a3 a3 a4 a3 i1"
_PREDICT = "a3 a3 a3 a3 i1 i1 a3 a2 a2 i a1 a1 i b a3 a2"
_MODAL_RUN = "a3 a3 a3 a3 i1 i1 a3 i i i a1 a3 a2"


def _sampled(k: int, p: int) -> Any:
    from .recurrences import SAMPLED_KERNELS

    return SAMPLED_KERNELS[(k, p)]


def _continuous() -> Any:
    from .recurrences import continuous_kernel

    return continuous_kernel


def _predict() -> Any:
    from .predictor import _predict_kernel

    return _predict_kernel


def _modal_run() -> Any:
    from .predictor import _modal_run as run

    return run


KERNELS: dict[str, tuple[Callable[[], Any], str]] = {
    "sampled3": (lambda: _sampled(3, 1), _SAMPLED),
    "sampled2": (lambda: _sampled(2, 1), _SAMPLED),
    "continuous": (_continuous, _CONTINUOUS),
    "predict": (_predict, _PREDICT),
    "modal_run": (_modal_run, _MODAL_RUN),
}
"""Each kernel a plan may call: (its dispatcher, its signature's argument codes)."""


def signature(codes: str) -> tuple[Any, ...]:
    """The numba argument types of a signature written in the codes above."""
    from numba import types

    out: list[Any] = []
    for c in codes.split():
        if c == "f":
            out.append(types.float64)
        elif c == "i":
            out.append(types.int64)
        elif c == "b":
            out.append(types.boolean)
        elif c == "i1":
            out.append(types.Array(types.int64, 1, "C"))
        else:
            out.append(types.Array(types.float64, int(c[1:]), "C"))
    return tuple(out)


def kernels_for(design: str, n_drones: int) -> list[str]:
    """The kernels a plan of ``design`` ("sampled" or "continuous") for ``n_drones`` drones
    calls, the costliest first."""
    from .predictor import BATCHED_MIN_N

    if design not in ("sampled", "continuous"):
        raise ValueError(f"design must be 'sampled' or 'continuous', got {design!r}")
    names = ["sampled3", "sampled2"] if design == "sampled" else ["continuous"]
    names.append("predict")
    if n_drones >= BATCHED_MIN_N:
        names.append("modal_run")
    return names


def is_cached(name: str) -> bool:
    """Whether kernel ``name`` is compiled in this process or in numba's cache (False when
    that cannot be told)."""
    disp_of, codes = KERNELS[name]
    disp = disp_of()
    sig = signature(codes)
    if sig in disp.overloads:
        return True
    try:  # the cache's index only (the kernel itself is loaded by compile_kernels)
        cache = disp._cache
        key = cache._index_key(sig, disp.targetctx.codegen())
        return bool(cache._enabled) and key in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba internals differ: assume not cached
        return False


def compile_kernels(names: Iterable[str]) -> dict[str, tuple[float, float]]:
    """Compile (or load from the cache) each named kernel for its signature, in order;
    (wall, CPU of this thread) seconds per kernel."""
    took: dict[str, tuple[float, float]] = {}
    for name in names:
        disp_of, codes = KERNELS[name]
        t0, c0 = time.perf_counter(), time.thread_time()
        disp_of().compile(signature(codes))
        took[name] = (time.perf_counter() - t0, time.thread_time() - c0)
        log.debug("warm-up: %s ready in %.2f s (CPU %.2f s)", name, *took[name])
    return took


@dataclass
class Warmup:
    """A running (or finished) warm-up; see :func:`start`."""

    names: list[str] = field(default_factory=list)
    """The kernels it makes ready (set by its thread)."""
    thread: threading.Thread | None = None
    error: str | None = None
    """What failed, if anything (the plan then compiles the rest itself)."""
    child_names: list[str] = field(default_factory=list)
    """The kernels handed to the child process."""
    seconds: float = 0.0
    """Wall time until every kernel was ready, s."""

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the warm-up to end; True if it has. Never raises."""
        if self.thread is None:
            return True
        self.thread.join(timeout)
        return not self.thread.is_alive()


def _split(names: Sequence[str]) -> tuple[list[str], list[str]]:
    """(this process's kernels, the child's): the second costliest there (the child also
    pays its start and imports, ~1 s), the rest here."""
    return [n for i, n in enumerate(names) if i != 1], list(names[1:2])


def _run(w: Warmup, design: str, n_drones: int, parallel: bool) -> None:
    t0 = time.perf_counter()
    child: subprocess.Popen[bytes] | None = None
    try:
        w.names = kernels_for(design, n_drones)  # imports numba here, not in the caller's thread
        mine: list[str] = list(w.names)
        theirs: list[str] = []
        if parallel and len(mine) > 1 and not is_cached(_split(mine)[1][0]):
            mine, theirs = _split(mine)
        if theirs:
            try:
                child = subprocess.Popen(
                    [sys.executable, "-m", "gcs.warmup", *theirs],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.PIPE,
                )
                w.child_names = theirs
            except OSError as err:
                log.debug("warm-up: no child process (%s)", err)
                mine, theirs = list(w.names), []
        compile_kernels(mine)
        if child is not None:
            try:
                _, err_out = child.communicate(timeout=CHILD_TIMEOUT_S)
                if child.returncode != 0:
                    log.debug("warm-up: child exited %s: %s", child.returncode, err_out.decode(errors="replace")[-500:])
            except subprocess.TimeoutExpired:
                child.kill()
                child.communicate()
        compile_kernels(theirs)  # the child's kernels from the cache (compiled here if it failed)
    except Exception as err:  # noqa: BLE001 - a warm-up must never take anything down
        w.error = f"{type(err).__name__}: {err}"
        log.warning("kernel warm-up failed (%s); the plan compiles what it needs itself", w.error)
    finally:
        if child is not None and child.poll() is None:
            child.kill()
            child.wait()
        w.seconds = time.perf_counter() - t0
        log.info(
            "kernel warm-up: %s ready in %.2f s%s",
            ", ".join(w.names),
            w.seconds,
            f" (child: {', '.join(w.child_names)})" if w.child_names else "",
        )


def spare_core() -> bool:
    """Whether another core is idle (1-minute load average at most the cores less one): a
    child compiling beside this process then shortens the wait; on a busy machine it only
    adds its own start (~1.5 s CPU) to the work."""
    try:
        return os.getloadavg()[0] <= (os.cpu_count() or 1) - 1
    except OSError:
        return False


def start(design: str = "sampled", n_drones: int = 1, parallel: bool | None = None) -> Warmup:
    """Start compiling the kernels a ``design`` plan for ``n_drones`` drones needs, in a
    daemon thread (and, with ``parallel``, by default when :func:`spare_core`, a child
    process); returns at once. :meth:`Warmup.wait` for it before the plan so that no
    kernel is compiled twice."""
    if parallel is None:
        parallel = spare_core()
    w = Warmup()
    w.thread = threading.Thread(target=_run, args=(w, design, n_drones, parallel), name="gcs-warmup", daemon=True)
    w.thread.start()
    return w


def start_for(
    mission: Any, strategy: str | None = None, design: str | None = None, parallel: bool | None = None
) -> Warmup:
    """:func:`start` for the plan :func:`gcs.planning.build_plan` makes of ``mission``
    (strategy and design overrides as there; the Nash games are continuous)."""
    from .mission import STRATEGIES

    c = mission.spec.controller
    d = design or c.design
    if STRATEGIES[strategy or c.strategy].game in ("nash", "open-nash"):
        d = "continuous"
    return start(d, mission.n, parallel)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gcs.warmup NAME...``: compile the named kernels into numba's cache and
    print what each took (with ``NUMBA_CACHE_DIR`` an empty folder: a fresh install's cost)."""
    names = list(sys.argv[1:] if argv is None else argv)
    unknown = [n for n in names if n not in KERNELS]
    if unknown or not names:
        print(f"usage: python -m gcs.warmup NAME... (known: {', '.join(KERNELS)})", file=sys.stderr)
        return 2
    for name, (wall, cpu) in compile_kernels(names).items():
        print(f"{name:<12} {wall:7.2f} s wall {cpu:7.2f} s CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
