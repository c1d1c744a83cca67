"""The station's flight: plan, connect, preflight, arm, take off, hand over to the
formation controller, fly the mission, hold, land -- with the failsafes around all of it.

Each phase hands the next what it made (:mod:`gcs.station.phases`): the plan
(:class:`FlightPlan`, before any vehicle is touched), the connected fleet
(:class:`ConnectedFleet`), the armed flight (:class:`ArmedFlight`), from which the
command tick loop is made (:class:`gcs.station.ticks.TickLoop`). Runs in one asyncio
loop: the links deliver telemetry into it, the tick loop sends SET_ATTITUDE_TARGET at
the command rate, and (semi-open loop) the planner worker thread re-predicts every Ts.
Whatever goes wrong -- Ctrl-C, SIGTERM, a silent vehicle, an exception anywhere -- ends
in :meth:`Station.safe_state`: every vehicle holds, then lands. The summary is written
from the flight's report (:meth:`Station.report`, :mod:`gcs.station.summary`).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import GcsError
from ..mavlink.clock import UNIX_MINUS_MONOTONIC_S
from ..mavlink.geodesy import MissionOrigin
from ..mavlink.link import Link, SendSequence
from ..mavlink.router import Router
from ..mavlink.tlog import TlogWriter
from ..mission import Mission
from ..planning import build_plan, check_min_height
from ..strategy import Plan
from .connect import open_fleet, timesync
from .controller import FlightController
from .fleet import FleetVehicle
from .journal import FlightJournal
from .landing import flying, hold_then_land, wait_landed
from .loghealth import LogHealth
from .options import FlightOptions
from .phases import ArmedFlight, ConnectedFleet, FlightPlan
from .preflight import connect_vehicle, preflight
from .record import FlightRecord
from .report import FlightReport, signing_section, vehicle_report
from .status import Clock, StatusBoard, vehicle_line
from .steps import AbortSignal, FlightAborted, command, each_vehicle
from .summary import short_summary, write_summary
from .ticks import TickLoop

__all__ = ["FlightAborted", "FlightOptions", "Station"]

log = logging.getLogger("gcs.station")


@dataclass
class _Reached:
    """How far the flight got: what the failsafe, the summary, the closing and the
    read-only views act on, in whichever phase the flight is (each None until its phase
    made it; the phases themselves are handed what they need)."""

    log: LogHealth | None = None
    """The .tlog and its health (opened by :meth:`Station.fly` before anything else)."""
    fleet: ConnectedFleet | None = None
    """The links and vehicles (the connect phase)."""
    ticks: TickLoop | None = None
    """The command tick loop (the hand-over)."""


class Station:
    """Flies one mission with the vehicles it names (or the dry run's mocks)."""

    def __init__(self, mission: Mission, options: FlightOptions, status: StatusBoard | None = None) -> None:
        self.mission = mission
        self.opt = options
        self.status = status or StatusBoard()
        c = mission.spec.controller
        self.strategy = options.strategy or c.strategy
        self.Ts = options.Ts if options.Ts is not None else c.Ts
        """The semi-open period, s."""
        self.delay_aware = options.delay_aware if options.delay_aware is not None else c.delay_aware
        o = mission.spec.origin
        self.origin = MissionOrigin(o.lat, o.lon, o.alt)
        self.router = Router(origin=self.origin)
        self.journal = FlightJournal(self.status)
        """The flight's phase, clocks and events."""
        self.mono_minus_unix_s = -UNIX_MINUS_MONOTONIC_S
        """Station monotonic clock minus Unix time, s (TIMESYNC ts1 values are monotonic ns)."""
        self._planned: FlightPlan | None = None
        """:meth:`make_plan`'s result (:meth:`fly` makes it when it was not made before)."""
        self._reached = _Reached()
        self._abort = AbortSignal()
        self._hold_only = False  # an operator's hold-all: the failsafe holds until told to land
        self._connections: tuple[str, ...] | None = options.connections
        self._sequence = SendSequence()
        """The station's packet sequence, one for all its links (:class:`SendSequence`)."""
        self._tasks: list[asyncio.Future[None]] = []
        """The flight's background tasks (log watch, TIMESYNC), cancelled at its end."""

    # -- read-only views (the web view, the benchmarks, the tests) ----------------------

    @property
    def phase(self) -> str:
        """The flight's phase (connect, preflight, arm, takeoff, handover, mission, hold,
        land, failsafe, operator-hold)."""
        return self.journal.phase

    @property
    def events(self) -> list[dict[str, Any]]:
        """The flight's events so far (:meth:`event`)."""
        return self.journal.events

    @property
    def plan(self) -> Plan | None:
        """The solved plan (None before :meth:`make_plan`)."""
        return self._planned.plan if self._planned is not None else None

    @property
    def controller(self) -> FlightController | None:
        """The formation controller (None before :meth:`make_plan`)."""
        return self._planned.controller if self._planned is not None else None

    @property
    def fleet(self) -> list[FleetVehicle]:
        """The vehicles (empty before the links are open)."""
        return self._reached.fleet.vehicles if self._reached.fleet is not None else []

    @property
    def links(self) -> dict[str, Link]:
        """The open links by connection string (empty before the connect phase)."""
        return self._reached.fleet.links if self._reached.fleet is not None else {}

    @property
    def record(self) -> FlightRecord | None:
        """The mission's per-tick record (None before the mission starts)."""
        return self._reached.ticks.record if self._reached.ticks is not None else None

    @property
    def tick(self) -> int:
        """The mission tick the streamer is at (0 before the hand-over)."""
        return self._reached.ticks.tick if self._reached.ticks is not None else 0

    @property
    def mission_start_unix(self) -> float | None:
        """Unix time of the first mission tick, s (None before it)."""
        return self.journal.mission_start or None

    @property
    def mission_monotonic0(self) -> float | None:
        """Station monotonic time of mission tick 0, s, while the mission streams (else None)."""
        return self._reached.ticks.mission_monotonic0 if self._reached.ticks is not None else None

    @property
    def tlog(self) -> TlogWriter | None:
        """The flight's .tlog writer (None before :meth:`fly` opens it)."""
        return self._reached.log.tlog if self._reached.log is not None else None

    @property
    def tick_lateness(self) -> list[float]:
        """Per mission tick: streamer wake minus scheduled time, s."""
        return self._reached.ticks.tick_lateness if self._reached.ticks is not None else []

    @property
    def sent_lateness(self) -> list[float]:
        """Per mission tick: its last command sent minus scheduled time, s."""
        return self._reached.ticks.sent_lateness if self._reached.ticks is not None else []

    @property
    def signing_guards(self) -> list[Any]:
        """The links' signing guards (empty when the mission does not sign)."""
        return self._reached.fleet.signing if self._reached.fleet is not None else []

    def clock(self) -> Clock:
        """The flight clock (from :meth:`fly`'s start) and the mission time (from the
        first formation-control tick), s."""
        plan = self.plan
        return self.journal.clock(float(plan.t[-1]) if plan is not None else None)

    def status_warnings(self) -> list[str]:
        """Standing warnings for the status line (the .tlog's health)."""
        return self._reached.log.warnings() if self._reached.log is not None else []

    # -- events and abort ---------------------------------------------------------------

    def event(self, kind: str, detail: str, vehicle: int | None = None) -> None:
        """Record a failsafe or flight event and show it, once (:meth:`FlightJournal.event`):
        ``t_s`` mission time, s (negative before the first mission tick), ``flight_s``
        the flight clock, s; ``vehicle`` the drone's number (1-based), None for the team."""
        self.journal.event(kind, detail, vehicle)

    def abort(self, reason: str) -> None:
        """Ask the flight to end in the failsafe (from the event loop's thread)."""
        self._abort.request(reason)

    # -- the flight ---------------------------------------------------------------------

    def make_plan(self) -> FlightPlan:
        """Solve the mission's game and check its sampled closed loop, before any vehicle
        is touched; the plan is kept for :meth:`fly` and returned.

        Raises :class:`gcs.errors.PlanError` for a plan that must not fly.
        """
        t0 = time.perf_counter()
        plan = build_plan(self.mission, self.strategy)
        check_min_height(self.mission, plan)
        c = self.mission.spec.controller
        controller = FlightController(
            plan,
            self.strategy,
            round(self.Ts / plan.h),
            c.predictor_knows_protection,
            blend_ticks=round(c.switch_blend_s / plan.h),
        )
        lead_ticks = int(round(float(np.median(self.mission.vehicle_delays())) / plan.h))
        note = f"solved {plan.n_ticks} ticks in {time.perf_counter() - t0:.2f} s; sampled closed loop stable" + (
            f"; commands lead by {lead_ticks} ticks (vehicle dead time)" if lead_ticks else ""
        )
        self._planned = FlightPlan(plan, controller, lead_ticks, note)
        return self._planned

    async def fly(self, connections: tuple[str, ...] | None = None) -> dict[str, Any]:
        """Fly the mission; return the summary. Always leaves the vehicles safe.

        The plan is made first (see :meth:`make_plan`): a plan that must not fly is
        refused before the station connects to any vehicle. ``connections`` replaces
        the vehicles' connection strings (the dry run's mocks).
        """
        if connections is not None:
            self._connections = tuple(connections)
        planned = self._planned if self._planned is not None else await asyncio.to_thread(self.make_plan)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.abort, f"signal {signal.Signals(sig).name}")
            except (NotImplementedError, RuntimeError):
                pass
        try:
            self.opt.out_dir.mkdir(parents=True, exist_ok=True)
            tlog = TlogWriter(
                self.opt.out_dir / "flight.tlog", truncate=self.opt.overwrite, exclusive=not self.opt.overwrite
            )
        except OSError as err:  # nothing has been touched yet: refuse to fly without a log
            raise GcsError(
                f"cannot open the flight log in {self.opt.out_dir}: {err.strerror or err}; not flying without a log"
            ) from None
        health = self._reached.log = LogHealth(tlog, self.journal)
        outcome = "completed"
        error: BaseException | None = None
        self.journal.start()
        self.event("plan", planned.note)
        if self.mission.spec.signing is None:
            self.event(
                "unsigned",
                "MAVLink signing is off: anyone who reaches a vehicle's link can command it "
                "and, speaking first, impersonate it (README: Signing)",
            )
        self._tasks.append(asyncio.ensure_future(health.watch()))
        # What exists now (the imported modules, the plan, its law: ~150 000 objects) lives as
        # long as the flight: frozen, the collector's full passes during the flight traverse only
        # what the flight allocates, instead of stalling the event loop for 0.1-0.4 s each.
        gc.freeze()
        try:
            fleet = await self._connect(tlog)
            await self._preflight(fleet)
            armed = await self._arm_and_takeoff(fleet, planned)
            ticks = await self._handover(armed, tlog)
            await self._mission(armed, ticks)
            await self._finish(fleet)
        except FlightAborted as err:
            outcome, error = "aborted", err
        except (Exception, asyncio.CancelledError) as err:  # noqa: BLE001 - any failure lands the team
            outcome, error = "failed", err
            self.event("error", f"{type(err).__name__}: {err}")
        finally:
            try:
                if outcome != "completed":
                    await self.safe_state(str(error) if error else "unknown")
                summary = self._summary(health, outcome, error)
            finally:
                await self._close()
                gc.unfreeze()
        if outcome != "completed":
            raise FlightAborted(f"flight {outcome}: {error}; summary in {self.opt.out_dir}") from error
        return summary

    def check_log(self) -> None:
        """Report a change of the .tlog's health now (:meth:`LogHealth.check`; also done
        every :attr:`LogHealth.WATCH_S` while flying)."""
        if self._reached.log is not None:
            self._reached.log.check()

    async def _connect(self, tlog: TlogWriter) -> ConnectedFleet:
        """Open the links and wait for every vehicle's HEARTBEAT (all at once)."""
        self.journal.phase = "connect"
        conns = self._connections or tuple(v.connection for v in self.mission.vehicles())
        fleet = await open_fleet(self.mission, conns, self.router, tlog, self._sequence, self.journal)
        self._reached.fleet = fleet
        self.router.start()
        self._tasks.append(asyncio.ensure_future(timesync(fleet.vehicles)))
        self.status.message(f"gcs: waiting for {len(fleet.vehicles)} vehicles' heartbeats")
        await each_vehicle(fleet.vehicles, lambda v: connect_vehicle(v, self.mission, self.opt, self._abort), "connect")
        return fleet

    async def _preflight(self, fleet: ConnectedFleet) -> None:
        """Every vehicle's position, then the checks (:func:`gcs.station.preflight.preflight`)."""
        self.journal.phase = "preflight"
        await preflight(fleet.vehicles, self.mission, self.opt, self._abort, self.status)

    async def _arm_vehicle(self, v: FleetVehicle) -> None:
        """The profile's pre-arm mode (ArduPilot: GUIDED, which the takeoff needs), then arm."""
        mode = v.profile.pre_arm_mode()
        if mode is not None:
            await command(v, mode, f"{v.name}: mode before arming")
        await command(v, v.profile.arm(), f"{v.name}: arm")
        v.armed_by_station = True

    async def _arm_and_takeoff(self, fleet: ConnectedFleet, planned: FlightPlan) -> ArmedFlight:
        """Arm every vehicle, take each off to its first desired altitude (at least
        ``failsafe.takeoff_alt_m`` above its home) and wait until all are there."""
        self.journal.phase = "arm"
        vehicles = fleet.vehicles
        await self._abort.guard(each_vehicle(vehicles, self._arm_vehicle, "arm"), "arm")
        self.journal.phase = "takeoff"
        src = self.opt.position_source
        targets, alts = [], []
        for v in vehicles:
            home_z = v.state(1.0, src)[6]
            alts.append(max(float(planned.plan.ref[0, v.index, 6]) - home_z, self.mission.spec.failsafe.takeoff_alt_m))
            targets.append(home_z + alts[-1])

        async def take_off(v: FleetVehicle) -> None:
            gp = v.telemetry.global_position
            home_amsl = gp.alt_m - gp.relative_alt_m if gp is not None else None
            await command(v, v.profile.takeoff(alts[v.index], home_amsl), f"{v.name}: takeoff")

        await self._abort.guard(each_vehicle(vehicles, take_off, "takeoff"), "takeoff")
        deadline = time.monotonic() + self.opt.takeoff_timeout_s
        while True:
            xs = [v.try_state(1.0, src) for v in vehicles]
            if all(
                x is not None and abs(x[6] - z) < 0.1 and abs(x[7]) < 0.15 for x, z in zip(xs, targets, strict=True)
            ):
                break
            if time.monotonic() > deadline:
                raise GcsError(f"takeoff: not every vehicle reached its altitude in {self.opt.takeoff_timeout_s:g} s")
            self._show(None)
            await self._abort.guard(asyncio.sleep(0.1), "wait")
        return ArmedFlight(fleet, planned)

    async def _handover(self, armed: ArmedFlight, tlog: TlogWriter) -> TickLoop:
        """Stream level setpoints, then switch every vehicle to its offboard mode; the
        tick loop that streams them is returned."""
        self.journal.phase = "handover"
        ticks = TickLoop(
            armed,
            self.mission,
            self.opt,
            self.delay_aware,
            tlog,
            self.journal,
            abort=self.abort,
            aborted=self._abort.is_set,
            show=self._show,
        )
        self._reached.ticks = ticks
        ticks.start()
        vehicles = armed.vehicles
        lead = max(v.profile.setpoints.lead_time_s for v in vehicles)
        await self._abort.guard(asyncio.sleep(lead + 0.3), "lead-in")
        await self._abort.guard(
            asyncio.gather(*(v.profile.send(v.profile.offboard_mode(), v.link, v.sysid) for v in vehicles)),
            "offboard",
        )
        deadline = time.monotonic() + 10.0  # HEARTBEAT is 1 Hz: several may be lost on a poor link
        while not all(v.telemetry.heartbeat and v.profile.is_offboard(v.telemetry.heartbeat) for v in vehicles):
            if time.monotonic() > deadline:
                raise GcsError("handover: not every vehicle reports the offboard mode")
            await self._abort.guard(asyncio.sleep(0.02), "wait")
        return ticks

    async def _mission(self, armed: ArmedFlight, ticks: TickLoop) -> None:
        """Start the formation controller from the measured team and fly the plan to its end."""
        self.journal.phase = "mission"
        ctl = armed.planned.controller
        x0 = ticks.measure()
        if ctl.open_loop:
            ticks.log_start(x0)
        await asyncio.to_thread(ctl.start, x0)
        ticks.begin_mission(x0)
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
        await self._abort.guard(ticks.wait_done(), "mission")

    async def _finish(self, fleet: ConnectedFleet) -> None:
        """The mission is over: every vehicle holds, then (unless ``--no-land``) lands."""
        self.journal.phase = "hold"
        self._stop_ticks()
        up = flying(fleet.vehicles, self.journal)
        if not self.opt.land:
            await asyncio.gather(*(hold_then_land(v, self.journal, land=False) for v in up))
            self.status.message("gcs: mission complete; vehicles holding (--no-land)")
            return
        self.journal.phase = "land"
        await asyncio.gather(*(hold_then_land(v, self.journal) for v in up))
        await self._wait_landed(up)

    def _stop_ticks(self) -> None:
        """Stop the setpoints and the planner worker (nothing before the hand-over)."""
        if self._reached.ticks is not None:
            self._reached.ticks.stop()

    async def _wait_landed(self, vehicles: list[FleetVehicle]) -> None:
        await wait_landed(vehicles, self.fleet, self.opt.land_timeout_s, self.journal, lambda: self._show(None))

    async def safe_state(self, reason: str) -> None:
        """Every vehicle holds, then lands. Safe to call from any phase."""
        self.journal.phase = "failsafe"
        self._stop_ticks()
        if self._hold_only:
            self.event("failsafe", f"{reason}: every vehicle holds until land-all, Ctrl-C or SIGTERM")
        else:
            self.event("failsafe", f"{reason}: every vehicle holds, then lands")
        self._abort.rearm()  # the failsafe itself must not be aborted
        up = flying(self.fleet, self.journal)
        if not up:
            return
        if self._hold_only:  # an operator's hold-all: any abort (land-all, a signal) lands
            await asyncio.gather(*(hold_then_land(v, self.journal, land=False) for v in up))
            self.journal.phase = "operator-hold"
            told = asyncio.ensure_future(self._abort.wait())
            while not told.done():
                self._show(None)
                await asyncio.wait([told], timeout=0.5)
            self.journal.phase = "failsafe"
            self.event("failsafe", f"{self._abort.reason}: every vehicle lands")
        await asyncio.gather(*(hold_then_land(v, self.journal) for v in up))
        await self._wait_landed(up)

    def operator_command(self, command: str, who: str) -> str:
        """Hold-all or land-all from an operator (the web view): the failsafe path of
        Ctrl-C (:meth:`abort`, then :meth:`safe_state`). ``"land"``: every vehicle holds,
        then lands. ``"hold"``: every vehicle holds and stays until a land-all, Ctrl-C or
        SIGTERM (before takeoff, and once the mission is over, it lands as ``"land"``).
        ``who`` names the operator in the events. Returns what was done."""
        if command not in ("hold", "land"):
            raise ValueError(f"command must be 'hold' or 'land', got {command!r}")
        self.event("operator", f"{command}-all from {who}")
        phase = self.phase
        streaming = self._reached.ticks is not None and self._reached.ticks.streaming
        if phase in ("hold", "land") and not streaming and not self._abort.is_set():
            return f"the mission is over and the team is already in {phase}: nothing changed"
        if phase == "operator-hold" and command == "hold":
            return "the team already holds"
        if phase == "failsafe":
            return "the team is already in the failsafe (hold, then land)"
        self._hold_only = command == "hold" and phase in ("arm", "takeoff", "handover", "mission")
        self.abort(f"{who}: {command} all")
        return "every vehicle holds" + ("" if self._hold_only else ", then lands")

    def _show(self, tatd: float | None) -> None:
        """Redraw the status: per vehicle its line and its distance from its desired
        position now, m; ``tatd`` the team's TATD so far, m."""
        lines = []
        rec, k, plan = self.record, self.tick, self.plan
        for v in self.fleet:
            err = None
            if rec is not None and plan is not None and k < len(rec.x):
                e = rec.x[k, v.index, [0, 3, 6]] - plan.ref[k, v.index, [0, 3, 6]]
                err = float(np.linalg.norm(e)) if np.all(np.isfinite(e)) else None
            lines.append(vehicle_line(v, err))
        self.status.show(self.phase, self.clock(), tatd, lines, time.monotonic(), self.status_warnings())

    # -- the end ------------------------------------------------------------------------

    def report(self, health: LogHealth, signing: dict[str, Any]) -> FlightReport:
        """The flight's report now, for the summary: plain values, with the .tlog's
        ``health`` and the ``signing`` section as snapshotted."""
        ticks = self._reached.ticks
        return FlightReport(
            mission=self.mission,
            out_dir=self.opt.out_dir,
            position_source=self.opt.position_source,
            strategy=self.strategy,
            Ts=self.Ts,
            delay_aware=self.delay_aware,
            mono_minus_unix_s=self.mono_minus_unix_s,
            mission_start_unix=self.mission_start_unix,
            record=self.record,
            replans=tuple(self._planned.controller.events) if self._planned is not None else (),
            vehicles=tuple(vehicle_report(v) for v in self.fleet),
            tick_lateness_s=np.array(ticks.tick_lateness if ticks is not None else []),
            sent_lateness_s=np.array(ticks.sent_lateness if ticks is not None else []),
            events=self.events,
            unknown_sysids=self.router.unknown_sysids(),
            signing=signing,
            senders={url: link.senders.snapshot() for url, link in self.links.items()},
            tlog=health.report(),
        )

    def _summary(self, health: LogHealth, outcome: str, error: BaseException | None) -> dict[str, Any]:
        """Write the summary (and npz); a file that cannot be written is reported, never raised:
        the vehicles are already safe and the flight ends as it would have."""
        self.journal.rebase_on_mission()  # events before the first mission tick were timed from the flight's start
        # one snapshot for the event and the summary (the readers still run)
        sig = signing_section(self.mission.spec.signing, self.signing_guards, self.links)
        if sig["enabled"]:
            c = {
                "unsigned_dropped": sig["rejected_unsigned"],
                "bad_signature_dropped": sig["rejected_bad_signature"],
                "unsigned_accepted": sig["accepted_unsigned"],
            }
            self.event("signing", "telemetry dropped: " + ", ".join(f"{k}={n}" for k, n in c.items()))
        health.check()
        st = health.tlog.stats
        if st.errors:
            self.status.message(
                f"gcs: warning: {health.tlog.path} lost {st.errors} records "
                f"({'still failing' if health.degraded else 'resumed'}; last error {st.last_error}); "
                f"{st.records} records written are intact"
            )
        report = self.report(health, sig)
        try:
            summary = write_summary(report, outcome, error)
        except OSError as err:
            self.event(
                "summary-failed",
                f"summary.json cannot be written in {self.opt.out_dir}: "
                f"{err.strerror or err} (errno {err.errno}); no half file left",
            )
            summary = short_summary(report, outcome)
        for name, state in summary.get("files", {}).items():
            if state != "written":
                self.event("file-failed", f"{name} {state}")
        return summary

    async def _close(self) -> None:
        """Stop everything the flight started and close its links and its .tlog."""
        for t in self._tasks:
            t.cancel()
        if self._reached.ticks is not None:
            self._reached.ticks.cancel()
        try:
            await self.router.stop()
        except Exception:  # closing must not mask the flight's own outcome
            log.exception("router stop failed")
        for link in self.links.values():
            link.close()
        if self._reached.log is not None:
            self._reached.log.tlog.close()
