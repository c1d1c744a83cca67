"""N-drone teams for the performance and scale studies (issue 5).

N drones on a chain, tree or random connected graph, in a line formation 1.5 m apart
around the default mission's rectangle, with homogeneous (R_i = 1) or heterogeneous
(R_i log-uniform in [1, 10]) control weights. :func:`team_mission` builds it as a
valid :class:`gcs.mission.Mission` (N <= 255: MAVLink system ids; mocks only, not for
flight); :func:`team_plan` plans it directly, for any N.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..mission import Mission, MissionFile
from ..model import GRAVITY, VehicleModel
from ..path import CentralPath
from ..protection import InputBounds, ProtectionLimits, ThrustMap
from ..team import Team

Graph = Literal["chain", "tree", "random"]


def graph_edges(n: int, graph: Graph, seed: int = 0) -> list[list[int]]:
    """1-based undirected edges of a connected graph on n nodes."""
    if n < 2:
        return []
    if graph == "chain":
        return [[i, i + 1] for i in range(1, n)]
    if graph == "tree":  # binary tree rooted at the leader
        return [[(i - 2) // 2 + 1, i] for i in range(2, n + 1)]
    if graph == "random":  # a random spanning tree plus about n/2 extra edges
        rng = np.random.default_rng(seed)
        edges = {(int(rng.integers(1, i)), i) for i in range(2, n + 1)}
        for _ in range(n // 2):
            a, b = sorted(rng.choice(np.arange(1, n + 1), 2, replace=False).tolist())
            edges.add((a, b))
        return [list(e) for e in sorted(edges)]
    raise ValueError(f"unknown graph {graph!r}; allowed: chain, tree, random")


WAYPOINTS = [[0.0, 0.0, 1.5], [3.5, 0.0, 1.5], [3.5, 1.5, 2.0], [0.0, 1.5, 2.0], [0.0, 0.0, 1.5]]
"""The central path, ENU metres."""
SPEED, R_MIN = 0.25, 0.5
"""Path speed (m/s) and fillet radius (m)."""
TS = 2.0
"""Semi-open period in s."""


def _weights_and_offsets(n: int, heterogeneous: bool, seed: int) -> tuple[list[float], list[list[float]]]:
    rng = np.random.default_rng(seed)
    R = (10 ** rng.uniform(0, 1, n)).round(3).tolist() if heterogeneous else [1.0] * n
    return R, [[0.0, 1.5 * (i - (n - 1) / 2), 0.0] for i in range(n)]


def team_of(
    n: int, graph: Graph = "chain", heterogeneous: bool = False, seed: int = 0
) -> tuple[Team, list[VehicleModel]]:
    """The team and vehicle models of :func:`team_plan` (and :func:`team_mission`)."""
    R, offsets = _weights_and_offsets(n, heterogeneous, seed)
    edges = tuple((a - 1, b - 1) for a, b in graph_edges(n, graph, seed))
    W = np.zeros((n, len(edges)))
    for e, (a, b) in enumerate(edges):
        W[a, e] = W[b, e] = 5.0
    team = Team(
        alpha=np.full(n, 1.0 / n),
        R=np.repeat(np.array(R)[:, None], 4, 1),
        edges=edges,
        weights=W,
        leader=0,
        q=5.0,
        offsets=np.array(offsets),
    )
    return team, [VehicleModel() for _ in range(n)]


def team_plan(
    n: int,
    graph: Graph = "chain",
    heterogeneous: bool = False,
    rate_hz: float = 50.0,
    design: str = "sampled",
    seed: int = 0,
    hold_s: float = 3.0,
):
    """The plan of the same team as :func:`team_mission`, for any N (no mission file)."""
    from ..planning import plan_team

    team, models = team_of(n, graph, heterogeneous, seed)
    bounds = InputBounds.from_limits(
        [ProtectionLimits()] * n, [ThrustMap(hover=0.5)] * n, [m.mass for m in models], GRAVITY
    )
    path = CentralPath(np.array(WAYPOINTS), SPEED, R_MIN, hold_s=hold_s)
    return plan_team(team, models, path, 0.0, bounds, rate_hz, "pareto", design)  # type: ignore[arg-type]


def team_mission(
    n: int,
    graph: Graph = "chain",
    heterogeneous: bool = False,
    rate_hz: float = 50.0,
    design: str = "sampled",
    seed: int = 0,
    hold_s: float = 3.0,
) -> Mission:
    """An N-drone study mission (see the module docstring)."""
    R, offsets = _weights_and_offsets(n, heterogeneous, seed)
    data = {
        "name": f"scale-{graph}-{n}{'-het' if heterogeneous else ''}",
        "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
        "vehicle_defaults": {
            "model": {"a_theta": 10.0, "a_phi": 10.0, "a_r": 5.0, "mass": 0.027},
            "thrust": {"hover": 0.5},
            "protection": {"max_tilt_deg": 45, "max_yaw_rate_deg_s": 360, "thrust_min": 0.0, "thrust_max": 1.0},
        },
        "vehicles": [{"id": i + 1, "connection": "mock"} for i in range(n)],
        "team": {
            "leader": 1,
            "alpha": [1.0 / n] * n,
            "R": R,
            "q": 5,
            "edges": graph_edges(n, graph, seed),
            "weights": 5,
            "offsets": offsets,
        },
        "path": {
            "waypoints": WAYPOINTS,
            "speed": SPEED,
            "r_min": R_MIN,
            "heading_deg": 0,
            "hold_s": hold_s,
        },
        "controller": {"strategy": "semi-open", "Ts": TS, "command_rate_hz": rate_hz, "design": design},
    }
    return Mission(MissionFile.model_validate(data), source=f"<{data['name']}>")
