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
from .mission import Mission, Strategy as StrategyName
from .model import AXES, VehicleModel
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


class UnstableLoopError(PlanError):
    """The sampled closed loop is unstable on some axes (a :class:`PlanError`)."""

    def __init__(self, message: str, rho: dict[str, float]) -> None:
        super().__init__(message)
        self.rho = dict(rho)
        """Largest |eigenvalue| per checked axis."""
        self.unstable_axes = tuple(a for a, r in rho.items() if r >= 1.0)
        """The axes whose spectral radius is >= 1, in the order x, y, z, heading."""


def check_sampled_stability(law: TeamLaw, plant: DiscretePlant, design: str,
                            axes: tuple[str, ...] = AXES) -> None:
    """Raise :class:`UnstableLoopError` if the sampled closed loop is unstable on any of ``axes``.

    Checked at the start, a quarter and the middle of the horizon (where the
    time-varying gain is close to its steady state). ``axes`` other than all of them
    is for analysis only (e.g. one axis of a plan refused for another): the station
    and the simulator always check every axis.
    """
    n = law.n_ticks
    ticks = sorted({0, n // 4, n // 2})
    rho = {a: r for a, r in closed_loop_spectral_radius(law, plant, ticks).items() if a in axes}
    bad = {a: r for a, r in rho.items() if r >= 1.0}
    if bad:
        worst = max(bad, key=bad.get)
        raise UnstableLoopError(
            f"the sampled closed loop is unstable at {1 / plant.h:g} Hz with design={design}: "
            f"spectral radius {bad[worst]:.3g} >= 1 on axis {worst} "
            f"(all axes: {', '.join(f'{a} {r:.3g}' for a, r in rho.items())}). "
            "Use controller.design: sampled, raise controller.command_rate_hz, or raise team.R.",
            rho,
        )


def build_plan(
    mission: Mission,
    strategy: StrategyName | None = None,
    design: Design | None = None,
    rate_hz: float | None = None,
    check_axes: tuple[str, ...] = AXES,
) -> Plan:
    """Solve the mission's game on its command grid and check the result is flyable
    (``check_axes``: see :func:`check_sampled_stability`; keep all for anything that flies)."""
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
                     mission.input_bounds(), rate_hz, GAME_OF_STRATEGY[strategy], design, check_axes)


def plan_team(
    team: Team,
    models: list[VehicleModel],
    path: CentralPath,
    heading_rad: float,
    bounds: InputBounds,
    rate_hz: float,
    game: Game = "pareto",
    design: Design = "sampled",
    check_axes: tuple[str, ...] = AXES,
) -> Plan:
    """The plan of a team on a path, without a mission file (studies of any size).

    Desired states on the command grid at ``rate_hz`` (heading in rad from east), the
    game's law, the exact discrete plant, the stability check and the fast predictor.
    """
    t = command_grid(path.duration, rate_hz)
    formation = formation_reference(path, team.offsets, heading_rad, t)
    h = 1.0 / rate_hz
    if game in ("nash", "open-nash") and design == "sampled":
        design = "continuous"  # the Nash games are solved in continuous time only
    law = solve_game(team, models, formation, h, game=game, design=design)
    plant = DiscretePlant.build(models, h)
    check_sampled_stability(law, plant, design, check_axes)
    return Plan(law=law, plant=plant, bounds=bounds, t=t, formation=formation, predictor=Predictor(law, plant, bounds))


def make_strategy(
    plan: Plan, strategy: StrategyName, Ts: float, knows_protection: bool = True
) -> Strategy:
    """The strategy object of a name; ``Ts`` in s is the semi-open period."""
    if strategy == "semi-open":
        return SemiOpenLoop(plan, max(int(round(Ts / plan.h)), 1), knows_protection)
    if strategy == "open":
        return OpenLoop(plan, knows_protection)
    return ClosedLoop(plan)


