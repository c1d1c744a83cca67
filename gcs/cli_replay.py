"""``gcs replay``: report, re-run or re-broadcast a logged flight."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path
from typing import Any

import click

from .errors import GcsError

STRATEGIES = ["closed", "open", "semi-open", "nash", "open-nash", "lqr"]


def parse_sets(sets: tuple[str, ...]) -> dict[str, Any]:
    """``("team.R=[600,1,1,1,1]", "controller.Ts=1")`` -> nested mission updates;
    values are YAML (numbers, lists, strings, booleans)."""
    import yaml

    out: dict[str, Any] = {}
    for item in sets:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise GcsError(f"--set {item!r}: expected FIELD=VALUE, e.g. team.R=[600,1,1,1,1]")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as err:
            raise GcsError(f"--set {item!r}: value is not valid YAML: {err}") from None
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise GcsError(f"--set {item!r}: {p} is set twice")
        node[parts[-1]] = value
    return out


@click.command()
@click.argument("tlog", type=click.Path(dir_okay=False))
@click.option("--mission", "mission_path", type=click.Path(dir_okay=False), default=None,
              help="Mission file (default: the one summary.json beside the log names; required without it).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Report folder (default: replay/ beside the log).")
@click.option("--position-source", type=click.Choice(["local", "global"]), default=None,
              help="Positions from LOCAL_POSITION_NED + GPS_GLOBAL_ORIGIN or GLOBAL_POSITION_INT "
                   "(default: summary.json's, else local when every vehicle sent it).")
@click.option("--flight-strategy", type=click.Choice(STRATEGIES), default=None,
              help="The strategy the flight flew, for a log without summary.json (default: the mission's).")
@click.option("--flight-Ts", "flight_Ts", type=float, default=None,
              help="The flight's semi-open period in s, for a log without summary.json.")
@click.option("--no-identify", is_flag=True,
              help="Do not build the plan to identify the telemetry the station used from its commands "
                   "(faster; measurements from the timing rule only).")
@click.option("--rerun", is_flag=True, help="Feed the logged telemetry through the controller and compare commands.")
@click.option("--strategy", type=click.Choice(STRATEGIES), default=None, help="Re-run with this strategy.")
@click.option("--Ts", "Ts", type=float, default=None, help="Re-run with this semi-open period, s.")
@click.option("--set", "sets", multiple=True, metavar="FIELD=VALUE",
              help="Re-run with a mission field changed (YAML value), e.g. team.R=[600,1,1,1,1]; repeatable.")
@click.option("--broadcast", "broadcast_url", default=None, metavar="URL",
              help="Instead of a report, stream the vehicles' packets to URL (e.g. udpout:127.0.0.1:14550).")
@click.option("--speed", type=float, default=1.0, show_default=True, help="Broadcast time scale (10: ten times faster).")
@click.option("--start", "start_s", type=float, default=0.0, show_default=True,
              help="Broadcast from this many seconds after the log's first record.")
@click.option("--duration", "duration_s", type=float, default=None, help="Broadcast this many seconds of log.")
@click.option("--web", "web", default=None, is_flag=False, flag_value="127.0.0.1:0", metavar="[HOST:PORT]",
              help="Instead of a report, serve the flight in the web view with play/pause, speed and a time "
                   "slider (default 127.0.0.1 and a free port).")
def replay(tlog: str, mission_path: str | None, out_dir: str | None, position_source: str | None,
           flight_strategy: str | None, flight_Ts: float | None, no_identify: bool, rerun: bool, strategy: str | None, Ts: float | None, sets: tuple[str, ...],
           broadcast_url: str | None, speed: float, start_s: float, duration_s: float | None,
           web: str | None) -> None:
    """Replay TLOG: write metrics.json and plots like `gcs sim` (plus saturation, re-plans,
    message rates, events), re-run it through the controller (--rerun), or stream it
    to another ground station (--broadcast)."""
    if broadcast_url:
        _broadcast(tlog, broadcast_url, speed, start_s, duration_s)
        return
    from .replay.report import build_report, identify, open_replay, summary_table, write_report
    from .replay.rerun import rerun as do_rerun

    t_all = time.perf_counter()
    rp = open_replay(tlog, mission_path, position_source=position_source, strategy=flight_strategy, Ts=flight_Ts)
    if web is not None:
        _web(rp, web)
        return
    changed = bool(strategy or Ts is not None or sets)
    if changed and not rerun:
        raise GcsError("--strategy, --Ts and --set change a re-run: add --rerun")
    if not no_identify or rerun:
        identify(rp)
    rr = None
    if rerun:
        t = time.perf_counter()
        updates = parse_sets(sets)
        rr = do_rerun(rp.ts, rp.cmds, rp.mission, flight_strategy=rp.strategy, flight_Ts=rp.Ts,
                      replans=(rp.summary or {}).get("replans"), strategy=strategy, Ts=Ts, updates=updates or None,
                      flight_plan=rp.plan, identification=rp.identification or rp.attempt)
        rp.timings["rerun_s"] = time.perf_counter() - t
    report = build_report(rp, rr)
    out = Path(out_dir) if out_dir else Path(tlog).resolve().parent / "replay"
    t = time.perf_counter()
    write_report(rp, report, out, rr)
    rp.timings["write_s"] = time.perf_counter() - t
    rp.timings["total_s"] = time.perf_counter() - t_all
    report["timings_s"] = dict(rp.timings)
    from .results import write_json_atomic

    write_json_atomic(out / "metrics.json", report)
    click.echo(summary_table(report))
    tm = rp.timings
    click.echo(f"\nreport in {out}/  ({tm['total_s']:.1f} s: read {tm['read_s']:.1f}, states {tm['states_s']:.1f}"
               + (f", identify {tm['identify_s']:.1f}" if "identify_s" in tm else "")
               + (f", re-run {tm['rerun_s']:.1f}" if "rerun_s" in tm else "") + ")")


def _broadcast(tlog: str, url: str, speed: float, start_s: float, duration_s: float | None) -> None:
    from .replay.broadcast import broadcast
    from .replay.decode import load_log

    log = load_log(tlog)
    stopping = {"now": False}

    def on_signal(*_: Any) -> None:
        stopping["now"] = True

    old = signal.signal(signal.SIGINT, on_signal)
    try:
        def progress(st: Any) -> None:
            click.echo(f"\r  {st.packets} packets, {st.wall_s:.0f} s", nl=False, err=True)

        click.echo(f"gcs: broadcasting {tlog} to {url} at {speed:g}x", err=True)
        st = broadcast(log, url, speed, start_s=start_s, duration_s=duration_s, progress=progress,
                       stop=lambda: stopping["now"])
    finally:
        signal.signal(signal.SIGINT, old)
    click.echo("", err=True)
    click.echo(f"sent {st.packets} packets ({st.bytes} bytes) of systems {st.sysids}: {st.log_span_s:.2f} s of log "
               f"in {st.wall_s:.2f} s ({st.log_span_s / st.wall_s if st.wall_s > 0 else float('nan'):.2f}x)"
               + (f", {st.errors} write errors" if st.errors else ""))
    if stopping["now"]:
        sys.exit(130)


def _web(rp: Any, web: str) -> None:
    """Serve the replay in the web view until Ctrl-C (see :mod:`gcs.web.replay`). The
    states are the timing rule's, without the identification (which can take minutes
    on an aborted flight and moves a state by a telemetry sample at most)."""
    import asyncio

    from .web.replay import serve_replay
    from .web.server import parse_address

    try:
        host, port = parse_address(web)
    except ValueError as err:
        raise click.BadParameter(str(err), param_hint="--web") from None
    asyncio.run(serve_replay(rp, host, port, echo=click.echo))
