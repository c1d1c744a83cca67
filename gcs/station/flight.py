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
import functools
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
from ..mavlink import tick_records
from ..mavlink.clock import UNIX_MINUS_MONOTONIC_S, unix_now, unix_of
from ..mavlink.commands import CommandError, request_message, request_message_interval
from ..mavlink.geodesy import MissionOrigin
from ..mavlink.link import Link, LinkConfig, SendBatch, SendSequence, mavlink, open_link
from ..mavlink.profiles import profile_for
from ..mavlink.router import Router
from ..mavlink.telemetry import send_timesync
from ..mavlink.tlog import TlogWriter
from ..mission import Mission, Strategy as StrategyName
from ..planning import build_plan, check_min_height
from ..strategy import Plan
from .controller import FlightController, ReplanEvent
from .fleet import FleetVehicle
from .planner import PlannerFault, PlannerWorker
from .status import Clock, StatusBoard, vehicle_line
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


def _made(value: T | None, what: str, by: str) -> T:
    """``value``, which an earlier phase of the flight (``by``) sets; a RuntimeError
    naming it while it is still None (a phase run out of order)."""
    if value is None:
        raise RuntimeError(f"{what} is not there yet: {by} makes it")
    return value


@dataclass(frozen=True)
class FlightOptions:
    """How the station flies a mission."""

    out_dir: Path
    """Folder for the .tlog and the summary."""
    land: bool = True
    """Land at the end (False: stay in hold)."""
    strategy: StrategyName | None = None
    """Override of controller.strategy."""
    Ts: float | None = None
    """Override of controller.Ts, s."""
    connections: tuple[str, ...] | None = None
    """Override of the vehicles' connection strings (the dry run's)."""
    profile: str | None = None
    """Override of every vehicle's autopilot profile."""
    connect_timeout_s: float = 30.0
    """Time to wait for every vehicle's HEARTBEAT, s."""
    position_timeout_s: float = 120.0
    """Time to wait for every vehicle's first valid position, s (an autopilot's EKF
    can take tens of seconds after boot: ArduCopter SITL about 40 s)."""
    takeoff_timeout_s: float = 60.0
    """Time to wait for every vehicle to reach its takeoff altitude."""
    land_timeout_s: float = 60.0
    """Time to wait for every vehicle to be on the ground and disarmed."""
    position_source: str = "local"
    """"local": LOCAL_POSITION_NED with the vehicle's GPS_GLOBAL_ORIGIN (float metres);
    "global": GLOBAL_POSITION_INT (1e-7 deg, about 1 cm)."""
    ardupilot_mode: str = "GUIDED"
    """The mode ArduPilot vehicles fly the mission in: "GUIDED" or "GUIDED_NOGPS" (both
    take off in GUIDED)."""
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
        self.lead_ticks = 0
        self.controller: FlightController | None = None
        self.planner: PlannerWorker | None = None
        self.record: FlightRecord | None = None
        self.phase = "connect"
        self.events: list[dict[str, Any]] = []
        self._abort = asyncio.Event()
        self._abort_reason = ""
        self._shared = _Shared()
        self._t0 = 0.0
        """Wall time of the first mission tick (0 before it), s since the epoch."""
        self._flight_start = unix_now()
        """Wall time the flight began (events before the mission are timed from it until then)."""
        self._streaming = "off"  # off | level | mission
        self._tick = 0
        self._tlog: TlogWriter | None = None
        self._sequence = SendSequence()
        """The station's packet sequence, one for all its links (:class:`SendSequence`)."""
        self._tick_mav = mavlink.MAVLink(
            None, srcSystem=LinkConfig().source_system, srcComponent=tick_records.TICK_COMPONENT
        )
        """Encoder of the tick records (:mod:`gcs.mavlink.tick_records`), logged and never sent."""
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
        self.mono_minus_unix_s = -UNIX_MINUS_MONOTONIC_S
        """Station monotonic clock minus Unix time, s (TIMESYNC ts1 values are monotonic ns)."""
        self._log_errors_seen = 0
        self.log_degraded = False
        """The .tlog is failing (reported by a ``log-degraded`` event, not yet resumed)."""
        self.log_outages = 0
        """``log-degraded`` events."""
        self.log_resumes = 0
        """``log-resumed`` events."""
        self._hold_only = False  # an operator's hold-all: the failsafe holds until told to land
        self._background: set[asyncio.Future] = set()
        """Fire-and-forget tasks (a re-engage, a lone landing), held here until done so that
        the loop's weak reference is not their only one."""

    # -- what a phase relies on (None until the phase that makes it) -------------------

    @property
    def _solved_plan(self) -> Plan:
        """The plan (made by :meth:`make_plan`, before any vehicle is touched)."""
        return _made(self.plan, "the plan", "make_plan")

    @property
    def _flight_controller(self) -> FlightController:
        """The formation controller (made with the plan)."""
        return _made(self.controller, "the formation controller", "make_plan")

    @property
    def _flight_record(self) -> FlightRecord:
        """The mission's record (made at the hand-over to the formation controller)."""
        return _made(self.record, "the flight record", "the mission")

    @property
    def _streamer_loop(self) -> asyncio.AbstractEventLoop:
        """The event loop the streamer runs in (set by its first run)."""
        return _made(self._loop, "the streamer's event loop", "the streamer")

    # -- what the summary, the web view and the benchmarks read (read-only views) -------

    @property
    def tick(self) -> int:
        """The mission tick the streamer is at (0 before the hand-over)."""
        return self._tick

    @property
    def mission_start_unix(self) -> float | None:
        """Unix time of the first mission tick, s (None before it)."""
        return self._t0 or None

    @property
    def mission_monotonic0(self) -> float | None:
        """Station monotonic time of mission tick 0, s, while the mission streams (else None)."""
        return self._mono0 or None if self._streaming == "mission" else None

    @property
    def tlog(self) -> TlogWriter | None:
        """The flight's .tlog writer (None before :meth:`check_log` opens it)."""
        return self._tlog

    @property
    def tick_lateness(self) -> list[float]:
        """Per mission tick: streamer wake minus scheduled time, s."""
        return self._lateness

    @property
    def sent_lateness(self) -> list[float]:
        """Per mission tick: its last command sent minus scheduled time, s."""
        return self._sent_lateness

    @property
    def signing_guards(self) -> list[Any]:
        """The links' signing guards (empty when the mission does not sign)."""
        return self._signing

    def _spawn(self, coro: Awaitable[None]) -> None:
        """Run ``coro`` as a task of its own, kept referenced until it ends."""
        task = asyncio.ensure_future(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)

    # -- events and abort -------------------------------------------------------------

    def clock(self) -> Clock:
        """The flight clock (from :meth:`fly`'s start) and the mission time (from the
        first formation-control tick), s."""
        now = unix_now()
        return Clock(
            now - self._flight_start,
            now - self._t0 if self._t0 else None,
            self.plan.t[-1] if self.plan is not None else None,
        )

    def event(self, kind: str, detail: str, vehicle: int | None = None) -> None:
        """Record a failsafe or flight event and show it, once (on the status; in the log
        at INFO, for ``--log-level INFO``). Its ``t_s`` is mission time (s from the first
        mission tick; negative before it, see :meth:`_event_times`); ``flight_s`` the
        flight clock (s from the flight's start)."""
        now = unix_now()
        flight_s = now - self._flight_start
        self.events.append(
            {
                "t_s": round(now - (self._t0 or self._flight_start), 3),
                "unix": now,
                "flight_s": round(flight_s, 3),
                "phase": self.phase,
                "kind": kind,
                "vehicle": vehicle,
                "detail": detail,
            }
        )
        self.status.message(f"[T+{flight_s:.1f}] gcs: {kind}: {detail}")
        log.info("%s: %s", kind, detail)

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
        self.controller = FlightController(
            self.plan,
            self.strategy,
            round(self.Ts / self.plan.h),
            c.predictor_knows_protection,
            blend_ticks=round(c.switch_blend_s / self.plan.h),
        )
        self.lead_ticks = int(round(float(np.median(self.mission.vehicle_delays())) / self.plan.h))
        """Ticks the commands are computed ahead of the clock to compensate the vehicles'
        dead time (``model.delay_s``): at tick k the law acts on the state predicted for
        tick k + lead_ticks, when the command will take effect."""
        self._plan_note = (
            f"solved {self.plan.n_ticks} ticks in {time.perf_counter() - t0:.2f} s; "
            "sampled closed loop stable"
            + (f"; commands lead by {self.lead_ticks} ticks (vehicle dead time)" if self.lead_ticks else "")
        )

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
            self._tlog = TlogWriter(
                self.opt.out_dir / "flight.tlog", truncate=self.opt.overwrite, exclusive=not self.opt.overwrite
            )
        except OSError as err:  # nothing has been touched yet: refuse to fly without a log
            raise GcsError(
                f"cannot open the flight log in {self.opt.out_dir}: {err.strerror or err}; not flying without a log"
            ) from None
        outcome = "completed"
        error: BaseException | None = None
        self._flight_start = unix_now()
        self.event("plan", self._plan_note)
        if self.mission.spec.signing is None:
            self.event(
                "unsigned",
                "MAVLink signing is off: anyone who reaches a vehicle's link can command it "
                "and, speaking first, impersonate it (README: Signing)",
            )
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
        except (Exception, asyncio.CancelledError) as err:  # noqa: BLE001 - any failure lands the team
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
            self.event(
                "log-degraded",
                f"{w.path.name} cannot be written ({st.last_error}); "
                f"{st.records} records kept, {st.errors} lost so far; flying on, "
                "the log resumes by itself if writes succeed again",
            )
        elif self.log_degraded and not st.failing and st.streak >= self.LOG_RESUMED_AFTER:
            self.log_degraded = False
            self.log_resumes += 1
            self.event(
                "log-resumed", f"{w.path.name} is written again ({st.errors} records lost in all, {st.records} written)"
            )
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
                cfg = LinkConfig(name=url, allow_address_change=self.mission.spec.links.allow_address_change)
                self.links[url] = await open_link(url, cfg, tlog=self._tlog, sequence=self._sequence)
                self._setup_signing(self.links[url], len(self.links) - 1)
                self.links[url].on_sender_event(functools.partial(self._sender_event, url))
            link = self.links[url]
            tel = self.router.add_vehicle(link, v.system_id, name=f"drone {v.id}")
            self.fleet.append(
                FleetVehicle(i, v, link, tel, models[i], limits[i], maps[i], delay_s=self.mission.vehicle_delays()[i])
            )
        self.router.start()
        self._timesync_task = asyncio.ensure_future(self._timesync())
        self.status.message(f"gcs: waiting for {len(self.fleet)} vehicles' heartbeats")
        await self._each_vehicle(self._connect_vehicle, "connect")

    def _sender_event(self, url: str, ev: Any) -> None:
        """A link ignored a source speaking with a bound system id, or a vehicle moved."""
        drone = next((v.index + 1 for v in self.fleet if v.sysid == ev.sysid), None)
        self.event(ev.kind, f"link {url}: {ev.detail}", drone)

    async def _connect_vehicle(self, v: FleetVehicle) -> None:
        """Wait (at most ``connect_timeout_s``) for one vehicle's HEARTBEAT, choose its
        profile, ask for its streams at the command rate and for its origin and home
        (a refused request becomes a preflight note). Its five commands go one after
        the other, each awaiting its ACK; the vehicles run at once (:meth:`_each_vehicle`)."""
        await self._abortable(
            v.telemetry.wait_for("HEARTBEAT", self.opt.connect_timeout_s),
            f"{v.name} heartbeat",
            self.opt.connect_timeout_s + 1,
        )
        hb = v.telemetry.heartbeat
        assert hb is not None  # the wait above returns once one has come
        v.chosen_profile = profile_for(hb.autopilot, self.opt.profile or v.spec.profile, self.opt.ardupilot_mode)
        rate = self.mission.spec.controller.command_rate_hz
        # the state's streams at the command rate, then the profile's others (ArduPilot
        # sends EXTENDED_SYS_STATE, which tells landed, only when asked)
        wanted = [(name, rate) for name in STREAMS]
        wanted += [(s.message, s.rate_hz) for s in v.profile.streams if s.message not in STREAMS]
        for name, hz in wanted:
            try:
                await request_message_interval(v.link, v.sysid, name, hz)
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
        raise GcsError(
            f"{what}: {len(errors)} of {len(self.fleet)} vehicles failed:\n  " + "\n  ".join(str(e) for e in errors)
        )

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

        key_path = self.mission.signing_key_path()
        assert key_path is not None  # the mission has a signing section
        key = load_key(key_path)
        self._signing.append(setup_link(link, key, require=sg.require, link_id=link_id))
        del key

    async def _preflight(self) -> None:
        self.phase = "preflight"
        src = self.opt.position_source
        deadline = time.monotonic() + self.opt.position_timeout_s
        progress = asyncio.ensure_future(self._position_progress(deadline))
        try:
            await self._each_vehicle(lambda v: self._wait_position(v, deadline), "preflight")
        finally:
            progress.cancel()
        deadline = time.monotonic() + self.opt.connect_timeout_s
        # On a lossy link one snapshot can find a 1 Hz HEARTBEAT a few seconds old: wait
        # (at most PREFLIGHT_FRESH_WAIT_S) for every vehicle's to be fresh before judging it.
        fresh_by = min(deadline, time.monotonic() + PREFLIGHT_FRESH_WAIT_S)
        while time.monotonic() < fresh_by and any(
            v.telemetry.heartbeat is None or time.monotonic() - v.telemetry.heartbeat.monotonic > 1.5
            for v in self.fleet
        ):
            await self._abortable(asyncio.sleep(0.1), "wait")
        checks = await self._each_vehicle(
            lambda v: v.profile.preflight_checks(v.link, v.telemetry, allow_param_set=self.opt.allow_param_set),
            "preflight",
        )
        fails: list[str] = []
        for v, found in zip(self.fleet, checks, strict=True):
            fails += found
            explicit, where = self.mission.thrust_field(v.spec)
            fails += [f"{v.name}: {f}" for f in v.profile.check_thrust_map(v.thrust_map, explicit, where)]
            x = v.state(1.0, src)
            if np.hypot(x[0], x[3]) > 5000:
                fails.append(f"{v.name}: {np.hypot(x[0], x[3]):.0f} m from the mission origin")
        pos = np.array([v.state(1.0, src)[[0, 3, 6]] for v in self.fleet])
        for a in range(len(pos)):
            for b in range(a + 1, len(pos)):
                if np.linalg.norm(pos[a] - pos[b]) < 0.5:
                    fails.append(
                        f"{self.fleet[a].name} and {self.fleet[b].name} are "
                        f"{np.linalg.norm(pos[a] - pos[b]):.2f} m apart on the ground"
                    )
        if fails:
            raise GcsError("preflight failed:\n  " + "\n  ".join(fails))

    POSITION_PROGRESS_S = 5.0
    """How often the preflight says which vehicles it still waits a position from, s."""

    async def _position_progress(self, deadline: float) -> None:
        """Every :attr:`POSITION_PROGRESS_S`, name the vehicles still without a position."""
        start = time.monotonic()
        while True:
            await asyncio.sleep(self.POSITION_PROGRESS_S)
            waiting = [v for v in self.fleet if v.try_state(1.0, self.opt.position_source) is None]
            if not waiting:
                return
            texts = [t.text for v in waiting for t in list(v.telemetry.status_texts)[-1:]]
            self.status.message(
                f"gcs: waiting for a position (EKF) from {len(waiting)} of {len(self.fleet)} vehicles: "
                + ", ".join(v.name for v in waiting)
                + f" ({time.monotonic() - start:.0f} s of at most {deadline - start:.0f} s)"
                + (f"; last said: {texts[-1]}" if texts else "")
            )

    async def _wait_position(self, v: FleetVehicle, deadline: float) -> None:
        """Wait until ``v`` has a valid position in the mission frame (monotonic
        ``deadline``, s), asking again for its GPS_GLOBAL_ORIGIN every second."""
        src = self.opt.position_source
        asked = time.monotonic()
        while v.try_state(1.0, src) is None:
            if time.monotonic() > deadline:
                raise GcsError(
                    f"preflight: {v.name} has no valid position in the mission frame "
                    f"(source {src}) after {self.opt.position_timeout_s:g} s "
                    "(gcs fly --position-timeout S waits longer)" + self._said(v, 0.0)
                )
            if src == "local" and v.telemetry.gps_origin is None and time.monotonic() - asked > 1.0:
                asked = time.monotonic()  # the one-shot answer may have been lost: ask again
                await self._request_once(v, "GPS_GLOBAL_ORIGIN")
            await self._abortable(asyncio.sleep(0.1), "wait")

    def _said(self, v: FleetVehicle, since: float) -> str:
        """The vehicle's warnings and errors (STATUSTEXT) since monotonic ``since`` (0: its
        last one), as a suffix for a message; empty if it said nothing."""
        texts = (
            v.telemetry.status_texts_since(since, max_severity=mavlink.MAV_SEVERITY_WARNING)
            if since
            else list(v.telemetry.status_texts)[-1:]
        )
        return ("; the vehicle says: " + " / ".join(dict.fromkeys(t.text for t in texts))) if texts else ""

    STATUSTEXT_WAIT_S = 0.3
    """How long a refused command waits for the vehicle's reason (STATUSTEXT), s."""

    async def _command(self, v: FleetVehicle, spec: Any, what: str) -> None:
        """Send one command to ``v``; a refusal or timeout raises :class:`GcsError`
        naming the vehicle, with the reason the autopilot gave in STATUSTEXT."""
        sent = time.monotonic() - 0.05  # a reason can come just before the ACK
        try:
            await v.profile.send(spec, v.link, v.sysid)
        except CommandError as err:
            await asyncio.sleep(self.STATUSTEXT_WAIT_S)
            raise GcsError(f"{what}: {err}{self._said(v, sent)}") from None

    async def _arm_vehicle(self, v: FleetVehicle) -> None:
        """The profile's pre-arm mode (ArduPilot: GUIDED, which the takeoff needs), then arm."""
        mode = v.profile.pre_arm_mode()
        if mode is not None:
            await self._command(v, mode, f"{v.name}: mode before arming")
        await self._command(v, v.profile.arm(), f"{v.name}: arm")
        v.armed_by_station = True

    async def _arm_and_takeoff(self) -> None:
        self.phase = "arm"
        await self._abortable(self._each_vehicle(self._arm_vehicle, "arm"), "arm")
        self.phase = "takeoff"
        targets, alts = [], []
        for v in self.fleet:
            home_z = v.state(1.0, self.opt.position_source)[6]
            alts.append(
                max(float(self._solved_plan.ref[0, v.index, 6]) - home_z, self.mission.spec.failsafe.takeoff_alt_m)
            )
            targets.append(home_z + alts[-1])

        async def take_off(v: FleetVehicle) -> None:
            gp = v.telemetry.global_position
            home_amsl = gp.alt_m - gp.relative_alt_m if gp is not None else None
            await self._command(v, v.profile.takeoff(alts[v.index], home_amsl), f"{v.name}: takeoff")

        await self._abortable(self._each_vehicle(take_off, "takeoff"), "takeoff")
        deadline = time.monotonic() + self.opt.takeoff_timeout_s
        while True:
            xs = [v.try_state(1.0, self.opt.position_source) for v in self.fleet]
            if all(
                x is not None and abs(x[6] - z) < 0.1 and abs(x[7]) < 0.15 for x, z in zip(xs, targets, strict=True)
            ):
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
        await self._abortable(
            asyncio.gather(*(v.profile.send(v.profile.offboard_mode(), v.link, v.sysid) for v in self.fleet)),
            "offboard",
        )
        deadline = time.monotonic() + 10.0  # HEARTBEAT is 1 Hz: several may be lost on a poor link
        while not all(v.telemetry.heartbeat and v.profile.is_offboard(v.telemetry.heartbeat) for v in self.fleet):
            if time.monotonic() > deadline:
                raise GcsError("handover: not every vehicle reports the offboard mode")
            await self._abortable(asyncio.sleep(0.02), "wait")

    STALE_DECAY_S = 1.0
    """Time constant, s, with which a stale vehicle's last deviation from its desired
    state fades to zero in the team state the laws see."""
    STALE_EVENT_EVERY_S = 10.0
    """At most one ``vehicle-stale`` event per vehicle in this time, s (the summary counts them all)."""

    def _measure(self, now: float | None = None, k: int = 0) -> np.ndarray:
        """The team state (N, 10) at monotonic time ``now`` (default: as last measured)
        for mission tick ``k``.

        A vehicle without a position fresher than ``failsafe.stale_after_s`` (lost, or
        silent for a moment) is not carried forward from its old sample (over a
        second that drove its neighbours' commands to the clip). The laws see it at
        its desired state of tick ``k`` plus its last measured deviation, which fades
        with :attr:`STALE_DECAY_S`: no step in its neighbours' commands, no growing
        extrapolation, and after a few seconds no influence at all. It is flagged
        :attr:`FleetVehicle.stale` until it is heard again."""
        x = np.empty((len(self.fleet), 10))
        stale_s = self.mission.spec.failsafe.stale_after_s
        src = self.opt.position_source
        bias_tau = self.mission.spec.controller.velocity_bias_tau_s
        t = time.monotonic() if now is None else now
        plan = self._solved_plan
        ref = plan.ref[min(k, plan.n_ticks)]
        for v in self.fleet:
            xi = None
            if not v.lost and v.position_age(t, src) <= stale_s:
                if now is None:
                    xi = v.try_state(stale_s, src)
                else:
                    u_last = self._u_last[v.index] if self._u_last is not None else None
                    xi = v.state_now(now, u_last, stale_s, src, self.delay_aware)
            if xi is not None:
                if v.stale:
                    log.info("%s: position received again", v.name)
                    v.restart_velocity_window()
                if bias_tau > 0 and now is not None:
                    xi = v.unbiased_velocity(xi, now, bias_tau)
                v.stale = False
                v.last_deviation, v.last_fresh = xi - ref[v.index], t
                x[v.index] = xi
                continue
            if not v.stale and self._streaming == "mission":
                v.stale_periods += 1
                if t - v.last_stale_event > self.STALE_EVENT_EVERY_S:  # a flapping link: one event, then counts
                    v.last_stale_event = t
                    self.event(
                        "vehicle-stale",
                        f"{v.name}: no position for over {stale_s:g} s; the others see "
                        f"it on its slot plus its last deviation, fading in {self.STALE_DECAY_S:g} s "
                        f"(stale {v.stale_periods} time(s) so far)",
                        v.index + 1,
                    )
            v.stale = True
            fade = math.exp(-max(t - v.last_fresh, 0.0) / self.STALE_DECAY_S) if v.last_fresh else 0.0
            dev = v.last_deviation if v.last_deviation is not None else 0.0
            x[v.index] = ref[v.index] + fade * dev
        return x

    def _ahead(self, x: np.ndarray, due: float, k: int) -> np.ndarray:
        """The team state of tick ``k`` (measured at station time ``due``) predicted
        :attr:`lead_ticks` ahead, when the commands sent now take effect; a stale
        vehicle keeps its deviation from its desired state."""
        plan = self._solved_plan
        lead, h = self.lead_ticks, plan.h
        ref = plan.ref
        out = np.empty_like(x)
        for v in self.fleet:
            i = v.index
            out[i] = (ref[k + lead, i] + (x[i] - ref[k, i])) if v.stale else v.ahead(x[i], lead, h, due)
        return out

    async def _mission(self) -> None:
        self.phase = "mission"
        ctl, plan = self._flight_controller, self._solved_plan
        x0 = self._measure()
        if ctl.open_loop:
            self._log_tick(tick_records.START_NAME, 0, x0, x0, np.zeros((len(self.fleet), 4)))
        await asyncio.to_thread(ctl.start, x0)
        self.record = FlightRecord.empty(plan, len(self.fleet))
        with self._shared.lock:
            self._shared.tick, self._shared.x = 0, x0
        self._t0 = unix_now()
        self._mono0 = 0.0  # set by the first mission tick
        self._tick = 0
        self._streaming = "mission"
        if ctl.strategy == "semi-open":
            self.planner = PlannerWorker(
                ctl,
                self._snapshot,
                lambda: self._tick + self.lead_ticks,
                plan.h,
                on_event=self._on_replan,
                on_fault=self._on_fault,
                fail_after=self.opt.planner_fault_after,
                fail_always=self.opt.planner_fault_always,
            )
            self.planner.start()
        self.event(
            "handover",
            f"formation controller in command ({ctl.strategy}, Ts {self.Ts:g} s"
            + (
                ", measurements from their vehicle time where the link delay is significant"
                if self.delay_aware
                else ", measurements from their arrival"
            )
            + ")",
        )
        await self._abortable(self._mission_done.wait(), "mission")

    def _snapshot(self) -> tuple[int, np.ndarray]:
        with self._shared.lock:
            x = self._shared.x
            if x is None:
                raise RuntimeError("no team state yet: the mission's start shares it")
            return self._shared.tick, x.copy()

    def _on_replan(self, ev: ReplanEvent) -> None:
        if ev.late:
            log.info("late re-plan: switch tick %d, compute %.1f ms", ev.switch_tick, ev.compute_s * 1e3)

    def _on_fault(self, fault: PlannerFault) -> None:
        loop = self._streamer_loop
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
            except Exception as err:  # noqa: BLE001 - a crash in the controller: fail safe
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
        ctl, plan = self._flight_controller, self._solved_plan
        if not self._mono0:
            self._mono0 = now
            self._t0 = unix_of(now)  # Unix time of tick 0
        k = int(round((now - self._mono0) / plan.h))
        k = max(k, self._tick)
        lead = self.lead_ticks
        if k + lead >= plan.n_ticks:
            return True
        self._tick = k
        due = self._mono0 + k * plan.h  # the tick's scheduled time, station monotonic s
        self._lateness.append(now - due)
        self._tick_due = due
        self._check_links()
        x = self._measure(due, k)
        x_law = self._ahead(x, due, k) if lead else x
        tau = self.mission.spec.controller.disturbance_tau_s
        u_eq: np.ndarray | None = None
        if tau > 0:  # offset-free: the laws act about each vehicle's disturbed equilibrium
            for v in self.fleet:
                if not v.stale:
                    v.estimate_disturbance(x[v.index], due, tau)
            x_eq, u_eq = (np.stack(e) for e in zip(*(v.equilibrium() for v in self.fleet), strict=True))
            x_law = x_law - x_eq
        with self._shared.lock:
            self._shared.tick, self._shared.x = k + lead, x_law
        if not ctl.covers(k + lead):
            raise RuntimeError(f"the plan in force ended at tick {k + lead}")
        u = ctl.command(k + lead, x_law)
        if u_eq is not None:
            u = u + u_eq
        for v in self.fleet:
            if v.landing:
                continue
            v.send_input(u[v.index], plan.h, x[v.index, 8], batch)
        self._u_last = u
        self._log_tick(tick_records.TICK_NAME, k, x, x_law, u)
        self._flight_record.store(k, x, u, [v.lost or v.stale for v in self.fleet])
        return False

    def _log_tick(self, name: str, k: int, x: np.ndarray, x_law: np.ndarray, u: np.ndarray) -> None:
        """Log what the laws were given at tick ``k`` (:mod:`gcs.mavlink.tick_records`),
        before the tick's commands."""
        if self._tlog is None:
            return
        flags = [
            tick_records.FLAG_STALE * v.stale + tick_records.FLAG_LOST * v.lost + tick_records.FLAG_LANDING * v.landing
            for v in self.fleet
        ]
        now = unix_now()
        packets = tick_records.encode(self._tick_mav, name, k, x, x_law, u, flags, self.lead_ticks)
        self._tlog.write_many([(pk, now) for pk in packets])

    def _check_links(self) -> None:
        fs = self.mission.spec.failsafe
        now = time.monotonic()
        for v in self.fleet:
            age = v.telemetry.last_heard_age()
            hb = v.telemetry.heartbeat
            if not v.lost and not v.landing and hb is not None and hb.armed:
                self._watch_mode(v, hb, now)
            if not v.lost and hb is not None and not hb.armed:  # rebooted or disarmed in flight
                v.lost = v.landing = True
                self.event("vehicle-reset", f"{v.name} reports disarmed in flight (rebooted?)", v.index + 1)
                if fs.on_link_loss == "hold":
                    self.abort(f"{v.name} disarmed in flight; team holds")
            elif not v.lost and age > fs.link_timeout_s:
                v.lost = True
                self.event("link-lost", f"{v.name} silent for {age:.1f} s (limit {fs.link_timeout_s:g} s)", v.index + 1)
                if fs.on_link_loss == "hold":
                    self.abort(f"{v.name} lost; team holds")
            elif v.lost and age < 0.5 and not v.landing:
                v.landing = True
                self.event("link-back", f"{v.name} heard again; landing it", v.index + 1)
                self._spawn(self._land_one(v))

    def _watch_mode(self, v: FleetVehicle, hb: Any, now: float) -> None:
        """A vehicle that left the offboard mode while its link is alive (a setpoint
        timeout, a pilot, its own failsafe) is re-engaged once a second; out of it
        longer than ``failsafe.offboard_regain_s`` the team goes to the failsafe."""
        fs = self.mission.spec.failsafe
        if v.profile.is_offboard(hb):
            if v.out_of_offboard_since is not None:
                gap = now - v.out_of_offboard_since
                v.out_of_offboard_s = max(v.out_of_offboard_s, gap)
                self.event(
                    "offboard-regained", f"{v.name} back in {v.profile.mode_name(hb)} after {gap:.2f} s", v.index + 1
                )
                v.out_of_offboard_since = None
            return
        if v.out_of_offboard_since is None:
            v.out_of_offboard_since = now
            self.event(
                "offboard-lost",
                f"{v.name} left offboard control: now {v.profile.mode_name(hb)}; "
                f"re-engaging (at most {fs.offboard_regain_s:g} s)",
                v.index + 1,
            )
        gap = now - v.out_of_offboard_since
        v.out_of_offboard_s = max(v.out_of_offboard_s, gap)
        if gap > fs.offboard_regain_s:
            self.abort(
                f"{v.name} out of offboard control for {gap:.1f} s "
                f"(limit failsafe.offboard_regain_s = {fs.offboard_regain_s:g} s)"
            )
        elif now - v.regain_sent >= 1.0:
            v.regain_sent = now
            self._spawn(self._regain(v))

    async def _regain(self, v: FleetVehicle) -> None:
        try:
            await v.profile.send(v.profile.offboard_mode(), v.link, v.sysid)
        except CommandError as err:
            log.info("re-engaging %s: %s", v.name, err)

    async def _land_one(self, v: FleetVehicle) -> None:
        try:
            await v.profile.send(v.profile.land(), v.link, v.sysid)
        except CommandError as err:
            self.event("land-failed", str(err), v.index + 1)

    async def _finish(self) -> None:
        self.phase = "hold"
        self._streaming = "off"
        self._stop_planner()
        flying = self._flying()
        if not self.opt.land:
            await asyncio.gather(*(self._hold_then_land(v, land=False) for v in flying))
            self.status.message("gcs: mission complete; vehicles holding (--no-land)")
            return
        self.phase = "land"
        await asyncio.gather(*(self._hold_then_land(v) for v in flying))
        await self._wait_landed(flying)

    def _flying(self) -> list[FleetVehicle]:
        """The vehicles the failsafe acts on: armed (by the station, or reporting armed)
        and reachable. A lost vehicle is left to its own failsafe (commands to it would
        only delay the others); one that never armed is not touched."""
        out = []
        for v in self.fleet:
            hb = v.telemetry.heartbeat
            if v.chosen_profile is None or not (v.armed_by_station or (hb is not None and hb.armed)):
                continue
            if v.lost:
                self.event(
                    "left-to-own-failsafe", f"{v.name} is lost: no command sent, its own failsafe acts", v.index + 1
                )
                continue
            out.append(v)
        return out

    async def _hold_then_land(self, v: FleetVehicle, land: bool = True) -> None:
        """Hold, then (``land``) land ``v`` on its own: no vehicle waits for another's
        answers. A refused hold goes straight to land; a failure is an event. A vehicle
        already landing (sent LAND when its link came back) is left to land."""
        if v.landing:
            return
        for spec, what in ((v.profile.hold_mode(), "hold"), (v.profile.land(), "land"))[: 2 if land else 1]:
            try:
                await self._command(v, spec, f"{v.name}: {what}")
            except GcsError as err:
                self.event(f"{what}-failed", str(err), v.index + 1)
        v.landing = v.landing or land

    async def _wait_landed(self, vehicles: list[FleetVehicle]) -> None:
        """Wait until every one of ``vehicles`` is disarmed on the ground (HEARTBEAT not
        armed; EXTENDED_SYS_STATE on ground where the vehicle sends it), or lost."""
        deadline = time.monotonic() + self.opt.land_timeout_s
        while time.monotonic() < deadline:
            done = []
            for v in vehicles:
                hb, es = v.telemetry.heartbeat, v.telemetry.extended_sys_state
                on_ground = es is None or es.landed_state == _LANDED
                done.append(v.lost or (hb is not None and not hb.armed and on_ground))
            if all(done):
                lost = [v.name for v in self.fleet if v.lost]
                self.event(
                    "landed",
                    "every vehicle landed and disarmed" + (f" (not counting lost {', '.join(lost)})" if lost else ""),
                )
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
        if self._hold_only:
            self.event("failsafe", f"{reason}: every vehicle holds until land-all, Ctrl-C or SIGTERM")
        else:
            self.event("failsafe", f"{reason}: every vehicle holds, then lands")
        self._abort = asyncio.Event()  # the failsafe itself must not be aborted
        flying = self._flying()
        if not flying:
            return
        if self._hold_only:  # an operator's hold-all: any abort (land-all, a signal) lands
            await asyncio.gather(*(self._hold_then_land(v, land=False) for v in flying))
            self.phase = "operator-hold"
            told = asyncio.ensure_future(self._abort.wait())
            while not told.done():
                self._show(None)
                await asyncio.wait([told], timeout=0.5)
            self.phase = "failsafe"
            self.event("failsafe", f"{self._abort_reason}: every vehicle lands")
        await asyncio.gather(*(self._hold_then_land(v) for v in flying))
        await self._wait_landed(flying)

    def operator_command(self, command: str, who: str) -> str:
        """Hold-all or land-all from an operator (the web view): the failsafe path of
        Ctrl-C (:meth:`abort`, then :meth:`safe_state`). ``"land"``: every vehicle holds,
        then lands. ``"hold"``: every vehicle holds and stays until a land-all, Ctrl-C or
        SIGTERM (before takeoff, and once the mission is over, it lands as ``"land"``).
        ``who`` names the operator in the events. Returns what was done."""
        if command not in ("hold", "land"):
            raise ValueError(f"command must be 'hold' or 'land', got {command!r}")
        self.event("operator", f"{command}-all from {who}")
        if self.phase in ("hold", "land") and self._streaming == "off" and not self._abort.is_set():
            return f"the mission is over and the team is already in {self.phase}: nothing changed"
        if self.phase == "operator-hold" and command == "hold":
            return "the team already holds"
        if self.phase == "failsafe":
            return "the team is already in the failsafe (hold, then land)"
        self._hold_only = command == "hold" and self.phase in ("arm", "takeoff", "handover", "mission")
        self.abort(f"{who}: {command} all")
        return "every vehicle holds" + ("" if self._hold_only else ", then lands")

    def _show(self, tatd: float | None) -> None:
        lines = []
        for v in self.fleet:
            err = None
            if self.record is not None and self._tick < len(self.record.x):
                e = (
                    self.record.x[self._tick, v.index, [0, 3, 6]]
                    - self._solved_plan.ref[self._tick, v.index, [0, 3, 6]]
                )
                err = float(np.linalg.norm(e)) if np.all(np.isfinite(e)) else None
            lines.append(vehicle_line(v, err))
        self.status.show(self.phase, self.clock(), tatd, lines, time.monotonic(), self.status_warnings())

    def _summary(self, outcome: str, error: BaseException | None) -> dict[str, Any]:
        """Write the summary (and npz); a file that cannot be written is reported, never raised:
        the vehicles are already safe and the flight ends as it would have."""
        if self._t0:  # events before the first mission tick were timed from the flight's start
            for e in self.events:
                e["t_s"] = round(e["unix"] - self._t0, 3)
        sig = signing_section(self)  # one snapshot for the event and the summary (readers still run)
        if sig["enabled"]:
            c = {
                "unsigned_dropped": sig["rejected_unsigned"],
                "bad_signature_dropped": sig["rejected_bad_signature"],
                "unsigned_accepted": sig["accepted_unsigned"],
            }
            self.event("signing", "telemetry dropped: " + ", ".join(f"{k}={n}" for k, n in c.items()))
        self.check_log()
        tlog = self._tlog
        st = tlog.stats if tlog is not None else None
        if tlog is not None and st is not None and st.errors:
            self.status.message(
                f"gcs: warning: {tlog.path} lost {st.errors} records "
                f"({'still failing' if self.log_degraded else 'resumed'}; last error {st.last_error}); "
                f"{st.records} records written are intact"
            )
        try:
            summary = write_summary(self, outcome, error, sig)
        except OSError as err:
            self.event(
                "summary-failed",
                f"summary.json cannot be written in {self.opt.out_dir}: "
                f"{err.strerror or err} (errno {err.errno}); no half file left",
            )
            from .summary import _figures

            summary = {
                "outcome": outcome,
                "figures": _figures(self),
                "command_ticks": {},
                "replans": [],
                "replan_compute_ms_max": None,
                "tlog": str(self.opt.out_dir / "flight.tlog"),
            }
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
