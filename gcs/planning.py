"""From a validated mission to a :class:`gcs.strategy.Plan`: the desired path on the
command grid, the game's law, the exact discrete plant and the protection, plus the
checks that refuse a plan before anything flies (a graph component without the
leader, an unstable sampled closed loop).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import MissionError, PathError, PlanError
from .games import Design, Game, TeamLaw, solve_game
from .mission import Mission, Strategy as StrategyName, run_size_problem
from .model import AXES, POSITION_STATES, VehicleModel
from .path import CentralPath, formation_reference
from .plant import DiscretePlant
from .protection import InputBounds
from .team import Team
from .predictor import Predictor
from .strategy import ClosedLoop, OpenLoop, Plan, SemiOpenLoop, Strategy

GAME_OF_STRATEGY: dict[str, Game] = {
    "closed": "pareto",
    "open": "pareto",
    "semi-open": "pareto",
    "nash": "nash",
    "open-nash": "open-nash",
    "lqr": "lqr",
}
"""Which game each strategy plays; nash, open-nash and lqr run in closed loop."""


def mission_path(mission: Mission) -> CentralPath:
    """The central path of the mission."""
    p = mission.spec.path
    try:
        return CentralPath(np.array(p.waypoints, dtype=float), p.speed, p.r_min, hold_s=p.hold_s)
    except PathError as err:
        raise MissionError(f"{mission.source}: path.waypoints: {err}") from None


def command_grid(duration: float, rate_hz: float) -> np.ndarray:
    """Tick times 0, h, 2h, ... covering ``duration`` s at ``rate_hz``."""
    h = 1.0 / rate_hz
    n = max(int(math.ceil(duration / h - 1e-9)), 1)
    return np.arange(n + 1) * h


def closed_loop_spectral_radius(law: TeamLaw, plant: DiscretePlant, ticks: list[int]) -> dict[str, float]:
    """Largest |eigenvalue| of Ad - Bd K_k per axis over the given ticks.

    Computed per block of the law's basis (a similarity transform of the team's
    closed loop, so the eigenvalues are the same).
    """
    out = {}
    for axis in AXES:
        law_a = law.laws[axis]
        ad, bd = law_a.basis.block_plant(plant.ad[axis], plant.bd[axis])
        out[axis] = max(
            float(np.max(np.abs(np.linalg.eigvals(ad - bd @ law_a.block_gain(k))))) for k in ticks
        )
    return out


def check_sampled_stability(law: TeamLaw, plant: DiscretePlant, design: str) -> None:
    """Raise :class:`PlanError` if the sampled closed loop is unstable on any axis.

    Checked at the start, a quarter and the middle of the horizon (where the
    time-varying gain is close to its steady state).
    """
    n = law.n_ticks
    ticks = sorted({0, n // 4, n // 2})
    rho = closed_loop_spectral_radius(law, plant, ticks)
    bad = {a: r for a, r in rho.items() if r >= 1.0}
    if bad:
        worst = max(bad, key=bad.get)
        raise PlanError(
            f"the sampled closed loop is unstable at {1 / plant.h:g} Hz with design={design}: "
            f"spectral radius {bad[worst]:.3g} >= 1 on axis {worst} "
            f"(all axes: {', '.join(f'{a} {r:.3g}' for a, r in rho.items())}). "
            "Use controller.design: sampled, raise controller.command_rate_hz, or raise team.R."
        )


def build_plan(
    mission: Mission,
    strategy: StrategyName | None = None,
    design: Design | None = None,
    rate_hz: float | None = None,
) -> Plan:
    """Solve the mission's game on its command grid and check the result is flyable."""
    c = mission.spec.controller
    strategy = strategy or c.strategy
    design = design or c.design
    rate_hz = rate_hz or c.command_rate_hz
    team = mission.team()
    orphans = team.components_without_leader()
    if orphans:
        names = "; ".join("drones " + ", ".join(str(i + 1) for i in g) for g in orphans)
        raise PlanError(f"{mission.source}: team.edges: graph components without the leader: {names}")
    return plan_team(team, mission.vehicle_models(), mission_path(mission), math.radians(mission.spec.path.heading_deg),
                     mission.input_bounds(), rate_hz, GAME_OF_STRATEGY[strategy], design)


def plan_team(
    team: Team,
    models: list[VehicleModel],
    path: CentralPath,
    heading_rad: float,
    bounds: InputBounds,
    rate_hz: float,
    game: Game = "pareto",
    design: Design = "sampled",
) -> Plan:
    """The plan of a team on a path, without a mission file (studies of any size).

    Desired states on the command grid at ``rate_hz`` (heading in rad from east), the
    game's law, the exact discrete plant, the stability check and the fast predictor.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise PlanError(f"command rate must be a finite number > 0 Hz, got {rate_hz!r}")
    problem = run_size_problem(team.n, path.duration, rate_hz)
    if problem:  # refused before anything of that size is allocated
        raise PlanError(f"plan too large: {problem}")
    t = command_grid(path.duration, rate_hz)
    formation = formation_reference(path, team.offsets, heading_rad, t)
    h = 1.0 / rate_hz
    if game in ("nash", "open-nash") and design == "sampled":
        design = "continuous"  # the Nash games are solved in continuous time only
    law = solve_game(team, models, formation, h, game=game, design=design)
    plant = DiscretePlant.build(models, h)
    check_sampled_stability(law, plant, design)
    return Plan(law=law, plant=plant, bounds=bounds, t=t, formation=formation, predictor=Predictor(law, plant, bounds))


def check_min_height(mission: Mission, plan: Plan) -> None:
    """Raise :class:`PlanError` if any drone's desired altitude on the plan's grid falls
    below ``failsafe.min_height_m`` above its home (ENU z of ``vehicles[i].home``, 0 when
    not given: on the ground at the origin's altitude).

    A check for flights (``gcs fly`` refuses such a plan before any vehicle is touched);
    offline runs may fly such a path (``missions/paper.yaml`` is the paper's study file,
    whose drone 5 flies below the ground).
    """
    min_h = mission.spec.failsafe.min_height_m
    z = POSITION_STATES[2]
    zc = plan.formation.common[:, z]
    k = int(np.argmin(zc))
    worst = None
    for i, v in enumerate(mission.vehicles()):
        home_z = float(v.home[2]) if v.home is not None else 0.0
        height = float(zc[k] + plan.formation.offsets[i, z]) - home_z
        if height < min_h and (worst is None or height < worst[1]):
            worst = (i, height, home_z)
    if worst is not None:
        i, height, home_z = worst
        raise PlanError(
            f"{mission.source}: failsafe.min_height_m: drone {i + 1}'s desired altitude falls to {height:.3g} m above "
            f"its home at t = {plan.t[k]:.3g} s (path z {zc[k]:.3g} m + team.offsets[{i}] z "
            f"{plan.formation.offsets[i, z]:.3g} m - home z {home_z:.3g} m); the minimum is {min_h:g} m. "
            f"Raise path.waypoints or team.offsets[{i}], or fly it offline with `gcs sim`"
        )


def make_strategy(
    plan: Plan, strategy: StrategyName, Ts: float, knows_protection: bool = True
) -> Strategy:
    """The strategy object of a name; ``Ts`` in s is the semi-open period."""
    if strategy == "semi-open":
        return SemiOpenLoop(plan, max(int(round(Ts / plan.h)), 1), knows_protection)
    if strategy == "open":
        return OpenLoop(plan, knows_protection)
    return ClosedLoop(plan)


