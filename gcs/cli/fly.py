"""``gcs fly``: fly a mission with real vehicles, with mock vehicles (``--dry-run``), or
with ArduCopter SITL instances the station starts itself (``--sitl``)."""

from __future__ import annotations

import asyncio
import datetime as _dt
import logging
import sys
from pathlib import Path

import click

from .. import warmup
from ..errors import GcsError
from ..mission import STRATEGIES, Strategy as StrategyName, load_mission
from .params import FiniteRange, ensure_writable_dir, schema_range

ARDUPILOT_MODES = ("GUIDED", "GUIDED_NOGPS")
"""The names of gcs.mavlink.profiles.ardupilot.OFFBOARD_MODES, without importing the
MAVLink layer before a bad mission is refused (tests/test_profiles.py keeps them equal)."""

FLIGHT_FILES = ("flight.tlog", "summary.json", "flight.npz")
"""What a flight leaves in its folder; a folder holding any of them holds a flight."""


def _planner_fault(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is not None and not (value.rstrip("+").isdigit() and int(value.rstrip("+")) >= 1):
        raise click.BadParameter(f"expected N or N+ with N >= 1, got {value!r}")
    return value


def flight_folder(out_dir: str | None, name: str, overwrite: bool) -> Path:
    """The flight's folder, checked before anything flies: ``--out DIR`` must not hold
    another flight (``FLIGHT_FILES``) unless ``overwrite`` (then its files are removed
    by :func:`clear_flight` once the plan is accepted); the default ``runs/flight-<name>-<UTC time>`` gets a
    ``-2``, ``-3``, ... suffix if taken. The folder is created and a probe file written."""
    if out_dir is None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = base = Path(f"runs/flight-{name}-{stamp}")
        k = 2
        while out.exists():
            out, k = Path(f"{base}-{k}"), k + 1
    else:
        out = Path(out_dir)
        held = [f for f in FLIGHT_FILES if (out / f).exists()] if out.is_dir() else []
        if held and not overwrite:
            raise GcsError(
                f"--out {out}: already holds a flight ({', '.join(held)}); a flight never writes into "
                "another flight's log: give a new folder, or --overwrite to replace it"
            )
    return ensure_writable_dir(out, "--out")


def clear_flight(out: Path) -> None:
    """Remove the files of the flight in ``out`` (``--overwrite``), so that no old summary
    or record is left beside the new log."""
    for f in FLIGHT_FILES:
        try:
            (out / f).unlink(missing_ok=True)
        except OSError as err:
            raise GcsError(f"--out {out}: cannot remove the old {f} ({err.strerror or err})") from None


@click.command()
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option("--dry-run", is_flag=True, help="Fly mock vehicles that the station starts itself.")
@click.option(
    "--mock-processes",
    type=click.IntRange(1, 255),
    default=None,
    metavar="N",
    help="With --dry-run: serve the mocks from N processes (runs of consecutive vehicles, each "
    "process one loop). Default: one per vehicle up to 10 vehicles, else at most 25 vehicles per "
    "process (at least 2 processes).",
)
@click.option(
    "--sitl",
    "sitl",
    is_flag=False,
    flag_value="",
    default=None,
    metavar="ARDUCOPTER",
    help="Fly ArduCopter SITL instances that the station starts itself (one per drone); "
    "the binary's path, or $GCS_ARDUCOPTER when none is given.",
)
@click.option(
    "--position-timeout",
    type=FiniteRange(min=1.0, max=3600.0),
    default=120.0,
    show_default=True,
    help="Longest wait for every vehicle's first position (an EKF can take ~40 s after boot), s.",
)
@click.option("--no-land", is_flag=True, help="Hold at the end instead of landing.")
@click.option("--strategy", type=click.Choice(list(STRATEGIES)), default=None, help="Override controller.strategy.")
@click.option("--Ts", "Ts", type=schema_range("controller.Ts"), default=None, help="Override the semi-open period, s.")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Flight folder for the .tlog and summary (default runs/flight-<mission>-<UTC time>); "
    "refused if it already holds a flight, unless --overwrite.",
)
@click.option("--overwrite", is_flag=True, help="Replace the flight already in --out (its log, summary and record).")
@click.option(
    "--position-source",
    type=click.Choice(["local", "global"]),
    default="local",
    show_default=True,
    help="LOCAL_POSITION_NED + GPS_GLOBAL_ORIGIN (float m), or GLOBAL_POSITION_INT (1e-7 deg).",
)
@click.option(
    "--ardupilot-mode",
    type=click.Choice(ARDUPILOT_MODES),
    default="GUIDED",
    show_default=True,
    help="The mode ArduPilot vehicles fly the mission in (they take off in GUIDED).",
)
@click.option("--allow-param-set", is_flag=True, help="Let profiles fix wrong autopilot parameters.")
@click.option(
    "--inject-planner-fault",
    type=str,
    default=None,
    hidden=True,
    metavar="N[+]",
    callback=_planner_fault,
    help="Fault injection: the planner worker raises on its n-th re-plan (N+: and every later one).",
)
@click.option("--log-level", type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"]), default="WARNING")
@click.option(
    "--web",
    "web",
    default=None,
    is_flag=False,
    flag_value="127.0.0.1:0",
    metavar="[HOST:PORT]",
    help="Serve a live web view of the flight (default 127.0.0.1 and a free port; the address "
    "with the flight's command token is printed at start).",
)
def fly(
    mission: str,
    dry_run: bool,
    mock_processes: int | None,
    sitl: str | None,
    position_timeout: float,
    no_land: bool,
    strategy: StrategyName | None,
    Ts: float | None,
    out_dir: str | None,
    overwrite: bool,
    position_source: str,
    ardupilot_mode: str,
    allow_param_set: bool,
    inject_planner_fault: str | None,
    log_level: str,
    web: str | None,
) -> None:
    """Fly MISSION: preflight, arm, take off, formation flight, hold, land."""
    logging.basicConfig(level=log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    if dry_run and sitl is not None:
        raise click.UsageError("--dry-run and --sitl are two kinds of vehicles: choose one")
    if mock_processes is not None and not dry_run:
        raise click.UsageError("--mock-processes is for the mocks of --dry-run")
    web_at = _web_address(web)
    m = load_mission(mission)  # a bad file fails here, before the planner's heavy imports
    if mock_processes is not None and mock_processes > m.n:
        raise click.BadParameter(f"{mock_processes} processes for {m.n} vehicles", param_hint="--mock-processes")
    if not (dry_run or sitl is not None):
        mocks_named = [i for i, v in enumerate(m.spec.vehicles) if v.connection == "mock"]
        if mocks_named:
            raise GcsError(
                f"{m.source}: vehicles[{mocks_named[0]}].connection: 'mock' names no real vehicle: "
                "give its connection string, or fly with --dry-run"
            )
    out = flight_folder(out_dir, m.spec.name, overwrite)
    warm = warmup.start_for(m, strategy)  # numba kernels compile (a fresh install) while the station imports

    from ..station.dryrun import DryRun, start_dry_run
    from ..station.flight import FlightAborted, FlightOptions, Station
    from ..station.sitl import SitlFleet, find_binary, start_sitl

    binary = find_binary(sitl or None) if sitl is not None else None

    opts = FlightOptions(
        out_dir=out,
        land=not no_land,
        strategy=strategy,
        Ts=Ts,
        overwrite=overwrite,
        profile="mock" if dry_run else "ardupilot" if binary else None,
        position_source=position_source,
        ardupilot_mode=ardupilot_mode,
        position_timeout_s=position_timeout,
        allow_param_set=allow_param_set,
        planner_fault_after=int(inject_planner_fault.rstrip("+")) if inject_planner_fault else None,
        planner_fault_always=bool(inject_planner_fault and inject_planner_fault.endswith("+")),
    )
    station = Station(m, opts)
    warm.wait(warmup.WAIT_S)  # never raises; a failed warm-up leaves the compiling to the plan
    station.make_plan()  # an unsafe plan is refused here, before any vehicle (or mock) is touched
    if overwrite:
        clear_flight(out)
    started: DryRun | SitlFleet | None = None  # vehicles the station starts itself
    if dry_run:
        click.echo(f"gcs: dry run: starting {m.n} mock vehicles (their log: {out / 'mocks.log'})")
        started = start_dry_run(m, log_file=out / "mocks.log", processes=mock_processes)
    elif binary is not None:
        click.echo(f"gcs: starting {m.n} ArduCopter SITL instances ({binary}) in {out / 'sitl'}")
        started = start_sitl(m, binary, out / "sitl")
    try:
        conns = started.connections if started else None
        if web_at is None:
            summary = asyncio.run(station.fly(connections=conns))
        else:
            from ..web.live import fly_with_web

            summary = asyncio.run(fly_with_web(station, conns, *web_at, echo=click.echo))
    except FlightAborted as err:
        click.echo(f"gcs: {err}", err=True)
        sys.exit(3)
    finally:
        if started is not None:
            started.stop()
    f = summary["figures"]
    ct = summary["command_ticks"]
    click.echo(f"gcs: {m.spec.name}: flight {summary['outcome']}")
    if "tatd_3d_m" in f:
        click.echo(f"  TATD (from {f['tatd_start_s']:g} s)  x-only {f['tatd_x_m']:.4g} m   3-D {f['tatd_3d_m']:.4g} m")
        click.echo(f"  formation deviation  {f['formation_deviation_m']:.4g} m")
    if ct.get("ticks"):
        click.echo(
            f"  command ticks {ct['ticks']}, within 5 ms {100 * ct['share_within_5ms']:.1f} %, "
            f"p99 lateness {ct['p99_ms']:.1f} ms"
        )
    if summary["replans"]:
        click.echo(f"  re-plans {len(summary['replans'])}, slowest {summary['replan_compute_ms_max']:.1f} ms")
    click.echo(f"  log {summary['tlog']}, summary {out / 'summary.json'}")


def _web_address(web: str | None) -> tuple[str, int] | None:
    """``--web``'s HOST:PORT, or None without the option; a bad one is a usage error (exit 2)."""
    if web is None:
        return None
    from ..web.server import parse_address

    try:
        return parse_address(web)
    except ValueError as err:
        raise click.BadParameter(str(err), param_hint="--web") from None
