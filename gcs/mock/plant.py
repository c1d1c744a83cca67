"""The mock vehicle's physics: the SPEC §2 linear model of one drone, discretized
exactly (zero-order hold, ``scipy.linalg.expm``) at the physics step, plus ground
contact and an optional bounded wind gust.

Frame: local ENU about the mission origin, state (x, xdot, theta, y, ydot, phi, z,
zdot, psi, r) in m, m/s, rad, rad/s; input (theta_d, phi_d, dF_d, r_d) in rad, rad,
N, rad/s. The ground is the plane z = 0. No sockets, no clocks: the caller steps it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..model import POSITION_STATES, VehicleModel
from ..types import FloatArray, Matrix

X, XD, TH, Y, YD, PH, Z, ZD, PSI, R = range(10)


def zoh_discretize(A: Matrix, B: Matrix, dt: float) -> tuple[Matrix, Matrix]:
    """Exact zero-order-hold discretization of x' = A x + B u over ``dt`` s.

    Returns (Ad, Bd) with Ad = e^{A dt} and Bd = int_0^dt e^{A s} ds B, both read off
    the exponential of the augmented matrix [[A, B], [0, 0]] dt.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:]


@dataclass
class GustModel:
    """A bounded random acceleration (m/s^2, ENU) acting on the airframe.

    A first-order Gauss-Markov process per axis with time constant ``tau`` s and
    stationary standard deviation ``std`` m/s^2, clipped to +-``bound`` m/s^2.
    The vertical component is a third of the horizontal one.
    """

    std: float
    bound: float
    tau: float = 2.0
    rng: np.random.Generator | None = None

    def __post_init__(self) -> None:
        self.rng = self.rng if self.rng is not None else np.random.default_rng()
        self.value = np.zeros(3)

    def step(self, dt: float) -> FloatArray:
        """Advance by ``dt`` s and return the acceleration (3,) in m/s^2, ENU."""
        if self.std <= 0:
            return self.value
        phi = math.exp(-dt / self.tau)
        scale = np.array([1.0, 1.0, 1.0 / 3.0]) * self.std
        noise = self.rng.normal(size=3) * scale * math.sqrt(1 - phi * phi)
        self.value = np.clip(phi * self.value + noise, -self.bound, self.bound)
        return self.value


class Plant:
    """One drone's linear plant stepped at a fixed ``dt`` (s) with ground contact.

    On the ground (z = 0 and no net upward acceleration) the vehicle does not slide:
    horizontal and vertical velocities are zero and the horizontal position is kept.
    """

    def __init__(self, model: VehicleModel, dt: float, state: FloatArray | None = None) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.model = model
        """The model constants."""
        self.dt = dt
        """Physics step in s."""
        A, B = model.matrices()
        self.Ad, self.Bd = zoh_discretize(A, B, dt)
        self.x: FloatArray = np.zeros(10) if state is None else np.asarray(state, dtype=float).copy()
        """The state (10,), ENU."""
        if self.x.shape != (10,):
            raise ValueError(f"state must have shape (10,), got {self.x.shape}")
        self.x[Z] = max(self.x[Z], 0.0)
        self.on_ground = self.x[Z] <= 0.0
        """True while resting on the ground plane."""
        self.last_input: FloatArray = np.zeros(4)
        """The input applied at the last step."""

    @property
    def position(self) -> FloatArray:
        """(x, y, z) in m, ENU."""
        return self.x[list(POSITION_STATES)].copy()

    @property
    def velocity(self) -> FloatArray:
        """(xdot, ydot, zdot) in m/s, ENU."""
        return self.x[[XD, YD, ZD]].copy()

    @property
    def tilt(self) -> tuple[float, float]:
        """World-frame tilt states (theta, phi) in rad."""
        return float(self.x[TH]), float(self.x[PH])

    @property
    def yaw(self) -> float:
        """Heading psi in rad, ENU (not wrapped)."""
        return float(self.x[PSI])

    @property
    def yaw_rate(self) -> float:
        """Yaw rate r in rad/s, ENU."""
        return float(self.x[R])

    def tilt_rates(self) -> tuple[float, float]:
        """(theta', phi') in rad/s under the last input."""
        m = self.model
        u = self.last_input
        return m.a_theta * (u[0] - self.x[TH]), m.a_phi * (u[1] - self.x[PH])

    def step(self, u: FloatArray, disturbance: FloatArray | None = None) -> None:
        """Advance one step under input ``u`` (4,) held constant, and an optional
        disturbance acceleration (3,) in m/s^2 ENU (applied exactly for a constant
        acceleration: position + a dt^2 / 2, velocity + a dt)."""
        u = np.asarray(u, dtype=float)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"plant input must be finite, got {u}")
        prev_xy = self.x[[X, Y]].copy()
        self.last_input = u.copy()
        x = self.Ad @ self.x + self.Bd @ u
        if disturbance is not None and not self.on_ground:
            d = np.asarray(disturbance, dtype=float)
            x[[X, Y, Z]] += 0.5 * d * self.dt * self.dt
            x[[XD, YD, ZD]] += d * self.dt
        if x[Z] <= 0.0:
            # ground contact: the ground stops the descent
            x[Z] = 0.0
            x[ZD] = 0.0
            if u[2] <= 0.0:
                # resting (thrust at or below hover): friction holds it in place
                x[[X, Y]] = prev_xy
                x[[XD, YD]] = 0.0
        self.on_ground = bool(x[Z] <= 0.0)
        self.x = x

    def settle_on_ground(self) -> None:
        """Put a resting vehicle level and still on the ground (disarmed)."""
        self.x[[XD, YD, ZD, TH, PH, R]] = 0.0
        self.x[Z] = 0.0
        self.on_ground = True
