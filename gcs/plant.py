"""The team's linear plant (SPEC §2) discretized exactly for a zero-order-hold input.

Pure numpy: x_{k+1} = Ad x_k + Bd u_k per axis, with the inputs held over the
command period h. This is the plant of the offline simulator and the model inside
every open-loop predictor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lq import zoh
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis, VehicleModel, axis_team_matrices
from .types import FloatArray, Matrix


@dataclass(frozen=True)
class DiscretePlant:
    """Exact ZOH discretization of the team plant at period ``h`` (s), per axis."""

    h: float
    """Step in s."""
    n: int
    """Number of drones."""
    Ad: dict[Axis, Matrix]
    """Per-axis state transition, (N k, N k), drone-major."""
    Bd: dict[Axis, Matrix]
    """Per-axis input matrix, (N k, N)."""

    @classmethod
    def build(cls, models: list[VehicleModel], h: float) -> "DiscretePlant":
        """Discretize the team of ``models`` at step ``h``."""
        Ad, Bd = {}, {}
        for axis in AXES:
            A, B = axis_team_matrices(models, axis)
            Ad[axis], Bd[axis] = zoh(A, B, h)
        return cls(h, len(models), Ad, Bd)

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Advance the team state x (N, 10) one period under inputs u (N, 4)."""
        out = np.empty_like(x)
        for axis in AXES:
            idx = list(AXIS_STATES[axis])
            xa = x[:, idx].reshape(-1)
            nxt = self.Ad[axis] @ xa + self.Bd[axis] @ u[:, AXIS_INPUT[axis]]
            out[:, idx] = nxt.reshape(self.n, len(idx))
        return out
