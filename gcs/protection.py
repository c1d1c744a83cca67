"""Inclination protection (docs/method.md §1, §4): bounds on what reaches the plant.

Every command the station or the simulator applies passes through
:meth:`InputBounds.clip`. Inputs are per drone (theta_d, phi_d, dF_d, r_d): world-frame
tilt demands in rad, thrust deviation from hover in N, yaw-rate demand in rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .types import FloatArray, Matrix


@dataclass(frozen=True)
class ProtectionLimits:
    """Limits of one vehicle."""

    max_tilt: float = math.pi / 4
    """Largest |pitch| and |roll| demand in rad."""
    max_yaw_rate: float = 2 * math.pi
    """Largest |yaw-rate| demand in rad/s."""
    thrust_min: float = 0.0
    """Smallest normalized thrust command (0..1)."""
    thrust_max: float = 1.0
    """Largest normalized thrust command (0..1)."""

    def __post_init__(self) -> None:
        if not 0 < self.max_tilt < math.pi / 2:
            raise ValueError(f"max_tilt must be in (0, pi/2) rad, got {self.max_tilt}")
        if self.max_yaw_rate <= 0:
            raise ValueError(f"max_yaw_rate must be > 0 rad/s, got {self.max_yaw_rate}")
        if not 0 <= self.thrust_min < self.thrust_max <= 1:
            raise ValueError(f"need 0 <= thrust_min < thrust_max <= 1, got {self.thrust_min}, {self.thrust_max}")


@dataclass(frozen=True)
class ThrustMap:
    """Normalized thrust <-> thrust deviation near hover (docs/method.md §7).

    T = hover + (dF / m) / slope, with ``slope`` in m/s^2 per unit of normalized
    thrust (default g / hover, a linear thrust curve).
    """

    hover: float = 0.5
    """Normalized thrust that holds altitude."""
    slope: float | None = None
    """m/s^2 per unit of normalized thrust near hover; None means g / hover."""
    tilt_compensation: bool = True
    """If True the station divides by cos(roll) cos(pitch); False where the autopilot does it."""

    def slope_value(self, g: float) -> float:
        """The slope in m/s^2 per unit thrust."""
        return self.slope if self.slope is not None else g / self.hover

    def to_normalized(self, dF: FloatArray | float, mass: float, g: float) -> FloatArray:
        """Thrust deviation in N to normalized thrust (before tilt compensation and clipping)."""
        return self.hover + (np.asarray(dF) / mass) / self.slope_value(g)

    def to_deviation(self, thrust: FloatArray | float, mass: float, g: float) -> FloatArray:
        """Normalized thrust to thrust deviation from hover in N."""
        return (np.asarray(thrust) - self.hover) * self.slope_value(g) * mass


@dataclass(frozen=True)
class InputBounds:
    """Box bounds of the team input, arrays of shape (N, 4) in (theta_d, phi_d, dF_d, r_d)."""

    lower: Matrix
    upper: Matrix

    @classmethod
    def from_limits(
        cls, limits: list[ProtectionLimits], thrust: list[ThrustMap], masses: list[float], g: float
    ) -> InputBounds:
        """Build the bounds of a team; the thrust range follows from each vehicle's map."""
        lo, hi = [], []
        for lim, tm, m in zip(limits, thrust, masses, strict=True):
            dmin = float(tm.to_deviation(lim.thrust_min, m, g))
            dmax = float(tm.to_deviation(lim.thrust_max, m, g))
            lo.append([-lim.max_tilt, -lim.max_tilt, dmin, -lim.max_yaw_rate])
            hi.append([lim.max_tilt, lim.max_tilt, dmax, lim.max_yaw_rate])
        return cls(np.array(lo), np.array(hi))

    @classmethod
    def unbounded(cls, n: int) -> InputBounds:
        """No protection: only for analysis of the unprotected design, never for a plant."""
        return cls(np.full((n, 4), -np.inf), np.full((n, 4), np.inf))

    def clip(self, u: FloatArray) -> FloatArray:
        """Clip inputs of shape (..., N, 4); NaN becomes 0 (hover), the safe value."""
        u = np.nan_to_num(np.asarray(u, dtype=float), nan=0.0)
        return np.clip(u, self.lower, self.upper)

    def clip_axis(self, u: FloatArray, i: int) -> FloatArray:
        """Clip one input ``i`` (0..3) of every drone, shape (N,); NaN becomes 0."""
        return np.clip(np.nan_to_num(u, nan=0.0), self.lower[:, i], self.upper[:, i])

    def saturated(self, u: FloatArray, tol: float = 1e-12) -> np.ndarray:
        """Boolean mask (..., N, 4): where ``u`` lies outside the bounds."""
        return (u < self.lower - tol) | (u > self.upper + tol)
