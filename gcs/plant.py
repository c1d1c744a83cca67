"""The team's linear plant (docs/method.md §2) discretized exactly for a zero-order-hold input.

Pure numpy: x_{k+1} = Ad x_k + Bd u_k per axis, with the inputs held over the
command period h. The drones are independent, so each axis is stored as its N
per-drone blocks (O(N) memory, not a dense (N k)^2 matrix). This is the plant of the
offline simulator and the model inside every open-loop predictor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lq import zoh
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis, VehicleModel, axis_drone_matrices, block_diagonal
from .types import FloatArray, Matrix


@dataclass(frozen=True)
class DiscretePlant:
    """Exact ZOH discretization of the team plant at period ``h`` (s), per axis and drone."""

    h: float
    """Step in s."""
    n: int
    """Number of drones."""
    ad: dict[Axis, FloatArray]
    """Per-axis, per-drone state transition, (N, k, k)."""
    bd: dict[Axis, FloatArray]
    """Per-axis, per-drone input column, (N, k, 1)."""

    @classmethod
    def build(cls, models: list[VehicleModel], h: float) -> DiscretePlant:
        """Discretize the team of ``models`` at step ``h``."""
        ad, bd = {}, {}
        unique = list(dict.fromkeys(models))  # equal models are discretized once
        which = np.array([unique.index(m) for m in models]) if len(unique) > 1 else np.zeros(len(models), int)
        for axis in AXES:
            a, b = axis_drone_matrices(unique, axis)
            a_d, b_d = zoh(a, b, h)
            ad[axis], bd[axis] = a_d[which], b_d[which]
        return cls(h, len(models), ad, bd)

    def dense(self, axis: Axis) -> tuple[Matrix, Matrix]:
        """The axis' team matrices Ad (N k, N k) and Bd (N k, N), drone-major."""
        return block_diagonal(self.ad[axis], self.bd[axis])

    def step(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """Advance the team state x (N, 10) one period under inputs u (N, 4)."""
        out = np.empty_like(x)
        for axis in AXES:
            idx = list(AXIS_STATES[axis])
            out[:, idx] = (
                np.einsum("nij,nj->ni", self.ad[axis], x[:, idx])
                + self.bd[axis][:, :, 0] * u[:, AXIS_INPUT[axis]][:, None]
            )
        return out
