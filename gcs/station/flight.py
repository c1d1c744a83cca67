"""The station's flight: connect, preflight, arm, take off, hand over to the formation
controller, fly the mission, hold, land -- with the failsafes around all of it.

Runs in one asyncio loop: the links deliver telemetry into it, the streamer task sends
SET_ATTITUDE_TARGET at the command rate, and (semi-open loop) the planner worker
thread re-predicts every Ts. Whatever goes wrong -- Ctrl-C, SIGTERM, a silent
vehicle, an exception anywhere -- ends in :meth:`Station.safe_state`: every vehicle
holds, then lands.
"""

from __future__ import annotations

import asyncio
import logging
import math
import signal
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..errors import GcsError
from ..mavlink.commands import CommandError, request_message, request_message_interval
from ..mavlink.geodesy import MissionOrigin
from ..mavlink.link import Link, LinkConfig, SendBatch, mavlink, open_link
from ..mavlink.profiles import profile_for
from ..mavlink.router import Router
from ..mavlink.telemetry import send_timesync
from ..mavlink.tlog import TlogWriter
from ..mission import Mission
from ..planning import build_plan, check_min_height
from ..strategy import Plan
from .controller import FlightController, ReplanEvent
from .fleet import FleetVehicle
from .planner import PlannerFault, PlannerWorker
from .status import StatusBoard, vehicle_line
from .summary import FlightRecord, signing_section, write_summary

log = logging.getLogger("gcs.station")

STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
"""Telemetry the station needs at least at the command rate."""

_LANDED = mavlink.MAV_LANDED_STATE_ON_GROUND

T = TypeVar("T")

PREFLIGHT_FRESH_WAIT_S = 6.0
"""Longest wait, before the preflight checks, for every vehicle's HEARTBEAT to be fresh."""


class FlightAborted(GcsError):
    """The flight ended in the failsafe; the vehicles were put in a safe state."""


@dataclass(frozen=True)
class FlightOptions:
    """How the station flies a mission."""

    out_dir: Path
    """Folder for the .tlog and the summary."""
    land: bool = True
    """Land at the end (False: stay in hold)."""
    strategy: str | None = None
    """Override of controller.strategy."""
    Ts: float | None = None
    """Override of controller.Ts, s."""
    connections: tuple[str, ...] | None = None
    """Override of the vehicles' connection strings (the dry run's)."""
    profile: str | None = None
    """Override of every vehicle's autopilot profile."""
    connect_timeout_s: float = 30.0
    """Time to wait for every vehicle's HEARTBEAT and position."""
    takeoff_timeout_s: float = 60.0
    """Time to wait for every vehicle to reach its takeoff altitude."""
    land_timeout_s: float = 60.0
    """Time to wait for every vehicle to be on the ground and disarmed."""
    position_source: str = "local"
    """"local": LOCAL_POSITION_NED with the vehicle's GPS_GLOBAL_ORIGIN (float metres);
    "global": GLOBAL_POSITION_INT (1e-7 deg, about 1 cm)."""
    allow_param_set: bool = False
    """Let profiles fix wrong parameters (ArduPilot GUID_OPTIONS) instead of refusing."""
    planner_fault_after: int | None = None
    """Fault injection: the planner worker raises on its n-th re-plan."""
    planner_fault_always: bool = False
    """Fault injection: ... and on every re-plan after it."""
    status_every_s: float = 0.5
    """Status refresh period, s."""
    overwrite: bool = False
    """Replace a flight already in ``out_dir`` (False: its flight.tlog must not exist)."""
    delay_aware: bool | None = None
    """Override of controller.delay_aware (measurements advanced from the vehicle's own
    sample time, mapped by TIMESYNC, instead of their arrival)."""


@dataclass
class _Shared:
    """State shared between the streamer (event loop) and the planner worker thread."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    tick: int = 0
    x: np.ndarray | None = None


class Station:
    """Flies one mission with the vehicles it names (or the dry run's mocks)."""

    def __init__(self, mission: Mission, options: FlightOptions, status: StatusBoard | None = None) -> None:
        self.mission = mission
        self.opt = options
        self.status = status or StatusBoard()
        c = mission.spec.controller
        self.strategy = options.strategy or c.strategy
        self.Ts = options.Ts if options.Ts is not None else c.Ts
        self.delay_aware = options.delay_aware if options.delay_aware is not None else c.delay_aware
        o = mission.spec.origin
        self.origin = MissionOrigin(o.lat, o.lon, o.alt)
        self.router = Router(origin=self.origin)
        self.links: dict[str, Link] = {}
        self.fleet: list[FleetVehicle] = []
        self.plan: Plan | None = None
        self.controller: FlightController | None = None
        self.planner: PlannerWorker | None = None
        self.record: FlightRecord | None = None
        self.phase = "connect"
        self.events: list[dict[str, Any]] = []
        self._abort = asyncio.Event()
        self._abort_reason = ""
        self._shared = _Shared()
        self._t0 = 0.0
        self._streaming = "off"  # off | level | mission
        self._tick = 0
        self._tlog: TlogWriter | None = None
        self._lead_started = 0.0
        self._lateness: list[float] = []
        """Per mission tick: streamer wake - scheduled time, s."""
        self._sent_lateness: list[float] = []
        """Per mission tick: its last command sent - scheduled time, s."""
        self._tick_due: float | None = None
        self._mission_done = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._streamer_task: asyncio.Future | None = None
        self._mono0 = 0.0
        self._plan_note = ""
        self._u_last: np.ndarray | None = None
        self._connections: tuple[str, ...] | None = options.connections
        self._signing: list[Any] = []  # SigningGuard per link (mission signing option)
        self._log_watch_task: asyncio.Future | None = None
        self._timesync_task: asyncio.Future | None = None
        self.mono_minus_unix_s = time.monotonic() - time.time()
        """Station monotonic clock minus Unix time, s (TIMESYNC ts1 values are monotonic ns)."""
        self._log_errors_seen = 0
        self.log_degraded = False
        """The .tlog is failing (reported by a ``log-degraded`` event, not yet resumed)."""
        self.log_outages = 0
        """``log-degraded`` events."""
        self.log_resumes = 0
        """``log-resumed`` events."""

    # -- events and abort -------------------------------------------------------------

    def event(self, kind: str, detail: str, vehicle: int | None = None) -> None:
        """Record a failsafe or flight event and show it."""
        t = time.time() - self._t0 if self._t0 else 0.0
        self.events.append({"t_s": round(t, 3), "phase": self.phase, "kind": kind,
                            "vehicle": vehicle, "detail": detail})
        self.status.message(f"gcs: {kind}: {detail}")
        log.warning("%s: %s", kind, detail)

    def abort(self, reason: str) -> None:
        """Ask the flight to end in the failsafe (thread-safe from the loop)."""
        if not self._abort.is_set():
            self._abort_reason = reason
            self._abort.set()

    async def _abortable(self, coro: Any, what: str, timeout: float | None = None) -> Any:
        """Await ``coro`` unless the flight is aborted first; raise FlightAborted then."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self._abort.wait())
        done, _ = await asyncio.wait({task, stop}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            stop.cancel()
            return task.result()
        task.cancel()
        stop.cancel()
        if stop in done:
            raise FlightAborted(self._abort_reason)
        raise GcsError(f"{what}: no result within {timeout:g} s")

    # -- the flight ---------------------------------------------------------------------

    def make_plan(self) -> None:
        """Solve the mission's game and check its sampled closed loop, before any vehicle is touched.

        Raises :class:`gcs.errors.PlanError` for a plan that must not fly.
        """
        t0 = time.perf_counter()
        self.plan = build_plan(self.mission, self.strategy)
        check_min_height(self.mission, self.plan)
        c = self.mission.spec.controller
        self.controller = FlightController(self.plan, self.strategy, round(self.Ts / self.plan.h),
                                           c.predictor_knows_protection)
        self._plan_note = (f"solved {self.plan.n_ticks} ticks in {time.perf_counter() - t0:.2f} s; "
                           "sampled closed loop stable")

    async def fly(self, connections: tuple[str, ...] | None = None) -> dict[str, Any]:
        """Fly the mission; return the summary. Always leaves the vehicles safe.

        The plan is made first (see :meth:`make_plan`): a plan that must not fly is
        refused before the station connects to any vehicle. ``connections`` replaces
        the vehicles' connection strings (the dry run's mocks).
        """
        if connections is not None:
            self._connections = tuple(connections)
        if self.plan is None:
            await asyncio.to_thread(self.make_plan)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.abort, f"signal {signal.Signals(sig).name}")
            except (NotImplementedError, RuntimeError):
                pass
        try:
            self.opt.out_dir.mkdir(parents=True, exist_ok=True)
            self._tlog = TlogWriter(self.opt.out_dir / "flight.tlog", truncate=self.opt.overwrite,
                                    exclusive=not self.opt.overwrite)
        except OSError as err:  # nothing has been touched yet: refuse to fly without a log
            raise GcsError(f"cannot open the flight log in {self.opt.out_dir}: {err.strerror or err}; "
                           "not flying without a log") from None
        outcome = "completed"
        error: BaseException | None = None
        self.event("plan", self._plan_note)
        self._log_watch_task = asyncio.ensure_future(self._watch_log())
        try:
            await self._connect()
            await self._preflight()
            await self._arm_and_takeoff()
            await self._handover()
            await self._mission()
            await self._finish()
        except FlightAborted as err:
            outcome, error = "aborted", err
        except (Exception, asyncio.CancelledError) as err:
            outcome, error = "failed", err
            self.event("error", f"{type(err).__name__}: {err}")
        finally:
            try:
                if outcome != "completed":
                    await self.safe_state(str(error) if error else "unknown")
                summary = self._summary(outcome, error)
            finally:
                await self._close()
        if outcome != "completed":
            raise FlightAborted(f"flight {outcome}: {error}; summary in {self.opt.out_dir}") from error
        return summary

    LOG_WATCH_S = 0.25
    """How often the station checks that its .tlog is being written, s."""

    LOG_RESUMED_AFTER = 50
    """Records written in a row before a degraded .tlog counts as resumed (near a size
    limit or a full disk a small record can fit between failing ones)."""

    def check_log(self) -> None:
        """Report a change of the .tlog's health: ``log-degraded`` when writes start
        failing (disk full, file-size limit, I/O error; the flight goes on, the records
        in the file stay intact), ``log-resumed`` once :attr:`LOG_RESUMED_AFTER` records
        in a row were written again. Counted in :attr:`log_outages`, :attr:`log_resumes`."""
        w = self._tlog
        if w is None:
            return
        st = w.stats
        if not self.log_degraded and st.errors > self._log_errors_seen:
            self.log_degraded = True
            self.log_outages += 1
            self.event("log-degraded", f"{w.path.name} cannot be written ({st.last_error}); "
                       f"{st.records} records kept, {st.errors} lost so far; flying on, "
                       "the log resumes by itself if writes succeed again")
        elif self.log_degraded and not st.failing and st.streak >= self.LOG_RESUMED_AFTER:
            self.log_degraded = False
            self.log_resumes += 1
            self.event("log-resumed", f"{w.path.name} is written again ({st.errors} records lost in all, "
                       f"{st.records} written)")
        self._log_errors_seen = st.errors

    async def _watch_log(self) -> None:
        while True:
            await asyncio.sleep(self.LOG_WATCH_S)
            try:
                self.check_log()
            except Exception:  # reporting must never take the flight down
                log.exception("log check failed")

    def status_warnings(self) -> list[str]:
        """Standing warnings for the status line."""
        out = []
        w = self._tlog
        if w is not None:
            st = w.stats
            if self.log_degraded:
                out.append(f"LOG DEGRADED: {st.errors} records lost ({st.last_error})")
            elif st.errors:
                out.append(f"log resumed; {st.errors} records lost")
        return out

    async def _connect(self) -> None:
        self.phase = "connect"
        specs = self.mission.vehicles()
        conns = self._connections or tuple(v.connection for v in specs)
        models, limits = self.mission.vehicle_models(), self.mission.protection_limits()
        maps = self.mission.thrust_maps()
        for i, (v, url) in enumerate(zip(specs, conns, strict=True)):
            if url not in self.links:
                self.links[url] = await open_link(url, LinkConfig(name=url), tlog=self._tlog)
                self._setup_signing(self.links[url], len(self.links) - 1)
            link = self.links[url]
            tel = self.router.add_vehicle(link, v.system_id, name=f"drone {v.id}")
            self.fleet.append(FleetVehicle(i, v, link, tel, models[i], limits[i], maps[i]))
        self.router.start()
        self._timesync_task = asyncio.ensure_future(self._timesync())
        self.status.message(f"gcs: waiting for {len(self.fleet)} vehicles' heartbeats")
        await self._each_vehicle(self._connect_vehicle, "connect")

    async def _connect_vehicle(self, v: FleetVehicle) -> None:
        """Wait (at most ``connect_timeout_s``) for one vehicle's HEARTBEAT, choose its
        profile, ask for its streams at the command rate and for its origin and home
        (a refused request becomes a preflight note). Its five commands go one after
        the other, each awaiting its ACK; the vehicles run at once (:meth:`_each_vehicle`)."""
        await self._abortable(v.telemetry.wait_for("HEARTBEAT", self.opt.connect_timeout_s),
                              f"{v.name} heartbeat", self.opt.connect_timeout_s + 1)
        hb = v.telemetry.heartbeat
        v.profile = profile_for(hb.autopilot, self.opt.profile or v.spec.profile)
        rate = self.mission.spec.controller.command_rate_hz
        for name in STREAMS:
            try:
                await request_message_interval(v.link, v.sysid, name, rate)
            except CommandError as err:
                v.notes.append(str(err))
        for name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            await self._request_once(v, name)

    async def _each_vehicle(self, fn: Callable[[FleetVehicle], Awaitable[T]], what: str) -> list[T]:
        """``fn(v)`` for every vehicle at once; the results in fleet order.

        Every vehicle's call runs to its end before a failure is raised (none is left
        running behind the failsafe): an abort first, then the only failure as it is,
        several :class:`GcsError` together in one naming each vehicle's."""
        res = await asyncio.gather(*(fn(v) for v in self.fleet), return_exceptions=True)
        errors = [r for r in res if isinstance(r, BaseException)]
        if not errors:
            return res  # type: ignore[return-value]
        for err in errors:
            if isinstance(err, (FlightAborted, asyncio.CancelledError)):
                raise err
        if len(errors) == 1 or not all(isinstance(e, GcsError) for e in errors):
            raise errors[0]
        raise GcsError(f"{what}: {len(errors)} of {len(self.fleet)} vehicles failed:\n  "
                       + "\n  ".join(str(e) for e in errors))

    TIMESYNC_PERIOD_S = 0.25
    """TIMESYNC requests per link every this many s (the clock estimate's input)."""

    async def _timesync(self) -> None:
        """Ask every link's vehicles for their time (TIMESYNC) for the whole flight: the
        clock offsets that map time_boot_ms to station time (:mod:`gcs.mavlink.timesync`)."""
        by_link: dict[int, tuple[Link, list]] = {}
        for v in self.fleet:
            by_link.setdefault(id(v.link), (v.link, []))[1].append(v.telemetry)
        while True:
            for link, tels in by_link.values():
                try:
                    send_timesync(link, tels)
                except Exception:  # timing is an aid: never let it take the flight down
                    log.exception("TIMESYNC send failed")
            await asyncio.sleep(self.TIMESYNC_PERIOD_S)

    async def _request_once(self, v: FleetVehicle, name: str) -> None:
        """MAV_CMD_REQUEST_MESSAGE; a failure becomes a preflight note, not an error."""
        try:
            await request_message(v.link, v.sysid, name)
        except CommandError as err:
            v.notes.append(str(err))

    def _setup_signing(self, link: Link, link_id: int) -> None:
        """Sign what the link sends; drop (and count) unsigned / wrongly signed telemetry."""
        sg = self.mission.spec.signing
        if sg is None:
            return
        from ..mavlink.signing import load_key, setup_link

        key = load_key(self.mission.signing_key_path())
        self._signing.append(setup_link(link, key, require=sg.require, link_id=link_id))
        del key

    async def _preflight(self) -> None:
        self.phase = "preflight"
        src = self.opt.position_source
        deadline = time.monotonic() + self.opt.connect_timeout_s
        await self._each_vehicle(lambda v: self._wait_position(v, deadline), "preflight")
        # On a lossy link one snapshot can find a 1 Hz HEARTBEAT a few seconds old: wait
        # (at most PREFLIGHT_FRESH_WAIT_S) for every vehicle's to be fresh before judging it.
        fresh_by = min(deadline, time.monotonic() + PREFLIGHT_FRESH_WAIT_S)
        while time.monotonic() < fresh_by and any(
                v.telemetry.heartbeat is None or time.monotonic() - v.telemetry.heartbeat.monotonic > 1.5
                for v in self.fleet):
            await self._abortable(asyncio.sleep(0.1), "wait")
        checks = await self._each_vehicle(
            lambda v: v.profile.preflight_checks(v.link, v.telemetry, allow_param_set=self.opt.allow_param_set),
            "preflight")
        fails: list[str] = []
        for v, found in zip(self.fleet, checks):
            fails += found
            x = v.state(1.0, src)
            if np.hypot(x[0], x[3]) > 5000:
                fails.append(f"{v.name}: {np.hypot(x[0], x[3]):.0f} m from the mission origin")
        pos = np.array([v.state(1.0, src)[[0, 3, 6]] for v in self.fleet])
        for a in range(len(pos)):
            for b in range(a + 1, len(pos)):
                if np.linalg.norm(pos[a] - pos[b]) < 0.5:
                    fails.append(f"{self.fleet[a].name} and {self.fleet[b].name} are "
                                 f"{np.linalg.norm(pos[a] - pos[b]):.2f} m apart on the ground")
        if fails:
            raise GcsError("preflight failed:\n  " + "\n  ".join(fails))

    async def _wait_position(self, v: FleetVehicle, deadline: float) -> None:
        """Wait until ``v`` has a valid position in the mission frame (monotonic
        ``deadline``, s), asking again for its GPS_GLOBAL_ORIGIN every second."""
        src = self.opt.position_source
        asked = time.monotonic()
        while v.try_state(1.0, src) is None:
            if time.monotonic() > deadline:
                raise GcsError(f"preflight: {v.name} has no valid position in the mission frame "
                               f"(source {src}) after {self.opt.connect_timeout_s:g} s")
            if src == "local" and v.telemetry.gps_origin is None and time.monotonic() - asked > 1.0:
                asked = time.monotonic()  # the one-shot answer may have been lost: ask again
                await self._request_once(v, "GPS_GLOBAL_ORIGIN")
            await self._abortable(asyncio.sleep(0.1), "wait")

    async def _arm_and_takeoff(self) -> None:
        self.phase = "arm"
        await self._abortable(asyncio.gather(*(v.profile.send(v.profile.arm(), v.link, v.sysid)
                                               for v in self.fleet)), "arm")
        self.phase = "takeoff"
        targets = []
        for v in self.fleet:
            home_z = v.state(1.0, self.opt.position_source)[6]
            alt = max(float(self.plan.ref[0, v.index, 6]) - home_z,
                      self.mission.spec.failsafe.takeoff_alt_m)
            targets.append(home_z + alt)
            gp = v.telemetry.global_position
            home_amsl = gp.alt_m - gp.relative_alt_m if gp is not None else None
            await v.profile.send(v.profile.takeoff(alt, home_amsl), v.link, v.sysid)
        deadline = time.monotonic() + self.opt.takeoff_timeout_s
        while True:
            xs = [v.try_state(1.0, self.opt.position_source) for v in self.fleet]
            if all(x is not None and abs(x[6] - z) < 0.1 and abs(x[7]) < 0.15 for x, z in zip(xs, targets)):
                break
            if time.monotonic() > deadline:
                raise GcsError(f"takeoff: not every vehicle reached its altitude in {self.opt.takeoff_timeout_s:g} s")
            self._show(None)
            await self._abortable(asyncio.sleep(0.1), "wait")

    async def _handover(self) -> None:
        """Stream level setpoints, then switch every vehicle to its offboard mode."""
        self.phase = "handover"
        self._streaming = "level"
        self._streamer_task = asyncio.ensure_future(self._streamer())
        lead = max(v.profile.setpoints.lead_time_s for v in self.fleet)
        await self._abortable(asyncio.sleep(lead + 0.3), "lead-in")
        await self._abortable(asyncio.gather(*(v.profile.send(v.profile.offboard_mode(), v.link, v.sysid)
                                               for v in self.fleet)), "offboard")
        deadline = time.monotonic() + 10.0  # HEARTBEAT is 1 Hz: several may be lost on a poor link
        while not all(v.telemetry.heartbeat and v.profile.is_offboard(v.telemetry.heartbeat) for v in self.fleet):
            if time.monotonic() > deadline:
                raise GcsError("handover: not every vehicle reports the offboard mode")
            await self._abortable(asyncio.sleep(0.02), "wait")

    def _measure(self, now: float | None = None) -> np.ndarray:
        """The team state (N, 10) at monotonic time ``now`` (default: as last measured);
        lost vehicles get the model's prediction."""
        x = np.empty((len(self.fleet), 10))
        prev = self._shared.x
        timeout = self.mission.spec.failsafe.link_timeout_s
        src = self.opt.position_source
        for v in self.fleet:
            if v.lost:
                xi = None
            elif now is None:
                xi = v.try_state(timeout, src)
            else:
                u_last = self._u_last[v.index] if self._u_last is not None else None
                xi = v.state_now(now, u_last, timeout, src, self.delay_aware)
            if xi is None:
                xi = prev[v.index] if prev is not None else self.plan.ref[0, v.index]
            x[v.index] = xi
        return x

    async def _mission(self) -> None:
        self.phase = "mission"
        ctl, plan = self.controller, self.plan
        x0 = self._measure()
        await asyncio.to_thread(ctl.start, x0)
        self.record = FlightRecord.empty(plan, len(self.fleet))
        with self._shared.lock:
            self._shared.tick, self._shared.x = 0, x0
        self._t0 = time.time()
        self._mono0 = 0.0  # set by the first mission tick
        self._tick = 0
        self._streaming = "mission"
        if ctl.strategy == "semi-open":
            self.planner = PlannerWorker(
                ctl, self._snapshot, lambda: self._tick, plan.h,
                on_event=self._on_replan, on_fault=self._on_fault,
                fail_after=self.opt.planner_fault_after, fail_always=self.opt.planner_fault_always,
            )
            self.planner.start()
        self.event("handover", f"formation controller in command ({ctl.strategy}, Ts {self.Ts:g} s"
                   + (", delay-aware" if self.delay_aware else ", measurements from their arrival") + ")")
        await self._abortable(self._mission_done.wait(), "mission")

    def _snapshot(self) -> tuple[int, np.ndarray]:
        with self._shared.lock:
            return self._shared.tick, self._shared.x.copy()

    def _on_replan(self, ev: ReplanEvent) -> None:
        if ev.late:
            log.info("late re-plan: switch tick %d, compute %.1f ms", ev.switch_tick, ev.compute_s * 1e3)

    def _on_fault(self, fault: PlannerFault) -> None:
        loop = self._loop
        loop.call_soon_threadsafe(self.event, "planner-fault", f"{fault.message}; keeping the current plan")

    async def _streamer(self) -> None:
        """Send setpoints at the command rate until the mission ends or the flight aborts."""
        self._loop = asyncio.get_running_loop()
        h = 1.0 / self.mission.spec.controller.command_rate_hz
        next_t = time.monotonic()
        last_status = 0.0
        while not self._abort.is_set():
            now = time.monotonic()
            # always yield: a streamer behind schedule must still let the telemetry in
            await asyncio.sleep(max(0.0, next_t - now))
            now = time.monotonic()
            try:
                # the tick's commands go out together: one tlog write, then the sends
                with SendBatch() as batch:
                    if self._streaming == "level":
                        for v in self.fleet:
                            att = v.telemetry.attitude
                            v.send_level(math.pi / 2 - att.yaw if att is not None else v.yaw_demand, batch)
                    elif self._streaming == "mission":
                        if self._mission_tick(now, batch):
                            self._mission_done.set()
                            return
                    else:
                        return
                due, self._tick_due = self._tick_due, None
                if due is not None:  # when the tick's last command went out
                    self._sent_lateness.append(time.monotonic() - due)
            except Exception as err:  # a crash in the controller: fail safe
                self.event("controller-crash", f"{type(err).__name__}: {err}")
                self.abort(f"controller crash: {err}")
                return
            if now - last_status >= self.opt.status_every_s:
                last_status = now
                self._show(self.record.tatd_so_far(self._tick) if self.record else None)
            if self._streaming == "mission" and self._mono0:
                # the mission's own grid from its first tick on: the lead-in's grid has another
                # phase (its anchor is the wake time of the first mission tick), which made
                # every later tick up to h/2 late (or early) for the whole flight
                next_t = self._mono0 + (self._tick + 1) * h
            else:
                next_t += h
                if next_t < time.monotonic() - 5 * h:  # fell far behind: resynchronize
                    next_t = time.monotonic()

    def _mission_tick(self, now: float, batch: SendBatch | None = None) -> bool:
        """One command tick of the mission, its commands queued in ``batch`` (sent now
        without one); True when the plan is over."""
        ctl, plan = self.controller, self.plan
        if not self._mono0:
            self._mono0 = now
            self._t0 = time.time() - (time.monotonic() - now)  # wall time of tick 0
        k = int(round((now - self._mono0) / plan.h))
        k = max(k, self._tick)
        if k >= plan.n_ticks:
            return True
        self._tick = k
        due = self._mono0 + k * plan.h  # the tick's scheduled time, station monotonic s
        self._lateness.append(now - due)
        self._tick_due = due
        self._check_links()
        x = self._measure(due)
        with self._shared.lock:
            self._shared.tick, self._shared.x = k, x
        if not ctl.covers(k):
            raise RuntimeError(f"the plan in force ended at tick {k}")
        u = ctl.command(k, x)
        for v in self.fleet:
            if v.landing:
                continue
            v.send_input(u[v.index], plan.h, x[v.index, 8], batch)
        self._u_last = u
        # lost vehicles: predict them with the model under the commands sent
        if any(v.lost for v in self.fleet):
            nxt = plan.plant.step(x, u)
            with self._shared.lock:
                for v in self.fleet:
                    if v.lost:
                        self._shared.x[v.index] = nxt[v.index]
        self.record.store(k, x, u, [v.lost for v in self.fleet])
        return False

    def _check_links(self) -> None:
        fs = self.mission.spec.failsafe
        for v in self.fleet:
            age = v.telemetry.last_heard_age()
            hb = v.telemetry.heartbeat
            if not v.lost and hb is not None and not hb.armed:  # rebooted or disarmed in flight
                v.lost = v.landing = True
                self.event("vehicle-reset", f"{v.name} reports disarmed in flight (rebooted?)", v.index + 1)
                if fs.on_link_loss == "hold":
                    self.abort(f"{v.name} disarmed in flight; team holds")
            elif not v.lost and age > fs.link_timeout_s:
                v.lost = True
                self.event("link-lost", f"{v.name} silent for {age:.1f} s (limit {fs.link_timeout_s:g} s)",
                           v.index + 1)
                if fs.on_link_loss == "hold":
                    self.abort(f"{v.name} lost; team holds")
            elif v.lost and age < 0.5 and not v.landing:
                v.landing = True
                self.event("link-back", f"{v.name} heard again; landing it", v.index + 1)
                asyncio.ensure_future(self._land_one(v))

    async def _land_one(self, v: FleetVehicle) -> None:
        try:
            await v.profile.send(v.profile.land(), v.link, v.sysid)
        except CommandError as err:
            self.event("land-failed", str(err), v.index + 1)

    async def _finish(self) -> None:
        self.phase = "hold"
        self._streaming = "off"
        self._stop_planner()
        await self._all(lambda v: v.profile.hold_mode(), "hold")
        if not self.opt.land:
            self.status.message("gcs: mission complete; vehicles holding (--no-land)")
            return
        self.phase = "land"
        await self._all(lambda v: v.profile.land(), "land")
        await self._wait_landed()

    async def _all(self, spec_of: Any, what: str) -> list[str]:
        """Send one command to every reachable vehicle at once; return the failures."""
        async def one(v: FleetVehicle) -> str | None:
            if v.profile is None:
                return None
            try:
                await v.profile.send(spec_of(v), v.link, v.sysid)
            except (CommandError, GcsError) as err:
                return str(err)
            return None
        res = await self._each_vehicle(one, what)
        fails = [r for r in res if r]
        for f in fails:
            self.event(f"{what}-failed", f)
        return fails

    async def _wait_landed(self) -> None:
        deadline = time.monotonic() + self.opt.land_timeout_s
        while time.monotonic() < deadline:
            done = []
            for v in self.fleet:
                hb, es = v.telemetry.heartbeat, v.telemetry.extended_sys_state
                on_ground = es is not None and es.landed_state == _LANDED
                done.append(v.lost or (hb is not None and not hb.armed and on_ground))
            if all(done):
                lost = [v.name for v in self.fleet if v.lost]
                self.event("landed", "every vehicle landed and disarmed"
                           + (f" (not counting lost {', '.join(lost)})" if lost else ""))
                return
            self._show(None)
            await asyncio.sleep(0.2)
        self.event("land-timeout", f"not every vehicle reported landed within {self.opt.land_timeout_s:g} s")

    def _stop_planner(self) -> None:
        if self.planner is not None:
            self.planner.stop()
            self.planner.join(timeout=5.0)

    async def safe_state(self, reason: str) -> None:
        """Every vehicle holds, then lands. Safe to call from any phase."""
        self.phase = "failsafe"
        self._streaming = "off"
        self._stop_planner()
        self.event("failsafe", f"{reason}: every vehicle holds, then lands")
        self._abort = asyncio.Event()  # the failsafe itself must not be aborted
        armed = [v for v in self.fleet if v.profile is not None]
        if not armed:
            return
        await self._all(lambda v: v.profile.hold_mode(), "hold")
        await self._all(lambda v: v.profile.land(), "land")
        await self._wait_landed()

    def _show(self, tatd: float | None) -> None:
        t = time.time() - self._t0 if self._t0 else 0.0
        lines = []
        for v in self.fleet:
            err = None
            if self.record is not None and self._tick < len(self.record.x):
                e = self.record.x[self._tick, v.index, [0, 3, 6]] - self.plan.ref[self._tick, v.index, [0, 3, 6]]
                err = float(np.linalg.norm(e)) if np.all(np.isfinite(e)) else None
            lines.append(vehicle_line(v, err))
        self.status.show(self.phase, t, tatd, lines, time.monotonic(), self.status_warnings())

    def _summary(self, outcome: str, error: BaseException | None) -> dict[str, Any]:
        """Write the summary (and npz); a file that cannot be written is reported, never raised:
        the vehicles are already safe and the flight ends as it would have."""
        sig = signing_section(self)  # one snapshot for the event and the summary (readers still run)
        if sig["enabled"]:
            c = {"unsigned_dropped": sig["rejected_unsigned"], "bad_signature_dropped": sig["rejected_bad_signature"],
                 "unsigned_accepted": sig["accepted_unsigned"]}
            self.event("signing", "telemetry dropped: " + ", ".join(f"{k}={n}" for k, n in c.items()))
        self.check_log()
        st = self._tlog.stats if self._tlog is not None else None
        if st is not None and st.errors:
            self.status.message(f"gcs: warning: {self._tlog.path} lost {st.errors} records "
                                f"({'still failing' if self.log_degraded else 'resumed'}; last error {st.last_error}); "
                                f"{st.records} records written are intact")
        try:
            summary = write_summary(self, outcome, error, sig)
        except OSError as err:
            self.event("summary-failed", f"summary.json cannot be written in {self.opt.out_dir}: "
                       f"{err.strerror or err} (errno {err.errno}); no half file left")
            from .summary import _figures
            summary = {"outcome": outcome, "figures": _figures(self), "command_ticks": {}, "replans": [],
                       "replan_compute_ms_max": None, "tlog": str(self.opt.out_dir / "flight.tlog")}
        for name, state in summary.get("files", {}).items():
            if state != "written":
                self.event("file-failed", f"{name} {state}")
        return summary

    async def _close(self) -> None:
        self._streaming = "off"
        for t in (self._log_watch_task, self._timesync_task):
            if t is not None:
                t.cancel()
        task = self._streamer_task
        if task is not None and not task.done():
            task.cancel()
        try:
            await self.router.stop()
        except Exception:  # closing must not mask the flight's own outcome
            log.exception("router stop failed")
        for link in self.links.values():
            link.close()
        if self._tlog is not None:
            self._tlog.close()
