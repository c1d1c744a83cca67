"""The one place where the controller's frames meet MAVLink's (docs/method.md §2, §7).

Controller side: local **ENU** (x east, y north, z up, metres), yaw psi_ENU measured
counter-clockwise from east, body **FLU** (forward, left, up).

MAVLink side: LOCAL_NED (x north, y east, z down), yaw psi_NED measured clockwise
from north, body **FRD** (forward, right, down); roll positive right wing down, pitch
positive nose up.

Pure functions, no I/O. Angles in rad, positions in m, velocities in m/s, rates in
rad/s, accelerations in m/s^2, thrust normalized 0..1 and thrust deviations in N.
Every function accepts scalars or numpy arrays (broadcasting) unless it says otherwise.

Conversions:

* vectors: ENU (e, n, u) <-> NED (n, e, -u); FLU (f, l, u) <-> FRD (f, -l, -u);
* yaw: psi_ENU = pi/2 - psi_NED (wrapped to (-pi, pi]); yaw rate r_ENU = -r_NED;
* tilt: the model's world-frame tilt demands (theta_d, phi_d) are the horizontal
  accelerations a_x = g theta_d (east), a_y = -g phi_d (north). Rotated into the
  heading, forward = (cos psi, sin psi) and right = (sin psi, -cos psi) in ENU, the
  FRD small-angle attitude is pitch = -a_forward / g, roll = a_right / g;
* quaternion: (w, x, y, z) of the ZYX (yaw, then pitch, then roll) Euler sequence,
  the attitude of BODY_FRD relative to LOCAL_NED, as MAVLink's ATTITUDE_QUATERNION and
  SET_ATTITUDE_TARGET and pymavlink's :class:`pymavlink.quaternion.Quaternion` use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from ..types import FloatArray

__all__ = [
    "AttitudeCommand",
    "TYPE_MASK_ATTITUDE_ONLY",
    "TYPE_MASK_THROTTLE_IGNORE",
    "attitude_target_type_mask",
    "body_to_tilt",
    "build_attitude_command",
    "enu_to_ned",
    "euler_to_quaternion",
    "flu_to_frd",
    "frd_to_flu",
    "ned_to_enu",
    "quaternion_to_euler",
    "tilt_to_body",
    "wrap_pi",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
    "yaw_rate_enu_to_ned",
    "yaw_rate_ned_to_enu",
]

TYPE_MASK_ATTITUDE_ONLY = 7
"""SET_ATTITUDE_TARGET type_mask that ignores the three body rates (bits 0-2)."""

TYPE_MASK_THROTTLE_IGNORE = 64
"""ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE: never set it (docs/method.md §7)."""

TYPE_MASK_ATTITUDE_IGNORE = 128
"""ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE."""


def wrap_pi(angle: FloatArray | float) -> FloatArray | float:
    """Wrap an angle in rad to (-pi, pi]; pi stays pi and -pi becomes pi."""
    a = np.asarray(angle, dtype=float)
    out = math.pi - np.mod(math.pi - a, 2 * math.pi)
    return float(out) if out.ndim == 0 else out


def _swap_xy_negate_z(v: FloatArray) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"expected an array of shape (..., 3), got {a.shape}")
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def enu_to_ned(v: FloatArray) -> FloatArray:
    """World vectors (..., 3) from ENU (east, north, up) to NED (north, east, down).

    Positions in m, velocities in m/s or accelerations in m/s^2 alike.
    """
    return _swap_xy_negate_z(v)


def ned_to_enu(v: FloatArray) -> FloatArray:
    """World vectors (..., 3) from NED (north, east, down) to ENU (east, north, up)."""
    return _swap_xy_negate_z(v)


def flu_to_frd(v: FloatArray) -> FloatArray:
    """Body vectors (..., 3) from FLU to FRD: (f, l, u) -> (f, -l, -u).

    Use for body rates (p, q, r) in rad/s as well as for body velocities.
    """
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f"expected an array of shape (..., 3), got {a.shape}")
    return a * np.array([1.0, -1.0, -1.0])


def frd_to_flu(v: FloatArray) -> FloatArray:
    """Body vectors (..., 3) from FRD to FLU: (f, r, d) -> (f, -r, -d)."""
    return flu_to_frd(v)


def yaw_ned_to_enu(psi_ned: FloatArray | float) -> FloatArray | float:
    """Heading in rad, clockwise from north (NED) -> counter-clockwise from east (ENU).

    psi_ENU = pi/2 - psi_NED, wrapped to (-pi, pi].
    """
    return wrap_pi(math.pi / 2 - np.asarray(psi_ned, dtype=float))


def yaw_enu_to_ned(psi_enu: FloatArray | float) -> FloatArray | float:
    """Heading in rad, counter-clockwise from east (ENU) -> clockwise from north (NED).

    psi_NED = pi/2 - psi_ENU, wrapped to (-pi, pi].
    """
    return wrap_pi(math.pi / 2 - np.asarray(psi_enu, dtype=float))


def yaw_rate_ned_to_enu(r_ned: FloatArray | float) -> FloatArray | float:
    """Yaw rate in rad/s about NED down -> about ENU up: r_ENU = -r_NED."""
    out = -np.asarray(r_ned, dtype=float)
    return float(out) if out.ndim == 0 else out


def yaw_rate_enu_to_ned(r_enu: FloatArray | float) -> FloatArray | float:
    """Yaw rate in rad/s about ENU up -> about NED down: r_NED = -r_ENU."""
    return yaw_rate_ned_to_enu(r_enu)


def _scalar_or_array(x: np.ndarray | float) -> FloatArray | float:
    a = np.asarray(x, dtype=float)
    return float(a) if a.ndim == 0 else a


def tilt_to_body(
    theta_d: FloatArray | float, phi_d: FloatArray | float, yaw_enu: FloatArray | float, g: float
) -> tuple[FloatArray | float, FloatArray | float]:
    """World-frame tilt demands (rad) -> FRD small-angle (roll, pitch) in rad.

    a_x = g theta_d (east) and a_y = -g phi_d (north) are the demanded world ENU
    accelerations in m/s^2. With the heading yaw_enu (rad, from east,
    counter-clockwise) forward = (cos psi, sin psi) and right = (sin psi, -cos psi);
    pitch = -a_forward / g (nose down accelerates forward) and roll = a_right / g
    (right wing down accelerates to the right). ``g`` in m/s^2. Not clipped.
    """
    th = np.asarray(theta_d, dtype=float)
    ph = np.asarray(phi_d, dtype=float)
    psi = np.asarray(yaw_enu, dtype=float)
    ax, ay = g * th, -g * ph
    c, s = np.cos(psi), np.sin(psi)
    a_fwd = ax * c + ay * s
    a_right = ax * s - ay * c
    return _scalar_or_array(a_right / g), _scalar_or_array(-a_fwd / g)


def body_to_tilt(
    roll: FloatArray | float, pitch: FloatArray | float, yaw_enu: FloatArray | float, g: float
) -> tuple[FloatArray | float, FloatArray | float]:
    """FRD small-angle (roll, pitch) in rad at heading yaw_enu -> world tilt (theta, phi) in rad.

    The exact inverse of :func:`tilt_to_body`: a_forward = -g pitch, a_right = g roll,
    a = a_forward (cos psi, sin psi) + a_right (sin psi, -cos psi) in ENU, then
    theta = a_x / g and phi = -a_y / g.
    """
    r = np.asarray(roll, dtype=float)
    p = np.asarray(pitch, dtype=float)
    psi = np.asarray(yaw_enu, dtype=float)
    a_fwd, a_right = -g * p, g * r
    c, s = np.cos(psi), np.sin(psi)
    ax = a_fwd * c + a_right * s
    ay = a_fwd * s - a_right * c
    return _scalar_or_array(ax / g), _scalar_or_array(-ay / g)


def euler_to_quaternion(
    roll: FloatArray | float, pitch: FloatArray | float, yaw_ned: FloatArray | float
) -> FloatArray:
    """FRD Euler angles (rad; ZYX order: yaw about NED down, then pitch, then roll)
    -> unit quaternion (w, x, y, z), shape (..., 4).

    The quaternion is the attitude of BODY_FRD relative to LOCAL_NED (it rotates NED
    into body axes), the convention of SET_ATTITUDE_TARGET.q and of pymavlink's
    ``Quaternion([roll, pitch, yaw]).q``.
    """
    r = np.asarray(roll, dtype=float) / 2
    p = np.asarray(pitch, dtype=float) / 2
    y = np.asarray(yaw_ned, dtype=float) / 2
    cr, sr = np.cos(r), np.sin(r)
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    yq = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return np.stack([w, x, yq, z], axis=-1)


def quaternion_to_euler(q: FloatArray) -> tuple[FloatArray | float, FloatArray | float, FloatArray | float]:
    """Quaternion (..., 4) as (w, x, y, z), BODY_FRD relative to LOCAL_NED -> (roll, pitch, yaw_ned) in rad.

    The quaternion is normalized first (callers that must reject non-unit input check
    the norm themselves). Pitch is in [-pi/2, pi/2], roll and yaw in (-pi, pi].
    """
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"expected a quaternion of shape (..., 4), got {a.shape}")
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return _scalar_or_array(roll), _scalar_or_array(pitch), _scalar_or_array(wrap_pi(yaw))


@dataclass(frozen=True)
class AttitudeCommand:
    """One SET_ATTITUDE_TARGET worth of command, in MAVLink's frames."""

    q: tuple[float, float, float, float]
    """Unit quaternion (w, x, y, z), BODY_FRD relative to LOCAL_NED."""
    thrust: float
    """Normalized collective thrust 0..1 (after tilt compensation and clipping)."""
    roll: float
    """FRD roll in rad, positive right wing down (after clipping)."""
    pitch: float
    """FRD pitch in rad, positive nose up (after clipping)."""
    yaw_ned: float
    """Heading demand in rad, clockwise from north, in (-pi, pi]."""


def attitude_target_type_mask() -> int:
    """The SET_ATTITUDE_TARGET type_mask gcs always sends: 7 (ignore body rates).

    THROTTLE_IGNORE (64) is never set (docs/method.md §7).
    """
    return TYPE_MASK_ATTITUDE_ONLY


def _finite_or(value: float, fallback: float) -> float:
    return float(value) if math.isfinite(value) else fallback


def build_attitude_command(
    u: FloatArray,
    yaw_demand_enu: float,
    current_yaw_enu: float,
    model: VehicleModel,
    thrust_map: ThrustMap,
    limits: ProtectionLimits,
) -> AttitudeCommand:
    """Turn one drone's model input into an attitude command (docs/method.md §7).

    ``u`` = (theta_d, phi_d, dF_d, r_d): world-frame tilt demands in rad, thrust
    deviation from hover in N, yaw-rate demand in rad/s (not used here: the heading
    demand ``yaw_demand_enu``, rad ENU, is the caller's integral of r_d, and type_mask 7
    ignores rates). ``current_yaw_enu`` (rad ENU) is the vehicle's measured heading.

    Steps: rotate the tilt demands into the current heading (:func:`tilt_to_body`);
    clip roll and pitch to +-limits.max_tilt (inclination protection, always on);
    T = hover + (dF_d / m) / slope; divide by cos(roll) cos(pitch) if
    ``thrust_map.tilt_compensation``; clip T to [thrust_min, thrust_max]; quaternion
    from (roll, pitch, yaw demand in NED).

    NaN handling: a NaN tilt or thrust entry counts as 0 (level, hover), as in
    :meth:`gcs.protection.InputBounds.clip`; a NaN heading demand falls back to the
    current heading, and a NaN current heading to the demand (both NaN: 0, east), so a
    corrupt input never reaches the vehicle as anything but a level hover.
    """
    arr = np.asarray(u, dtype=float)
    if arr.shape != (4,):
        raise ValueError(f"u must have shape (4,) = (theta_d, phi_d, dF_d, r_d), got {arr.shape}")
    theta_d, phi_d, dF = (float(v) if math.isfinite(v) else 0.0 for v in arr[:3])
    cur = float(current_yaw_enu)
    dem = float(yaw_demand_enu)
    cur = _finite_or(cur, _finite_or(dem, 0.0))
    dem = _finite_or(dem, cur)

    roll, pitch = tilt_to_body(theta_d, phi_d, cur, model.g)
    roll = float(np.clip(roll, -limits.max_tilt, limits.max_tilt))
    pitch = float(np.clip(pitch, -limits.max_tilt, limits.max_tilt))

    thrust = float(thrust_map.to_normalized(dF, model.mass, model.g))
    if thrust_map.tilt_compensation:
        thrust /= math.cos(roll) * math.cos(pitch)
    thrust = float(np.clip(thrust, limits.thrust_min, limits.thrust_max))

    yaw_ned = float(yaw_enu_to_ned(dem))
    q = euler_to_quaternion(roll, pitch, yaw_ned)
    return AttitudeCommand(
        q=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        thrust=thrust,
        roll=roll,
        pitch=pitch,
        yaw_ned=yaw_ned,
    )
