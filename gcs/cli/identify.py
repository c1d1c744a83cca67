"""``gcs identify``: fit each vehicle's model (a_theta, a_phi, a_r, hover thrust, thrust
slope, dead time) from a flight log, or fly a short excitation mission first."""

from __future__ import annotations

import datetime as _dt
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click
import yaml

from ..errors import GcsError
from .params import FiniteRange

if TYPE_CHECKING:
    from ..station.dryrun import DryRun
    from ..station.sitl import SitlFleet


class IdentifyError(GcsError):
    """The log cannot be identified (missing, not a tlog, no commands, too little excitation)."""


def _summary_of(tlog: Path) -> dict | None:
    """The flight's summary: summary.json beside the log (a gcs flight folder), else
    ``<log name>.summary.json``; None if neither."""
    for p in (tlog.with_name("summary.json"), tlog.with_suffix(".summary.json")):
        if p.is_file():
            try:
                return json.loads(p.read_text())
            except (OSError, ValueError):
                raise IdentifyError(f"{p}: not a readable summary (JSON)") from None
    return None


def _mission_of(tlog: Path, mission_path: str | None):
    """The mission of a flight: --mission, else summary.json's mission_file; None if neither."""
    from ..mission import load_mission

    if mission_path:
        return load_mission(mission_path), Path(mission_path)
    mf = (_summary_of(tlog) or {}).get("mission_file")
    if mf and Path(mf).is_file():
        return load_mission(mf), Path(mf)
    return None, None


def identify_log(
    tlog: Path,
    out_file: Path,
    plot_dir: Path,
    *,
    mission_path: str | None = None,
    tilt_compensation: bool | None = None,
    max_delay_s: float = 0.5,
    merge_into: Path | None = None,
    tilt_frame: str = "auto",
) -> int:
    """Identify every commanded vehicle of ``tlog``; print the table, write the YAML block
    to ``out_file``, the plots to ``plot_dir`` and (with a known mission) the mission with
    the block merged beside ``out_file``. Returns the number of parameters not identifiable."""
    from ..identification.fit import FitSettings
    from ..identification.logdata import commanded_sysids, vehicle_series
    from ..identification.plots import plot_vehicle
    from ..identification.report import (
        block_yaml,
        identification_block,
        merge_into_mission,
        not_identified,
        summary_text,
    )
    from ..identification.vehicle import identify_vehicle
    from ..mission import _validate
    from ..replay.decode import load_log

    if not tlog.is_file():
        raise IdentifyError(f"{tlog}: no such file")
    log = load_log(str(tlog))
    if log.scan.n_records == 0:
        raise IdentifyError(f"{tlog}: not a tlog (no valid MAVLink record in {log.scan.skipped_bytes} bytes)")
    sysids = commanded_sysids(log)
    if not sysids:
        raise IdentifyError(
            f"{tlog}: no SET_ATTITUDE_TARGET from a ground station to a vehicle in the log: "
            "nothing to identify (the log must hold the station's commands, as gcs fly writes)"
        )
    mission, mpath = _mission_of(tlog, mission_path)
    start = (_summary_of(tlog) or {}).get("mission_start_unix")
    settings = FitSettings(max_delay_s=max_delay_s)
    results = []
    for sid in sysids:
        v = vehicle_series(log, sid, start_unix=start, tilt_compensation=tilt_compensation)
        if v.t_att.size < 10:
            raise IdentifyError(
                f"{tlog}: vehicle {sid} has {v.t_att.size} ATTITUDE samples while commanded: "
                "nothing to fit the response to"
            )
        results.append(identify_vehicle(v, settings, tilt_frame))
    click.echo(summary_text(results))

    drone_of = {v.system_id: v.id for v in mission.vehicles()} if mission else None
    base = None
    if mission is not None:
        vd = mission.spec.vehicle_defaults
        base = {"model": vd.model.model_dump(), "thrust": vd.thrust.model_dump(exclude_none=True)}
    tc = {r.tilt_compensated for r in results}
    block = identification_block(results, drone_of, base=base, tilt_compensation=tc.pop() if len(tc) == 1 else None)
    out_file.parent.mkdir(parents=True, exist_ok=True)
    out_file.write_text(block_yaml(block, results))
    plot_dir.mkdir(parents=True, exist_ok=True)
    pngs = [plot_vehicle(r, plot_dir / f"identify-vehicle{r.sysid}.png") for r in results]
    click.echo(f"gcs: identify: model block {out_file}; plots {', '.join(str(p) for p in pngs)}")
    target = merge_into or mpath
    if target is not None:
        data = yaml.safe_load(target.read_text())
        merged = merge_into_mission(data, block)
        _validate(merged, str(target))  # the block must make a valid mission
        mi = out_file.with_name("mission-identified.yaml")
        mi.write_text(yaml.safe_dump(merged, sort_keys=False))
        click.echo(f"gcs: identify: {target} with the identified constants: {mi}")
    missing = not_identified(results)
    if missing:
        raise IdentifyError(
            "not identifiable (too little excitation or a poor fit), left out of the block:\n  " + "\n  ".join(missing)
        )
    return 0


def _take_sitl(args: tuple[str, ...]) -> tuple[str | None, tuple[str, ...]]:
    """Split `gcs fly`'s ``--sitl [PATH]`` / ``--sitl=PATH`` off the passed-through
    arguments: (PATH, "" for the default binary, or None; the other arguments)."""
    rest: list[str] = []
    sitl: str | None = None
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--sitl":
            if i + 1 < len(args) and not args[i + 1].startswith("-"):
                sitl, i = args[i + 1], i + 2
            else:
                sitl, i = "", i + 1
            continue
        if a.startswith("--sitl="):
            sitl = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return sitl, tuple(rest)


def _fly_and_identify(
    mission_file: str,
    dry_run: bool,
    out_dir: Path,
    fly_args: tuple[str, ...],
    tilt_compensation: bool | None,
    max_delay_s: float,
    tilt_frame: str,
) -> None:
    from ..identification.excite import excitation_mission
    from ..mission import load_mission

    m = load_mission(mission_file)
    exc = excitation_mission(m)
    out_dir.mkdir(parents=True, exist_ok=True)
    exc_path = out_dir / "excitation.yaml"
    exc_path.write_text(yaml.safe_dump(exc.spec.model_dump(mode="json", exclude_none=True), sort_keys=False))
    flight = out_dir / "flight"
    mocks: DryRun | SitlFleet | None = None
    vehicles: list[dict] = []
    fly_file = exc_path
    sitl, fly_args = _take_sitl(fly_args)
    if dry_run and sitl is not None:
        raise click.UsageError("--dry-run and --sitl are two kinds of vehicles: choose one")
    try:
        # Vehicles the station would start itself (mocks, SITL) are started here, as
        # `gcs fly --dry-run/--sitl` would, but facing the original mission's heading:
        # the excitation heading differs, so the yaw loop gets a step at the hand-over.
        if dry_run:
            from ..station.dryrun import mock_vehicles, start_dry_run

            click.echo(f"gcs: identify: dry run: starting {exc.n} mock vehicles")
            yaw0 = math.radians(m.spec.path.heading_deg)
            mocks = start_dry_run(exc, per_vehicle={v.id: {"yaw_enu": yaw0} for v in exc.vehicles()})
            vehicles = mock_vehicles(exc, mocks.connections)
        elif sitl is not None:
            from ..station.sitl import find_binary, sitl_vehicles, start_sitl

            binary = find_binary(sitl or None)
            click.echo(f"gcs: identify: starting {exc.n} ArduCopter SITL instances ({binary})")
            mocks = start_sitl(m, binary, out_dir / "sitl")  # same homes, the original heading
            vehicles = sitl_vehicles(exc, mocks.connections)
        if mocks is not None:
            data = exc.spec.model_dump(mode="json", exclude_none=True)
            data["vehicles"] = vehicles
            fly_file = out_dir / "excitation-vehicles.yaml"
            fly_file.write_text(yaml.safe_dump(data, sort_keys=False))
        cmd = [sys.executable, "-m", "gcs", "fly", str(fly_file), "--out", str(flight), *fly_args]
        click.echo(f"gcs: identify: flying {exc_path} ({' '.join(cmd[3:])})")
        code = subprocess.run(cmd).returncode
    finally:
        if mocks is not None:
            mocks.stop()
    if code != 0:
        raise IdentifyError(f"the excitation flight failed (gcs fly exit {code}); its folder is {flight}")
    identify_log(
        flight / "flight.tlog",
        out_dir / "model.yaml",
        out_dir,
        mission_path=str(exc_path),
        tilt_compensation=tilt_compensation,
        max_delay_s=max_delay_s,
        merge_into=Path(mission_file),
        tilt_frame=tilt_frame,
    )


@click.command("identify", context_settings={"ignore_unknown_options": True})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
@click.option(
    "--fly",
    "fly_mission",
    type=click.Path(dir_okay=False),
    default=None,
    metavar="MISSION",
    help="Fly a short excitation mission derived from MISSION first, then identify from its log. "
    "Arguments after the options are passed to `gcs fly` (e.g. --sitl PATH).",
)
@click.option("--dry-run", is_flag=True, help="With --fly: fly mock vehicles.")
@click.option(
    "--out",
    "out",
    type=click.Path(),
    default=None,
    help="FLIGHT.tlog: the YAML block's file (default model.yaml beside the log); "
    "--fly: the folder (default runs/identify-<mission>-<UTC time>).",
)
@click.option(
    "--plot",
    "plot_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Folder for the PNG plots (default: the --out folder).",
)
@click.option(
    "--mission",
    "mission_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="The flight's mission (drone ids, mass; default: summary.json's); a copy with the "
    "identified constants is written beside the block.",
)
@click.option(
    "--tilt-compensation/--no-tilt-compensation",
    default=None,
    help="Whether the station divided the thrust by cos(roll) cos(pitch) "
    "[default: yes unless the HEARTBEAT says ArduPilot].",
)
@click.option(
    "--tilt-frame",
    type=click.Choice(["auto", "world", "body"]),
    default="auto",
    show_default=True,
    help="Fit the tilt loops on the model's world-frame tilts or on FRD pitch/roll "
    "(auto: body for ArduPilot, whose attitude loop tracks the quaternion).",
)
@click.option(
    "--max-delay",
    type=FiniteRange(0.0, 0.5, min_open=True),
    default=0.5,
    show_default=True,
    help="Largest dead time searched, s (the mission's model.delay_s allows up to 0.5).",
)
def identify(
    args: tuple[str, ...],
    fly_mission: str | None,
    dry_run: bool,
    out: str | None,
    plot_dir: str | None,
    mission_path: str | None,
    tilt_compensation: bool | None,
    tilt_frame: str,
    max_delay: float,
) -> None:
    """Identify each vehicle's model from FLIGHT.tlog (or fly --fly MISSION first).

    Fits a_theta, a_phi (first-order tilt loops), a_r (yaw-rate loop), the thrust map
    (hover thrust, slope) and the command-to-response dead time, prints them with 95 %
    intervals and the fit quality, plots measured against simulated responses and
    writes a `vehicle_defaults:` block for a mission file.

    ARGS: the FLIGHT.tlog; with --fly, arguments passed on to `gcs fly`
    (e.g. `gcs identify --fly missions/sitl-arducopter.yaml --sitl PATH`).
    Exit 2 if the log cannot be read or a constant is not identifiable (the
    rest is still printed and written).
    """
    if fly_mission is not None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        name = Path(fly_mission).stem
        _fly_and_identify(
            fly_mission,
            dry_run,
            Path(out or f"runs/identify-{name}-{stamp}"),
            args,
            tilt_compensation,
            max_delay,
            tilt_frame,
        )
        return
    if dry_run:
        raise click.UsageError("--dry-run needs --fly MISSION")
    if len(args) != 1 or args[0].startswith("-"):
        raise click.UsageError("give one FLIGHT.tlog (or --fly MISSION)" + (f"; got {' '.join(args)}" if args else ""))
    tlog = Path(args[0])
    out_file = Path(out) if out else tlog.with_name("model.yaml")
    identify_log(
        tlog,
        out_file,
        Path(plot_dir) if plot_dir else out_file.parent,
        mission_path=mission_path,
        tilt_compensation=tilt_compensation,
        max_delay_s=max_delay,
        tilt_frame=tilt_frame,
    )
