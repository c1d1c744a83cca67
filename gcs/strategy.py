"""Strategies of docs/method.md §4: how the game's law turns into commands.

* closed loop -- u_k from the measured state every tick;
* open loop -- u_k from a state predicted from the initial state;
* semi-open loop -- every Ts, re-predict from the measured state.

Inclination protection (:class:`gcs.protection.InputBounds`) is applied to every
command a strategy returns. The predictor either clips its own inputs exactly as
the vehicle will ("knows the protection", the default) or not (the paper's
predictor (10d-f), to show the divergence that causes).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .games import TeamLaw
from .plant import DiscretePlant
from .predictor import Predictor
from .protection import InputBounds
from .reference import FormationReference
from .types import FloatArray


@dataclass(frozen=True)
class Plan:
    """Everything that does not depend on the measured state, computed once per mission."""

    law: TeamLaw
    """The game's affine law on the command grid."""
    plant: DiscretePlant
    """The exact discrete plant at the command period (the predictor's model)."""
    bounds: InputBounds
    """Inclination protection."""
    t: FloatArray
    """Command grid in s from the mission start, (K+1,)."""
    formation: FormationReference
    """Desired states on the grid, compact: the central path's (K+1, 10) plus offsets (N, 10)."""
    predictor: Predictor | None = None
    """The compiled predictor (None: step tick by tick in Python, the reference)."""

    @cached_property
    def ref(self) -> FloatArray:
        """Desired states on the grid, (K+1, N, 10) (built on first use: 164 MB at N = 1000)."""
        return self.formation.dense()

    @property
    def h(self) -> float:
        """Command period in s."""
        return self.plant.h

    @property
    def n_ticks(self) -> int:
        """Number of command ticks in the mission."""
        return len(self.t) - 1

    def command(self, k: int, x: FloatArray) -> FloatArray:
        """The protected closed-loop command at tick k for the team state x (N, 10)."""
        return self.bounds.clip(self.law.inputs(k, x))


@dataclass(frozen=True, eq=False)
class Prediction:
    """An open-loop plan from tick ``k0``: the commands to send and the states they should give."""

    k0: int
    """First tick of the prediction."""
    states: FloatArray | Callable[[], FloatArray]
    """The predicted states (see :attr:`x`), or a function that computes them when first asked."""
    u: FloatArray
    """Protected commands for ticks k0..k0+n-1, (n, N, 4)."""

    @cached_property
    def x(self) -> FloatArray:
        """Predicted states at ticks k0..k0+n, (n+1, N, 10) (mapped from the modes on first use)."""
        return self.states() if callable(self.states) else self.states

    def covers(self, k: int) -> bool:
        """Whether tick k has a command in this prediction."""
        return self.k0 <= k < self.k0 + len(self.u)

    def command(self, k: int) -> FloatArray:
        """The command for tick k (the last one, held, past the end)."""
        return self.u[min(max(k - self.k0, 0), len(self.u) - 1)]


def predict(plan: Plan, k0: int, x0: FloatArray, n_steps: int, knows_protection: bool = True) -> Prediction:
    """Predict the team from state x0 (N, 10) at tick k0 over ``n_steps`` ticks.

    x_hat_{k+1} = Ad x_hat_k + Bd u_hat_k with u_hat_k = sat(u(x_hat_k)) if the
    predictor knows the protection, else the unclipped u(x_hat_k); the commands
    returned are always protected.
    """
    n_steps = max(int(n_steps), 1)
    if plan.predictor is not None:
        states, us = plan.predictor.predict(k0, np.asarray(x0, dtype=float), n_steps, knows_protection)
        return Prediction(k0, states, us)
    xs = np.empty((n_steps + 1,) + x0.shape)
    us = np.empty((n_steps, plan.law.n, 4))
    x = np.array(x0, dtype=float)
    xs[0] = x
    for j in range(n_steps):
        raw = plan.law.inputs(k0 + j, x)
        u = plan.bounds.clip(raw)
        us[j] = u
        x = plan.plant.step(x, u if knows_protection else raw)
        xs[j + 1] = x
    return Prediction(k0, xs, us)


class Strategy(ABC):
    """Base class: ``command(k, x_measured)`` returns the protected command at tick k."""

    name = "strategy"

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.replans: list[int] = []
        """Ticks at which a new prediction was made."""

    @abstractmethod
    def command(self, k: int, x_measured: FloatArray) -> FloatArray:
        """Protected command (N, 4) for tick k."""


class ClosedLoop(Strategy):
    """u_k = sat(law(k, measured state))."""

    name = "closed"

    def command(self, k: int, x_measured: FloatArray) -> FloatArray:
        return self.plan.command(k, x_measured)


class SemiOpenLoop(Strategy):
    """Re-predict from the measured state every ``period_ticks`` ticks.

    ``period_ticks = 1`` is the closed loop; a period beyond the mission is the
    open loop from the first measurement. ``horizon_ticks`` bounds each
    prediction (default: to the next re-plan, which is all the offline simulator
    ever uses; the station predicts to the end of the mission as a fallback).
    """

    name = "semi-open"

    def __init__(
        self,
        plan: Plan,
        period_ticks: int,
        knows_protection: bool = True,
        horizon_ticks: int | None = None,
    ) -> None:
        super().__init__(plan)
        if period_ticks < 1:
            raise ValueError(f"period_ticks must be >= 1, got {period_ticks}")
        self.period_ticks = int(period_ticks)
        self.knows_protection = knows_protection
        self.horizon_ticks = horizon_ticks
        self.prediction: Prediction | None = None

    def _due(self, k: int) -> bool:
        return self.prediction is None or (k - self.prediction.k0) >= self.period_ticks

    def command(self, k: int, x_measured: FloatArray) -> FloatArray:
        pred = self.prediction
        if pred is None or self._due(k):
            remaining = max(self.plan.n_ticks - k, 1)
            n = self.horizon_ticks or min(self.period_ticks, remaining)
            pred = self.prediction = predict(self.plan, k, x_measured, n, self.knows_protection)
            self.replans.append(k)
        return pred.command(k)


class OpenLoop(SemiOpenLoop):
    """One prediction from the first measurement over the whole mission."""

    name = "open"

    def __init__(self, plan: Plan, knows_protection: bool = True) -> None:
        super().__init__(plan, period_ticks=10**12, knows_protection=knows_protection, horizon_ticks=plan.n_ticks)
