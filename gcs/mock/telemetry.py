"""What the mock vehicle tells the world: MAVLink messages built from its state, and
the schedule of its telemetry streams (default rates, MAV_CMD_SET_MESSAGE_INTERVAL).

All conversion to NED/FRD goes through :mod:`gcs.mavlink.frames`; geodetic positions
come from the mission origin and the ENU position through ``pymap3d.enu2geodetic``.

Mock-specific debug values, sent as NAMED_VALUE_INT (2 Hz by default, message id 252):

* ``SP_OK``: SET_ATTITUDE_TARGET messages accepted since boot;
* ``SP_REJ``: SET_ATTITUDE_TARGET messages ignored (bad quaternion, THROTTLE_IGNORE, ...);
* ``SP_MASK``: type_mask of the last accepted one (-1 before the first).
"""

from __future__ import annotations

import math
import time
from typing import TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ..mavlink import frames
from ..mavlink.geodesy import EnuToGeodetic, MissionOrigin, enu_to_geodetic
from .config import MockConfig
from .vehicle import ACCEPTED, DENIED, MockAutopilot
from .wire import Layout, Packed

HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
NAMED_VALUE_INT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME

DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    EXTENDED_SYS_STATE: 5.0,
    ATTITUDE: 50.0,
    LOCAL_POSITION_NED: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    ATTITUDE_TARGET: 10.0,
    NAMED_VALUE_INT: 2.0,
    GPS_RAW_INT: 1.0,
    VFR_HUD: 2.0,
    BATTERY_STATUS: 1.0,
    SYSTEM_TIME: 1.0,
    HOME_POSITION: 0.5,
    ATTITUDE_QUATERNION: 0.0,
    GPS_GLOBAL_ORIGIN: 0.0,
}
"""Default stream rates in Hz (0: only on request). Every one of these can be set with
MAV_CMD_SET_MESSAGE_INTERVAL and sent once with MAV_CMD_REQUEST_MESSAGE. The streams
that only ground-station displays need (GPS_RAW_INT, VFR_HUD, BATTERY_STATUS,
SYSTEM_TIME, HOME_POSITION) are slow, as PX4's normal-mode rates, to keep a 100-vehicle
team cheap: about 6 packets/s more per vehicle."""

REQUESTABLE: frozenset[int] = frozenset(DEFAULT_RATES_HZ) | {AUTOPILOT_VERSION}
"""Message ids that MAV_CMD_REQUEST_MESSAGE can ask for."""

_COMMON_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
CAPABILITIES = {
    "px4": _COMMON_CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    "ardupilot": _COMMON_CAPABILITIES,
}
"""AUTOPILOT_VERSION.capabilities per personality: the real autopilot's bits for what the
mock implements (ArduCopter SITL sends 0xFBEF; FTP, terrain, fences, rally points,
global position targets, flight termination and compass calibration are left out). PX4 also
announces its bytewise parameter encoding."""

SW_VERSION = {"px4": (1, 15, 0), "ardupilot": (4, 5, 0)}
"""Firmware version each personality reports (official release), encoded in
AUTOPILOT_VERSION.flight_sw_version as both autopilots do: major << 24 | minor << 16 |
patch << 8 | FIRMWARE_VERSION_TYPE (ArduCopter SITL V4.7.0-dev: 0x04070000)."""

GPS_FIX_TYPE = {"px4": mavlink.GPS_FIX_TYPE_3D_FIX, "ardupilot": mavlink.GPS_FIX_TYPE_3D_FIX}
"""GPS_RAW_INT.fix_type: a plain 3-D fix (ArduCopter SITL reports 6, RTK fixed)."""

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
"""SYS_STATUS bit: present and enabled always, healthy when the vehicle can arm
(MAVSDK's health.is_armable; ArduPilot and PX4 set it so)."""

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)


_ATTITUDE = Layout(mavlink.MAVLink_attitude_message)
_LOCAL_POSITION_NED = Layout(mavlink.MAVLink_local_position_ned_message)
_GLOBAL_POSITION_INT = Layout(mavlink.MAVLink_global_position_int_message)
_ATTITUDE_TARGET = Layout(mavlink.MAVLink_attitude_target_message)
"""The streams sent at tens of Hz go out through :mod:`gcs.mock.wire` (pymavlink's bytes,
without its message objects); the slow ones through pymavlink's encoders."""

Outgoing: TypeAlias = "mavlink.MAVLink_message | Packed"
"""A message for ``MAVLink.send``: a pymavlink message or a :class:`gcs.mock.wire.Packed`."""

MAX_INTERVAL_US = 2**31 - 1
"""Longest message interval, us: MESSAGE_INTERVAL.interval_us is an int32 (about 36 min)."""


class Telemetry:
    """Builds the mock's messages and decides when each stream is due."""

    def __init__(
        self, ap: MockAutopilot, mav: mavlink.MAVLink, config: MockConfig, rng: np.random.Generator, now: float
    ) -> None:
        self.ap = ap
        self.mav = mav
        self.cfg = config
        self.rng = rng
        self.interval: dict[int, float | None] = {
            mid: (1.0 / hz if hz > 0 else None) for mid, hz in DEFAULT_RATES_HZ.items()
        }
        """Current interval in s per message id (None: not streamed)."""
        self.next_due: dict[int, float] = dict.fromkeys(self.interval, now)
        """When each stream is due next, s (monotonic); read only for streams that are on."""
        self._earliest = now
        """min of :attr:`next_due` over the streams that are on (inf: none), kept by
        :meth:`due` and :meth:`set_interval`, the two that change the schedule."""
        self.epoch: float | None = None
        """Stream grid (s, monotonic), or None: each stream's next message one interval
        after its last. Set: after each message, the next is due at the next instant
        ``epoch + k * interval`` (k whole), so that streams of the same interval share
        their instants across the vehicles of one loop (:mod:`gcs.mock.group`); the rates
        are unchanged, only the phase."""
        self.energy_used = 0.0
        lat0, lon0, h0 = config.origin
        self._geodetic = EnuToGeodetic(lat0, lon0, h0)
        self.home_geo = enu_to_geodetic(*config.home, MissionOrigin(lat0, lon0, h0))
        """Home as (lat deg, lon deg, alt m)."""

    # --- schedule -----------------------------------------------------------------------

    def next_deadline(self) -> float:
        """Earliest time (s, monotonic) at which some stream is due."""
        return self._earliest

    def _reschedule(self) -> None:
        due = self.next_due
        self._earliest = min((due[m] for m, iv in self.interval.items() if iv is not None), default=math.inf)

    def due(self, now: float) -> list[Outgoing]:
        """Messages of every stream due at ``now``; reschedules them."""
        if now < self._earliest:
            return []
        out: list[Outgoing] = []
        for mid, iv in self.interval.items():
            if iv is None or now < self.next_due[mid]:
                continue
            if self.epoch is None:
                nxt = self.next_due[mid] + iv
                self.next_due[mid] = nxt if nxt > now - iv else now + iv  # no burst after a stall
            else:  # the grid instant after the last due one (late by less than iv: sent at once, as above)
                nxt = self.epoch + round((self.next_due[mid] - self.epoch) / iv + 1.0) * iv
                if nxt <= now - iv:  # no burst after a stall: the grid instant after now
                    nxt = self.epoch + (math.floor((now - self.epoch) / iv) + 1) * iv
                    if nxt <= now:  # (now - epoch) / iv rounded down across a whole number
                        nxt += iv
                self.next_due[mid] = nxt
            out.extend(self.build(mid, now))
        self._reschedule()
        return out

    def set_interval(self, msgid: int, interval_us: float, now: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default, else the
        interval in microseconds (at most :data:`MAX_INTERVAL_US`, what MESSAGE_INTERVAL
        can report; NaN, inf and longer: DENIED). Returns MAV_RESULT."""
        if msgid not in DEFAULT_RATES_HZ or not math.isfinite(interval_us) or interval_us > MAX_INTERVAL_US:
            return DENIED
        if interval_us < 0:
            self.interval[msgid] = None
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ[msgid]
            self.interval[msgid] = 1.0 / hz if hz > 0 else None
        else:
            self.interval[msgid] = max(interval_us * 1e-6, 1e-3)
        self.next_due[msgid] = now
        self._reschedule()
        return ACCEPTED

    def get_interval_us(self, msgid: int) -> int:
        """Current interval in us as MESSAGE_INTERVAL reports it (-1: off, 0: unknown id)."""
        if msgid not in self.interval:
            return 0
        iv = self.interval[msgid]
        return -1 if iv is None else int(round(iv * 1e6))

    # --- messages -----------------------------------------------------------------------

    def build(self, msgid: int, now: float) -> list[Outgoing]:
        """The message(s) with id ``msgid`` describing the vehicle at ``now``."""
        builder = _BUILDERS.get(msgid)
        if builder is None:
            return []
        if msgid in _NEED_POSITION and now - self.ap.boot_time < self.cfg.position_after_s:
            return self._without_position(msgid, now)
        return builder(self, now)

    def _without_position(self, msgid: int, now: float) -> list[Outgoing]:
        """What a vehicle without a position estimate sends for ``msgid``: nothing, or
        (ArduPilot) GLOBAL_POSITION_INT with lat = lon = 0."""
        if msgid != GLOBAL_POSITION_INT or not self.ap.p.zero_global_position_before_fix:
            return []
        return [Packed(_GLOBAL_POSITION_INT, self._boot_ms(now), 0, 0, 0, 0, 0, 0, 0, 0)]

    def _boot_ms(self, now: float) -> int:
        return int((now - self.ap.boot_time) * 1000) & 0xFFFFFFFF

    def boot_ns(self, now: float) -> int:
        """Time since boot at ``now`` (monotonic s) in ns, at least 1: the clock of
        ``time_boot_ms`` (PX4 answers TIMESYNC from hrt_absolute_time, its time_boot_ms clock)."""
        return max(int((now - self.ap.boot_time) * 1e9), 1)

    def timesync_answer(self, ts1: int, now: float) -> list[Outgoing]:
        """The answer to a TIMESYNC request (tc1 = 0, ts1 = the requester's time):
        tc1 = our time since boot in ns, ts1 echoed (as PX4 and ArduPilot answer)."""
        return [self.mav.timesync_encode(self.boot_ns(now), int(ts1))]

    def heartbeat(self, now: float) -> list[Outgoing]:
        """HEARTBEAT: quadrotor, the personality's autopilot, custom mode, and base_mode as
        the real autopilot sets it (the mode's flags, :mod:`gcs.mock.modes`, and SAFETY_ARMED)."""
        ap = self.ap
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | ap.mode.base_flags
        if ap.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        return [
            self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, ap.p.autopilot, base, ap.mode.custom_mode, status, 3)
        ]

    def sys_status(self, now: float) -> list[Outgoing]:
        """SYS_STATUS: all sensors healthy, the pre-arm check bit (:data:`PREARM`), a simple
        battery that drains while armed (:meth:`battery`)."""
        ap = self.ap
        if ap.armed:
            self.energy_used += 0.1 * (self.interval[SYS_STATUS] or 1.0)
        remaining, volts, current = self.battery()
        health = SENSORS | PREARM if ap.prearm_ok() else SENSORS
        return [
            self.mav.sys_status_encode(
                SENSORS | PREARM,
                SENSORS | PREARM,
                health,
                250,
                int(volts * 1000),
                current,
                int(remaining),
                0,
                0,
                0,
                0,
                0,
                0,
            )
        ]

    def battery(self) -> tuple[float, float, int]:
        """(remaining %, volts, current cA): a 3S pack, 12.6 V full, about 1 % per 10 s of
        flight (drained by :meth:`sys_status`)."""
        remaining = max(0.0, 100.0 - self.energy_used)
        return remaining, 10.5 + 2.1 * remaining / 100.0, 350 if self.ap.armed else 20

    def battery_status(self, now: float) -> list[Outgoing]:
        """BATTERY_STATUS of the pack of :meth:`battery` (one cell voltage entry for the pack, as SITL)."""
        remaining, volts, current = self.battery()
        voltages = [int(volts * 1000)] + [65535] * 9
        consumed = int(self.energy_used * 33.0)  # mAh of a 3300 mAh pack (BATT_CAPACITY)
        return [
            self.mav.battery_status_encode(
                0,
                mavlink.MAV_BATTERY_FUNCTION_ALL,
                mavlink.MAV_BATTERY_TYPE_LIPO,
                32767,
                voltages,
                current,
                consumed,
                -1,
                int(remaining),
                0,
                mavlink.MAV_BATTERY_CHARGE_STATE_OK,
                [0, 0, 0, 0],
                0,
                0,
            )
        ]

    def gps_raw_int(self, now: float) -> list[Outgoing]:
        """GPS_RAW_INT: a 3-D fix at the true position (no ``noise_std``; no random draw), 10 satellites."""
        pos = self.ap.plant.position
        lat, lon, alt = self._geodetic(float(pos[0]), float(pos[1]), float(pos[2]))
        ve, vn = float(self.ap.plant.x[1]), float(self.ap.plant.x[4])
        speed = math.hypot(ve, vn)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000 if speed > 0.05 else 65535
        a_mm = round(alt * 1000)
        return [
            self.mav.gps_raw_int_encode(
                int((now - self.ap.boot_time) * 1e6),
                GPS_FIX_TYPE[self.cfg.autopilot],
                round(lat * 1e7),
                round(lon * 1e7),
                a_mm,
                121,
                200,
                round(speed * 100),
                cog,
                10,
                a_mm,
                300,
                300,
                100,
                0,
                0,
            )
        ]

    def vfr_hud(self, now: float) -> list[Outgoing]:
        """VFR_HUD: ground speed (= airspeed, no wind model), heading deg, throttle %, AMSL altitude, climb rate."""
        ap = self.ap
        x = ap.plant.x
        speed = math.hypot(float(x[1]), float(x[4]))
        hdg = int(math.degrees(ap.attitude()[2]) % 360.0) % 360
        thrust = ap.attitude_target()[1] if ap.armed else 0.0
        # VFR_HUD's throttle is a uint16 percent: a thrust the protection would clip (below
        # 0 on the ground at arming, say) must not stop the stream with a packing error
        throttle = round(100 * min(1.0, max(0.0, thrust))) if math.isfinite(thrust) else 0
        alt = self.home_geo[2] + float(x[6]) - float(ap.home[2])
        return [self.mav.vfr_hud_encode(speed, speed, hdg, throttle, alt, float(x[7]))]

    def system_time(self, now: float) -> list[Outgoing]:
        """SYSTEM_TIME: the wall clock (UNIX us) and time since boot."""
        return [self.mav.system_time_encode(int(time.time() * 1e6), self._boot_ms(now))]

    def extended_sys_state(self, now: float) -> list[Outgoing]:
        """EXTENDED_SYS_STATE: the landed state."""
        return [self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state())]

    def attitude(self, now: float) -> list[Outgoing]:
        """ATTITUDE: FRD roll, pitch, NED yaw (rad) and body rates (rad/s)."""
        roll, pitch, yaw, p, q, r = self.ap.attitude()
        return [Packed(_ATTITUDE, self._boot_ms(now), roll, pitch, yaw, p, q, r)]

    def attitude_quaternion(self, now: float) -> list[Outgoing]:
        """ATTITUDE_QUATERNION: the same attitude as (w, x, y, z), FRD relative to NED."""
        roll, pitch, yaw, p, q, r = self.ap.attitude()
        quat = frames.euler_to_quaternion(roll, pitch, yaw)
        return [self.mav.attitude_quaternion_encode(self._boot_ms(now), *(float(v) for v in quat), p, q, r)]

    def _noisy_position(self) -> tuple[float, float, float]:
        """The ENU position (m) with the position noise: one draw of three normals per
        call when ``noise_std`` > 0 (the same draws, and sums, as on numpy arrays)."""
        x = self.ap.plant.x
        e, n, u = float(x[0]), float(x[3]), float(x[6])
        if self.cfg.noise_std > 0:
            d = self.rng.normal(scale=self.cfg.noise_std, size=3)
            e, n, u = e + float(d[0]), n + float(d[1]), u + float(d[2])
        return e, n, u

    def _reported_velocity(self) -> tuple[float, float, float]:
        """The ENU velocity (m/s) the vehicle reports: the plant's, plus the configured
        horizontal bias (``velocity_bias_east`` / ``_north``)."""
        x = self.ap.plant.x
        return float(x[1]) + self.cfg.velocity_bias_east, float(x[4]) + self.cfg.velocity_bias_north, float(x[7])

    # The two position streams in plain floats: ENU -> NED is (n, e, -u), the
    # arithmetic of frames.enu_to_ned on one vector, so the values are its bits.

    def local_position_ned(self, now: float) -> list[Outgoing]:
        """LOCAL_POSITION_NED about home (the vehicle's own frame), m and m/s, with position noise."""
        e, n, u = self._noisy_position()
        home = self.ap.home
        de, dn, du = e - float(home[0]), n - float(home[1]), u - float(home[2])
        ve, vn, vu = self._reported_velocity()
        return [Packed(_LOCAL_POSITION_NED, self._boot_ms(now), dn, de, -du, vn, ve, -vu)]

    def global_position_int(self, now: float) -> list[Outgoing]:
        """GLOBAL_POSITION_INT from the mission origin and the ENU position (WGS84), with noise."""
        e, n, u = self._noisy_position()
        lat, lon, alt = self._geodetic(e, n, u)  # = pymap3d, 150x faster
        ve, vn, vu = self._reported_velocity()
        hdg = math.degrees(self.ap.attitude()[2]) % 360.0
        return [
            Packed(
                _GLOBAL_POSITION_INT,
                self._boot_ms(now),
                round(lat * 1e7),
                round(lon * 1e7),
                round(alt * 1000),
                round((u - float(self.ap.home[2])) * 1000),
                round(vn * 100.0),  # cm/s NED
                round(ve * 100.0),
                round(-vu * 100.0),
                round(hdg * 100) % 36000,
            )
        ]

    def gps_global_origin(self, now: float) -> list[Outgoing]:
        """GPS_GLOBAL_ORIGIN: home, the origin of the vehicle's local frame."""
        lat, lon, alt = self.home_geo
        return [self.mav.gps_global_origin_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)))]

    def home_position(self, now: float) -> list[Outgoing]:
        """HOME_POSITION: home geodetic, local (0, 0, 0)."""
        lat, lon, alt = self.home_geo
        return [
            self.mav.home_position_encode(
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(alt * 1000)),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                int(time.time() * 1e6),
            )
        ]

    def attitude_target(self, now: float) -> list[Outgoing]:
        """ATTITUDE_TARGET: what the attitude loop tracks now (the accepted setpoint in offboard)."""
        q, thrust = self.ap.attitude_target()
        return [Packed(_ATTITUDE_TARGET, self._boot_ms(now), frames.TYPE_MASK_ATTITUDE_ONLY, q, 0.0, 0.0, 0.0, thrust)]

    def named_values(self, now: float) -> list[Outgoing]:
        """NAMED_VALUE_INT SP_OK, SP_REJ, SP_MASK (module docstring)."""
        ms = self._boot_ms(now)
        ap = self.ap
        values = (
            (b"SP_OK", ap.setpoints_accepted),
            (b"SP_REJ", sum(ap.setpoints_rejected.values())),
            (b"SP_MASK", ap.last_type_mask),
        )
        return [self.mav.named_value_int_encode(ms, name, int(v)) for name, v in values]

    def autopilot_version(self, now: float) -> list[Outgoing]:
        """AUTOPILOT_VERSION: capabilities and the personality's firmware version."""
        major, minor, patch = SW_VERSION[self.cfg.autopilot]
        sw = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        custom = list(b"gcsmock\x00")
        return [
            self.mav.autopilot_version_encode(
                CAPABILITIES[self.cfg.autopilot],
                sw,
                0,
                0,
                0,
                custom,
                [0] * 8,
                [0] * 8,
                0,
                0,
                0x6763730000000000 | self.cfg.sysid,
            )
        ]


_NEED_POSITION = frozenset({LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN, HOME_POSITION})
"""Messages a vehicle sends only once it has a position estimate (``position_after_s``)."""

_BUILDERS = {
    HEARTBEAT: Telemetry.heartbeat,
    SYS_STATUS: Telemetry.sys_status,
    EXTENDED_SYS_STATE: Telemetry.extended_sys_state,
    ATTITUDE: Telemetry.attitude,
    ATTITUDE_QUATERNION: Telemetry.attitude_quaternion,
    LOCAL_POSITION_NED: Telemetry.local_position_ned,
    GLOBAL_POSITION_INT: Telemetry.global_position_int,
    GPS_GLOBAL_ORIGIN: Telemetry.gps_global_origin,
    HOME_POSITION: Telemetry.home_position,
    ATTITUDE_TARGET: Telemetry.attitude_target,
    NAMED_VALUE_INT: Telemetry.named_values,
    AUTOPILOT_VERSION: Telemetry.autopilot_version,
    GPS_RAW_INT: Telemetry.gps_raw_int,
    VFR_HUD: Telemetry.vfr_hud,
    BATTERY_STATUS: Telemetry.battery_status,
    SYSTEM_TIME: Telemetry.system_time,
}
