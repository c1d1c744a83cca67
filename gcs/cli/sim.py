"""``gcs sim``: fly a mission offline and write its results folder."""

from __future__ import annotations

from typing import TYPE_CHECKING

import click

from .. import warmup
from ..mission import STRATEGIES, load_mission
from ..sim.plot_process import PlotProcess
from .params import ensure_writable_dir, schema_range

if TYPE_CHECKING:
    from ..games import Design
    from ..mission import Strategy as StrategyName
    from ..sim.simulate import PlantKind


@click.command()
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option(
    "--strategy",
    type=click.Choice(list(STRATEGIES)),
    default=None,
    help="Strategy (default: the mission's controller.strategy).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Results folder (default: runs/sim-<mission>-<strategy>).",
)
@click.option(
    "--plant",
    type=click.Choice(["linear", "nonlinear"]),
    default="linear",
    show_default=True,
    help="Linear model of docs/method.md §2, or the nonlinear rigid body.",
)
@click.option(
    "--Ts",
    "Ts",
    type=schema_range("controller.Ts"),
    default=None,
    help="Semi-open period in s (default: the mission's).",
)
@click.option(
    "--design",
    type=click.Choice(["sampled", "continuous"]),
    default=None,
    help="Sampled-data or continuous (emulation) design (default: the mission's).",
)
@click.option(
    "--rate",
    "rate_hz",
    type=schema_range("controller.command_rate_hz"),
    default=None,
    help="Command rate in Hz (default: the mission's).",
)
@click.option("--unaware-predictor", is_flag=True, help="The open-loop predictor ignores the protection.")
def sim(
    mission: str,
    strategy: StrategyName | None,
    out_dir: str | None,
    plant: PlantKind,
    Ts: float | None,
    design: Design | None,
    rate_hz: float | None,
    unaware_predictor: bool,
) -> None:
    """Fly MISSION offline (exact zero-order hold between ticks, protection on) and write
    trajectories, metrics.json and plots."""
    m = load_mission(mission)  # a bad file fails here, before the planner's heavy imports
    out = ensure_writable_dir(out_dir or f"runs/sim-{m.spec.name}-{strategy or m.spec.controller.strategy}")
    plotter = PlotProcess.start()  # before any thread: imports matplotlib while the run is computed
    warm = warmup.start_for(m, strategy, design)  # kernels compile or load while the results modules import

    from ..sim.results import write_run
    from ..sim.runs import run_mission

    try:
        warm.wait(warmup.WAIT_S)
        run = run_mission(
            m,
            strategy,
            plant=plant,
            Ts=Ts,
            design=design,
            rate_hz=rate_hz,
            knows_protection=False if unaware_predictor else None,
        )
        write_run(run, out, plotter)
    finally:
        if plotter is not None:
            plotter.close()
    f = run.figures
    click.echo(
        f"{m.spec.name}: strategy {f['strategy']}, design {f['design']}, plant {f['plant']}, "
        f"{f['command_rate_hz']:g} Hz, {f['duration_s']:.1f} s mission"
    )
    click.echo(f"  TATD (from {f['tatd_start_s']:g} s)  x-only {f['tatd_x_m']:.4g} m   3-D {f['tatd_3d_m']:.4g} m")
    click.echo(f"  formation deviation  {f['formation_deviation_m']:.4g} m")
    click.echo(
        f"  team cost            {f['team_cost']:.5g}  (J_i: {', '.join(f'{c:.4g}' for c in f['player_costs'])})"
    )
    click.echo(f"  time saturated       {', '.join(f'{100 * s:.1f}%' for s in f['saturated_share'])}")
    click.echo(f"  plan {f['plan_time_s']:.2f} s, simulation {f['sim_time_s']:.2f} s, re-plans {f['replans']}")
    click.echo(f"  results in {out}/")
