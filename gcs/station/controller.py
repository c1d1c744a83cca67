"""The formation controller at flight time: the plan, the strategy's current
prediction, and the atomic switch to a new one. No I/O; thread-safe.

The streamer calls :meth:`FlightController.command` every command tick; the
planner worker calls :meth:`FlightController.replan` every Ts from its own thread
(semi-open loop, docs/method.md §4). A re-plan starts from the measured state advanced to
the switch tick with the commands the current plan sends meanwhile.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..mission import STRATEGIES, Strategy as StrategyName
from ..strategy import Plan, Prediction, predict
from ..types import FloatArray


@dataclass(frozen=True)
class ReplanEvent:
    """One semi-open re-plan."""

    measured_tick: int
    """Tick of the measurement the plan starts from."""
    switch_tick: int
    """First tick the new plan commands."""
    compute_s: float
    """Wall time the prediction took, s."""
    late: bool
    """The plan was ready only after its switch tick had begun."""


class FlightController:
    """Commands for every tick from the plan under one strategy.

    ``strategy`` is "closed" (the law on the measured state each tick), "open"
    (one prediction from the first measurement) or "semi-open" (a new prediction
    every ``period_ticks``); nash, open-nash and lqr plans run closed loop.

    A semi-open prediction covers ``window_periods`` periods (default 3), not the
    whole remaining mission: only its first period is ever flown while the worker
    is healthy, the rest is the reserve that keeps the vehicles commanded through a
    failed re-plan; if re-plans keep failing the plan runs out and the station fails
    safe. (Predicting a 10-minute mission to its end at every re-plan costs seconds
    and starves the event loop.)

    ``blend_ticks`` > 0 makes each switch bumpless: over the first ``blend_ticks`` ticks
    of a new prediction the command moves linearly from the old prediction's to the
    new one's, ``u = (1 - w) u_old + w u_new`` with ``w = (k - k0 + 1) / (blend_ticks + 1)``.
    A model that differs from the vehicle lets the old prediction drift from the
    truth, and the new one then starts with the whole correction at once (on
    ArduPilot SITL with a guessed model: pitch to the clip for about 140 ms). Both
    commands are protected and the protection's bounds are a box, so their blend is
    inside it too.
    """

    def __init__(
        self,
        plan: Plan,
        strategy: StrategyName,
        period_ticks: int,
        knows_protection: bool = True,
        window_periods: int = 3,
        blend_ticks: int = 0,
    ) -> None:
        self.plan = plan
        self.strategy = STRATEGIES[strategy].loop
        """The strategy's loop (:data:`gcs.mission.STRATEGIES`): the games other than
        the cooperative one run closed loop."""
        self.period_ticks = max(int(period_ticks), 1)
        self.window_ticks = self.period_ticks * max(int(window_periods), 1)
        """Ticks each semi-open prediction covers."""
        self.knows_protection = knows_protection
        self._lock = threading.Lock()
        self._prediction: Prediction | None = None
        self._pending: Prediction | None = None
        self._previous: Prediction | None = None
        self.blend_ticks = max(int(blend_ticks), 0)
        """Ticks over which a switch moves from the old prediction's commands to the new one's."""
        self.events: list[ReplanEvent] = []
        """Re-plans so far."""

    @property
    def open_loop(self) -> bool:
        """Whether commands come from predictions (open or semi-open loop)."""
        return self.strategy != "closed"

    @property
    def prediction(self) -> Prediction | None:
        """The prediction in force (the last one made, once its switch tick has come)."""
        with self._lock:
            return self._prediction

    @property
    def pending(self) -> Prediction | None:
        """The prediction made by the last re-plan, waiting for its switch tick (None if none)."""
        with self._lock:
            return self._pending

    def discard_pending(self) -> None:
        """Drop a re-plan's prediction that has not taken over yet (the one in force stays)."""
        with self._lock:
            self._pending = None

    def in_force(self, k: int) -> Prediction | None:
        """The prediction for tick k; a pending one takes over at its first tick (atomic switch)."""
        with self._lock:
            if self._pending is not None and k >= self._pending.k0:
                self._previous, self._prediction, self._pending = self._prediction, self._pending, None
            return self._prediction

    def start(self, x0: FloatArray) -> None:
        """Make the first prediction from the hand-over state x0 (N, 10) at tick 0."""
        if self.open_loop:
            self._install(predict(self.plan, 0, x0, self._horizon(0), self.knows_protection))

    def _horizon(self, k0: int) -> int:
        """Ticks to predict from k0: to the end for the open loop, a window for the semi-open loop."""
        remaining = max(self.plan.n_ticks - k0, 1)
        return remaining if self.strategy == "open" else min(remaining, self.window_ticks)

    def _install(self, pred: Prediction, pending: bool = False) -> None:
        with self._lock:
            if pending:
                self._pending = pred
            else:
                self._prediction, self._pending = pred, None

    def command(self, k: int, x_measured: FloatArray) -> FloatArray:
        """The protected command (N, 4) for tick k."""
        if not self.open_loop:
            return self.plan.command(k, x_measured)
        pred = self.in_force(k)
        if pred is None:
            raise RuntimeError("open-loop controller used before start()")
        u = pred.command(k)
        prev = self._previous
        if prev is not None and pred.k0 <= k < pred.k0 + self.blend_ticks and prev.covers(k):
            w = (k - pred.k0 + 1) / (self.blend_ticks + 1)
            u = (1.0 - w) * prev.command(k) + w * u
        return u

    def covers(self, k: int) -> bool:
        """Whether the current plan has a command for tick k (it always does in closed loop)."""
        if not self.open_loop:
            return True
        pred = self.in_force(k)
        return pred is not None and k < pred.k0 + len(pred.u)

    def replan(
        self, measured_tick: int, x_measured: FloatArray, switch_tick: int, now_tick: Callable[[], int]
    ) -> ReplanEvent:
        """Predict from a measurement and switch to the new plan at ``switch_tick``.

        The measured state is advanced from ``measured_tick`` to ``switch_tick``
        through the plant with the commands of the plan in force, then predicted to
        the end of the mission. ``now_tick`` tells the current tick, to flag a late plan.
        """
        t0 = time.perf_counter()
        with self._lock:
            old = self._pending or self._prediction
        x = np.array(x_measured, dtype=float)
        for k in range(measured_tick, switch_tick):
            u = old.command(k) if old is not None else self.plan.command(k, x)
            x = self.plan.plant.step(x, u)
        new = predict(self.plan, switch_tick, x, self._horizon(switch_tick), self.knows_protection)
        late = now_tick() >= switch_tick
        self._install(new, pending=True)
        ev = ReplanEvent(measured_tick, switch_tick, time.perf_counter() - t0, late)
        self.events.append(ev)
        return ev
