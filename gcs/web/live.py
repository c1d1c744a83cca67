"""The web view of a live flight: a publisher task in the station's own asyncio loop
that reads the :class:`gcs.station.flight.Station` every :data:`PERIOD_S` and pushes
a frame (:func:`gcs.web.state.build_frame`) to the browsers, and
:func:`fly_with_web`, which flies a mission with it.

The publisher only reads the station (telemetry records, the flight record, the
events list); the one thing the page can change goes through
:meth:`Station.operator_command`, the failsafe path Ctrl-C takes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import secrets
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from ..planning import mission_path
from .server import WebServer, is_loopback
from .state import FrameInput, RunningFigures, VehicleStatus, build_frame, build_layout

if TYPE_CHECKING:
    from ..mission import Mission
    from ..station.flight import Station

log = logging.getLogger("gcs.web")

PERIOD_S = 0.05
"""Shortest frame period, s: 20 Hz, or every third tick (16.7 Hz) of a 50 Hz mission
when snapped to the command ticks (:meth:`StationPublisher.next_time`)."""

SERIES_MAX = 4000
"""Time-series points kept for a browser that connects late (halved when reached)."""

AFTER_TICK = 0.3
"""Where in the command period a frame is built during the formation flight: this
fraction of a period after a mission tick (its commands are out by then)."""

TRAIL_EVERY = 2
"""Every this many frames a trail point is kept for late browsers."""

TRAIL_MAX = 600
"""Trail points kept per vehicle."""


def frame_time(after: float, period_s: float, mono0: float | None, h: float) -> float:
    """The first frame time at least ``period_s`` after ``after`` (monotonic s); with
    the mission's tick grid (tick 0 at ``mono0``, period ``h``, s) the first one that
    is :data:`AFTER_TICK` of a period past a tick."""
    due = after + period_s
    if mono0 is None:
        return due
    k = math.ceil((due - mono0) / h - AFTER_TICK - 1e-9)
    return mono0 + (k + AFTER_TICK) * h


def path_points(mission: Mission, step_s: float = 0.2) -> np.ndarray:
    """(M, 3) the mission's central path every ``step_s`` s, ENU m."""
    path = mission_path(mission)
    t = np.arange(0.0, path.duration + step_s, step_s)
    return path.sample(t)[0]


def vehicle_status(station: Station) -> list[VehicleStatus]:
    """Each vehicle's status as the station's terminal table shows it, plus battery and
    its last STATUSTEXT."""
    from ..station.status import vehicle_line

    out = []
    for v in station.fleet:
        ln = vehicle_line(v, None)
        ss = v.telemetry.sys_status
        st = v.telemetry.last.get("STATUSTEXT")
        text = None
        if st is not None:
            raw = getattr(st.msg, "text", "")
            text = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)
            text = text.rstrip("\0")
        out.append(
            VehicleStatus(
                ln.name,
                ln.mode,
                ln.armed,
                ln.rate_hz,
                ln.loss,
                ln.lost,
                ss.battery_remaining_pct if ss else None,
                ss.voltage_v if ss else None,
                text,
            )
        )
    return out


def station_frame_input(station: Station, figures: RunningFigures | None = None) -> FrameInput:
    """The station's state now as a :class:`FrameInput` (reads only), with the TATD and
    formation deviation of ``figures`` (kept up to date by the caller)."""
    m = station.mission
    n = m.n
    plan, rec = station.plan, station.record
    clock = station.clock()
    timeout = m.spec.failsafe.link_timeout_s
    x = np.full((n, 10), np.nan)
    for v in station.fleet:
        xi = v.try_state(timeout, station.opt.position_source)
        if xi is not None:
            x[v.index] = xi
    tick = station.tick
    if plan is None:
        xd = np.full((n, 10), np.nan)
    else:
        k = min(tick, plan.n_ticks) if rec is not None else 0
        xd = plan.ref[k]
    tatd, fdev = (figures.tatd_m, figures.formation_dev_m) if figures is not None else (None, None)
    status = vehicle_status(station)
    if len(status) < n:  # before the links are open
        names = [f"drone {v.id} (sysid {v.system_id})" for v in m.vehicles()]
        status += [VehicleStatus(names[i], "?", False) for i in range(len(status), n)]
    return FrameInput(
        station.phase,
        clock.flight_s,
        clock.mission_s,
        x,
        xd,
        status,
        tatd,
        fdev,
        station.events,
        station.status_warnings(),
    )


class StationPublisher:
    """Builds a frame from the station every :data:`PERIOD_S` and publishes it; keeps
    the time series and trails so far for browsers that connect late."""

    def __init__(self, station: Station, server: WebServer | None = None, period_s: float = PERIOD_S) -> None:
        self.station = station
        self.server = server
        self.period_s = period_s
        self.team = station.mission.team()
        self.series: list[list[float | None]] = []
        """[mission_s, tatd_m, formation_dev_m, formation_now_m] per frame in the mission."""
        self.trails: list[deque] = [deque(maxlen=TRAIL_MAX) for _ in range(self.team.n)]
        self.frames = 0
        self.build_s: deque = deque(maxlen=5000)
        """Wall seconds each frame took to build and publish (in the station's loop)."""
        self.build_cpu_s: deque = deque(maxlen=5000)
        """CPU seconds of the same (the loop thread's; preemption by other processes excluded)."""
        self.figures = RunningFigures(self.team, station.mission.spec.controller.tatd_start_s)
        self._next_tick = 0  # the first flight-record tick the figures have not seen
        self.outcome: str | None = None
        self.last: dict[str, Any] | None = None
        self._path = path_points(station.mission)

    def hello(self) -> dict[str, Any]:
        """The first message a browser gets: layout and history."""
        m = self.station.mission
        names = [f"drone {v.id} (sysid {v.system_id})" for v in m.vehicles()]
        plan = self.station.plan
        msg = build_layout(
            self.team,
            self._path,
            names,
            duration_s=float(plan.t[-1]) if plan is not None else 0.0,
            tatd_start_s=m.spec.controller.tatd_start_s,
            mode="live",
            commands=True,
            mission_name=m.spec.name,
        )
        msg["history"] = {"series": list(self.series), "trails": [list(t) for t in self.trails]}
        if self.last is not None:
            msg["frame"] = self.last
        return msg

    def step(self) -> dict[str, Any]:
        """Build, remember and publish one frame; return it."""
        t, c = time.perf_counter(), time.thread_time()
        self._update_figures()
        inp = station_frame_input(self.station, self.figures)
        if self.outcome is not None:
            inp = dataclasses.replace(inp, outcome=self.outcome)
        frame = build_frame(inp, self.team)
        if frame["mission_s"] is not None:
            self.series.append(
                [frame["mission_s"], frame["tatd_m"], frame["formation_dev_m"], frame["formation_now_m"]]
            )
            if len(self.series) > SERIES_MAX:
                self.series = self.series[::2]
        if self.frames % TRAIL_EVERY == 0:
            for i, v in enumerate(frame["vehicles"]):
                if v["pos"] is not None:
                    self.trails[i].append(v["pos"])
        self.frames += 1
        self.last = frame
        if self.server is not None:
            self.server.publish(frame)
        self.build_s.append(time.perf_counter() - t)
        self.build_cpu_s.append(time.thread_time() - c)
        return frame

    def _update_figures(self) -> None:
        """Feed the flight record's new ticks (those flown) to the running figures."""
        rec, tick = self.station.record, self.station.tick
        if rec is None or tick < self._next_tick:
            return
        rows = np.arange(self._next_tick, min(tick, rec.x.shape[0] - 1) + 1)
        rows = rows[np.all(np.isfinite(rec.x[rows, :, 0]), axis=1)]
        self.figures.add(rec.x[rows], rec.ref[rows], rec.t[rows])
        self._next_tick = tick + 1

    def next_time(self, after: float) -> float:
        """When the next frame is due (monotonic s), at least :attr:`period_s` after
        ``after``: during the formation flight, snapped to :data:`AFTER_TICK` of a
        command period after a mission tick, when the tick's commands are out and the
        next tick is furthest away, so a frame never delays a command."""
        st = self.station
        return frame_time(after, self.period_s, st.mission_monotonic0, 1.0 / st.mission.spec.controller.command_rate_hz)

    async def run(self) -> None:
        """Publish every :attr:`period_s` (see :meth:`next_time`) until cancelled; a
        failing frame is logged and skipped, never raised into the flight."""
        next_t = time.monotonic()
        while True:
            try:
                self.step()
            except Exception:  # the view must never take the flight down
                log.exception("web frame failed")
            next_t = self.next_time(next_t)
            now = time.monotonic()
            if next_t < now:  # behind (a busy loop): from now on
                next_t = self.next_time(now - self.period_s)
            await asyncio.sleep(max(0.0, next_t - now))


async def fly_with_web(
    station: Station, connections: tuple[str, ...] | None, host: str, port: int, echo: Callable[[str], None]
) -> dict[str, Any]:
    """Fly ``station``'s mission with the web view served on ``host:port`` (0: a free
    port); print the page's address with the flight's token through ``echo``. Returns
    :meth:`Station.fly`'s summary (and raises what it raises)."""
    token = secrets.token_urlsafe(18)
    pub = StationPublisher(station)

    def refused(text: str) -> None:
        station.event("web-refused", text)

    server = WebServer(host, port, pub.hello, token=token, on_command=station.operator_command, on_refused=refused)
    pub.server = server
    url = await server.start()
    echo(f"gcs: web view: {url}#token={token}")
    echo(
        "gcs: web view: Hold-all and Land-all need the token in that address; without it the page only watches"
        + ("" if is_loopback(host) else f" (listening on {host}: anyone who can reach it can watch)")
    )
    started = time.monotonic()
    task = asyncio.ensure_future(pub.run())
    outcome = "failed"
    try:
        summary = await station.fly(connections)
        outcome = summary["outcome"]
        return summary
    except BaseException as err:
        outcome = "aborted" if "flight aborted" in str(err) else "failed"
        raise
    finally:
        task.cancel()
        pub.outcome = outcome
        try:
            pub.step()
            server.broadcast({"type": "end", "outcome": outcome})
            await asyncio.sleep(0.3)  # let the last frame reach the browsers
        except Exception:
            log.exception("web view: last frame failed")
        b, c = np.array(pub.build_s) * 1e3, np.array(pub.build_cpu_s) * 1e3
        if b.size:
            log.info(
                "web view: %d frames in %.1f s (%.1f Hz); build wall p50 %.2f ms p99 %.2f ms, CPU p50 %.2f ms "
                "p99 %.2f ms; %d dropped for slow browsers",
                pub.frames,
                time.monotonic() - started,
                pub.frames / max(time.monotonic() - started, 1e-9),
                np.percentile(b, 50),
                np.percentile(b, 99),
                np.percentile(c, 50),
                np.percentile(c, 99),
                server.dropped,
            )
        await server.stop()
