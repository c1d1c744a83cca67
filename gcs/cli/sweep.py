"""``gcs sweep``: a Monte Carlo sweep of offline flights of one mission (:mod:`gcs.studies.montecarlo`).

Flies ``--flights`` flights from the mission's initial states with seeded random
position errors (and optional measurement noise), in chunks of seeds on the local
process pool (``--workers``) or a Dask cluster (``--scheduler``); writes
``flights.csv`` (one row per flight) and ``sweep.json`` (the summary with quantiles,
how the work was spread and the throughput) and prints the summary.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import click

from ..mission import STRATEGIES, load_mission
from .params import FiniteRange, ensure_writable_dir
from .pool import WORKERS, executor, scheduler_options

if TYPE_CHECKING:
    from ..mission import Strategy as StrategyName
    from ..sim.simulate import PlantKind

# the ranges of gcs.studies.montecarlo, repeated here so a bad value fails before numpy and the planner import
MAX_FLIGHTS = 1_000_000
MAX_SEED = 2**32 - 1


@click.command()
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option(
    "--flights",
    type=click.IntRange(1, MAX_FLIGHTS),
    default=1000,
    show_default=True,
    help="Number of flights (seeds SEED .. SEED + FLIGHTS - 1).",
)
@click.option(
    "--position-std",
    "position_std",
    type=FiniteRange(min=0.0, max=10.0),
    default=0.1,
    show_default=True,
    help="Standard deviation of each initial ENU position coordinate's error, m.",
)
@click.option(
    "--noise-std",
    type=FiniteRange(min=0.0, max=1.0),
    default=0.0,
    show_default=True,
    help="Standard deviation of the measurement noise the strategy sees (m, m/s, rad).",
)
@click.option(
    "--seed", type=click.IntRange(0, MAX_SEED), default=0, show_default=True, help="Seed of the first flight."
)
@click.option(
    "--strategy",
    type=click.Choice(list(STRATEGIES)),
    default=None,
    help="Strategy (default: the mission's controller.strategy).",
)
@click.option(
    "--plant",
    type=click.Choice(["linear", "nonlinear"]),
    default="linear",
    show_default=True,
    help="Plant of every flight.",
)
@click.option(
    "--chunk",
    type=click.IntRange(1, MAX_FLIGHTS),
    default=None,
    help="Flights per task (default: about 4 tasks per worker, at most 1000 flights each).",
)
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@scheduler_options
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Output folder (default: runs/sweep-<mission>).",
)
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def sweep(
    mission: str,
    flights: int,
    position_std: float,
    noise_std: float,
    seed: int,
    strategy: StrategyName | None,
    plant: PlantKind,
    chunk: int | None,
    workers: int | None,
    scheduler: str | None,
    scheduler_timeout: float,
    out_dir: str | None,
    no_progress: bool,
) -> None:
    """Fly FLIGHTS offline flights of MISSION from seeded random initial position errors
    (Monte Carlo), in chunks of seeds on the local pool or a Dask cluster; writes
    flights.csv and sweep.json and prints the quantiles of every figure."""
    m = load_mission(mission)
    from ..studies.montecarlo import FIGURES, run_sweep, sweep_spec, write_sweep

    spec = sweep_spec(m, flights, position_std, noise_std, strategy, plant, seed)
    with executor(scheduler, workers, scheduler_timeout) as ex:
        out = ensure_writable_dir(out_dir or f"runs/sweep-{m.spec.name}")  # once the scheduler answered
        t0 = time.perf_counter()
        result = run_sweep(spec, workers, ex, chunk, progress=not no_progress)
        total = time.perf_counter() - t0
    files = write_sweep(result, out, {"total_s": total})
    click.echo(
        f"sweep {m.spec.name}: {flights} flights, strategy {spec.strategy}, plant {plant}, "
        f"position std {position_std:g} m, noise std {noise_std:g}, seeds {seed}..{seed + flights - 1}"
    )
    click.echo(
        f"  {len(result.tasks)} tasks of {result.chunk} flights on {result.workers} worker(s) "
        f"({result.backend}); {result.elapsed_s:.2f} s, {result.flights_per_s:.1f} flights/s, "
        f"{result.flights_per_s / result.workers:.1f} flights/s per worker"
    )
    summary = result.summary()
    cols = ("p05", "p50", "p95", "p99", "max")
    click.echo(f"  {'figure':<24}" + "".join(f"{c:>12}" for c in cols))
    for name in FIGURES:
        s = summary[name]
        click.echo(
            f"  {name:<24}"
            + "".join(f"{s.get(c, float('nan')):>12.5g}" for c in cols)
            + ("" if s["finite"] == flights else f"   ({flights - s['finite']} not finite)")
        )
    click.echo(f"  results in {out}/ ({', '.join(p.name for p in files.values())})")
