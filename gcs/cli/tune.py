"""``gcs tune``: search the team's Pareto weights and control weights of a mission
(:mod:`gcs.studies.tune`), on the local pool or a Dask cluster (``--scheduler``)."""

from __future__ import annotations

import math
import time

import click

from ..errors import GcsError
from ..mission import ALPHA_MIN, R_MAX, R_MIN, load_mission
from .params import FiniteRange, ensure_writable_dir
from .pool import WORKERS, executor, scheduler_options


@click.command()
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option(
    "--objective",
    type=click.Choice(["tatd", "tatd-x", "formation", "team-cost"]),
    default="tatd",
    show_default=True,
    help="tatd = 3-D TATD; tatd-x = the paper's x-only TATD; formation = formation "
    "deviation; team-cost = sum alpha_i J_i with the mission's own weights.",
)
@click.option(
    "--budget",
    type=click.IntRange(min=6, max=100_000),
    default=60,
    show_default=True,
    help="Largest number of runs, the baseline included (at least 6: the baseline and a population of 5).",
)
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Output folder (default: runs/tune-<mission>-<objective>).",
)
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True, help="Seed of the search.")
@click.option(
    "--alpha-min",
    type=FiniteRange(min=ALPHA_MIN, max=0.19),
    default=0.02,
    show_default=True,
    help="Smallest Pareto weight of any drone (below 1/N).",
)
@click.option(
    "--r-range",
    nargs=2,
    type=FiniteRange(min=R_MIN, max=R_MAX),
    default=(0.1, 1e4),
    show_default=True,
    help="Bounds LO HI of every R_i (searched on a log scale), LO < HI.",
)
@scheduler_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def tune(
    mission: str,
    objective: str,
    budget: int,
    workers: int | None,
    out_dir: str | None,
    seed: int,
    alpha_min: float,
    r_range: tuple[float, float],
    scheduler: str | None,
    scheduler_timeout: float,
    no_progress: bool,
) -> None:
    """Search the team's Pareto weights alpha and control weights R of MISSION for the
    smallest OBJECTIVE (bounded differential evolution), with the mission's strategy.
    Writes best.yaml (a mission file with the tuned team) and history.json."""
    if not r_range[0] < r_range[1]:
        raise click.BadParameter(f"LO {r_range[0]:g} must be below HI {r_range[1]:g}", param_hint="--r-range")
    m = load_mission(mission)
    if alpha_min * m.n >= 1:
        raise click.BadParameter(
            f"{alpha_min:g} x {m.n} drones >= 1: the weights could not sum to 1; "
            f"allowed: {ALPHA_MIN:g} <= value < {1 / m.n:.4g}",
            param_hint="--alpha-min",
        )
    from ..studies.sweep import PoolMap
    from ..studies.tune import TuneSettings, tune_mission, write_tune

    settings = TuneSettings(
        objective=objective,
        budget=budget,
        seed=seed,
        alpha_min=alpha_min,
        r_bounds=(float(r_range[0]), float(r_range[1])),
    )
    with executor(scheduler, workers, scheduler_timeout) as ex:
        out = ensure_writable_dir(out_dir or f"runs/tune-{m.spec.name}-{objective}")  # once the scheduler answered
        t0 = time.perf_counter()
        with PoolMap(workers, ex, desc=f"tune {objective}", progress=not no_progress) as pool:
            result = tune_mission(m, settings, pool)
        elapsed = time.perf_counter() - t0
    files = write_tune(result, m, out, elapsed)
    base, best = result.baseline, result.best
    click.echo(
        f"tune {m.spec.name}: objective {objective} ({result.objective_doc}), strategy {result.strategy}, "
        f"{len(result.history)} runs in {elapsed:.1f} s"
    )
    cols = ("objective", "tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost_mission_weights")
    click.echo(f"  {'':<10}" + "".join(f"{c:>26}" for c in cols))
    for label, ev in (("mission", base), ("best", best)):
        values = [ev.objective] + [ev.figures.get(c, math.nan) for c in cols[1:]]
        click.echo(f"  {label:<10}" + "".join(f"{v:>26.6g}" for v in values))
    click.echo(f"  mission alpha {_fmt(base.alpha)}  R {_fmt(base.R)}")
    click.echo(f"  best    alpha {_fmt(best.alpha)}  R {_fmt(best.R)}")
    gain = (1 - best.objective / base.objective) * 100 if base.objective > 0 and math.isfinite(base.objective) else 0
    click.echo(
        f"  {'improved by ' + format(gain, '.2f') + ' %' if result.improved else 'no improvement found'}; "
        f"files: {', '.join(str(p) for p in files.values())}"
    )
    failed = [ev for ev in result.history if ev.status != "ok" or not math.isfinite(ev.objective)]
    if result.history and len(failed) == len(result.history):
        first = failed[0]
        raise GcsError(
            f"tune {m.spec.name}: every one of the {len(failed)} runs failed "
            f"(first: {first.status}{': ' + first.note if first.note else ''}); nothing was tuned"
        )


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
