"""A nonlinear rigid-body plant for the offline simulator (no small-angle assumption).

Per drone: ENU position and velocity, body attitude as Z-Y-X Euler angles in
ENU/FLU (yaw psi about up, pitch about the body's left axis -- positive tips the
nose down and the thrust forward -- roll about the forward axis), and yaw rate r.
The attitude loops are the same first-order loops as the linear model, but the
thrust m g + dF acts along the body z axis:

    v' = ((m g + dF) / m) R(psi, pitch, roll) e_z - g e_z

World-frame tilt demands (theta_d, phi_d) map to body demands through the current
heading exactly as the station maps them for a real vehicle (docs/method.md §7). Integrated
with classical RK4 on sub-steps of at most 2 ms (local error ~ (a dt)^5 / 120 with
a = 10 1/s the fastest loop: 1e-11).
"""

from __future__ import annotations

import math

import numpy as np

from ..model import VehicleModel
from ..types import FloatArray


def world_tilt_to_body(theta_w: FloatArray, phi_w: FloatArray, psi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World tilt (a_x = g theta_w, a_y = -g phi_w) to FLU body (pitch, roll) for heading psi."""
    ax, ay = theta_w, -phi_w
    fwd = np.cos(psi) * ax + np.sin(psi) * ay
    left = -np.sin(psi) * ax + np.cos(psi) * ay
    return fwd, -left


def body_to_world_tilt(pitch: FloatArray, roll: FloatArray, psi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`world_tilt_to_body`."""
    fwd, left = pitch, -roll
    ax = np.cos(psi) * fwd - np.sin(psi) * left
    ay = np.sin(psi) * fwd + np.cos(psi) * left
    return ax, -ay


class RigidBodyTeam:
    """N nonlinear drones. Internal state per drone: (px, py, pz, vx, vy, vz, pitch, roll, psi, r)."""

    def __init__(self, models: list[VehicleModel], x0: FloatArray) -> None:
        self.models = models
        self.a_th = np.array([m.a_theta for m in models])
        self.a_ph = np.array([m.a_phi for m in models])
        self.a_r = np.array([m.a_r for m in models])
        self.mass = np.array([m.mass for m in models])
        self.g = models[0].g
        pitch, roll = world_tilt_to_body(x0[:, 2], x0[:, 5], x0[:, 8])
        self.s = np.stack(
            [x0[:, 0], x0[:, 3], x0[:, 6], x0[:, 1], x0[:, 4], x0[:, 7], pitch, roll, x0[:, 8], x0[:, 9]], axis=1
        )

    def _deriv(self, s: FloatArray, u: FloatArray) -> FloatArray:
        pitch_d, roll_d = world_tilt_to_body(u[:, 0], u[:, 1], s[:, 8])
        pitch, roll, psi = s[:, 6], s[:, 7], s[:, 8]
        f = (self.mass * self.g + u[:, 2]) / self.mass
        cp, sp, cr, sr, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll), np.cos(psi), np.sin(psi)
        # R = Rz(psi) Ry(pitch) Rx(roll); body z in the world frame:
        bz = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
        d = np.empty_like(s)
        d[:, 0:3] = s[:, 3:6]
        d[:, 3:6] = f[:, None] * bz
        d[:, 5] -= self.g
        d[:, 6] = self.a_th * (pitch_d - pitch)
        d[:, 7] = self.a_ph * (roll_d - roll)
        d[:, 8] = s[:, 9]
        d[:, 9] = self.a_r * (u[:, 3] - s[:, 9])
        return d

    def step(self, u: FloatArray, h: float, max_dt: float = 0.002) -> None:
        """Advance by h seconds under inputs u (N, 4) held constant (RK4, sub-steps <= max_dt s)."""
        substeps = max(1, math.ceil(h / max_dt - 1e-9))
        dt = h / substeps
        s = self.s
        for _ in range(substeps):
            k1 = self._deriv(s, u)
            k2 = self._deriv(s + 0.5 * dt * k1, u)
            k3 = self._deriv(s + 0.5 * dt * k2, u)
            k4 = self._deriv(s + dt * k3, u)
            s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.s = s

    def state(self) -> FloatArray:
        """The controller's view (N, 10): (x, xdot, theta_w, y, ydot, phi_w, z, zdot, psi, r)."""
        s = self.s
        th, ph = body_to_world_tilt(s[:, 6], s[:, 7], s[:, 8])
        return np.stack([s[:, 0], s[:, 3], th, s[:, 1], s[:, 4], ph, s[:, 2], s[:, 5], s[:, 8], s[:, 9]], axis=1)
