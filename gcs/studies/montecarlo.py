"""Monte Carlo sweep: N offline flights of one mission from seeded random initial errors.

Flight ``seed`` starts from the mission's initial states (:func:`gcs.sim.runs.initial_states`)
with every drone's ENU position displaced by independent normal errors of standard
deviation ``position_std_m`` (m; velocities, attitudes and rates unchanged), drawn from
``numpy.random.default_rng(seed)``; with ``noise_std`` > 0 the strategy also sees white
measurement noise (:func:`gcs.sim.simulate.simulate`) from a seed drawn from a
generator seeded with ``[seed, 1]`` (:func:`noise_seed`). A flight with zero errors and no noise is exactly
:func:`gcs.sim.runs.run_mission` on the mission's plan.

How the work is spread (docs/performance.md, "Sweeps beyond one machine"):

* one task is a :class:`Chunk`, a range of seeds; :func:`chunk_size` picks the range from
  the number of flights and of workers (about :data:`CHUNKS_PER_WORKER` chunks per worker,
  at most :data:`MAX_CHUNK` flights each), or the caller gives it;
* the plan (the game's law, the plant, the predictor) is solved at most once per process and
  kept in a small per-process cache keyed by :func:`plan_key` (the mission's content and the
  game of the strategy), so a task carries the mission (a few kB), never the plan; the local
  pool's forked workers inherit the plan the parent solved to check the mission;
* a task returns its figures as one float array, (flights, len(:data:`FIGURES`)), with the
  process that ran it and whether it had to solve the plan.

The figures of a flight are the same whatever process ran it and however the seeds were
chunked (every flight is computed alone, from its own seed).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import socket
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import metrics
from ..mission import STRATEGIES, Mission, Strategy as StrategyName
from ..model import POSITION_STATES, STATE_NAMES
from ..planning import build_plan, make_strategy
from ..sim.runs import initial_states
from ..sim.simulate import PlantKind, SimResult, simulate
from ..strategy import Plan
from ..types import FloatArray
from .sweep import default_workers, limit_blas_threads, run_parallel

FIGURES: tuple[str, ...] = ("initial_error_m", "tatd_3d_m", "formation_deviation_m", "max_tilt_deg", "saturated_share")
"""The per-flight figures, in the columns of :attr:`SweepResult.figures`:

* ``initial_error_m``: largest initial position error of a drone, m (the drawn error);
* ``tatd_3d_m``: 3-D time-averaged tracking deviation from the mission's ``tatd_start_s``, m;
* ``formation_deviation_m``: formation deviation over the same window, m;
* ``max_tilt_deg``: largest tilt of any drone over the flight, deg (angle of the body z
  axis from the vertical, ``acos(cos theta cos phi)`` of the true state);
* ``saturated_share``: share of drone-ticks with at least one input on a protection bound
  (the team mean of :func:`gcs.metrics.saturation_share`).
"""

CHUNKS_PER_WORKER = 4
"""Default number of chunks per worker: enough to even out slow and fast workers, few
enough that the per-task cost (a few ms on a Dask cluster) is negligible."""
MAX_CHUNK = 1000
"""Largest default chunk, in flights (a progress step, and the work lost if a worker dies)."""
PLAN_CACHE_SIZE = 4
"""Plans kept per process (most recently used)."""
MAX_FLIGHTS = 1_000_000
"""Largest sweep (flights)."""
MAX_SEED = 2**32 - 1
"""Largest first seed."""

_TILT = (STATE_NAMES.index("theta"), STATE_NAMES.index("phi"))
_PLANS: OrderedDict[str, Plan] = OrderedDict()
_PLANS_LOCK = threading.Lock()


@dataclass(frozen=True)
class SweepSpec:
    """What to fly: ``flights`` flights of ``mission``, seeds ``first_seed .. first_seed + flights - 1``."""

    mission: Mission
    strategy: StrategyName
    flights: int
    position_std_m: float = 0.0
    """Standard deviation of each initial ENU position coordinate's error, m."""
    noise_std: float = 0.0
    """Standard deviation of the measurement noise the strategy sees (m, m/s, rad per state)."""
    first_seed: int = 0
    plant: PlantKind = "linear"
    key: str = ""
    """:func:`plan_key` of the mission and strategy (filled by :func:`sweep_spec`)."""

    @property
    def seeds(self) -> range:
        """The seeds of the sweep's flights, in order."""
        return range(self.first_seed, self.first_seed + self.flights)


def plan_key(mission: Mission, strategy: StrategyName) -> str:
    """The plan cache's key: SHA-256 of the mission's content (every field, as JSON; not its
    file name) and of the game its strategy plays (closed, open and semi-open share a plan)."""
    h = hashlib.sha256(mission.spec.model_dump_json().encode())
    h.update(b"\0" + STRATEGIES[strategy].game.encode())
    return h.hexdigest()


def sweep_spec(
    mission: Mission,
    flights: int,
    position_std_m: float = 0.0,
    noise_std: float = 0.0,
    strategy: StrategyName | None = None,
    plant: PlantKind = "linear",
    first_seed: int = 0,
) -> SweepSpec:
    """A checked :class:`SweepSpec` (``strategy`` None: the mission's); raises ValueError
    naming the field and its allowed range."""
    if not (isinstance(flights, int) and 1 <= flights <= MAX_FLIGHTS):
        raise ValueError(f"flights: {flights!r} is not in 1..{MAX_FLIGHTS}")
    for name, v in (("position_std_m", position_std_m), ("noise_std", noise_std)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}: {v!r} is not a finite number >= 0")
    if not (isinstance(first_seed, int) and 0 <= first_seed <= MAX_SEED):
        raise ValueError(f"first_seed: {first_seed!r} is not in 0..{MAX_SEED}")
    if plant not in ("linear", "nonlinear"):
        raise ValueError(f"plant: {plant!r} is not linear or nonlinear")
    strategy = strategy or mission.spec.controller.strategy
    return SweepSpec(
        mission,
        strategy,
        flights,
        float(position_std_m),
        float(noise_std),
        first_seed,
        plant,
        plan_key(mission, strategy),
    )


def cached_plan(spec: SweepSpec) -> tuple[Plan, bool]:
    """The spec's plan from this process's cache, solving it on a miss; and whether it was solved here."""
    key = spec.key or plan_key(spec.mission, spec.strategy)
    with _PLANS_LOCK:  # Dask workers with several threads share the cache
        plan = _PLANS.get(key)
        if plan is not None:
            _PLANS.move_to_end(key)
            return plan, False
        plan = build_plan(spec.mission, strategy=spec.strategy)
        _PLANS[key] = plan
        while len(_PLANS) > PLAN_CACHE_SIZE:
            _PLANS.popitem(last=False)
        return plan, True


def flight_initial_state(mission: Mission, plan: Plan, seed: int, position_std_m: float) -> FloatArray:
    """Initial states (N, 10) of flight ``seed``: the mission's, each drone's position (ENU m)
    plus N(0, position_std_m^2) per coordinate from ``default_rng(seed)``."""
    x0 = initial_states(mission, plan)
    err = np.random.default_rng(seed).normal(0.0, 1.0, (x0.shape[0], len(POSITION_STATES)))
    x0[:, list(POSITION_STATES)] += position_std_m * err
    return x0


def noise_seed(seed: int) -> int:
    """The measurement-noise seed of flight ``seed``, drawn from ``default_rng([seed, 1])``
    (a stream independent of the initial errors' ``default_rng(seed)``)."""
    return int(np.random.default_rng([seed, 1]).integers(0, 2**63 - 1))


def fly(spec: SweepSpec, plan: Plan, seed: int) -> SimResult:
    """Fly flight ``seed`` of the sweep on ``plan``."""
    m, c = spec.mission, spec.mission.spec.controller
    x0 = flight_initial_state(m, plan, seed, spec.position_std_m)
    strat = make_strategy(plan, spec.strategy, c.Ts, c.predictor_knows_protection)
    return simulate(
        plan,
        strat,
        x0,
        plant=spec.plant,
        models=m.vehicle_models(),
        noise_std=spec.noise_std,
        seed=noise_seed(seed) if spec.noise_std > 0 else 0,
    )


def flight_figures(mission: Mission, plan: Plan, result: SimResult) -> list[float]:
    """The :data:`FIGURES` of one flight of ``mission`` flown on ``plan`` (units there)."""
    x, xd, t = result.x, result.xd, result.t
    t0 = mission.spec.controller.tatd_start_s
    pos = list(POSITION_STATES)
    init = float(np.max(np.linalg.norm(x[0][:, pos] - initial_states(mission, plan)[:, pos], axis=1)))
    tilt = np.arccos(np.clip(np.cos(x[..., _TILT[0]]) * np.cos(x[..., _TILT[1]]), -1.0, 1.0))
    return [
        init,
        metrics.tatd(x, xd, t, t0, "xyz"),
        metrics.formation_deviation(x, xd, t, t0, mission.team()),
        float(np.degrees(np.max(tilt))),
        float(np.mean(metrics.saturation_share(result.saturated))),
    ]


@dataclass(frozen=True)
class Chunk:
    """One task: flights ``spec.first_seed + start`` up to (without) ``spec.first_seed + stop``."""

    spec: SweepSpec
    start: int
    stop: int


@dataclass(frozen=True)
class ChunkResult:
    """What a task sends back."""

    start: int
    stop: int
    figures: FloatArray
    """(stop - start, len(FIGURES)) float64."""
    worker: str
    """``host:pid`` of the process that ran it."""
    planned: bool
    """Whether this task had to solve the plan (a cache miss in its process)."""
    plan_s: float
    """Wall time of the plan lookup (a solve on a miss), s."""
    fly_s: float
    """Wall time of the flights, s."""
    cpu_s: float
    """CPU time of the task's thread (plan and flights), s: what the task cost whatever else loads the core."""


def run_chunk(chunk: Chunk) -> ChunkResult:
    """Fly the chunk's flights one after the other on the process's cached plan."""
    t0, c0 = time.perf_counter(), time.thread_time()
    plan, planned = cached_plan(chunk.spec)
    t1 = time.perf_counter()
    out = np.empty((chunk.stop - chunk.start, len(FIGURES)))
    m = chunk.spec.mission
    with np.errstate(all="ignore"):  # a diverging flight gives inf/NaN figures, not an error
        for j, i in enumerate(range(chunk.start, chunk.stop)):
            out[j] = flight_figures(m, plan, fly(chunk.spec, plan, chunk.spec.first_seed + i))
    return ChunkResult(
        chunk.start,
        chunk.stop,
        out,
        f"{socket.gethostname()}:{os.getpid()}",
        planned,
        t1 - t0,
        time.perf_counter() - t1,
        time.thread_time() - c0,
    )


def chunk_size(flights: int, workers: int, chunk: int | None = None) -> int:
    """Flights per task: ``chunk`` if given (at most ``flights``), else about
    :data:`CHUNKS_PER_WORKER` chunks per worker, between 1 and :data:`MAX_CHUNK` flights."""
    if chunk is not None:
        if chunk < 1:
            raise ValueError(f"chunk: {chunk!r} is not >= 1")
        return min(int(chunk), flights)
    return max(1, min(MAX_CHUNK, math.ceil(flights / (max(workers, 1) * CHUNKS_PER_WORKER))))


def make_chunks(spec: SweepSpec, size: int) -> list[Chunk]:
    """The sweep cut into consecutive chunks of ``size`` flights (the last one shorter)."""
    return [Chunk(spec, a, min(a + size, spec.flights)) for a in range(0, spec.flights, size)]


@dataclass
class SweepResult:
    """A finished sweep: one row of :data:`FIGURES` per flight, in seed order."""

    spec: SweepSpec
    figures: FloatArray
    """(flights, len(FIGURES)) float64."""
    chunk: int
    """Flights per task."""
    workers: int
    """Worker processes (threads, on a Dask cluster) the sweep was spread over."""
    backend: str
    """``one process``, ``local pool`` or ``dask``."""
    elapsed_s: float
    """Wall time from the first task submitted to the last result, s (the parent's plan check excluded)."""
    tasks: list[dict[str, Any]] = field(default_factory=list)
    """Per task: start, stop, worker, planned, plan_s, fly_s, cpu_s."""

    @property
    def seeds(self) -> np.ndarray:
        """Seed of each row."""
        return np.arange(self.spec.first_seed, self.spec.first_seed + self.spec.flights)

    def column(self, name: str) -> FloatArray:
        """One figure of every flight."""
        return self.figures[:, FIGURES.index(name)]

    @property
    def flights_per_s(self) -> float:
        """Throughput, flights per wall second."""
        return self.spec.flights / self.elapsed_s if self.elapsed_s > 0 else math.inf

    def summary(self) -> dict[str, dict[str, float | int]]:
        """Per figure: count of finite values, mean, std, min, quantiles 5/50/95/99 %, max."""
        out: dict[str, dict[str, float | int]] = {}
        for j, name in enumerate(FIGURES):
            v = self.figures[:, j]
            v = v[np.isfinite(v)]
            s: dict[str, float | int] = {"finite": int(v.size)}
            if v.size:
                q = np.quantile(v, [0.05, 0.5, 0.95, 0.99])
                s.update(
                    mean=float(np.mean(v)),
                    std=float(np.std(v)),
                    min=float(np.min(v)),
                    p05=float(q[0]),
                    p50=float(q[1]),
                    p95=float(q[2]),
                    p99=float(q[3]),
                    max=float(np.max(v)),
                )
            out[name] = s
        return out


def executor_threads(executor: Executor) -> int | None:
    """Threads of the Dask cluster behind ``executor`` (the executor of a ``distributed``
    client, which keeps its client as ``_client``), or None for any other executor."""
    client = getattr(executor, "_client", None)
    info = getattr(client, "scheduler_info", None)
    if info is None:
        return None
    return sum(int(w.get("nthreads", 1)) for w in info()["workers"].values()) or None


def run_sweep(
    spec: SweepSpec,
    workers: int | None = None,
    executor: Executor | None = None,
    chunk: int | None = None,
    progress: bool = True,
) -> SweepResult:
    """Fly the sweep in chunks: in this process (``workers`` 1), on a local process pool of
    ``workers`` (default all cores) or on ``executor`` (e.g. a Dask cluster's). The plan is
    solved here first (a mission that cannot be planned fails before any task is sent, and
    the local pool's forked workers inherit it)."""
    limit_blas_threads()  # the same BLAS threading as the workers': the same plan, to the bit
    cached_plan(spec)
    if executor is not None:
        threads = executor_threads(executor)
        n, backend = threads or workers or default_workers(), "dask" if threads else type(executor).__name__
    else:
        n, backend = workers or default_workers(), "local pool"
    size = chunk_size(spec.flights, n, chunk)
    chunks = make_chunks(spec, size)
    if executor is None:
        n = min(n, len(chunks))
        if n == 1:
            backend = "one process"
    t0 = time.perf_counter()
    results: Sequence[ChunkResult] = run_parallel(
        run_chunk, chunks, n, executor, desc="flight chunks", progress=progress
    )
    elapsed = time.perf_counter() - t0
    figures = np.empty((spec.flights, len(FIGURES)))
    tasks = []
    for r in results:
        figures[r.start : r.stop] = r.figures
        tasks.append(
            {
                "start": r.start,
                "stop": r.stop,
                "worker": r.worker,
                "planned": r.planned,
                "plan_s": r.plan_s,
                "fly_s": r.fly_s,
                "cpu_s": r.cpu_s,
            }
        )
    return SweepResult(spec, figures, size, n, backend, elapsed, tasks)


def _cell(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))


def write_sweep(result: SweepResult, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``flights.csv`` (seed and :data:`FIGURES` per flight; floats as Python's shortest
    round-trip repr, so reading back gives the same bits) and ``sweep.json`` (the sweep, how
    it ran, and :meth:`SweepResult.summary`) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "flights.csv", out / "sweep.json"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(("seed",) + FIGURES)
        for seed, row in zip(result.seeds.tolist(), result.figures.tolist(), strict=True):
            w.writerow([seed] + [_cell(v) for v in row])
    s = result.spec
    busy = sum(t["fly_s"] + t["plan_s"] for t in result.tasks)
    cpu = sum(t["cpu_s"] for t in result.tasks)
    doc = {
        "mission": s.mission.spec.name,
        "mission_file": str(s.mission.source),
        "strategy": s.strategy,
        "plant": s.plant,
        "flights": s.flights,
        "first_seed": s.first_seed,
        "position_std_m": s.position_std_m,
        "noise_std": s.noise_std,
        "plan_key": s.key,
        "figures": list(FIGURES),
        "execution": {
            "backend": result.backend,
            "workers": result.workers,
            "chunk": result.chunk,
            "tasks": len(result.tasks),
            "processes": len({t["worker"] for t in result.tasks}),
            "plans_solved_by_tasks": sum(1 for t in result.tasks if t["planned"]),
            "elapsed_s": result.elapsed_s,
            "task_busy_s": busy,
            "task_cpu_s": cpu,
            "flights_per_cpu_s": s.flights / cpu if cpu > 0 else None,
            "flights_per_s": result.flights_per_s,
            "flights_per_s_per_worker": result.flights_per_s / result.workers,
        },
        "summary": _json_safe(result.summary()),
        **(extra or {}),
    }
    json_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return {"csv": csv_path, "json": json_path}


def _json_safe(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    return v


def read_flights(path: Path) -> tuple[np.ndarray, FloatArray]:
    """Seeds and figures back from a ``flights.csv`` of :func:`write_sweep` (the same bits)."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(rows[0]) != ("seed",) + FIGURES:
        raise ValueError(f"{path}: not a flights.csv (header {rows[0] if rows else None})")
    seeds = np.array([int(r[0]) for r in rows[1:]], dtype=np.int64)
    figs = np.array([[float(v) for v in r[1:]] for r in rows[1:]], dtype=float).reshape(-1, len(FIGURES))
    return seeds, figs
