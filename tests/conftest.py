"""Shared fixtures: the paper's team built directly from docs/method.md §1 numbers.

Flights (a `gcs fly` process and its mock processes, real UDP) run in three serial
lanes, the xdist groups "flights-1" (station, fuzz, signing, web view, shutdown,
unwatched vehicles, identification on mocks), "flights-2" (replay, logs,
disturbance) and "flights-3" (faults, link delay, dead time, then the ArduCopter
SITL fleet, started at its first test): one flight per worker at a time, so with
`-n 3` the 2 cores carry at most three flights (a mock flight takes ~55 % of a
core: 16 CPU-s over a 29 s short-mission flight, station and five mocks; a SITL
flight five simulators at ~17 % of a core, and the station). The lanes are sized
to take about the same time. Most of a flight is waiting on the real
clock, which is why three lanes fit two cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.model import VehicleModel
from gcs.team import Team


def paper_team(R: float = 1.0, leader: int = 0, alpha=None, tracks_formation: bool = True) -> Team:
    """The team of docs/method.md §1: edges (1,2),(1,3),(2,4),(3,5), w = 5 on the edges a drone touches."""
    edges = ((0, 1), (0, 2), (1, 3), (2, 4))
    W = np.zeros((5, 4))
    for e, (a, b) in enumerate(edges):
        W[a, e] = W[b, e] = 5.0
    return Team(
        alpha=np.full(5, 0.2) if alpha is None else np.asarray(alpha, float),
        R=np.full((5, 4), float(R)),
        edges=edges,
        weights=W,
        leader=leader,
        q=5.0,
        leader_tracks_formation=tracks_formation,
        offsets=np.array([[1, 4, 3], [-1, -2, 1], [3, 1, -2], [-3, -3, -1], [-4, -4, -4]], float),
    )


@pytest.fixture
def team() -> Team:
    return paper_team()


@pytest.fixture
def models() -> list[VehicleModel]:
    return [VehicleModel() for _ in range(5)]


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (or load from numba's on-disk cache) the planner's kernels once per test
    process, before any flight: a cold compile takes 10-20 s, which a flight subprocess
    started first would otherwise spend inside its own start-up."""
    from gcs.strategy import predict
    from gcs.studies.scale import team_plan

    for design, rate in (("sampled", 50.0), ("continuous", 200.0)):
        plan = team_plan(3, "chain", rate_hz=rate, design=design, hold_s=0.5)
        predict(plan, 0, plan.ref[0], 10, True)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """The paper's team on a 3-waypoint path at 0.1 m/s, sampled design at 100 Hz (studies)."""
    root = Path(__file__).resolve().parents[1]
    d = yaml.safe_load((root / "missions" / "paper.yaml").read_text())
    d["name"] = "small"
    d["path"]["waypoints"] = [[0, 0, 1], [1, 0, 1], [1, 1, 2]]
    d["path"]["speed"] = 0.1
    d["controller"]["command_rate_hz"] = 100
    d["controller"]["design"] = "sampled"
    p = tmp_path_factory.mktemp("mission") / "small.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test in a flight lane (an xdist group: a `gcs fly` process and its vehicles)
    is slow as well, so `pytest -m "not slow"` is the quick loop without flights."""
    for item in items:
        if item.get_closest_marker("xdist_group") is not None and item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="module")
def cluster():
    """A real Dask ``distributed.LocalCluster`` on 127.0.0.1 (two worker processes, one
    thread each) and a client of it, with the scheduler's task stream recording (so a
    test can see which worker ran what): (cluster, client)."""
    import distributed

    c = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_port=0,
        host="127.0.0.1",
        silence_logs=40,
    )
    client = distributed.Client(c, set_as_default=False)
    try:
        client.get_task_stream()  # registers the scheduler's task-stream plugin before any run
        yield c, client
    finally:
        client.close()
        c.close()
