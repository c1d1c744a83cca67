"""Shared fixtures: the paper's team built directly from SPEC §1 numbers."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.model import VehicleModel
from gcs.team import Team


def paper_team(R: float = 1.0, leader: int = 0, alpha=None, tracks_formation: bool = True) -> Team:
    """SPEC §1's team: edges (1,2),(1,3),(2,4),(3,5), w = 5 on the edges a drone touches."""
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
