"""The mock vehicle's flight logic: arming, modes, takeoff and landing, return to
launch, its own position hold, the offboard setpoint path (attitude, and position /
velocity targets) and the offboard and data-link-loss failsafes, all driving the
:class:`gcs.mock.plant.Plant`. Its tunables (takeoff altitude, speeds, tilt limit,
timeouts, failsafe actions) are the :class:`gcs.mock.params.Settings` that the
parameters drive.

No sockets and no clock of its own: the caller passes ``now`` (s, monotonic) to every
method, which keeps the logic testable and deterministic. Time advances only forward:
:meth:`MockAutopilot.advance` integrates up to ``now``, and every command first advances
to its own arrival time, so a setpoint or a mode change takes effect exactly when it
arrives. Within an advance the vehicle's own controllers (position hold, climb and
descent profiles, the heading loop of the offboard path) are sampled at most
``1 / physics_hz`` apart, as they always were; where the input cannot change (on the
ground, idle or disarmed) one exact step covers the whole interval. The arithmetic is
plain floats (the frame conversions are the scalar forms of :mod:`gcs.mavlink.frames`),
about 5 us per sub-step.
MAVLink frames (NED/FRD) appear only at the edges, through :mod:`gcs.mavlink.frames`.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..mavlink import frames
from ..types import FloatArray
from .config import MockConfig
from .modes import Behaviour, Mode
from .params.store import Settings
from .plant import GustModel, Plant

log = logging.getLogger("gcs.mock")

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4

# MAV_LANDED_STATE
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

FORCE_DISARM_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air."""

STREAM_GAP_S = 0.5
"""Setpoints further apart than this (a rate below 2 Hz) break the stream."""
STREAM_MIN_S = 1.0
"""PX4 enters OFFBOARD only after a stream of at least this long."""
LAND_DETECT_S = 0.5
"""Time on the ground in AUTO.LAND before the vehicle disarms."""
RTL_ARRIVED_M = 0.3
"""Return to launch: within this horizontal distance of home (and slower than
:data:`RTL_ARRIVED_MS`) the vehicle lands."""
RTL_ARRIVED_MS = 0.3
"""Return to launch: horizontal speed below which it counts as arrived, m/s."""

# own position controller (hover model: x'' = g theta, theta' = a (theta_d - theta))
KP_XY, KD_XY, A_XY_MAX = 1.8, 2.2, 3.0
KP_Z, KD_Z, A_Z_MAX = 4.0, 3.5, 5.0
CLIMB_ACCEL = 1.0
"""Acceleration and braking in m/s^2 of the takeoff climb profile."""
# SET_POSITION_TARGET_LOCAL_NED
POS_IGNORE = 0b111
VEL_IGNORE = 0b111000
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
FRAME_LOCAL_NED = 1
FRAME_BODY_NED = 8
MIN_SEGMENT_S = 1e-9
"""Advances shorter than this are skipped (the state is that close to ``now``)."""


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@dataclass(frozen=True)
class LocalTarget:
    """An accepted SET_POSITION_TARGET_LOCAL_NED, converted to the mock's ENU frame about
    the mission origin (None: that part is ignored by its type_mask)."""

    pos: tuple[float, float, float] | None
    """Position to hold, ENU m."""
    vel: tuple[float, float, float] | None
    """Velocity (feed-forward with a position), ENU m/s."""
    yaw_enu: float | None
    """Heading, rad ENU."""
    yaw_rate_enu: float | None
    """Yaw rate, rad/s ENU (used when no heading is given)."""


@dataclass(frozen=True)
class Setpoint:
    """An accepted SET_ATTITUDE_TARGET, or (``local`` set) SET_POSITION_TARGET_LOCAL_NED:
    both feed the same offboard stream and timeout, as in PX4."""

    t: float
    """Arrival time, s (monotonic)."""
    roll: float
    """FRD roll, rad."""
    pitch: float
    """FRD pitch, rad."""
    yaw_ned: float
    """Heading, rad NED."""
    thrust: float
    """Normalized thrust 0..1 as received."""
    type_mask: int
    q: tuple[float, float, float, float]
    local: LocalTarget | None = None
    """The position/velocity target (None: an attitude setpoint)."""


class MockAutopilot:
    """One vehicle's autopilot logic and physics."""

    def __init__(
        self, config: MockConfig, now: float, rng: np.random.Generator | None = None, settings: Settings | None = None
    ) -> None:
        self.cfg = config
        self.p = config.personality
        self.tm = config.effective_thrust_map
        self.s = settings if settings is not None else Settings.from_config(config)
        """The tunables parameters drive (takeoff altitude, speeds, tilt limit, timeouts),
        shared with the vehicle's :class:`gcs.mock.params.ParamStore` and read on every use."""
        self.arm_failures: list[str] = []
        """Pre-arm failures (parameters out of range, e.g. ["ANGLE_MAX"]); set by the server."""
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)
        m = config.model
        x0 = np.zeros(10)
        x0[[0, 3, 6]] = config.home
        x0[8] = config.yaw_enu
        self.plant = Plant(m, 1.0 / config.physics_hz, x0)
        self.home = np.array(config.home, dtype=float)
        """Home, ENU m: origin of the vehicle's LOCAL_POSITION_NED."""
        self.gust = GustModel(config.gust_std, config.gust_bound, rng=self.rng) if config.gust_std > 0 else None
        self.boot_time = now
        self._now = now
        self.armed = False
        self.mode: Mode = self.p.mode(self.p.initial_mode)
        self.behaviour = Behaviour.HOLD
        self.hold_pos = self.plant.position
        self.hold_yaw = self.plant.yaw
        self.z_ref = self.hold_pos[2]
        self.takeoff_z = self.hold_pos[2]
        self.vz_ref = 0.0
        self.rtl_z = self.hold_pos[2]
        """Return to launch: the altitude it returns at, ENU up m (same frame as home)."""
        self.rtl_climbing = False
        """Return to launch: still climbing to :attr:`rtl_z` over where it began."""
        self.ground_since: float | None = None
        self.idle_since: float | None = None
        """Since when the vehicle has rested armed on the ground (:meth:`_idle_on_ground`)."""
        self.last_gcs_heartbeat: float | None = None
        """When the last ground-station HEARTBEAT arrived (monotonic s), None: never."""
        self.setpoint: Setpoint | None = None
        self.stream_start: float | None = None
        self.setpoints_accepted = 0
        """Number of SET_ATTITUDE_TARGET accepted."""
        self.setpoints_rejected: Counter[str] = Counter()
        """Rejected SET_ATTITUDE_TARGET by reason."""
        self.last_type_mask = -1
        """type_mask of the last accepted setpoint (-1: none yet)."""
        self.u: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        """Plant input of the last sub-step: (theta_d, phi_d, dF_d, r_d)."""
        self.events: list[tuple[int, str]] = []
        """(MAV_SEVERITY, text) to report in STATUSTEXT; drained by the server."""
        self._last_reject_log = -math.inf
        self._rejects_since_log = 0
        dmin = float(self.tm.to_deviation(config.limits.thrust_min, m.mass, m.g))
        dmax = float(self.tm.to_deviation(config.limits.thrust_max, m.mass, m.g))
        self._dF_range = (dmin, dmax)
        self._sp_input: tuple[Setpoint, float, float, float, float] | None = None
        """The offboard setpoint as the attitude loop takes it: (setpoint, roll, pitch
        (clipped), dF_d, yaw reference ENU), computed once per setpoint."""
        self._gcs_loss_actions = dict(self.p.gcs_loss_actions)
        """The personality's data-link-loss actions by parameter value (read every sub-step)."""

    # --- reporting --------------------------------------------------------------------

    def _event(self, severity: int, text: str) -> None:
        log.info("sysid %d: %s", self.cfg.sysid, text)
        self.events.append((severity, text[:50]))

    def _set_mode(self, mode: Mode, behaviour: Behaviour, now: float) -> None:
        if mode != self.mode:
            self._event(6, f"mode {self.mode.name} -> {mode.name}")
        self.mode = mode
        if behaviour != self.behaviour:
            log.info("sysid %d: behaviour %s -> %s", self.cfg.sysid, self.behaviour.value, behaviour.value)
        self.behaviour = behaviour
        if behaviour == Behaviour.HOLD:
            self._hold_here()
        elif behaviour == Behaviour.LAND:
            self.z_ref = self.plant.position[2]
            self.hold_pos = self.plant.position
            self.ground_since = None
        elif behaviour == Behaviour.RTL:
            self._begin_return()

    def _begin_return(self) -> None:
        """Return to launch: as PX4 and ArduCopter, first up to the return altitude
        (RTL_RETURN_ALT / RTL_ALT above home, or the current altitude if higher) over
        where it is, at the climb rate, then home at that altitude. Neither autopilot's
        cone near home (PX4 RTL_CONE_ANG, ArduCopter RTL_CONE_SLOPE) is modelled."""
        self._hold_here()
        z = float(self.plant.position[2])
        self.rtl_z = max(z, float(self.home[2]) + self.s.rtl_return_alt_m)
        self.rtl_climbing = self.rtl_z - z > 0.05
        self.vz_ref = 0.0
        if self.rtl_climbing:
            self._event(6, f"return: climbing to {self.rtl_z - float(self.home[2]):.1f} m above home")

    def _hold_here(self) -> None:
        self.hold_pos = self.plant.position
        self.hold_yaw = self.plant.yaw
        self.z_ref = self.hold_pos[2]

    @property
    def now(self) -> float:
        """The time (s, monotonic) the state is at."""
        return self._now

    @property
    def time_boot_ms(self) -> int:
        """Milliseconds since boot at the state's time."""
        return int((self._now - self.boot_time) * 1000) & 0xFFFFFFFF

    def landed_state(self) -> int:
        """MAV_LANDED_STATE."""
        if not self.armed:
            return LANDED_ON_GROUND
        if self.behaviour == Behaviour.TAKEOFF:
            return LANDED_TAKEOFF
        if self.plant.on_ground:
            return LANDED_ON_GROUND
        if self.behaviour == Behaviour.LAND:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def attitude(self) -> tuple[float, float, float, float, float, float]:
        """(roll, pitch, yaw_ned, rollspeed, pitchspeed, yawspeed) in rad and rad/s, FRD/NED."""
        x = self.plant.x
        th, ph, psi, r = float(x[2]), float(x[5]), float(x[8]), float(x[9])
        g = self.cfg.model.g
        roll, pitch = frames.tilt_to_body_scalar(th, ph, psi, g)
        dth, dph = self.plant.tilt_rates()
        p, q = frames.tilt_to_body_scalar(dth, dph, psi, g)
        return roll, pitch, frames.yaw_enu_to_ned_scalar(psi), p, q, -r

    def attitude_target(self) -> tuple[tuple[float, float, float, float], float]:
        """The attitude the inner loop is tracking now: (q (w,x,y,z), thrust 0..1)."""
        g = self.cfg.model.g
        sp = self.setpoint
        if self.armed and self.behaviour == Behaviour.OFFBOARD and sp is not None and sp.local is None:
            return sp.q, sp.thrust
        roll, pitch = frames.tilt_to_body_scalar(self.u[0], self.u[1], self.plant.yaw, g)
        yaw_ned = frames.yaw_enu_to_ned_scalar(self.hold_yaw)
        q = frames.euler_to_quaternion(roll, pitch, yaw_ned)
        thrust = float(self.tm.to_normalized(self.u[2], self.cfg.model.mass, g)) if self.armed else 0.0
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3])), thrust

    def prearm_ok(self) -> bool:
        """Whether the pre-arm checks pass (SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK health):
        no parameter out of range and a mode that can be armed in. Being armed or in
        the air does not fail them (they are about the vehicle's configuration)."""
        return not self.arm_failures and self.mode.name not in self.p.unarmable_modes

    def stream_ok(self, now: float) -> bool:
        """True when setpoints have been arriving for > 1 s at > 2 Hz."""
        return (
            self.setpoint is not None
            and self.stream_start is not None
            and now - self.setpoint.t <= STREAM_GAP_S
            and now - self.stream_start >= STREAM_MIN_S
        )

    # --- commands -----------------------------------------------------------------------

    def arm_disarm(self, param1: float, param2: float, now: float) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM (param1 1: arm, 0: disarm; param2 21196: force);
        returns MAV_RESULT. As PX4: param1 rounding to neither 0 nor 1 (NaN, inf, 7) is
        DENIED; a param2 that is not the magic number (NaN, as MAVSDK sends) does not force."""
        self.advance(now)
        if not math.isfinite(param1) or round(param1) not in (0, 1):
            self._event(4, "arm/disarm denied: param1 must be 0 or 1")
            return DENIED
        arm = round(param1) == 1
        if arm:
            if self.armed:
                return ACCEPTED
            if not self.plant.on_ground:
                self._event(4, "arming denied: not on the ground")
                return DENIED
            if self.arm_failures:
                self._event(4, f"PreArm: Check {self.arm_failures[0]}")
                return FAILED
            if self.mode.name in self.p.unarmable_modes:
                self._event(4, f"Arm: {self.mode.name} mode not armable")
                return FAILED
            if self.mode.behaviour == Behaviour.OFFBOARD and self.p.offboard_needs_stream and not self.stream_ok(now):
                self._event(4, "arming denied: no offboard signal")
                return DENIED
            self.armed = True
            self.idle_since = None
            self._event(6, "armed")
            self._set_mode(
                self.mode, Behaviour.OFFBOARD if self.mode.behaviour == Behaviour.OFFBOARD else Behaviour.HOLD, now
            )
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        forced = math.isfinite(param2) and round(param2) == FORCE_DISARM_MAGIC
        if not self.plant.on_ground and not forced:
            self._event(4, "disarming denied: not landed")
            return DENIED
        self._disarm("disarmed by command")
        return ACCEPTED

    def _idle_on_ground(self, now: float) -> bool:
        """Whether the vehicle has rested armed on the ground, neither taking off nor
        landing, for the disarm delay (:attr:`Settings.disarm_delay_s`; 0: never)."""
        delay = self.s.disarm_delay_s
        if delay <= 0 or not self.plant.on_ground or self.behaviour in (Behaviour.TAKEOFF, Behaviour.LAND):
            self.idle_since = None
            return False
        if self.idle_since is None:
            self.idle_since = now
        return now - self.idle_since >= delay

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._event(6, why)
        self.behaviour = Behaviour.HOLD

    def set_mode(self, param1: float, param2: float, param3: float, now: float) -> int:
        """MAV_CMD_DO_SET_MODE; returns MAV_RESULT."""
        self.advance(now)
        mode = self.p.from_set_mode(param1, param2, param3)
        if mode is None:
            self._event(4, f"mode change denied: unknown mode {param1:g}/{param2:g}/{param3:g}")
            return DENIED
        if mode == self.mode:
            return ACCEPTED
        b = mode.behaviour
        if b == Behaviour.OFFBOARD:
            if self.p.offboard_needs_stream:
                if not self.stream_ok(now):
                    self._event(4, f"{mode.name} rejected: need >1 s of setpoints >2 Hz")
                    return TEMPORARILY_REJECTED
            elif not self._setpoint_fresh(now):
                b = Behaviour.HOLD
        elif b == Behaviour.TAKEOFF:
            if not self.armed:
                self._event(4, "takeoff denied: disarmed")
                return DENIED
            return self._start_takeoff(self.home[2] + self.s.takeoff_alt_m, mode, now)
        elif b == Behaviour.RTL:
            return self._start_rtl(mode, now)
        self._set_mode(mode, b, now)
        return ACCEPTED

    def return_to_launch(self, now: float) -> int:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: the personality's RTL mode; returns MAV_RESULT."""
        self.advance(now)
        return self._start_rtl(self.p.mode(self.p.rtl_mode), now)

    def _start_rtl(self, mode: Mode, now: float) -> int:
        if not self.armed:
            self._event(4, f"{mode.name} denied: disarmed")
            return DENIED
        self._set_mode(mode, Behaviour.LAND if self.plant.on_ground else Behaviour.RTL, now)
        return ACCEPTED

    def _setpoint_fresh(self, now: float) -> bool:
        return self.setpoint is not None and now - self.setpoint.t <= self.s.offboard_timeout_s

    def takeoff(self, altitude: float, relative: bool | None, now: float) -> int:
        """MAV_CMD_NAV_TAKEOFF with its altitude (param7 or COMMAND_INT z), in m.

        ``relative``: True if the altitude is above home, False if AMSL, None to follow
        the personality (PX4: AMSL, ArduPilot: relative). NaN: the default height.
        """
        self.advance(now)
        if not self.armed:
            self._event(4, "takeoff denied: disarmed")
            return DENIED
        if self.p.takeoff_needs_offboard_mode and self.mode.behaviour != Behaviour.OFFBOARD:
            self._event(4, f"takeoff denied in {self.mode.name}")
            return DENIED
        if self.mode.name in self.p.takeoff_ignored_modes:
            return ACCEPTED  # and nothing happens, as on the real autopilot
        if not math.isfinite(altitude):
            target = self.home[2] + self.s.takeoff_alt_m
        else:
            rel = (not self.p.takeoff_param7_amsl) if relative is None else relative
            target = self.home[2] + altitude if rel else altitude - self.cfg.origin[2]
        if target < self.plant.position[2] + 0.1 or target > 500:
            self._event(4, f"takeoff denied: target altitude {target:.2f} m ENU")
            return DENIED
        return self._start_takeoff(target, self.p.mode(self.p.takeoff_mode), now)

    def _start_takeoff(self, target_z: float, mode: Mode, now: float) -> int:
        self._set_mode(mode, Behaviour.TAKEOFF, now)
        self.hold_pos = self.plant.position
        self.hold_yaw = self.plant.yaw
        self.z_ref = self.hold_pos[2]
        self.takeoff_z = float(target_z)
        self.vz_ref = 0.0
        self._event(6, f"takeoff to {target_z:.2f} m")
        return ACCEPTED

    def land(self, now: float) -> int:
        """MAV_CMD_NAV_LAND; returns MAV_RESULT."""
        self.advance(now)
        self._set_mode(self.p.mode(self.p.land_mode), Behaviour.LAND, now)
        return ACCEPTED

    # --- setpoints --------------------------------------------------------------------------

    def attitude_setpoint(self, type_mask: int, q: tuple[float, ...], thrust: float, now: float) -> str | None:
        """A SET_ATTITUDE_TARGET addressed to this vehicle. Returns None if accepted,
        else the reason for ignoring it (counted in :attr:`setpoints_rejected`)."""
        self.advance(now)
        reason = self._check_setpoint(type_mask, q, thrust)
        if reason is not None:
            self.setpoints_rejected[reason] += 1
            self._rejects_since_log += 1
            if now - self._last_reject_log >= 1.0:
                log.info(
                    "sysid %d: ignored %d SET_ATTITUDE_TARGET (last: %s, type_mask %d, |q| %.4f)",
                    self.cfg.sysid,
                    self._rejects_since_log,
                    reason,
                    type_mask,
                    math.sqrt(sum(v * v for v in q)),
                )
                self._last_reject_log = now
                self._rejects_since_log = 0
            return reason
        q0, q1, q2, q3 = (float(v) for v in q)  # four: _check_setpoint refused any other length
        q = (q0, q1, q2, q3)
        roll, pitch, yaw_ned = frames.quaternion_to_euler_scalar(q)
        if self.setpoint is None or now - self.setpoint.t > STREAM_GAP_S:
            self.stream_start = now
        self.setpoint = Setpoint(now, roll, pitch, yaw_ned, float(thrust), int(type_mask), q)
        self.setpoints_accepted += 1
        self.last_type_mask = int(type_mask)
        if (
            self.armed
            and not self.p.offboard_loss_leaves_mode
            and self.mode.behaviour == Behaviour.OFFBOARD
            and self.behaviour == Behaviour.HOLD
        ):
            self._set_mode(self.mode, Behaviour.OFFBOARD, now)
        return None

    def local_setpoint(
        self,
        type_mask: int,
        frame: int,
        pos_ned: tuple[float, float, float],
        vel_ned: tuple[float, float, float],
        yaw_ned: float,
        yaw_rate_ned: float,
        now: float,
    ) -> str | None:
        """A SET_POSITION_TARGET_LOCAL_NED addressed to this vehicle (PX4's offboard position
        and velocity control, ArduPilot's GUIDED targets). MAV_FRAME_LOCAL_NED: position
        about home, velocity NED; MAV_FRAME_BODY_NED: velocity forward/right/down in the
        heading frame. Position, velocity or both (velocity as feed-forward); heading,
        yaw rate or neither (hold the heading). Accelerations are not supported. Returns
        None if accepted, else the reason (counted in :attr:`setpoints_rejected`)."""
        self.advance(now)
        reason = self._check_local(type_mask, frame, pos_ned, vel_ned, yaw_ned, yaw_rate_ned)
        if reason is not None:
            self.setpoints_rejected[reason] += 1
            return reason
        psi = self.plant.yaw
        pos = vel = None
        if not type_mask & POS_IGNORE:
            n_, e_, d_ = pos_ned
            pos = (float(self.home[0]) + e_, float(self.home[1]) + n_, float(self.home[2]) - d_)
        if not type_mask & VEL_IGNORE:
            vn, ve, vd = vel_ned
            if frame == FRAME_BODY_NED:  # forward/right in the heading frame
                c, s = math.cos(psi), math.sin(psi)  # psi: ENU heading of the nose
                vel = (vn * c + ve * s, vn * s - ve * c, -vd)
            else:
                vel = (ve, vn, -vd)
        yaw = None if type_mask & YAW_IGNORE else frames.yaw_ned_to_enu_scalar(yaw_ned)
        rate = None if type_mask & YAW_RATE_IGNORE or yaw is not None else -yaw_rate_ned
        target = LocalTarget(pos, vel, yaw, rate)
        if self.setpoint is None or now - self.setpoint.t > STREAM_GAP_S:
            self.stream_start = now
        hover = self.tm.hover
        self.setpoint = Setpoint(
            now, 0.0, 0.0, frames.yaw_enu_to_ned_scalar(psi), hover, int(type_mask), (1.0, 0.0, 0.0, 0.0), target
        )
        if (
            self.armed
            and not self.p.offboard_loss_leaves_mode
            and self.mode.behaviour == Behaviour.OFFBOARD
            and self.behaviour == Behaviour.HOLD
        ):
            self._set_mode(self.mode, Behaviour.OFFBOARD, now)
        return None

    @staticmethod
    def _check_local(
        type_mask: int, frame: int, pos: tuple[float, ...], vel: tuple[float, ...], yaw: float, yaw_rate: float
    ) -> str | None:
        if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
            return "frame"
        if frame == FRAME_BODY_NED and not type_mask & POS_IGNORE:
            return "body_position"
        if (type_mask & POS_IGNORE) not in (0, POS_IGNORE) or (type_mask & VEL_IGNORE) not in (0, VEL_IGNORE):
            return "partial_axes"
        if type_mask & POS_IGNORE and type_mask & VEL_IGNORE:
            return "no_position_or_velocity"
        used = [*(() if type_mask & POS_IGNORE else pos), *(() if type_mask & VEL_IGNORE else vel)]
        if not type_mask & YAW_IGNORE:
            used.append(yaw)
        elif not type_mask & YAW_RATE_IGNORE:
            used.append(yaw_rate)
        if not all(math.isfinite(v) for v in used):
            return "not_finite"
        return None

    def _check_setpoint(self, type_mask: int, q: tuple[float, ...], thrust: float) -> str | None:
        if type_mask & frames.TYPE_MASK_THROTTLE_IGNORE:
            return "throttle_ignore"
        if type_mask & frames.TYPE_MASK_ATTITUDE_IGNORE:
            return "attitude_ignore"
        if self.p.all_or_no_rates and (type_mask & 7) not in (0, 7):
            return "partial_rates"
        if len(q) != 4 or not all(math.isfinite(v) for v in q) or not math.isfinite(thrust):
            return "not_finite"
        if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
            return "non_unit_q"
        if not 0.0 <= thrust <= 1.0:
            return "thrust_range"
        return None

    # --- control and physics ------------------------------------------------------------------

    def _position_hold(
        self,
        rx: float,
        ry: float,
        rz: float,
        vz_ref: float,
        yaw_ref: float,
        az_ff: float = 0.0,
        vx_ref: float = 0.0,
        vy_ref: float = 0.0,
        yaw_rate: float | None = None,
    ) -> tuple[float, float, float, float]:
        m = self.cfg.model
        tilt = self.s.max_tilt
        x = self.plant.x
        px, vx, py, vy, pz, vz, psi = (float(x[i]) for i in (0, 1, 3, 4, 6, 7, 8))
        ahx = KP_XY * (rx - px) + KD_XY * (vx_ref - vx)
        ahy = KP_XY * (ry - py) + KD_XY * (vy_ref - vy)
        n = math.sqrt(ahx * ahx + ahy * ahy)
        if n > A_XY_MAX:
            ahx *= A_XY_MAX / n
            ahy *= A_XY_MAX / n
        theta_d = _clip(ahx / m.g, -tilt, tilt)
        phi_d = _clip(-ahy / m.g, -tilt, tilt)
        a_z = _clip(az_ff + KP_Z * (rz - pz) + KD_Z * (vz_ref - vz), -A_Z_MAX, A_Z_MAX)
        dF = _clip(m.mass * a_z, *self._dF_range)
        if yaw_rate is not None:
            lim = self.cfg.limits.max_yaw_rate
            return theta_d, phi_d, dF, _clip(yaw_rate, -lim, lim)
        return theta_d, phi_d, dF, self._yaw_rate_demand(yaw_ref, psi)

    def _local_input(self, sp: Setpoint, target: LocalTarget) -> tuple[float, float, float, float]:
        """The mock's position controller on a SET_POSITION_TARGET_LOCAL_NED: a position
        (with the velocity as feed-forward) or a velocity alone, limited to the speed
        settings (PX4 MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / _DN)."""
        x = self.plant.x
        vel = target.vel or (0.0, 0.0, 0.0)
        s = self.s
        ve, vn, vu = vel
        h = math.hypot(ve, vn)
        if h > s.xy_vel_max > 0:
            ve, vn = ve * s.xy_vel_max / h, vn * s.xy_vel_max / h
        vu = _clip(vu, -s.z_vel_max_dn, s.z_vel_max_up)
        yaw = target.yaw_enu if target.yaw_enu is not None else self.hold_yaw
        if target.pos is not None:
            return self._position_hold(*target.pos, vu, yaw, 0.0, ve, vn, target.yaw_rate_enu)
        # velocity only: the position terms follow the vehicle (KP * 0)
        px, py, pz = float(x[0]), float(x[3]), float(x[6])
        return self._position_hold(px, py, pz, vu, yaw, 0.0, ve, vn, target.yaw_rate_enu)

    def _yaw_rate_demand(self, yaw_ref_enu: float, psi: float | None = None) -> float:
        err = frames.wrap_pi_scalar(yaw_ref_enu - (self.plant.yaw if psi is None else psi))
        lim = self.cfg.limits.max_yaw_rate
        return _clip(self.cfg.yaw_gain * err, -lim, lim)

    def _setpoint_input(self, sp: Setpoint) -> tuple[Setpoint, float, float, float, float]:
        """What the attitude loop takes from a setpoint: clipped roll and pitch, dF_d, yaw reference."""
        m = self.cfg.model
        lim = self.cfg.limits
        tilt = self.s.max_tilt
        roll = _clip(sp.roll, -tilt, tilt)
        pitch = _clip(sp.pitch, -tilt, tilt)
        thrust = _clip(sp.thrust, lim.thrust_min, lim.thrust_max)
        if self.tm.tilt_compensation:
            # the station divided by cos(roll) cos(pitch): the vertical part is what counts
            thrust *= math.cos(roll) * math.cos(pitch)
        dF = float(self.tm.to_deviation(thrust, m.mass, m.g))
        return sp, roll, pitch, dF, frames.yaw_ned_to_enu_scalar(sp.yaw_ned)

    def _offboard_input(self) -> tuple[float, float, float, float]:
        sp = self.setpoint
        assert sp is not None
        if sp.local is not None:
            return self._local_input(sp, sp.local)
        cached = self._sp_input
        if cached is None or cached[0] is not sp:
            cached = self._sp_input = self._setpoint_input(sp)
        _, roll, pitch, dF, yaw_ref = cached
        psi = self.plant.yaw
        theta_d, phi_d = frames.body_to_tilt_scalar(roll, pitch, psi, self.cfg.model.g)
        return theta_d, phi_d, dF, self._yaw_rate_demand(yaw_ref, psi)

    def _control(self, now: float, dt: float) -> tuple[float, float, float, float]:
        """The input over the sub-step of ``dt`` s ending at ``now`` (state: its start)."""
        m = self.cfg.model
        if not self.armed:
            return 0.0, 0.0, -m.mass * m.g, 0.0  # motors off
        b = self.behaviour
        if b == Behaviour.OFFBOARD:
            if self.setpoint is None or now - self.setpoint.t > self.s.offboard_timeout_s:
                self._offboard_lost(now)
                return self._control(now, dt)
            return self._offboard_input()
        if b == Behaviour.TAKEOFF:
            return self._climb_input(self.takeoff_z, dt)
        if b == Behaviour.RTL:
            return self._climb_input(self.rtl_z, dt) if self.rtl_climbing else self._rtl_input()
        if b == Behaviour.LAND:
            self.z_ref = max(self.z_ref - self.s.land_speed * dt, -0.5)
            hp = self.hold_pos
            return self._position_hold(float(hp[0]), float(hp[1]), self.z_ref, -self.s.land_speed, self.hold_yaw)
        # HOLD
        if self.plant.on_ground:
            return 0.0, 0.0, self._dF_range[0], 0.0  # idle on the ground
        hp = self.hold_pos
        return self._position_hold(float(hp[0]), float(hp[1]), float(hp[2]), 0.0, self.hold_yaw)

    def _climb_input(self, target_z: float, dt: float) -> tuple[float, float, float, float]:
        """Up to ``target_z`` (ENU m) over the hold position: a trapezoidal climb profile
        that accelerates and brakes at CLIMB_ACCEL and cruises at the climb speed."""
        v_goal = min(self.s.climb_speed, math.sqrt(2 * CLIMB_ACCEL * max(target_z - self.z_ref, 0.0)))
        a_ff = _clip((v_goal - self.vz_ref) / dt, -CLIMB_ACCEL, CLIMB_ACCEL)
        self.vz_ref += a_ff * dt
        self.z_ref = min(self.z_ref + self.vz_ref * dt, target_z)
        hp = self.hold_pos
        return self._position_hold(float(hp[0]), float(hp[1]), self.z_ref, self.vz_ref, self.hold_yaw, a_ff)

    def _rtl_input(self) -> tuple[float, float, float, float]:
        """Toward home at the return altitude: the position hold aimed at a point on the
        way, as far ahead as makes its steady speed the return speed (KP lead = KD v)."""
        x = self.plant.x
        px, py = float(x[0]), float(x[3])
        dx, dy = float(self.home[0]) - px, float(self.home[1]) - py
        d = math.hypot(dx, dy)
        lead = self.s.rtl_speed * KD_XY / KP_XY
        k = 1.0 if d <= lead else lead / d
        return self._position_hold(px + k * dx, py + k * dy, float(self.hold_pos[2]), 0.0, self.hold_yaw)

    def _offboard_lost(self, now: float) -> None:
        age = math.inf if self.setpoint is None else now - self.setpoint.t
        if self.p.offboard_loss_leaves_mode:
            action = dict(self.p.offboard_loss_actions).get(int(self.s.offboard_loss_action), "hold")
            if action == "disarm":
                self._event(4, f"offboard lost ({age:.2f} s): disarm")
                self._disarm("disarmed: offboard loss")
            elif action == "land":
                self._event(4, f"offboard lost ({age:.2f} s): {self.p.land_mode}")
                self._set_mode(self.p.mode(self.p.land_mode), Behaviour.LAND, now)
            elif action == "rtl":
                self._event(4, f"offboard lost ({age:.2f} s): {self.p.rtl_mode}")
                self._set_mode(self.p.mode(self.p.rtl_mode), Behaviour.RTL, now)
            else:
                self._event(4, f"offboard lost ({age:.2f} s): {self.p.hold_mode}")
                self._set_mode(self.p.mode(self.p.hold_mode), Behaviour.HOLD, now)
        else:
            self._event(4, f"setpoints lost ({age:.2f} s): holding")
            self._set_mode(self.mode, Behaviour.HOLD, now)

    def _input_is_constant(self) -> bool:
        """True when the input cannot change until the next command: resting on the
        ground with the motors off or idling (no timer runs there either)."""
        if not self.plant.on_ground or self.gust is not None:
            return False
        return not self.armed or self.behaviour == Behaviour.HOLD

    def _airflow(self, T: float) -> FloatArray | None:
        """The air's acceleration on the airframe over the next ``T`` s, ENU m/s^2 (None:
        still air): steady wind, the gust, and linear drag on the velocity at its start
        (held over the sub-step, at most ``1 / physics_hz``)."""
        c = self.cfg
        gust = self.gust.step(T) if self.gust is not None else None
        if not (c.wind_east or c.wind_north or c.drag_per_s):
            return gust
        v = self.plant.velocity
        a = np.array([c.wind_east - c.drag_per_s * v[0], c.wind_north - c.drag_per_s * v[1], 0.0])
        return a if gust is None else a + gust

    def advance(self, now: float) -> None:
        """Advance logic and physics to ``now`` (s, monotonic; an earlier time is a no-op).

        Sub-steps of at most ``1 / physics_hz`` where the input depends on the state
        (the vehicle's controllers are sampled at that period, each sub-step's input
        held over it, the plant stepped exactly); a single exact step where the input is
        constant (:meth:`_input_is_constant`). Timed transitions (offboard timeout,
        data-link loss, land detection) are checked at the end of every sub-step.
        """
        dt = self.plant.dt
        while now - self._now > MIN_SEGMENT_S:
            t0 = self._now
            if self._input_is_constant():
                t1 = now
            else:
                t1 = min(now, t0 + dt)
            T = t1 - t0
            self.u = self._control(t1, T)
            self.plant.advance(self.u, T, self._airflow(T))
            if not self.armed and self.plant.on_ground:
                self.plant.settle_on_ground()
            self._now = t1
            self._transitions(t1)

    def step(self, now: float) -> None:
        """Advance to ``now`` (the fixed-rate entry point: called every ``1 / physics_hz``
        it steps exactly once, as :meth:`advance`)."""
        self.advance(now)

    def next_deadline(self) -> float:
        """The next time (s, monotonic) at which a timer of the vehicle runs out (setpoint
        timeout, data-link loss, land detection); inf if none runs. The sub-steps need
        no wake-up: :meth:`advance` takes them whenever it is called, so an event-driven
        caller advances at its message times and at this deadline, no oftener."""
        t = math.inf
        if not self.armed:
            return t
        if self.behaviour == Behaviour.OFFBOARD and self.setpoint is not None:
            t = self.setpoint.t + self.s.offboard_timeout_s
        if self._gcs_loss_on() and self.last_gcs_heartbeat is not None and not self.plant.on_ground:
            t = min(t, self.last_gcs_heartbeat + self.s.gcs_loss_timeout_s)
        if self.behaviour == Behaviour.LAND and self.ground_since is not None:
            t = min(t, self.ground_since + LAND_DETECT_S)
        return t

    def gcs_heartbeat(self, now: float) -> None:
        """A ground station's HEARTBEAT arrived."""
        self.advance(now)
        self.last_gcs_heartbeat = now

    def _gcs_loss_action(self) -> str:
        """What data-link loss does (NAV_DLL_ACT / FS_GCS_ENABLE): "none", "hold", "land", "rtl", "disarm"."""
        if self.s.gcs_loss_timeout_s <= 0:
            return "none"
        return self._gcs_loss_actions.get(int(self.s.gcs_loss_action), "land")

    def _gcs_loss_on(self) -> bool:
        """Whether the data-link-loss failsafe is on."""
        return self._gcs_loss_action() != "none"

    def _datalink_lost(self, now: float) -> bool:
        t = self.s.gcs_loss_timeout_s
        return (
            self.last_gcs_heartbeat is not None
            and now - self.last_gcs_heartbeat > t
            and self._gcs_loss_on()
            and not self.plant.on_ground
            and self.behaviour in (Behaviour.HOLD, Behaviour.OFFBOARD)
        )

    def _on_datalink_lost(self, now: float) -> None:
        action = self._gcs_loss_action()
        age = now - (self.last_gcs_heartbeat or now)
        if action == "rtl":
            self._event(4, f"GCS link lost ({age:.1f} s): {self.p.rtl_mode}")
            self._set_mode(self.p.mode(self.p.rtl_mode), Behaviour.RTL, now)
        elif action == "hold":
            self._event(4, f"GCS link lost ({age:.1f} s): {self.p.hold_mode}")
            self._set_mode(self.p.mode(self.p.hold_mode), Behaviour.HOLD, now)
            self.last_gcs_heartbeat = None  # once, until a ground station is heard again
        elif action == "disarm":
            self._event(4, f"GCS link lost ({age:.1f} s): disarm")
            self._disarm("disarmed: data-link loss")
        else:
            self._event(4, f"GCS link lost ({age:.1f} s): landing")
            self.land(now)

    def _transitions(self, now: float) -> None:
        if not self.armed:
            return
        if self._datalink_lost(now):
            self._on_datalink_lost(now)
        if self._idle_on_ground(now):
            self._disarm("Disarming motors")
            return
        if self.behaviour == Behaviour.TAKEOFF:
            x = self.plant.x
            if abs(float(x[6]) - self.takeoff_z) < 0.05 and abs(float(x[7])) < 0.2:
                self._event(6, "takeoff complete")
                self._set_mode(self.p.mode(self.p.hold_mode), Behaviour.HOLD, now)
                self.hold_pos = np.array([self.hold_pos[0], self.hold_pos[1], self.takeoff_z])
                self.z_ref = self.takeoff_z
        elif self.behaviour == Behaviour.RTL and self.rtl_climbing:
            x = self.plant.x
            if abs(float(x[6]) - self.rtl_z) < 0.05 and abs(float(x[7])) < 0.2:
                self._event(6, "return altitude reached: returning")
                self.rtl_climbing = False
                self.hold_pos = np.array([self.hold_pos[0], self.hold_pos[1], self.rtl_z])
                self.z_ref = self.rtl_z
        elif self.behaviour == Behaviour.RTL:
            x = self.plant.x
            d = math.hypot(float(x[0]) - float(self.home[0]), float(x[3]) - float(self.home[1]))
            if d < RTL_ARRIVED_M and math.hypot(float(x[1]), float(x[4])) < RTL_ARRIVED_MS:
                self._event(6, "home reached: landing")
                self._set_mode(self.mode, Behaviour.LAND, now)
        elif self.behaviour == Behaviour.LAND:
            if self.plant.on_ground:
                if self.ground_since is None:
                    self.ground_since = now
                elif now - self.ground_since >= LAND_DETECT_S:
                    self._disarm("landed: disarmed")
                    if self.p.offboard_loss_leaves_mode:  # PX4 drops back to its hold mode
                        self.mode = self.p.mode(self.p.hold_mode)
            else:
                self.ground_since = None
