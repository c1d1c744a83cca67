"""The semi-open-loop planner worker: a thread that re-predicts every Ts from the
latest measured team state while the streamer keeps sending (docs/method.md §4)."""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

from ..types import FloatArray
from .controller import FlightController, ReplanEvent

log = logging.getLogger("gcs.planner")


@dataclass(frozen=True)
class PlannerFault:
    """An exception in the worker: the current plan stays in force."""

    tick: int
    """Tick at which it happened."""
    message: str
    """What went wrong."""


class PlannerWorker(threading.Thread):
    """Every ``period_ticks`` ticks, take a snapshot ``(tick, x)`` and re-plan.

    ``snapshot()`` returns the latest measured team state (N, 10) and its tick;
    ``now_tick()`` the tick being sent. The new plan switches ``lead_ticks`` after
    the measurement. Fault injection for tests of the failsafe path: the worker
    raises on its re-plan number ``fail_after`` and, with ``fail_always``, on every
    one after it.
    """

    def __init__(
        self,
        controller: FlightController,
        snapshot: Callable[[], tuple[int, FloatArray]],
        now_tick: Callable[[], int],
        h: float,
        lead_ticks: int = 2,
        on_event: Callable[[ReplanEvent], None] | None = None,
        on_fault: Callable[[PlannerFault], None] | None = None,
        fail_after: int | None = None,
        fail_always: bool = False,
    ) -> None:
        super().__init__(name="gcs-planner", daemon=True)
        self.controller = controller
        self.snapshot = snapshot
        self.now_tick = now_tick
        self.h = h
        self.lead_ticks = max(int(lead_ticks), 1)
        self.on_event = on_event
        self.on_fault = on_fault
        self.fail_after = fail_after
        self.fail_always = fail_always
        self.faults: list[PlannerFault] = []
        self._halt = threading.Event()
        self._count = 0
        self._last_compute_s = 0.0

    def _lead(self) -> int:
        """Ticks between measurement and switch: the minimum, or 1.5x the last compute time."""
        return max(self.lead_ticks, math.ceil(1.5 * self._last_compute_s / self.h) + 1)

    def stop(self) -> None:
        """Ask the thread to end (it finishes the re-plan it is in)."""
        self._halt.set()

    def run(self) -> None:
        period = self.controller.period_ticks
        next_tick = period
        n_ticks = self.controller.plan.n_ticks
        while not self._halt.is_set() and next_tick < n_ticks:
            wait = (next_tick - self.now_tick()) * self.h
            if wait > 0 and self._halt.wait(wait):
                break
            k_meas, x = self.snapshot()
            try:
                self._count += 1
                if self.fail_after is not None and (
                    self._count == self.fail_after or (self.fail_always and self._count > self.fail_after)
                ):
                    raise RuntimeError(f"injected planner fault at re-plan {self._count}")
                ev = self.controller.replan(k_meas, x, k_meas + self._lead(), self.now_tick)
                self._last_compute_s = ev.compute_s
                if self.on_event:
                    self.on_event(ev)
            except Exception as err:  # noqa: BLE001 - the worker must never take the station down
                fault = PlannerFault(self.now_tick(), f"{type(err).__name__}: {err}")
                self.faults.append(fault)
                log.error("planner fault at tick %d: %s; keeping the current plan", fault.tick, fault.message)
                if self.on_fault:
                    self.on_fault(fault)
            next_tick = max(next_tick + period, self.now_tick() + 1)
        log.debug("planner stopped after %d re-plans", self._count)
