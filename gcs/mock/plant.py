"""The mock vehicle's physics: the linear model of docs/method.md §2 for one drone, advanced exactly
(zero-order hold) over any interval for an input held constant over it, plus ground
contact and an optional bounded wind gust.

Frame: local ENU about the mission origin, state (x, xdot, theta, y, ydot, phi, z,
zdot, psi, r) in m, m/s, rad, rad/s; input (theta_d, phi_d, dF_d, r_d) in rad, rad,
N, rad/s. The ground is the plane z = 0. No sockets, no clocks: the caller advances it.

The exact step: the model is four decoupled axes, each a chain of integrators behind
at most one first-order lag, so its zero-order-hold transition ``e^{A T}`` has a
closed form. With ``E = e^{-a T}`` and ``d = theta - theta_d`` (x axis; the y axis is
the same with ``-g`` and ``a_phi``):

    theta(T) = theta_d + d E
    xdot(T)  = xdot + g (theta_d T + d (1 - E) / a)
    x(T)     = x + xdot T + g (theta_d T^2 / 2 + d (T - (1 - E) / a) / a)

z is a double integrator of ``dF_d / m`` and the heading ``(psi, r)`` is the x axis'
lag-and-integrator pair with ``a_r``. :meth:`Plant.advance` evaluates this in plain
floats (a few microseconds, no matrix per interval length to cache): it equals
``scipy.linalg.expm`` of the augmented matrix (:func:`gcs.lq.zoh`) to rounding,
for every interval, so a held input can be integrated over 5 ms or 500 ms alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import POSITION_STATES, VehicleModel
from ..types import FloatArray, Matrix

X, XD, TH, Y, YD, PH, Z, ZD, PSI, R = range(10)


@dataclass
class GustModel:
    """A bounded random acceleration (m/s^2, ENU) acting on the airframe.

    A first-order Gauss-Markov process per axis with time constant ``tau`` s and
    stationary standard deviation ``std`` m/s^2, clipped to +-``bound`` m/s^2.
    The vertical component is a third of the horizontal one. :meth:`step` samples the
    process exactly for any ``dt``.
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
        assert self.rng is not None  # set in __post_init__
        noise = self.rng.normal(size=3) * scale * math.sqrt(1 - phi * phi)
        self.value = np.clip(phi * self.value + noise, -self.bound, self.bound)
        return self.value


def _lag_integrator(a: float, T: float) -> tuple[float, float, float]:
    """(E, (1 - E) / a, (T - (1 - E) / a) / a) for the lag rate ``a`` over ``T`` s."""
    em1 = -math.expm1(-a * T)  # 1 - E without cancellation
    f1 = em1 / a
    return 1.0 - em1, f1, (T - f1) / a


class Plant:
    """One drone's linear plant with ground contact, advanced exactly over any interval.

    ``dt`` (s) is the nominal physics step: :meth:`step` advances by exactly ``dt``, and
    the vehicle logic never holds a state-dependent input for longer than ``dt``.
    On the ground (z = 0 and no net upward acceleration) the vehicle does not slide:
    horizontal and vertical velocities are zero and the horizontal position is kept.
    """

    def __init__(self, model: VehicleModel, dt: float, state: FloatArray | None = None) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        self.model = model
        """The model constants."""
        self.dt = dt
        """Nominal physics step in s."""
        self.x: FloatArray = np.zeros(10) if state is None else np.asarray(state, dtype=float).copy()
        """The state (10,), ENU."""
        if self.x.shape != (10,):
            raise ValueError(f"state must have shape (10,), got {self.x.shape}")
        self.x[Z] = max(self.x[Z], 0.0)
        self.on_ground = bool(self.x[Z] <= 0.0)
        """True while resting on the ground plane."""
        self.last_input: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        """The input (theta_d, phi_d, dF_d, r_d) applied over the last interval."""
        self._consts = (model.a_theta, model.a_phi, model.a_r, 1.0 / model.mass, model.g)
        self._coefs: dict[float, tuple[tuple[float, float, float], ...]] = {}
        """The lag coefficients of the last few interval lengths (a sub-step of ``dt``
        ending at ``t0 + dt`` has one of a handful of lengths, ``dt`` to rounding)."""

    @property
    def position(self) -> FloatArray:
        """(x, y, z) in m, ENU."""
        return self.x[list(POSITION_STATES)]

    @property
    def velocity(self) -> FloatArray:
        """(xdot, ydot, zdot) in m/s, ENU."""
        return self.x[[XD, YD, ZD]]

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
        return m.a_theta * (u[0] - float(self.x[TH])), m.a_phi * (u[1] - float(self.x[PH]))

    def transition(self, T: float) -> tuple[Matrix, Matrix]:
        """(Ad, Bd) of the exact zero-order hold over ``T`` s, from the closed form
        (for checks against :func:`gcs.lq.zoh`; :meth:`advance` does not build them)."""
        Ad, Bd = np.zeros((10, 10)), np.zeros((10, 4))
        for k in range(10):
            e = np.zeros(10)
            e[k] = 1.0
            Ad[:, k] = self._exact(e.tolist(), (0.0, 0.0, 0.0, 0.0), T)
        for k in range(4):
            u = [0.0] * 4
            u[k] = 1.0
            Bd[:, k] = self._exact([0.0] * 10, tuple(u), T)
        return Ad, Bd

    def _exact(self, s: list[float], u: tuple[float, ...], T: float) -> tuple[float, ...]:
        a_th, a_ph, a_r, inv_m, g = self._consts
        coef = self._coefs.get(T)
        if coef is None:
            if len(self._coefs) >= 32:
                self._coefs.clear()
            coef = self._coefs[T] = (_lag_integrator(a_th, T), _lag_integrator(a_ph, T), _lag_integrator(a_r, T))
        (Ex, f1x, f2x), (Ey, f1y, f2y), (Er, f1r, _f2r) = coef
        x, xd, th, y, yd, ph, z, zd, psi, r = s
        ut, up, udf, ur = u
        hT2 = 0.5 * T * T
        dth, dph, dr = th - ut, ph - up, r - ur
        az = udf * inv_m
        return (
            x + xd * T + g * (ut * hT2 + dth * f2x),
            xd + g * (ut * T + dth * f1x),
            ut + dth * Ex,
            y + yd * T - g * (up * hT2 + dph * f2y),
            yd - g * (up * T + dph * f1y),
            up + dph * Ey,
            z + zd * T + az * hT2,
            zd + az * T,
            psi + ur * T + dr * f1r,
            ur + dr * Er,
        )

    def advance(self, u: tuple[float, ...] | FloatArray, T: float, disturbance: FloatArray | None = None) -> None:
        """Advance ``T`` s under input ``u`` (4,) held constant, and an optional
        disturbance acceleration (3,) in m/s^2 ENU, also held (applied exactly:
        position + a T^2 / 2, velocity + a T). Ground contact is resolved at the end
        of the interval, so intervals that may touch down or lift off are the
        caller's to keep short (the vehicle keeps them within ``dt``)."""
        u0, u1, u2, u3 = u
        u0, u1, u2, u3 = float(u0), float(u1), float(u2), float(u3)
        if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3)):
            raise ValueError(f"plant input must be finite, got {u}")
        if not T >= 0.0:
            raise ValueError(f"interval must be >= 0 s, got {T}")
        s = self.x.tolist()
        ui = (u0, u1, u2, u3)
        self.last_input = ui
        n = list(self._exact(s, ui, T))
        if disturbance is not None and not self.on_ground:
            dx, dy, dz = (float(v) for v in disturbance)
            hT2 = 0.5 * T * T
            n[X] += dx * hT2
            n[Y] += dy * hT2
            n[Z] += dz * hT2
            n[XD] += dx * T
            n[YD] += dy * T
            n[ZD] += dz * T
        if n[Z] <= 0.0:
            # ground contact: the ground stops the descent
            n[Z] = 0.0
            n[ZD] = 0.0
            if u2 <= 0.0:
                # resting (thrust at or below hover): friction holds it in place
                n[X], n[Y] = s[X], s[Y]
                n[XD] = n[YD] = 0.0
        self.on_ground = n[Z] <= 0.0
        self.x[:] = n

    def step(self, u: tuple[float, ...] | FloatArray, disturbance: FloatArray | None = None) -> None:
        """Advance one nominal step ``dt`` (see :meth:`advance`)."""
        self.advance(u, self.dt, disturbance)

    def settle_on_ground(self) -> None:
        """Put a resting vehicle level and still on the ground (disarmed)."""
        self.x[[XD, YD, ZD, TH, PH, R]] = 0.0
        self.x[Z] = 0.0
        self.on_ground = True
