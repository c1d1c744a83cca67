"""The one place where the controller's frames meet MAVLink's (docs/method.md §2, §7).

Controller side: local **ENU** (x east, y north, z up, metres), yaw psi_ENU measured
counter-clockwise from east, body **FLU** (forward, left, up).

MAVLink side: LOCAL_NED (x north, y east, z down), yaw psi_NED measured clockwise
from north, body **FRD** (forward, right, down); roll positive right wing down, pitch
positive nose up.

Pure functions, no I/O. Angles in rad, positions in m, velocities in m/s, rates in
rad/s, accelerations in m/s^2, thrust normalized 0..1 and thrust deviations in N.

Two forms of each angle conversion: the array form (the plain name) accepts scalars
or numpy arrays (broadcasting); the scalar form (``*_scalar``) takes and returns plain
floats with :mod:`math`, some ten times faster on one value, for the per-message paths
(the station's telemetry, the mock vehicle). Both forms run the same arithmetic (one
private kernel per conversion, fed ``math`` or ``numpy`` trigonometry), so they agree
to the bit wherever ``math`` and ``numpy`` do, and tests/test_frames.py checks them
against each other and against ``scipy.spatial.transform.Rotation``.

Conversions:

* vectors: ENU (e, n, u) <-> NED (n, e, -u); FLU (f, l, u) <-> FRD (f, -l, -u);
* yaw: psi_ENU = pi/2 - psi_NED (wrapped to (-pi, pi]); yaw rate r_ENU = -r_NED;
* wrapping: commands and errors wrap to (-pi, pi] (:func:`wrap_pi`); a measured heading
  wraps into [center - pi, center + pi) about the heading demand (:func:`wrap_angle`),
  so the tracking error never jumps by 2 pi;
* tilt: the model's world-frame tilt demands (theta_d, phi_d) are the horizontal
  accelerations a_x = g theta_d (east), a_y = -g phi_d (north). Rotated into the
  heading, forward = (cos psi, sin psi) and right = (sin psi, -cos psi) in ENU, the
  FRD small-angle attitude is pitch = -a_forward / g, roll = a_right / g;
* quaternion: (w, x, y, z) of the ZYX (yaw, then pitch, then roll) Euler sequence,
  the attitude of BODY_FRD relative to LOCAL_NED, as MAVLink's ATTITUDE_QUATERNION and
  SET_ATTITUDE_TARGET and pymavlink's :class:`pymavlink.quaternion.Quaternion` use;
* measurement: ATTITUDE (roll, pitch, yaw_NED, yawspeed) with the ENU position and
  velocity -> the model's state (x, xdot, theta, y, ydot, phi, z, zdot, psi, r), the
  inverse of the command mapping (:func:`measured_state`; the live station and the
  replay both measure with it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from ..model import GRAVITY, VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from ..types import FloatArray

__all__ = [
    "AttitudeCommand",
    "TYPE_MASK_ATTITUDE_ONLY",
    "TYPE_MASK_THROTTLE_IGNORE",
    "attitude_target_type_mask",
    "attitude_to_state",
    "attitude_to_state_scalar",
    "body_to_tilt",
    "body_to_tilt_scalar",
    "build_attitude_command",
    "build_attitude_commands",
    "CommandShape",
    "enu_to_ned",
    "euler_to_quaternion",
    "flu_to_frd",
    "frd_to_flu",
    "measured_state",
    "measured_state_scalar",
    "ned_to_enu",
    "quaternion_to_euler",
    "quaternion_to_euler_scalar",
    "tilt_to_body",
    "tilt_to_body_scalar",
    "wrap_angle",
    "wrap_pi",
    "wrap_pi_scalar",
    "yaw_enu_to_ned",
    "yaw_enu_to_ned_scalar",
    "yaw_ned_to_enu",
    "yaw_ned_to_enu_scalar",
    "yaw_ned_to_enu_unwrapped",
    "yaw_rate_enu_to_ned",
    "yaw_rate_ned_to_enu",
]

TYPE_MASK_ATTITUDE_ONLY = 7
"""SET_ATTITUDE_TARGET type_mask that ignores the three body rates (bits 0-2)."""

TYPE_MASK_THROTTLE_IGNORE = 64
"""ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE: never set it (docs/method.md §7)."""

TYPE_MASK_ATTITUDE_IGNORE = 128
"""ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE."""


_TWO_PI = 2.0 * math.pi


def wrap_pi(angle: FloatArray | float) -> FloatArray | float:
    """Wrap an angle in rad to (-pi, pi]; pi stays pi and -pi becomes pi."""
    a = np.asarray(angle, dtype=float)
    out = math.pi - np.mod(math.pi - a, _TWO_PI)
    return float(out) if out.ndim == 0 else out


def wrap_pi_scalar(angle: float) -> float:
    """:func:`wrap_pi` of a float (rad), in plain floats."""
    return math.pi - ((math.pi - angle) % _TWO_PI)


@overload
def wrap_angle(angle: float, center: float = 0.0) -> float: ...
@overload
def wrap_angle(angle: FloatArray, center: FloatArray | float = 0.0) -> FloatArray: ...
def wrap_angle(angle: FloatArray | float, center: FloatArray | float = 0.0) -> FloatArray | float:
    """``angle`` (rad) wrapped into ``[center - pi, center + pi)``, floats or arrays
    (broadcasting) alike: Python's and numpy's ``%`` are both the floored modulo, so
    the two give the same bits. The measured heading wraps about the heading demand."""
    return (angle - center + math.pi) % _TWO_PI - math.pi + center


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


def yaw_ned_to_enu_unwrapped(psi_ned: FloatArray) -> FloatArray:
    """A series of NED headings (rad, in time order) -> ENU headings, unwrapped
    (``numpy.unwrap`` of pi/2 - psi_NED: continuous, no 2 pi jumps)."""
    return np.unwrap(math.pi / 2 - np.asarray(psi_ned, dtype=float))


def yaw_ned_to_enu_scalar(psi_ned: float) -> float:
    """:func:`yaw_ned_to_enu` of a float (rad)."""
    return wrap_pi_scalar(math.pi / 2 - psi_ned)


def yaw_enu_to_ned_scalar(psi_enu: float) -> float:
    """:func:`yaw_enu_to_ned` of a float (rad)."""
    return wrap_pi_scalar(math.pi / 2 - psi_enu)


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


def _tilt_to_body(th: Any, ph: Any, c: Any, s: Any, g: Any) -> tuple[Any, Any]:
    """The kernel of :func:`tilt_to_body`, floats or arrays: c, s = cos, sin of yaw_ENU."""
    ax, ay = g * th, -g * ph
    a_fwd = ax * c + ay * s
    a_right = ax * s - ay * c
    return a_right / g, -a_fwd / g


def _body_to_tilt(roll: Any, pitch: Any, c: Any, s: Any, g: Any) -> tuple[Any, Any]:
    """The kernel of :func:`body_to_tilt`, floats or arrays: c, s = cos, sin of yaw_ENU
    (= sin, cos of yaw_NED: the measurement passes those)."""
    a_fwd, a_right = -g * pitch, g * roll
    ax = a_fwd * c + a_right * s
    ay = a_fwd * s - a_right * c
    return ax / g, -ay / g


def tilt_to_body(
    theta_d: FloatArray | float, phi_d: FloatArray | float, yaw_enu: FloatArray | float, g: FloatArray | float
) -> tuple[FloatArray | float, FloatArray | float]:
    """World-frame tilt demands (rad) -> FRD small-angle (roll, pitch) in rad.

    a_x = g theta_d (east) and a_y = -g phi_d (north) are the demanded world ENU
    accelerations in m/s^2. With the heading yaw_enu (rad, from east,
    counter-clockwise) forward = (cos psi, sin psi) and right = (sin psi, -cos psi);
    pitch = -a_forward / g (nose down accelerates forward) and roll = a_right / g
    (right wing down accelerates to the right). ``g`` in m/s^2 (per drone, broadcasting,
    or one value). Not clipped.
    """
    psi = np.asarray(yaw_enu, dtype=float)
    roll, pitch = _tilt_to_body(
        np.asarray(theta_d, dtype=float), np.asarray(phi_d, dtype=float), np.cos(psi), np.sin(psi), g
    )
    return _scalar_or_array(roll), _scalar_or_array(pitch)


def tilt_to_body_scalar(theta_d: float, phi_d: float, yaw_enu: float, g: float) -> tuple[float, float]:
    """:func:`tilt_to_body` of floats: (roll, pitch) FRD in rad."""
    return _tilt_to_body(theta_d, phi_d, math.cos(yaw_enu), math.sin(yaw_enu), g)


def body_to_tilt(
    roll: FloatArray | float, pitch: FloatArray | float, yaw_enu: FloatArray | float, g: FloatArray | float
) -> tuple[FloatArray | float, FloatArray | float]:
    """FRD small-angle (roll, pitch) in rad at heading yaw_enu -> world tilt (theta, phi) in rad.

    The exact inverse of :func:`tilt_to_body`: a_forward = -g pitch, a_right = g roll,
    a = a_forward (cos psi, sin psi) + a_right (sin psi, -cos psi) in ENU, then
    theta = a_x / g and phi = -a_y / g.
    """
    psi = np.asarray(yaw_enu, dtype=float)
    theta, phi = _body_to_tilt(
        np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float), np.cos(psi), np.sin(psi), g
    )
    return _scalar_or_array(theta), _scalar_or_array(phi)


def body_to_tilt_scalar(roll: float, pitch: float, yaw_enu: float, g: float) -> tuple[float, float]:
    """:func:`body_to_tilt` of floats: world (theta, phi) in rad."""
    return _body_to_tilt(roll, pitch, math.cos(yaw_enu), math.sin(yaw_enu), g)


def euler_to_quaternion(roll: FloatArray | float, pitch: FloatArray | float, yaw_ned: FloatArray | float) -> FloatArray:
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


def _euler_terms(w: Any, x: Any, y: Any, z: Any) -> tuple[tuple[Any, Any], Any, tuple[Any, Any]]:
    """The ZYX Euler extraction of a unit quaternion, floats or arrays: the atan2
    arguments of roll, the sine of pitch (unclipped) and the atan2 arguments of yaw."""
    return (
        (2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        2 * (w * y - z * x),
        (2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    )


def quaternion_to_euler(q: FloatArray) -> tuple[FloatArray | float, FloatArray | float, FloatArray | float]:
    """Quaternion (..., 4) as (w, x, y, z), BODY_FRD relative to LOCAL_NED -> (roll, pitch, yaw_ned) in rad.

    The quaternion is normalized first (callers that must reject non-unit input check
    the norm themselves). Pitch is in [-pi/2, pi/2], roll and yaw in (-pi, pi].
    """
    a = np.asarray(q, dtype=float)
    if a.shape[-1:] != (4,):
        raise ValueError(f"expected a quaternion of shape (..., 4), got {a.shape}")
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    r_args, sp, y_args = _euler_terms(a[..., 0], a[..., 1], a[..., 2], a[..., 3])
    roll = np.arctan2(*r_args)
    pitch = np.arcsin(np.clip(sp, -1.0, 1.0))
    yaw = np.arctan2(*y_args)
    return _scalar_or_array(roll), _scalar_or_array(pitch), _scalar_or_array(wrap_pi(yaw))


def quaternion_to_euler_scalar(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """:func:`quaternion_to_euler` of four floats (w, x, y, z): (roll, pitch, yaw_ned) in rad."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    r_args, sp, y_args = _euler_terms(w / n, x / n, y / n, z / n)
    pitch = math.asin(-1.0 if sp < -1.0 else (1.0 if sp > 1.0 else sp))
    return math.atan2(*r_args), pitch, wrap_pi_scalar(math.atan2(*y_args))


def _attitude_to_state(
    roll: Any, pitch: Any, yaw_ned: Any, yawspeed: Any, psi_center: Any, s: Any, c: Any, g: float
) -> tuple[Any, Any, Any, Any]:
    """The kernel of :func:`attitude_to_state`; s, c = sin, cos of yaw_NED."""
    theta, phi = _body_to_tilt(roll, pitch, s, c, g)  # cos, sin of yaw_ENU = pi/2 - yaw_NED
    return theta, phi, wrap_angle(math.pi / 2.0 - yaw_ned, psi_center), -yawspeed


def attitude_to_state(
    roll: FloatArray,
    pitch: FloatArray,
    yaw_ned: FloatArray,
    yawspeed: FloatArray,
    psi_center: FloatArray | float = 0.0,
    g: float = GRAVITY,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """ATTITUDE (FRD roll, pitch, NED yaw in rad; yawspeed in rad/s) -> the model's
    (theta, phi, psi, r), arrays (broadcasting).

    theta, phi: :func:`body_to_tilt` at yaw_ENU = pi/2 - yaw_NED (evaluated with sin and
    cos of yaw_NED); psi = pi/2 - yaw_NED wrapped into [psi_center - pi, psi_center + pi)
    (:func:`wrap_angle`); r = -yawspeed (the FRD body z rate, minus the ENU yaw rate for
    a level vehicle). ``g`` in m/s^2 is the tilt definition's (docs/method.md §2).
    """
    y = np.asarray(yaw_ned, dtype=float)
    return _attitude_to_state(
        np.asarray(roll, dtype=float),
        np.asarray(pitch, dtype=float),
        y,
        np.asarray(yawspeed, dtype=float),
        np.asarray(psi_center, dtype=float),
        np.sin(y),
        np.cos(y),
        g,
    )


def attitude_to_state_scalar(
    roll: float, pitch: float, yaw_ned: float, yawspeed: float, psi_center: float = 0.0, g: float = GRAVITY
) -> tuple[float, float, float, float]:
    """:func:`attitude_to_state` of floats: (theta, phi, psi, r) in rad and rad/s."""
    return _attitude_to_state(roll, pitch, yaw_ned, yawspeed, psi_center, math.sin(yaw_ned), math.cos(yaw_ned), g)


def measured_state(
    position_enu: tuple[FloatArray, FloatArray, FloatArray],
    velocity_enu: tuple[FloatArray, FloatArray, FloatArray],
    roll: FloatArray,
    pitch: FloatArray,
    yaw_ned: FloatArray,
    yawspeed: FloatArray,
    psi_center: FloatArray | float = 0.0,
    g: float = GRAVITY,
) -> FloatArray:
    """The measurement: the 10-state (..., 10) ``(x, xdot, theta, y, ydot, phi, z, zdot,
    psi, r)`` from the mission-frame position (east, north, up; m) and velocity (m/s)
    and the ATTITUDE fields (:func:`attitude_to_state`), arrays of one shape. The
    replay's rebuild of the station's measurements (:mod:`gcs.replay.states`)."""
    (x, y, z), (vx, vy, vz) = position_enu, velocity_enu
    theta, phi, psi, r = attitude_to_state(roll, pitch, yaw_ned, yawspeed, psi_center, g)
    return np.stack(
        np.broadcast_arrays(
            np.asarray(x, dtype=float),
            vx,
            theta,
            np.asarray(y, dtype=float),
            vy,
            phi,
            np.asarray(z, dtype=float),
            vz,
            psi,
            r,
        ),
        axis=-1,
    )


def measured_state_scalar(
    position_enu: tuple[float, float, float],
    velocity_enu: tuple[float, float, float],
    roll: float,
    pitch: float,
    yaw_ned: float,
    yawspeed: float,
    psi_center: float = 0.0,
    g: float = GRAVITY,
) -> FloatArray:
    """:func:`measured_state` of one sample (floats): the state (10,). The live
    station's measurement (:meth:`gcs.mavlink.telemetry.VehicleTelemetry.state_enu`)."""
    (x, y, z), (vx, vy, vz) = position_enu, velocity_enu
    theta, phi, psi, r = _attitude_to_state(
        roll, pitch, yaw_ned, yawspeed, psi_center, math.sin(yaw_ned), math.cos(yaw_ned), g
    )
    return np.array([x, vx, theta, y, vy, phi, z, vz, psi, r], dtype=float)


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


@dataclass(frozen=True)
class CommandShape:
    """The per-vehicle constants that shape a team's attitude commands, arrays (N,):
    gravity g (m/s^2) and mass (kg) of the model, the thrust map's hover thrust and
    slope (m/s^2 per unit of normalized thrust) and tilt compensation, and the
    protection's tilt (rad), yaw-rate (rad/s) and normalized thrust limits."""

    g: FloatArray
    mass: FloatArray
    hover: FloatArray
    slope: FloatArray
    tilt_comp: np.ndarray
    max_tilt: FloatArray
    max_yaw_rate: FloatArray
    thrust_min: FloatArray
    thrust_max: FloatArray

    @classmethod
    def of(
        cls, models: Sequence[VehicleModel], thrust_maps: Sequence[ThrustMap], limits: Sequence[ProtectionLimits]
    ) -> CommandShape:
        """The shape of a team from each vehicle's model, thrust map and protection limits."""

        def a(values: list[float]) -> FloatArray:
            return np.array(values, dtype=float)

        return cls(
            a([m.g for m in models]),
            a([m.mass for m in models]),
            a([tm.hover for tm in thrust_maps]),
            a([tm.slope_value(m.g) for tm, m in zip(thrust_maps, models, strict=True)]),
            np.array([tm.tilt_compensation for tm in thrust_maps], dtype=bool),
            a([lim.max_tilt for lim in limits]),
            a([lim.max_yaw_rate for lim in limits]),
            a([lim.thrust_min for lim in limits]),
            a([lim.thrust_max for lim in limits]),
        )


def build_attitude_commands(
    u: FloatArray, yaw_demand_enu: FloatArray, current_yaw_enu: FloatArray, shape: CommandShape
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`build_attitude_command` for a team in one pass (the station's command tick),
    or for many candidate teams at once (the replay's identification).

    ``u`` (..., N, 4) model inputs (theta_d, phi_d rad, dF_d N, r_d rad/s, r_d unused),
    ``yaw_demand_enu`` and ``current_yaw_enu`` (..., N) rad ENU, ``shape`` the N vehicles'
    constants. Returns (q (..., N, 4) (w, x, y, z) LOCAL_NED -> BODY_FRD, thrust (..., N)
    normalized, roll (..., N), pitch (..., N) rad FRD, yaw_ned (..., N) rad), with the same
    steps, protection (roll and pitch clipped to +-max_tilt, thrust to its limits) and NaN
    (and inf) handling as :func:`build_attitude_command`, in the same floating-point
    operations (the tilt compensation's cosines are numpy's, not :mod:`math`'s:
    tests/test_station_commands.py holds the two within 1e-12)."""
    arr = np.asarray(u, dtype=float)
    n = shape.g.shape[0]
    if arr.shape[-2:] != (n, 4):
        raise ValueError(f"u must have shape (..., {n}, 4) = (theta_d, phi_d, dF_d, r_d) per drone, got {arr.shape}")
    tpd = np.where(np.isfinite(arr[..., :3]), arr[..., :3], 0.0)
    theta_d, phi_d, dF = tpd[..., 0], tpd[..., 1], tpd[..., 2]
    cur = np.asarray(current_yaw_enu, dtype=float)
    dem = np.asarray(yaw_demand_enu, dtype=float)
    dem_ok = np.isfinite(dem)
    cur = np.where(np.isfinite(cur), cur, np.where(dem_ok, dem, 0.0))
    dem = np.where(dem_ok, dem, cur)

    roll, pitch = _tilt_to_body(theta_d, phi_d, np.cos(cur), np.sin(cur), shape.g)
    roll = np.clip(roll, -shape.max_tilt, shape.max_tilt)
    pitch = np.clip(pitch, -shape.max_tilt, shape.max_tilt)

    thrust = shape.hover + (dF / shape.mass) / shape.slope
    thrust = np.where(shape.tilt_comp, thrust / (np.cos(roll) * np.cos(pitch)), thrust)
    thrust = np.clip(thrust, shape.thrust_min, shape.thrust_max)

    yaw_ned = np.asarray(yaw_enu_to_ned(dem))
    q = euler_to_quaternion(roll, pitch, yaw_ned)
    return q, thrust, roll, pitch, yaw_ned
