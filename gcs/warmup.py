"""Make the planner's numba kernels ready before the first plan needs them.

A fresh install has an empty numba cache: compiling the sampled Riccati kernels of the
horizontal (k = 3) and vertical/heading (k = 2) modes and the predictor costs 8-10 s of CPU,
one kernel after the other (numba compiles under one lock per process). :func:`start`
(called by ``gcs fly`` and ``gcs sim`` right after loading the mission) never makes a plan
wait for that:

* kernels already in the cache are loaded by a daemon thread (milliseconds each) while the
  command imports the rest; :meth:`Warmup.wait` returns when they are;
* kernels not in the cache that have a numpy twin (:mod:`gcs.numpy_kernels`: bit-equal
  results, no compilation) run as their twins in this process, and a child process
  (``python -m gcs.warmup NAME...``, in its own session, so that it outlives the command)
  compiles them into the cache for the next command; the predictor's kernels first, which
  the thread then loads from the cache (the re-plans of a flight run compiled from then
  on; the sampled kernels are not loaded here: the plan is already made);
* a kernel without a twin (the continuous design's) is compiled by the thread, and the
  plan waits for it as it would compile it lazily.

Nothing it does changes a result: a twin's results are bit-equal to its kernel's, and a
kernel compiled for the same signature is the same machine code whoever compiles it. Whatever
fails (no child, a child that dies, a compile error) is logged and left to the plan, which
then compiles lazily as it always did; :meth:`Warmup.wait` never raises.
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

CHILD_TIMEOUT_S = 300.0
"""Longest the thread follows the child's compilation, s (the child itself runs on)."""

# Argument codes of the kernels' signatures: "a<d>" a C-contiguous float64 array of d
# dimensions, "i1" a C-contiguous int64 vector, "f" float64, "i" int64, "b" boolean.
_SAMPLED = "a3 a3 a3 a3 a3 a3 a3 a3 i1 a3 a1 a2 i1 f a2 f a4 a3 a3 a3 i1"
_CONTINUOUS = "a3 a3 a3 a3 a3 a3 a3 a1 a2 i1 f a3 a3 a2 f a4 a3 a3 a4 a3 i1"
_PREDICT = "a3 a3 a3 a4 i a3 a2 a2 i a1 a1 i b a3 a2"
_MODAL_RUN = "a3 a3 a3 a4 i a3 i i i a1 a3 a2"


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


def _twin(name: str) -> Callable[..., Any]:
    from . import numpy_kernels as nk

    twins: dict[str, Callable[..., Any]] = {
        "sampled": nk.sampled_kernel,
        "predict": nk.predict_kernel,
        "modal_run": nk.modal_run,
    }
    return twins["sampled" if name.startswith("sampled") else name]


TWINS = ("sampled3", "sampled2", "predict", "modal_run")
"""The kernels with a numpy twin (:mod:`gcs.numpy_kernels`), which a process runs while the
kernel is not compiled."""

RELOAD = ("predict", "modal_run")
"""The kernels the thread loads from the cache once the child has compiled them: the
predictor's, which a flight's re-plans call again and again (the sampled ones are called
once, by the plan)."""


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
    """The kernels handed to the child process (this process runs their twins meanwhile)."""
    child: subprocess.Popen[bytes] | None = None
    """The child process compiling ``child_names`` into the cache (it outlives the command)."""
    reloaded: list[str] = field(default_factory=list)
    """The child's kernels loaded from the cache by the thread since (:data:`RELOAD`)."""
    seconds: float = 0.0
    """Wall time until the plan's kernels were ready (loaded, compiled or twinned), s."""
    ready: threading.Event = field(default_factory=threading.Event)
    """Set when the plan may start (what :meth:`wait` waits for)."""
    done: threading.Event = field(default_factory=threading.Event)
    """Set when the thread has ended (the child's kernels loaded, or given up)."""

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the plan may start; True if it may. Never raises."""
        if self.thread is None:
            return True
        return self.ready.wait(timeout)


def _spawn_child(names: Sequence[str]) -> subprocess.Popen[bytes]:
    """``python -m gcs.warmup --background NAME...`` in its own session (a Ctrl-C of the
    command does not reach it, and it finishes filling the cache after the command has
    ended); its stdout reports each kernel as it is compiled."""
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.warmup", "--background", *names],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def _run(w: Warmup, design: str, n_drones: int, parallel: bool) -> None:
    from . import numpy_kernels

    t0 = time.perf_counter()
    try:
        w.names = kernels_for(design, n_drones)  # imports numba here, not in the caller's thread
        cached = [n for n in w.names if is_cached(n)]
        theirs = [n for n in w.names if parallel and n not in cached and n in TWINS]
        mine = [n for n in w.names if n not in theirs]
        if theirs:
            theirs.sort(key=lambda n: n not in RELOAD)  # the predictor first: the thread loads it
            try:
                w.child = _spawn_child(theirs)
                w.child_names = theirs
                for n in theirs:
                    numpy_kernels.use_twin(KERNELS[n][0](), _twin(n))
            except OSError as err:
                log.debug("warm-up: no child process (%s)", err)
                mine = list(w.names)
        compile_kernels(mine)  # the cached ones load, a kernel without a twin compiles
    except Exception as err:  # noqa: BLE001 - a warm-up must never take anything down
        w.error = f"{type(err).__name__}: {err}"
        log.warning("kernel warm-up failed (%s); the plan compiles what it needs itself", w.error)
    w.seconds = time.perf_counter() - t0
    w.ready.set()
    log.info(
        "kernel warm-up: %s ready in %.2f s%s",
        ", ".join(w.names),
        w.seconds,
        f" (numpy twins while a child compiles {', '.join(w.child_names)})" if w.child_names else "",
    )
    try:
        if w.child is not None:
            _follow_child(w, time.perf_counter() + CHILD_TIMEOUT_S)
    except Exception as err:  # noqa: BLE001 - the twins stay in use
        log.warning("kernel warm-up: following the child failed (%s); the numpy twins stay in use", err)
    finally:
        w.done.set()


def _follow_child(w: Warmup, deadline: float) -> None:
    """Read the child's report line by line; load each :data:`RELOAD` kernel it has compiled
    from the cache (the twin then gives way to it), until all are or the child ends."""
    assert w.child is not None and w.child.stdout is not None
    wanted = [n for n in w.child_names if n in RELOAD]
    while wanted and time.perf_counter() < deadline:
        line = w.child.stdout.readline().decode(errors="replace").split()
        if not line:  # the child ended (or closed its output)
            break
        if line[0] in wanted:
            took = compile_kernels([line[0]])[line[0]][0]  # from the cache the child just wrote
            wanted.remove(line[0])
            w.reloaded.append(line[0])
            log.info("kernel warm-up: %s compiled by the child, loaded in %.2f s (its twin gives way)", line[0], took)
    w.child.stdout.close()
    if wanted:
        log.info("kernel warm-up: %s not compiled by the child; the numpy twins stay in use", ", ".join(wanted))


def start(design: str = "sampled", n_drones: int = 1, parallel: bool | None = None) -> Warmup:
    """Make the kernels a ``design`` plan for ``n_drones`` drones needs ready, in a daemon
    thread (see the module docstring); returns at once. :meth:`Warmup.wait` for it before
    the plan so that no kernel is compiled twice. ``parallel=False``: no child and no twins
    (every kernel not in the cache is compiled by the thread)."""
    w = Warmup()
    w.thread = threading.Thread(
        target=_run, args=(w, design, n_drones, parallel is not False), name="gcs-warmup", daemon=True
    )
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


BACKGROUND_NICE = 19
"""Niceness of the warm-up's child once the kernels its command loads (:data:`RELOAD`) are
compiled: the rest only fills the cache for the next command, and must not take the CPU from
a flight (the station's ticks, the mocks) on a busy machine."""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gcs.warmup [--background] NAME...``: compile the named kernels into numba's
    cache and print what each took (with ``NUMBA_CACHE_DIR`` an empty folder: a fresh install's
    cost). ``--background`` (the warm-up's child): after the :data:`RELOAD` kernels, compile
    the rest at niceness :data:`BACKGROUND_NICE`."""
    names = list(sys.argv[1:] if argv is None else argv)
    background = names[:1] == ["--background"]
    names = names[1:] if background else names
    unknown = [n for n in names if n not in KERNELS]
    if unknown or not names:
        print(f"usage: python -m gcs.warmup [--background] NAME... (known: {', '.join(KERNELS)})", file=sys.stderr)
        return 2
    for name in names:
        if background and name not in RELOAD:
            background = False
            try:
                os.nice(BACKGROUND_NICE - os.nice(0))
            except OSError:  # not permitted (or no such call): compile at the niceness it has
                pass
        for n, (wall, cpu) in compile_kernels([name]).items():
            try:
                print(f"{n:<12} {wall:7.2f} s wall {cpu:7.2f} s CPU", flush=True)
            except OSError:  # the command that started it has ended: fill the cache all the same
                pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
