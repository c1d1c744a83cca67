"""From a validated mission to a :class:`gcs.strategy.Plan`: the desired path on the
command grid, the game's law, the exact discrete plant and the protection, plus the
checks that refuse a plan before anything flies (a graph component without the
leader, an unstable sampled closed loop).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .errors import MissionError, PathError, PlanError
from .games import Design, Game, TeamLaw, solve_game
from .mission import STRATEGIES, Mission, Strategy as StrategyName, run_size_problem
from .model import AXES, POSITION_STATES, VehicleModel
from .path import CentralPath, formation_reference
from .plant import DiscretePlant
from .predictor import Predictor
from .protection import InputBounds
from .strategy import ClosedLoop, OpenLoop, Plan, SemiOpenLoop, Strategy
from .team import Team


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
    closed loop, so the eigenvalues are the same), each distinct block loop once: a block's
    held gain for all the ticks before its transient, its transient gain at each tick in it.
    """
    out: dict[str, float] = {}
    for axis in AXES:
        law_a = law.laws[axis]
        ad, bd = law_a.basis.block_plant(plant.ad[axis], plant.bd[axis])
        ks = np.clip(np.asarray(ticks, dtype=np.int64), 0, law_a.n_ticks - 1)
        held = law_a.settle > ks.min()  # the blocks whose held gain some tick uses
        loops = [ad[held] - bd[held] @ law_a.G_steady[held]]
        for k in np.unique(ks):
            tail = np.flatnonzero(law_a.settle <= k)
            if tail.size:
                loops.append(ad[tail] - bd[tail] @ law_a.G_tail[law_a.start[tail] + k - law_a.settle[tail]])
        out[axis] = float(np.max(np.abs(np.linalg.eigvals(np.concatenate(loops)))))
    return out


class UnstableLoopError(PlanError):
    """The sampled closed loop is unstable on some axes (a :class:`PlanError`)."""

    def __init__(self, message: str, rho: dict[str, float]) -> None:
        super().__init__(message)
        self.rho = dict(rho)
        """Largest |eigenvalue| per checked axis."""
        self.unstable_axes = tuple(a for a, r in rho.items() if r >= 1.0)
        """The axes whose spectral radius is >= 1, in the order x, y, z, heading."""


def check_sampled_stability(law: TeamLaw, plant: DiscretePlant, design: str, axes: tuple[str, ...] = AXES) -> None:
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
        worst = max(bad, key=bad.__getitem__)
        raise UnstableLoopError(
            f"the sampled closed loop is unstable at {1 / plant.h:g} Hz with design={design}: "
            f"spectral radius {bad[worst]:.3g} >= 1 on axis {worst} "
            f"(all axes: {', '.join(f'{a} {r:.3g}' for a, r in rho.items())}). "
            "Use controller.design: sampled, raise controller.command_rate_hz, or raise team.R.",
            rho,
        )


ROBUST_SLOWER = 0.75
"""Margin of the dead-time check: the attitude and yaw-rate loops this much slower (a x 0.75)."""
ROBUST_EXTRA_DELAY_TICKS = 1
"""Margin of the dead-time check: this many ticks more dead time than the station compensates."""


def delayed_loop_matrix(
    ad: np.ndarray, bd: np.ndarray, ad_true: np.ndarray, bd_true: np.ndarray, K: np.ndarray, lead: int, delay: int
) -> np.ndarray:
    """The closed loop of one block when the station compensates ``lead`` ticks of dead
    time and the vehicle has ``delay``.

    The vehicle: ``x_{k+1} = ad_true x_k + bd_true u_{k-delay}``. The station:
    ``u_k = -K xhat_{k+lead}`` with the state predicted through its model and the
    commands already sent, ``xhat_{k+lead} = ad^lead x_k + sum_{j=1..lead} ad^(j-1) bd u_{k-j}``
    (``FleetVehicle.ahead``). Returned: the matrix of the state
    ``(x_k, u_{k-1}, ..., u_{k-m})``, m = max(lead, delay, 1). With ``lead == delay``
    and the true plant equal to the model its eigenvalues are those of ``ad - bd K``
    and zeros (the prediction is exact)."""
    kx, p = bd.shape
    m = max(lead, delay, 1)
    n = kx + m * p

    def slot(j: int) -> slice:  # column block of u_{k-j}, j = 1..m
        return slice(kx + (j - 1) * p, kx + j * p)

    u_row = np.zeros((p, n))  # u_k as a function of the state
    u_row[:, :kx] = -K @ np.linalg.matrix_power(ad, lead)
    for j in range(1, lead + 1):
        u_row[:, slot(j)] -= K @ np.linalg.matrix_power(ad, j - 1) @ bd
    M = np.zeros((n, n))
    M[:kx, :kx] = ad_true
    if delay == 0:
        M[:kx] += bd_true @ u_row
    else:
        M[:kx, slot(delay)] += bd_true
    M[kx : kx + p] = u_row
    for j in range(1, m):
        M[kx + j * p : kx + (j + 1) * p, slot(j)] = np.eye(p)
    return M


def check_dead_time(law: TeamLaw, models: list[VehicleModel], h: float, delay_s: float) -> None:
    """Raise :class:`PlanError` if the loop as flown on a vehicle with ``delay_s`` of dead
    time (compensated by ``round(delay_s / h)`` ticks of lead) is unstable, or loses
    stability within the margins :data:`ROBUST_SLOWER` (slower attitude and yaw loops
    than the model) and :data:`ROBUST_EXTRA_DELAY_TICKS` (more dead time than compensated).

    A real vehicle's attitude loop is slower and later than a first-order model makes
    it look; a plan whose sampled loop is stable on the model alone can oscillate on it
    (ArduPilot SITL with R = 1: +-30 deg at 0.76 s)."""
    lead = int(round(delay_s / h))
    slow = [
        dataclasses.replace(
            m, a_theta=m.a_theta * ROBUST_SLOWER, a_phi=m.a_phi * ROBUST_SLOWER, a_r=m.a_r * ROBUST_SLOWER
        )
        for m in models
    ]
    nominal, slower = DiscretePlant.build(models, h), DiscretePlant.build(slow, h)
    cases = (
        ("the model", nominal, lead),
        (f"attitude loops {100 * (1 - ROBUST_SLOWER):.0f} % slower", slower, lead),
        (f"{ROBUST_EXTRA_DELAY_TICKS} tick(s) more dead time", nominal, lead + ROBUST_EXTRA_DELAY_TICKS),
    )
    n = law.n_ticks
    for axis in AXES:
        law_a = law.laws[axis]
        ad, bd = law_a.basis.block_plant(nominal.ad[axis], nominal.bd[axis])
        for what, plant, delay in cases:
            adt, bdt = law_a.basis.block_plant(plant.ad[axis], plant.bd[axis])
            rho = 0.0
            for k in sorted({0, n // 4, n // 2}):
                G = law_a.block_gain(k)
                for b in range(G.shape[0]):
                    M = delayed_loop_matrix(ad[b], bd[b], adt[b], bdt[b], G[b], lead, delay)
                    rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(M)))))
            if rho >= 1.0:
                raise PlanError(
                    f"the plan is not robust to the vehicles' response: with {delay_s * 1e3:.0f} ms of dead time "
                    f"({lead} ticks compensated) and {what}, the sampled loop of axis {axis} has spectral radius "
                    f"{rho:.3g} >= 1. Raise team.R (a gentler law), or identify the vehicles again (gcs identify)."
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
    plan = plan_team(
        team,
        mission.vehicle_models(),
        mission_path(mission),
        math.radians(mission.spec.path.heading_deg),
        mission.input_bounds(),
        rate_hz,
        STRATEGIES[strategy].game,
        design,
        check_axes,
    )
    delay = float(np.median(mission.vehicle_delays()))
    if delay > 0:
        check_dead_time(plan.law, mission.vehicle_models(), plan.h, delay)
    return plan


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
    check_sampled_stability(law, plant, design, check_axes)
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


def make_strategy(plan: Plan, strategy: StrategyName, Ts: float, knows_protection: bool = True) -> Strategy:
    """The strategy object of a name; ``Ts`` in s is the semi-open period."""
    loop = STRATEGIES[strategy].loop
    if loop == "semi-open":
        return SemiOpenLoop(plan, max(int(round(Ts / plan.h)), 1), knows_protection)
    if loop == "open":
        return OpenLoop(plan, knows_protection)
    return ClosedLoop(plan)
