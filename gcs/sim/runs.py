"""One offline run of a mission: plan, strategy, simulation and its figures.

The sim command, the studies and the tuner all go through :func:`run_mission`, so a
figure means the same thing everywhere.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import metrics
from ..games import Design
from ..mission import Mission, Strategy as StrategyName
from ..planning import build_plan, make_strategy
from ..strategy import Plan
from .simulate import PlantKind, SimResult, simulate


@dataclass
class Run:
    """A finished offline run."""

    mission: Mission
    plan: Plan
    result: SimResult
    figures: dict[str, Any]
    """The metrics (see :func:`run_figures`)."""


def initial_states(mission: Mission, plan: Plan) -> np.ndarray:
    """The mission's initial states, or the desired states at t = 0 if it gives none."""
    x0 = mission.initial_states()
    return plan.ref[0].copy() if x0 is None else x0


def run_figures(mission: Mission, result: SimResult, h: float) -> dict[str, Any]:
    """Every metric of docs/method.md §6 for one run, as plain JSON-ready values."""
    team = mission.team()
    t0 = mission.spec.controller.tatd_start_s
    x, xd, t, u = result.x, result.xd, result.t, result.u
    costs = metrics.player_costs(x, xd, u, h, team)
    per_drone = [metrics.tatd(x[:, [i]], xd[:, [i]], t, t0, "xyz") for i in range(team.n)]
    return {
        "tatd_x_m": metrics.tatd(x, xd, t, t0, "x"),
        "tatd_3d_m": metrics.tatd(x, xd, t, t0, "xyz"),
        "tatd_start_s": t0,
        "tatd_3d_per_drone_m": per_drone,
        "formation_deviation_m": metrics.formation_deviation(x, xd, t, t0, team),
        "control_effort": metrics.control_effort(u, h).sum(axis=1).tolist(),
        "saturated_share": metrics.saturation_share(result.saturated).tolist(),
        "team_cost": float(np.dot(team.alpha, costs)),
        "player_costs": costs.tolist(),
        "replans": len(result.replans),
        "final_position_error_m": metrics.position_errors(x[-1:], xd[-1:])[0].tolist(),
    }


def run_mission(
    mission: Mission,
    strategy: StrategyName | None = None,
    *,
    plant: PlantKind = "linear",
    Ts: float | None = None,
    design: Design | None = None,
    rate_hz: float | None = None,
    knows_protection: bool | None = None,
    noise_std: float = 0.0,
    plan: Plan | None = None,
) -> Run:
    """Plan (unless ``plan`` is given) and fly one offline run; ``None`` takes the mission's setting."""
    c = mission.spec.controller
    strategy = strategy or c.strategy
    Ts = c.Ts if Ts is None else Ts
    knows = c.predictor_knows_protection if knows_protection is None else knows_protection
    t_start = time.perf_counter()
    if plan is None:
        plan = build_plan(mission, strategy=strategy, design=design, rate_hz=rate_hz)
    t_plan = time.perf_counter() - t_start
    strat = make_strategy(plan, strategy, Ts, knows)
    t1 = time.perf_counter()
    result = simulate(
        plan, strat, initial_states(mission, plan), plant=plant, models=mission.vehicle_models(), noise_std=noise_std
    )
    figures = run_figures(mission, result, plan.h)
    figures.update(
        {
            "mission": mission.spec.name,
            "strategy": strategy,
            "design": design or c.design,
            "plant": plant,
            "command_rate_hz": 1.0 / plan.h,
            "Ts_s": Ts,
            "predictor_knows_protection": knows,
            "duration_s": float(plan.t[-1]),
            "plan_time_s": t_plan,
            "sim_time_s": time.perf_counter() - t1,
        }
    )
    return Run(mission, plan, result, figures)
