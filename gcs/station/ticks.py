"""The command tick loop of a flight: from the hand-over to the end of the plan, at the
command rate, measure the team, run the formation controller, send the commands, log.

:class:`TickLoop` is made from the :class:`gcs.station.phases.ArmedFlight` when the
hand-over begins. It streams level setpoints (:meth:`TickLoop.start`) while the
vehicles switch to their offboard mode, then, from :meth:`TickLoop.begin_mission`, one
mission tick per command period (:meth:`TickLoop.mission_tick`, steps in
docs/architecture.md), with the semi-open planner worker re-predicting in its thread.
Times are station monotonic seconds unless named ``unix``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..mavlink import tick_records
from ..mavlink.clock import unix_now, unix_of
from ..mavlink.link import LinkConfig, SendBatch, mavlink
from ..mavlink.tlog import TlogWriter
from ..mission import Mission
from .controller import ReplanEvent
from .fleet import CommandQueue, FleetVehicle, advance_team, send_inputs, send_levels
from .journal import FlightJournal
from .options import FlightOptions
from .phases import ArmedFlight
from .planner import PlannerFault, PlannerWorker
from .record import FlightRecord
from .watch import LinkWatch

log = logging.getLogger("gcs.station")

STALE_DECAY_S = 1.0
"""Time constant, s, with which a stale vehicle's last deviation from its desired
state fades to zero in the team state the laws see."""
STALE_EVENT_EVERY_S = 10.0
"""At most one ``vehicle-stale`` event per vehicle in this time, s (the summary counts them all)."""


@dataclass
class _Shared:
    """State shared between the streamer (event loop) and the planner worker thread."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    tick: int = 0
    x: np.ndarray | None = None


class TickLoop:
    """Streams the commands of an armed flight: level setpoints, then the mission's.

    ``abort(reason)`` asks the flight to end in the failsafe and ``aborted()`` says
    whether it was; ``show(tatd_m)`` refreshes the status (every
    ``options.status_every_s``). The loop is made in the running event loop."""

    def __init__(
        self,
        flight: ArmedFlight,
        mission: Mission,
        options: FlightOptions,
        delay_aware: bool,
        tlog: TlogWriter,
        journal: FlightJournal,
        abort: Callable[[str], None],
        aborted: Callable[[], bool],
        show: Callable[[float | None], None],
    ) -> None:
        self.flight = flight
        self._vehicles = flight.vehicles
        self._plan = flight.planned.plan
        self._controller = flight.planned.controller
        self.lead_ticks = flight.planned.lead_ticks
        """Ticks the commands lead the clock (:attr:`gcs.station.phases.FlightPlan.lead_ticks`)."""
        self._mission = mission
        self._opt = options
        self._delay_aware = delay_aware
        self._tlog = tlog
        self._journal = journal
        self._abort = abort
        self._aborted = aborted
        self._show = show
        self._watch = LinkWatch(self._vehicles, mission.spec.failsafe, journal, abort)
        self._loop = asyncio.get_running_loop()
        """The event loop the streamer runs in (the planner's faults are reported into it)."""
        self._mode = "off"  # off | level | mission
        self._tick = 0
        self._mono0 = 0.0
        """Station monotonic time of mission tick 0, s (0 before the first mission tick)."""
        self._lateness: list[float] = []
        self._sent_lateness: list[float] = []
        self._tick_due: float | None = None
        """Scheduled time of the tick being sent, s (None between ticks)."""
        self._u_last: np.ndarray | None = None
        """The commands of the last mission tick (N, 4) (None before it)."""
        self._shared = _Shared()
        self._record = FlightRecord.empty(self._plan, len(self._vehicles))
        self._started = False
        self._done = asyncio.Event()
        self._task: asyncio.Future[None] | None = None
        self._planner: PlannerWorker | None = None
        self._tick_mav = mavlink.MAVLink(
            None, srcSystem=LinkConfig().source_system, srcComponent=tick_records.TICK_COMPONENT
        )
        """Encoder of the tick records (:mod:`gcs.mavlink.tick_records`), logged and never sent."""

    # -- read-only views ---------------------------------------------------------------

    @property
    def tick(self) -> int:
        """The mission tick the streamer is at (0 before the first)."""
        return self._tick

    @property
    def streaming(self) -> bool:
        """Setpoints are being sent (level or mission)."""
        return self._mode != "off"

    @property
    def record(self) -> FlightRecord | None:
        """The mission's per-tick record (None before :meth:`begin_mission`)."""
        return self._record if self._started else None

    @property
    def mission_monotonic0(self) -> float | None:
        """Station monotonic time of mission tick 0, s, while the mission streams (else None)."""
        return self._mono0 or None if self._mode == "mission" else None

    @property
    def tick_lateness(self) -> list[float]:
        """Per mission tick: streamer wake minus scheduled time, s."""
        return self._lateness

    @property
    def sent_lateness(self) -> list[float]:
        """Per mission tick: its last command sent minus scheduled time, s."""
        return self._sent_lateness

    # -- the loop's life ---------------------------------------------------------------

    def start(self) -> None:
        """Start streaming level setpoints (holding each vehicle's yaw) at the command rate."""
        self._mode = "level"
        self._task = asyncio.ensure_future(self.run())

    def log_start(self, x0: np.ndarray) -> None:
        """Log the open-loop start record: the team state ``x0`` (N, 10) the single
        prediction starts from (:mod:`gcs.mavlink.tick_records`)."""
        self._log_tick(tick_records.START_NAME, 0, x0, x0, np.zeros((len(self._vehicles), 4)))

    def begin_mission(self, x0: np.ndarray) -> None:
        """Switch from level setpoints to the mission's ticks, from the team state ``x0``
        (N, 10) the controller was started with; start the planner worker (semi-open)."""
        self._started = True
        with self._shared.lock:
            self._shared.tick, self._shared.x = 0, x0
        self._journal.mission_start = unix_now()
        self._mono0 = 0.0  # set by the first mission tick
        self._tick = 0
        self._mode = "mission"
        ctl, opt = self._controller, self._opt
        if ctl.strategy == "semi-open":
            self._planner = PlannerWorker(
                ctl,
                self._snapshot,
                lambda: self._tick + self.lead_ticks,
                self._plan.h,
                on_event=self._on_replan,
                on_fault=self._on_fault,
                fail_after=opt.planner_fault_after,
                fail_always=opt.planner_fault_always,
            )
            self._planner.start()

    async def wait_done(self) -> None:
        """Return when the plan's last tick has been sent."""
        await self._done.wait()

    def stop(self) -> None:
        """Stop sending setpoints (the streamer returns at its next wake) and the planner
        worker (joined, at most 5 s)."""
        self._mode = "off"
        if self._planner is not None:
            self._planner.stop()
            self._planner.join(timeout=5.0)

    def cancel(self) -> None:
        """Stop at once: the streamer task is cancelled (the flight is closing)."""
        self._mode = "off"
        task = self._task
        if task is not None and not task.done():
            task.cancel()

    # -- the streamer ------------------------------------------------------------------

    async def run(self) -> None:
        """Send setpoints at the command rate until the mission ends, :meth:`stop`, or the
        flight aborts."""
        h = 1.0 / self._mission.spec.controller.command_rate_hz
        next_t = time.monotonic()
        last_status = 0.0
        while not self._aborted():
            now = time.monotonic()
            # always yield: a streamer behind schedule must still let the telemetry in
            await asyncio.sleep(max(0.0, next_t - now))
            now = time.monotonic()
            try:
                # the tick's commands go out together: one tlog write, then the sends (at
                # 100 x 10 Hz, sends in slices of 10 with the loop let in between spread a
                # tick's commands over 56-64 ms at the median and lost OFFBOARD in a flight)
                with SendBatch() as batch:
                    if self._mode == "level":
                        yaws = []
                        for v in self._vehicles:
                            att = v.telemetry.attitude
                            yaws.append(math.pi / 2 - att.yaw if att is not None else v.yaw_demand)
                        send_levels(self._vehicles, yaws, batch)
                    elif self._mode == "mission":
                        if self.mission_tick(now, batch):
                            self._done.set()
                            return
                    else:
                        return
                due, self._tick_due = self._tick_due, None
                if due is not None:  # when the tick's last command went out
                    self._sent_lateness.append(time.monotonic() - due)
            except Exception as err:  # noqa: BLE001 - a crash in the controller: fail safe
                self._journal.event("controller-crash", f"{type(err).__name__}: {err}")
                self._abort(f"controller crash: {err}")
                return
            if now - last_status >= self._opt.status_every_s:
                last_status = now
                rec = self.record
                self._show(rec.tatd_so_far(self._tick) if rec is not None else None)
            if self._mode == "mission" and self._mono0:
                # the mission's own grid from its first tick on: the lead-in's grid has another
                # phase (its anchor is the wake time of the first mission tick), which made
                # every later tick up to h/2 late (or early) for the whole flight
                next_t = self._mono0 + (self._tick + 1) * h
            else:
                next_t += h
                if next_t < time.monotonic() - 5 * h:  # fell far behind: resynchronize
                    next_t = time.monotonic()

    def mission_tick(self, now: float, batch: CommandQueue | None = None) -> bool:
        """One command tick of the mission at station monotonic time ``now``, s, its
        commands queued in ``batch`` (sent now without one); True when the plan is over."""
        ctl, plan = self._controller, self._plan
        if not self._mono0:
            self._mono0 = now
            self._journal.mission_start = unix_of(now)  # Unix time of tick 0
        k = int(round((now - self._mono0) / plan.h))
        k = max(k, self._tick)
        lead = self.lead_ticks
        if k + lead >= plan.n_ticks:
            return True
        self._tick = k
        due = self._mono0 + k * plan.h  # the tick's scheduled time, station monotonic s
        self._lateness.append(now - due)
        self._tick_due = due
        self._watch.check()
        x = self.measure(due, k)
        x_law = self._ahead(x, due, k) if lead else x
        tau = self._mission.spec.controller.disturbance_tau_s
        u_eq: np.ndarray | None = None
        if tau > 0:  # offset-free: the laws act about each vehicle's disturbed equilibrium
            for v in self._vehicles:
                if not v.stale:
                    v.estimate_disturbance(x[v.index], due, tau)
            x_eq, u_eq = (np.stack(e) for e in zip(*(v.equilibrium() for v in self._vehicles), strict=True))
            x_law = x_law - x_eq
        with self._shared.lock:
            self._shared.tick, self._shared.x = k + lead, x_law
        if not ctl.covers(k + lead):
            raise RuntimeError(f"the plan in force ended at tick {k + lead}")
        u = ctl.command(k + lead, x_law)
        if u_eq is not None:
            u = u + u_eq
        flying = [v for v in self._vehicles if not v.landing]
        if flying:  # one pass for the team: build, protect, check, pack (fleet.send_inputs)
            rows = [v.index for v in flying]
            send_inputs(flying, u[rows], plan.h, x[rows, 8], batch)
        self._u_last = u
        self._log_tick(tick_records.TICK_NAME, k, x, x_law, u)
        self._record.store(k, x, u, [v.lost or v.stale for v in self._vehicles])
        return False

    def measure(self, now: float | None = None, k: int = 0) -> np.ndarray:
        """The team state (N, 10) at station monotonic time ``now``, s (default: as last
        measured) for mission tick ``k``.

        A vehicle without a position fresher than ``failsafe.stale_after_s`` (lost, or
        silent for a moment) is not carried forward from its old sample (over a
        second that drove its neighbours' commands to the clip). The laws see it at
        its desired state of tick ``k`` plus its last measured deviation, which fades
        with :data:`STALE_DECAY_S`: no step in its neighbours' commands, no growing
        extrapolation, and after a few seconds no influence at all. It is flagged
        :attr:`FleetVehicle.stale` until it is heard again."""
        x = np.empty((len(self._vehicles), 10))
        stale_s = self._mission.spec.failsafe.stale_after_s
        src = self._opt.position_source
        bias_tau = self._mission.spec.controller.velocity_bias_tau_s
        t = time.monotonic() if now is None else now
        plan = self._plan
        ref = plan.ref[min(k, plan.n_ticks)]
        got: dict[int, np.ndarray] = {}
        pending: list[tuple[FleetVehicle, tuple[np.ndarray, float, float]]] = []
        for v in self._vehicles:  # the samples; the exact advances below, for the team at once
            if not v.lost and v.position_age(t, src) <= stale_s:
                xs: np.ndarray | tuple[np.ndarray, float, float] | None
                if now is None:
                    xs = v.try_state(stale_s, src)
                else:
                    u_last = self._u_last[v.index] if self._u_last is not None else None
                    xs = v.sample_now(now, u_last, stale_s, src, self._delay_aware)
                if isinstance(xs, tuple):
                    pending.append((v, xs))
                elif xs is not None:
                    got[v.index] = xs
        if pending and now is not None:
            adv = advance_team(
                [v for v, _ in pending],
                np.stack([p[0] for _, p in pending]),
                [p[1] for _, p in pending],
                now,
                [p[2] for _, p in pending],
            )
            for r, (v, _) in enumerate(pending):
                got[v.index] = adv[r]
        for v in self._vehicles:
            xi = got.get(v.index)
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
            if not v.stale and self._mode == "mission":
                v.stale_periods += 1
                if t - v.last_stale_event > STALE_EVENT_EVERY_S:  # a flapping link: one event, then counts
                    v.last_stale_event = t
                    self._journal.event(
                        "vehicle-stale",
                        f"{v.name}: no position for over {stale_s:g} s; the others see "
                        f"it on its slot plus its last deviation, fading in {STALE_DECAY_S:g} s "
                        f"(stale {v.stale_periods} time(s) so far)",
                        v.index + 1,
                    )
            v.stale = True
            fade = math.exp(-max(t - v.last_fresh, 0.0) / STALE_DECAY_S) if v.last_fresh else 0.0
            dev = v.last_deviation if v.last_deviation is not None else 0.0
            x[v.index] = ref[v.index] + fade * dev
        return x

    def _ahead(self, x: np.ndarray, due: float, k: int) -> np.ndarray:
        """The team state of tick ``k`` (measured at station time ``due``, s) predicted
        :attr:`lead_ticks` ahead, when the commands sent now take effect; a stale
        vehicle keeps its deviation from its desired state."""
        plan = self._plan
        lead, h = self.lead_ticks, plan.h
        ref = plan.ref
        out = np.empty_like(x)
        for v in self._vehicles:
            i = v.index
            out[i] = (ref[k + lead, i] + (x[i] - ref[k, i])) if v.stale else v.ahead(x[i], lead, h, due)
        return out

    def _log_tick(self, name: str, k: int, x: np.ndarray, x_law: np.ndarray, u: np.ndarray) -> None:
        """Log what the laws were given at tick ``k`` (:mod:`gcs.mavlink.tick_records`),
        before the tick's commands."""
        flags = [
            tick_records.FLAG_STALE * v.stale + tick_records.FLAG_LOST * v.lost + tick_records.FLAG_LANDING * v.landing
            for v in self._vehicles
        ]
        now = unix_now()
        packets = tick_records.encode(self._tick_mav, name, k, x, x_law, u, flags, self.lead_ticks)
        self._tlog.write_many([(pk, now) for pk in packets])

    # -- the planner worker's side -----------------------------------------------------

    def _snapshot(self) -> tuple[int, np.ndarray]:
        """The latest (tick, team state) the laws acted on, for the planner thread."""
        with self._shared.lock:
            x = self._shared.x
            if x is None:
                raise RuntimeError("no team state yet: the mission's start shares it")
            return self._shared.tick, x.copy()

    def _on_replan(self, ev: ReplanEvent) -> None:
        """A re-plan done (planner thread): a late one is logged."""
        if ev.late:
            log.info("late re-plan: switch tick %d, compute %.1f ms", ev.switch_tick, ev.compute_s * 1e3)

    def _on_fault(self, fault: PlannerFault) -> None:
        """A re-plan failed (planner thread): an event, in the loop; the plan in force stays."""
        self._loop.call_soon_threadsafe(
            self._journal.event, "planner-fault", f"{fault.message}; keeping the current plan"
        )
