"""``gcs replay``: report, re-run or re-broadcast a logged flight."""

from __future__ import annotations

import json
import re
import signal
import sys
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import click
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import GcsError, MissionError
from ..mission import STRATEGIES, Strategy, field_bounds, format_validation_error, parse_yaml
from .params import NON_NEGATIVE, POSITIVE, FiniteRange, ensure_writable_dir, schema_range

_FIELD = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


def parse_sets(sets: tuple[str, ...]) -> dict[str, Any]:
    """``("team.R=[600,1,1,1,1]", "controller.Ts=1")`` -> nested mission updates;
    values are YAML (numbers, lists, strings, booleans). The values are checked by the
    mission schema when the updates are applied (:meth:`gcs.mission.Mission.with_updates`)."""
    out: dict[str, Any] = {}
    for item in sets:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise GcsError(f"--set {item!r}: expected FIELD=VALUE, e.g. team.R=[600,1,1,1,1]")
        if not _FIELD.match(key):
            raise GcsError(f"--set {item!r}: {key!r} is not a mission field such as team.R or controller.Ts")
        try:
            value = parse_yaml(raw, f"--set {key}")
        except MissionError as err:
            raise GcsError(str(err)) from None
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise GcsError(f"--set {item!r}: {p} is set twice")
        if isinstance(node.get(parts[-1]), dict):
            raise GcsError(f"--set {item!r}: {key} is set twice")
        node[parts[-1]] = value
    return out


# -- summary.json beside the log: what the replay reads of it, checked -------------------

_Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Loose(BaseModel):
    model_config = ConfigDict(extra="allow")


class _Parameters(_Loose):
    strategy: Strategy | None = None
    Ts_s: Annotated[float, Field(**field_bounds("controller.Ts"), allow_inf_nan=False)] | None = None
    design: Literal["sampled", "continuous"] | None = None
    command_rate_hz: (
        Annotated[float, Field(**field_bounds("controller.command_rate_hz"), allow_inf_nan=False)] | None
    ) = None
    predictor_knows_protection: bool | None = None
    alpha: list[_Finite] | None = None
    R: list[_Finite | list[_Finite]] | None = None
    leader: Annotated[int, Field(ge=1, le=255)] | None = None


class _Replan(_Loose):
    measured_tick: Annotated[int, Field(ge=0)]
    switch_tick: Annotated[int, Field(ge=0)]
    in_force_tick: Annotated[int, Field(ge=0)] | None = None
    compute_ms: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    late: bool = False


class _Event(_Loose):
    kind: str | None = None
    detail: str | None = None
    phase: str | None = None
    vehicle: int | None = None
    t_s: _Finite | None = None


class _CommandTicks(_Loose):
    p50_ms: _Finite | None = None


class _Figures(_Loose):
    tatd_3d_m: _Finite | None = None
    tatd_x_m: _Finite | None = None
    formation_deviation_m: _Finite | None = None


class _VehicleRow(_Loose):
    drone: int | None = None
    sysid: Annotated[int, Field(ge=0, le=255)] | None = None


class FlightSummaryFile(_Loose):
    """The fields of a flight's summary.json (:mod:`gcs.station.summary`) that
    ``gcs replay`` reads; others are kept but not checked."""

    mission: str | None = None
    mission_file: str | None = None
    mission_start_unix: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    position_source: Literal["local", "global"] | None = None
    parameters: _Parameters = _Parameters()
    command_ticks: _CommandTicks | None = None
    replans: list[_Replan] | None = None
    events: list[_Event] | None = None
    figures: _Figures | None = None
    vehicles: list[_VehicleRow] | None = None


MAX_SUMMARY_BYTES = 64 * 2**20
"""Largest summary.json read, bytes."""


def check_summary(tlog: str | Path) -> dict[str, Any] | None:
    """Read and check the summary.json beside ``tlog`` (None if there is none); raise
    :class:`GcsError` naming the file and field for a corrupt or hand-edited one."""
    path = Path(tlog).with_name("summary.json")
    if not path.is_file():
        return None
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_SUMMARY_BYTES + 1)
    except OSError as err:
        raise GcsError(f"{path}: cannot read ({err.strerror or err})") from None
    if len(raw) > MAX_SUMMARY_BYTES:
        raise GcsError(f"{path}: larger than {MAX_SUMMARY_BYTES // 2**20} MiB: not a flight summary")
    try:
        data = json.loads(raw.decode("utf-8"), parse_constant=lambda c: float(c))
    except UnicodeDecodeError as err:
        raise GcsError(
            f"{path}: not UTF-8 text (byte {err.start}): not a flight summary; move it away "
            "to replay the log with --mission"
        ) from None
    except (ValueError, RecursionError) as err:
        raise GcsError(
            f"{path}: not valid JSON ({str(err)[:200]}); move it away to replay the log with --mission"
        ) from None
    if not isinstance(data, dict):
        raise GcsError(f"{path}: a flight summary is a JSON object, this is a {type(data).__name__}")
    try:
        FlightSummaryFile.model_validate(data)
    except ValidationError as err:
        raise GcsError(
            format_validation_error(str(path), err, FlightSummaryFile, "flight summary")
            + "\n  (move it away to replay the log with --mission and the flags of the flight)"
        ) from None
    return data


def mission_mismatch(rp: Any) -> list[str]:
    """What differs between the log (and its summary) and the mission it is replayed
    against: vehicles' system ids, the commands' targets, the command rate, the
    mission's name. Empty when they agree."""
    import numpy as np

    out = []
    m = rp.mission
    sysids = {v.system_id for v in m.vehicles()}
    stations = set(np.unique(rp.cmds.source).tolist())
    hb = rp.log.series("HEARTBEAT")
    senders = set(np.unique(hb.sysid).tolist()) - stations if hb.index.size else set()
    if senders and senders != sysids:
        extra, missing = sorted(senders - sysids), sorted(sysids - senders)
        out.append(
            "vehicles: the log's vehicles have system ids "
            + str(sorted(senders))
            + f", the mission's {sorted(sysids)}"
            + (f" (not in the mission: {extra})" if extra else "")
            + (f" (silent in the log: {missing})" if missing else "")
        )
    sat = rp.log.series("SET_ATTITUDE_TARGET")
    if sat.index.size:
        targets = set(np.unique(sat["target_system"]).tolist())
        if targets - sysids:
            out.append(
                f"vehicles: the log commands system ids {sorted(targets - sysids)}, which the mission "
                "does not name (their commands are ignored)"
            )
    t = rp.cmds.time[rp.cmds.drone == 0] if len(rp.cmds) else np.zeros(0)
    if t.size > 10:
        d = np.diff(np.unique(t))
        d = d[d > 0]
        if d.size:
            rate = 1.0 / float(np.median(d))
            want = m.spec.controller.command_rate_hz
            if abs(rate / want - 1) > 0.2:
                out.append(
                    f"controller.command_rate_hz: the log's commands come at about {rate:.3g} Hz, "
                    f"the mission's rate is {want:g} Hz"
                )
    summ = rp.summary or {}
    if summ.get("mission") and summ["mission"] != m.spec.name:
        out.append(f"name: the flight flew mission {summ['mission']!r}, this is {m.spec.name!r}")
    rows = [v.get("sysid") for v in summ.get("vehicles") or [] if isinstance(v, dict)]
    if rows and set(rows) != sysids:
        out.append(
            f"vehicles: the flight's summary has system ids {sorted(r for r in rows if r is not None)}, "
            f"the mission's {sorted(sysids)}"
        )
    return out


@click.command()
@click.argument("tlog", type=click.Path(dir_okay=False))
@click.option(
    "--mission",
    "mission_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Mission file (default: the one summary.json beside the log names; required without it).",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Report folder (default: replay/ beside the log).",
)
@click.option(
    "--position-source",
    type=click.Choice(["local", "global"]),
    default=None,
    help="Positions from LOCAL_POSITION_NED + GPS_GLOBAL_ORIGIN or GLOBAL_POSITION_INT "
    "(default: summary.json's, else local when every vehicle sent it).",
)
@click.option(
    "--flight-strategy",
    type=click.Choice(list(STRATEGIES)),
    default=None,
    help="The strategy the flight flew, for a log without summary.json (default: the mission's).",
)
@click.option(
    "--flight-Ts",
    "flight_Ts",
    type=schema_range("controller.Ts"),
    default=None,
    help="The flight's semi-open period in s, for a log without summary.json.",
)
@click.option(
    "--no-identify",
    is_flag=True,
    help="Do not build the plan to identify the telemetry the station used from its commands "
    "(faster; measurements from the timing rule only).",
)
@click.option(
    "--ignore-tick-records",
    is_flag=True,
    help="Identify the measurements from the commands as for a log of another station, "
    "even if the log has this station's tick records of them.",
)
@click.option("--rerun", is_flag=True, help="Feed the logged telemetry through the controller and compare commands.")
@click.option("--strategy", type=click.Choice(list(STRATEGIES)), default=None, help="Re-run with this strategy.")
@click.option(
    "--Ts", "Ts", type=schema_range("controller.Ts"), default=None, help="Re-run with this semi-open period, s."
)
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="FIELD=VALUE",
    help="Re-run with a mission field changed (YAML value), e.g. team.R=[600,1,1,1,1]; repeatable.",
)
@click.option(
    "--broadcast",
    "broadcast_url",
    default=None,
    metavar="URL",
    help="Instead of a report, stream the vehicles' packets to URL (e.g. udpout:127.0.0.1:14550).",
)
@click.option(
    "--speed",
    type=FiniteRange(min=0.01, max=1000.0),
    default=1.0,
    show_default=True,
    help="Broadcast time scale (10: ten times faster).",
)
@click.option(
    "--start",
    "start_s",
    type=NON_NEGATIVE,
    default=0.0,
    show_default=True,
    help="Broadcast from this many seconds after the log's first record.",
)
@click.option("--duration", "duration_s", type=POSITIVE, default=None, help="Broadcast this many seconds of log.")
@click.option(
    "--web",
    "web",
    default=None,
    is_flag=False,
    flag_value="127.0.0.1:0",
    metavar="[HOST:PORT]",
    help="Instead of a report, serve the flight in the web view with play/pause, speed and a time "
    "slider (default 127.0.0.1 and a free port).",
)
def replay(
    tlog: str,
    mission_path: str | None,
    out_dir: str | None,
    position_source: str | None,
    flight_strategy: Strategy | None,
    flight_Ts: float | None,
    no_identify: bool,
    ignore_tick_records: bool,
    rerun: bool,
    strategy: Strategy | None,
    Ts: float | None,
    sets: tuple[str, ...],
    broadcast_url: str | None,
    speed: float,
    start_s: float,
    duration_s: float | None,
    web: str | None,
) -> None:
    """Replay TLOG: write metrics.json and plots like `gcs sim` (plus saturation, re-plans,
    message rates, events), re-run it through the controller (--rerun), or stream it
    to another ground station (--broadcast)."""
    if not Path(tlog).is_file():
        raise GcsError(f"{tlog}: no such file")
    if broadcast_url:
        from ..mission import connection_problem

        problem = connection_problem(broadcast_url) if broadcast_url != "mock" else "not a connection string"
        if problem:
            raise click.BadParameter(f"{broadcast_url!r}: {problem}", param_hint="--broadcast")
        _broadcast(tlog, broadcast_url, speed, start_s, duration_s)
        return
    changed = bool(strategy or Ts is not None or sets)
    if changed and not rerun:
        raise GcsError("--strategy, --Ts and --set change a re-run: add --rerun")
    updates = parse_sets(sets)
    check_summary(tlog)
    out = Path(out_dir) if out_dir else Path(tlog).resolve().parent / "replay"
    if mission_path is not None:
        from ..mission import load_mission

        m0 = load_mission(mission_path)  # a bad file fails before the log is read
        if updates:
            _with_sets(m0, updates)
    ensure_writable_dir(out)
    from ..replay.plotting import PlotServer

    # forked first (no thread yet): imports matplotlib on the other core while this process
    # imports the replay and reads the log
    plotter = PlotServer.start() if web is None else None
    try:
        from ..replay.report import build_report, identify, open_replay, summary_table, write_report
        from ..replay.rerun import rerun as do_rerun

        t_all = time.perf_counter()
        rp = open_replay(tlog, mission_path, position_source=position_source, strategy=flight_strategy, Ts=flight_Ts)
        if web is not None:
            _web(rp, web)
            return
        if updates:
            _with_sets(rp.mission, updates)
        for line in mission_mismatch(rp) if mission_path is not None else []:
            click.echo(f"gcs: warning: {rp.mission.source} does not match the log: {line}", err=True)
        if not no_identify or rerun:
            identify(rp, use_records=not ignore_tick_records)
        rr = None
        if rerun:
            t = time.perf_counter()
            rr = do_rerun(
                rp.ts,
                rp.cmds,
                rp.mission,
                flight_strategy=rp.strategy,
                flight_Ts=rp.Ts,
                replans=(rp.summary or {}).get("replans"),
                strategy=strategy,
                Ts=Ts,
                updates=updates or None,
                flight_plan=rp.plan,
                identification=rp.identification or rp.attempt,
            )
            rp.timings["rerun_s"] = time.perf_counter() - t
        report = build_report(rp, rr)
        t = time.perf_counter()
        write_report(rp, report, out, rr, plotter)
        rp.timings["write_s"] = time.perf_counter() - t
        rp.timings["total_s"] = time.perf_counter() - t_all
        report["timings_s"] = dict(rp.timings)
        from ..fileio import write_json_atomic

        write_json_atomic(out / "metrics.json", report)
        click.echo(summary_table(report))
        tm = rp.timings
        click.echo(
            f"\nreport in {out}/  ({tm['total_s']:.1f} s: read {tm['read_s']:.1f}, states {tm['states_s']:.1f}"
            + (f", identify {tm['identify_s']:.1f}" if "identify_s" in tm else "")
            + (f", re-run {tm['rerun_s']:.1f}" if "rerun_s" in tm else "")
            + ")"
        )
    finally:
        if plotter is not None:
            plotter.close()


def _with_sets(mission: Any, updates: dict[str, Any]) -> None:
    """Check the ``--set`` updates against the mission schema (before the re-run's work)."""
    try:
        mission.with_updates(updates)
    except MissionError as err:
        raise GcsError(f"--set: {err}") from None


def _broadcast(tlog: str, url: str, speed: float, start_s: float, duration_s: float | None) -> None:
    from ..replay.broadcast import broadcast
    from ..replay.decode import load_log

    log = load_log(tlog)
    stopping = {"now": False}

    def on_signal(*_: Any) -> None:
        stopping["now"] = True

    old = signal.signal(signal.SIGINT, on_signal)
    try:

        def progress(st: Any) -> None:
            click.echo(f"\r  {st.packets} packets, {st.wall_s:.0f} s", nl=False, err=True)

        click.echo(f"gcs: broadcasting {tlog} to {url} at {speed:g}x", err=True)
        st = broadcast(
            log, url, speed, start_s=start_s, duration_s=duration_s, progress=progress, stop=lambda: stopping["now"]
        )
    finally:
        signal.signal(signal.SIGINT, old)
    click.echo("", err=True)
    click.echo(
        f"sent {st.packets} packets ({st.bytes} bytes) of systems {st.sysids}: {st.log_span_s:.2f} s of log "
        f"in {st.wall_s:.2f} s ({st.log_span_s / st.wall_s if st.wall_s > 0 else float('nan'):.2f}x)"
        + (f", {st.errors} write errors" if st.errors else "")
    )
    if stopping["now"]:
        sys.exit(130)


def _web(rp: Any, web: str) -> None:
    """Serve the replay in the web view until Ctrl-C (see :mod:`gcs.web.replay`). The
    states are the station's tick records when the log has them, else the timing
    rule's, without the identification (which can take minutes on an aborted flight
    and moves a state by a telemetry sample at most)."""
    import asyncio

    from ..replay.report import identify
    from ..web.replay import serve_replay
    from ..web.server import parse_address

    if rp.records is not None:
        identify(rp)  # reads the records: milliseconds

    try:
        host, port = parse_address(web)
    except ValueError as err:
        raise click.BadParameter(str(err), param_hint="--web") from None
    asyncio.run(serve_replay(rp, host, port, echo=click.echo))
