"""The per-drone linear model of docs/method.md §2, split into its four decoupled axes.

Frame: local ENU (x east, y north, z up, metres from the mission origin); yaw psi
counter-clockwise from east; body FLU. The state of one drone (n = 10) is

    (x, xdot, theta, y, ydot, phi, z, zdot, psi, r)

and its input (4) is (theta_d, phi_d, dF_d, r_d): world-frame tilt demands in rad,
thrust deviation from hover in N, yaw-rate demand in rad/s. Linearized at hover:

=========  ====================  =========================================  ========
axis       states                dynamics                                   input
=========  ====================  =========================================  ========
x          x, xdot, theta        x' = xdot, xdot' = g theta,                theta_d
                                 theta' = a_theta (theta_d - theta)
y          y, ydot, phi          y' = ydot, ydot' = -g phi,                 phi_d
                                 phi' = a_phi (phi_d - phi)
z          z, zdot               z' = zdot, zdot' = dF_d / m                dF_d
heading    psi, r                psi' = r, r' = a_r (r_d - r)               r_d
=========  ====================  =========================================  ========

Default constants (:data:`CRAZYFLIE_DEFAULTS`): mass 0.027 kg and g = 9.81 m/s^2 as in
the paper (a Crazyflie 2.x, see J. Förster, *System identification of the Crazyflie 2.0
nano quadrocopter*, BSc thesis, ETH Zurich, 2015, for its mass and thrust map). We
could not find a published identification of the *first-order attitude-loop*
constants that the paper uses, so a_theta = a_phi = 10 1/s (a 0.1 s attitude
time constant) and a_r = 5 1/s are **labelled assumptions**, typical of the
Crazyflie's stock attitude controller; every vehicle in a mission file can override
them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .types import FloatArray, Matrix

Axis = Literal["x", "y", "z", "heading"]

AXES: tuple[Axis, ...] = ("x", "y", "z", "heading")
"""The four decoupled axes, in the order of the input vector."""

STATE_NAMES: tuple[str, ...] = ("x", "xdot", "theta", "y", "ydot", "phi", "z", "zdot", "psi", "r")
"""Names of the 10 per-drone states, in order."""

INPUT_NAMES: tuple[str, ...] = ("theta_d", "phi_d", "dF_d", "r_d")
"""Names of the 4 per-drone inputs, in order."""

N_STATES = 10
N_INPUTS = 4

AXIS_STATES: dict[Axis, tuple[int, ...]] = {
    "x": (0, 1, 2),
    "y": (3, 4, 5),
    "z": (6, 7),
    "heading": (8, 9),
}
"""Indices of each axis' states inside the 10-state vector of one drone."""

AXIS_INPUT: dict[Axis, int] = {"x": 0, "y": 1, "z": 2, "heading": 3}
"""Index of each axis' input inside the 4-input vector of one drone."""

POSITION_STATES: tuple[int, int, int] = (0, 3, 6)
"""Indices of x, y, z in the 10-state vector."""

VELOCITY_STATES: tuple[int, int, int] = (1, 4, 7)
"""Indices of xdot, ydot, zdot in the 10-state vector."""

GRAVITY = 9.81
"""Gravitational acceleration in m/s^2 (docs/method.md §2)."""


@dataclass(frozen=True)
class VehicleModel:
    """Constants of one drone's linear model (docs/method.md §2)."""

    a_theta: float = 10.0
    """Pitch-loop bandwidth in 1/s: theta' = a_theta (theta_d - theta). Assumption, see module doc."""
    a_phi: float = 10.0
    """Roll-loop bandwidth in 1/s. Assumption, see module doc."""
    a_r: float = 5.0
    """Yaw-rate-loop bandwidth in 1/s. Assumption, see module doc."""
    mass: float = 0.027
    """Mass in kg (Crazyflie 2.x)."""
    g: float = GRAVITY
    """Gravitational acceleration in m/s^2."""

    def axis_matrices(self, axis: Axis) -> tuple[Matrix, Matrix]:
        """Return ``(a, b)`` of one axis: ``a`` is (k, k), ``b`` is (k, 1), k = 3 or 2."""
        if axis == "x":
            a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, self.g], [0.0, 0.0, -self.a_theta]])
            b = np.array([[0.0], [0.0], [self.a_theta]])
        elif axis == "y":
            a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -self.g], [0.0, 0.0, -self.a_phi]])
            b = np.array([[0.0], [0.0], [self.a_phi]])
        elif axis == "z":
            a = np.array([[0.0, 1.0], [0.0, 0.0]])
            b = np.array([[0.0], [1.0 / self.mass]])
        elif axis == "heading":
            a = np.array([[0.0, 1.0], [0.0, -self.a_r]])
            b = np.array([[0.0], [self.a_r]])
        else:
            raise ValueError(f"unknown axis {axis!r}; allowed: {AXES}")
        return a, b

    def matrices(self) -> tuple[Matrix, Matrix]:
        """Return the full per-drone ``(A_i, b_i)``: (10, 10) and (10, 4)."""
        A = np.zeros((N_STATES, N_STATES))
        b = np.zeros((N_STATES, N_INPUTS))
        for axis in AXES:
            idx = np.array(AXIS_STATES[axis])
            a_ax, b_ax = self.axis_matrices(axis)
            A[np.ix_(idx, idx)] = a_ax
            b[idx, AXIS_INPUT[axis]] = b_ax[:, 0]
        return A, b


CRAZYFLIE_DEFAULTS = VehicleModel()
"""The default vehicle: a Crazyflie 2.x with the assumed inner-loop constants."""


def axis_team_matrices(models: list[VehicleModel] | tuple[VehicleModel, ...], axis: Axis) -> tuple[Matrix, Matrix]:
    """Team matrices of one axis for drones stacked drone-major.

    Returns ``A`` (N k, N k) block diagonal and ``B`` (N k, N) with drone i's input in
    column i, so that x_axis' = A x_axis + B u_axis with x_axis = (x_1, ..., x_N),
    each x_i the k states of that axis.
    """
    return block_diagonal(*axis_drone_matrices(models, axis))


def block_diagonal(a: FloatArray, b: FloatArray) -> tuple[Matrix, Matrix]:
    """Per-drone blocks a (N, k, k), b (N, k, 1) -> team A (N k, N k), B (N k, N), drone-major."""
    n, k = a.shape[0], a.shape[1]
    A = np.zeros((n * k, n * k))
    B = np.zeros((n * k, n))
    for i in range(n):
        A[i * k : (i + 1) * k, i * k : (i + 1) * k] = a[i]
        B[i * k : (i + 1) * k, i] = b[i][:, 0]
    return A, B


def axis_drone_matrices(
    models: list[VehicleModel] | tuple[VehicleModel, ...], axis: Axis
) -> tuple[FloatArray, FloatArray]:
    """Per-drone matrices of one axis stacked: ``a`` (N, k, k) and ``b`` (N, k, 1)."""
    unique = {m: m.axis_matrices(axis) for m in dict.fromkeys(models)}  # equal models built once
    if len(unique) == 1:
        ((a, b),) = unique.values()
        return np.repeat(a[None], len(models), 0), np.repeat(b[None], len(models), 0)
    pairs = [unique[m] for m in models]
    return np.stack([a for a, _ in pairs]), np.stack([b for _, b in pairs])


def axis_slice(axis: Axis, n_drones: int) -> np.ndarray:
    """Indices into the stacked 10N team state of the states of ``axis``, drone-major."""
    idx = np.array(AXIS_STATES[axis])
    return (np.arange(n_drones)[:, None] * N_STATES + idx[None, :]).ravel()
