"""Per-vehicle telemetry: the latest of each message, link statistics, and the
vehicle's state in the controller's frame (docs/method.md §2, §7).

Frames
------
MAVLink reports in NED / FRD:

* ``ATTITUDE``: roll, pitch, yaw (rad) are the ZYX Euler angles of the body frame FRD
  (x forward, y right, z down) relative to local NED; yaw is clockwise from north.
  rollspeed, pitchspeed, yawspeed (rad/s) are FRD body rates.
* ``GLOBAL_POSITION_INT``: lat, lon (degE7), alt (mm AMSL), relative_alt (mm above
  home), vx, vy, vz (cm/s, north, east, DOWN), hdg (cdeg, 65535 unknown); lat = lon = 0
  is no position (ArduPilot streams zeros until its first fix) and is ignored.
* ``LOCAL_POSITION_NED``: x north, y east, z down (m) and their rates (m/s) about the
  vehicle's OWN origin (``GPS_GLOBAL_ORIGIN``): vehicles' local frames differ.

The controller works in the mission ENU frame (x east, y north, z up, metres about
the mission origin; yaw psi counter-clockwise from east) with the state of one drone
ordered ``(x, xdot, theta, y, ydot, phi, z, zdot, psi, r)`` (docs/method.md §2), where theta and
phi are WORLD-frame tilts defined by the linear model ``xdot' = g*theta`` and
``ydot' = -g*phi``. :meth:`VehicleTelemetry.state_enu` converts (the measurement of
:func:`gcs.mavlink.frames.measured_state_scalar`, which the replay shares):

* position: geodetic -> ENU about the mission origin (:mod:`gcs.mavlink.geodesy`);
* velocity: ``(xdot, ydot, zdot) = (v_east, v_north, -v_down)``;
* heading: ``psi = pi/2 - yaw_NED`` (wrapped), ``r = -yawspeed`` (the FRD body z rate,
  equal to minus the ENU yaw rate for a level vehicle);
* tilt (small angle, the exact inverse of the command mapping of docs/method.md §7
  ``pitch = -a_forward/g``, ``roll = a_right/g``): the horizontal acceleration the
  attitude produces is ``a_forward = -g*pitch``, ``a_right = g*roll`` in the heading
  frame; rotated by the heading (forward = (sin yaw, cos yaw), right = (cos yaw,
  -sin yaw) in (east, north)) it is
  ``a_x = a_forward*sin(yaw) + a_right*cos(yaw)``,
  ``a_y = a_forward*cos(yaw) - a_right*sin(yaw)``, and ``theta = a_x/g``,
  ``phi = -a_y/g``. Facing north: theta = roll, phi = pitch; facing east:
  theta = -pitch, phi = roll.

Statistics: messages per second over a sliding window, MAVLink sequence-number loss
per (sysid, compid) with 255 -> 0 wraparound, and the age of the last message.

Time: every record carries its receive time (``time``, ``monotonic``) and, where the
message has it, the vehicle's ``time_boot_ms``. :attr:`VehicleTelemetry.clock`
(:class:`gcs.mavlink.timesync.VehicleClock`) maps vehicle time to station monotonic
time from TIMESYNC answers (:func:`send_timesync` asks) and sees reboots in the
``time_boot_ms`` of ATTITUDE, LOCAL_POSITION_NED and GLOBAL_POSITION_INT;
:meth:`VehicleTelemetry.sample_time` stamps a record with it.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from ..errors import GcsError
from .frames import measured_state_scalar
from .geodesy import MissionOrigin, geodetic_to_enu, local_ned_to_enu
from .link import Received, mavlink
from .timesync import SampleTime, VehicleClock

__all__ = [
    "Attitude",
    "AutopilotVersion",
    "ExtendedSysState",
    "GlobalPosition",
    "GpsGlobalOrigin",
    "Heartbeat",
    "HomePosition",
    "LinkStats",
    "LocalPositionNed",
    "RateMeter",
    "SequenceTracker",
    "StatusText",
    "SysStatus",
    "TelemetryUnavailable",
    "VehicleTelemetry",
    "send_timesync",
]

_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


class TelemetryUnavailable(GcsError):
    """A message the caller needs has not arrived (or is too old). Names the vehicle."""


# -- records ------------------------------------------------------------------------
# Immutable named tuples: the 50 Hz streams make 150 records per vehicle per second, and
# ``tuple.__new__(Attitude, values)`` (:data:`_record`) costs a fifth of a frozen
# dataclass's ``__init__`` (one ``object.__setattr__`` per field); fields are read by name.
_record = tuple.__new__


class Heartbeat(NamedTuple):
    """HEARTBEAT of the vehicle's autopilot component."""

    autopilot: int
    """MAV_AUTOPILOT (12 PX4, 3 ArduPilot)."""
    type: int
    """MAV_TYPE (2 quadrotor, ...)."""
    base_mode: int
    """MAV_MODE_FLAG bits."""
    custom_mode: int
    """Autopilot-specific mode (PX4: main mode << 16 | sub mode << 24; ArduPilot: mode number)."""
    system_status: int
    """MAV_STATE."""
    armed: bool
    """base_mode has MAV_MODE_FLAG_SAFETY_ARMED."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class Attitude(NamedTuple):
    """ATTITUDE: FRD body relative to NED."""

    roll: float
    """rad"""
    pitch: float
    """rad (positive nose up)"""
    yaw: float
    """rad, clockwise from north"""
    rollspeed: float
    """rad/s, body x"""
    pitchspeed: float
    """rad/s, body y"""
    yawspeed: float
    """rad/s, body z (down)"""
    time_boot_ms: int
    """Vehicle time since boot, ms."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class LocalPositionNed(NamedTuple):
    """LOCAL_POSITION_NED about the vehicle's own origin."""

    x: float
    """m north"""
    y: float
    """m east"""
    z: float
    """m down"""
    vx: float
    """m/s north"""
    vy: float
    """m/s east"""
    vz: float
    """m/s down"""
    time_boot_ms: int
    """Vehicle time since boot, ms."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class GlobalPosition(NamedTuple):
    """GLOBAL_POSITION_INT in SI units."""

    lat_deg: float
    """Latitude, degrees."""
    lon_deg: float
    """Longitude, degrees."""
    alt_m: float
    """Altitude AMSL, m."""
    relative_alt_m: float
    """Altitude above home, m."""
    v_north: float
    """m/s"""
    v_east: float
    """m/s"""
    v_down: float
    """m/s"""
    heading_deg: float | None
    """Heading, degrees clockwise from north, None if unknown."""
    time_boot_ms: int
    """Vehicle time since boot, ms."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class ExtendedSysState(NamedTuple):
    """EXTENDED_SYS_STATE."""

    vtol_state: int
    """MAV_VTOL_STATE."""
    landed_state: int
    """MAV_LANDED_STATE (1 on ground, 2 in air, 3 taking off, 4 landing, 0 unknown)."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class SysStatus(NamedTuple):
    """SYS_STATUS in SI units (None where the vehicle reports 'unknown')."""

    sensors_present: int
    """MAV_SYS_STATUS_SENSOR bits."""
    sensors_enabled: int
    """MAV_SYS_STATUS_SENSOR bits."""
    sensors_health: int
    """MAV_SYS_STATUS_SENSOR bits (1 = healthy)."""
    load_pct: float
    """Main loop load, percent."""
    voltage_v: float | None
    """Battery voltage, V."""
    current_a: float | None
    """Battery current, A."""
    battery_remaining_pct: int | None
    """Remaining battery, percent."""
    drop_rate_comm_pct: float
    """Communication drop rate reported by the vehicle, percent."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class HomePosition(NamedTuple):
    """HOME_POSITION."""

    lat_deg: float
    """degrees"""
    lon_deg: float
    """degrees"""
    alt_m: float
    """Altitude AMSL, m."""
    x: float
    """m north in the vehicle's local frame"""
    y: float
    """m east in the vehicle's local frame"""
    z: float
    """m down in the vehicle's local frame"""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class GpsGlobalOrigin(NamedTuple):
    """GPS_GLOBAL_ORIGIN: the geodetic origin of the vehicle's LOCAL_POSITION_NED."""

    lat_deg: float
    """degrees"""
    lon_deg: float
    """degrees"""
    alt_m: float
    """Altitude AMSL, m."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""


class StatusText(NamedTuple):
    """STATUSTEXT: a message of the autopilot's for the operator (e.g. why it refused to arm)."""

    severity: int
    """MAV_SEVERITY (0 emergency .. 7 debug)."""
    text: str
    """The text (at most 50 characters; longer ones are not reassembled)."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""

    def __str__(self) -> str:
        return self.text


STATUSTEXT_KEPT = 32
"""STATUSTEXT messages each vehicle's telemetry keeps (the newest)."""


class AutopilotVersion(NamedTuple):
    """AUTOPILOT_VERSION."""

    capabilities: int
    """MAV_PROTOCOL_CAPABILITY bits."""
    flight_sw_version: int
    """Autopilot version (major << 24 | minor << 16 | patch << 8 | type)."""
    os_sw_version: int
    """Operating system version."""
    board_version: int
    """Board version."""
    vendor_id: int
    """USB vendor id."""
    product_id: int
    """USB product id."""
    uid: int
    """Hardware UID."""
    time: float
    """Receive time, s since epoch."""
    monotonic: float
    """Receive time, time.monotonic() s."""

    @property
    def version_string(self) -> str:
        """``major.minor.patch`` of the flight software."""
        v = self.flight_sw_version
        return f"{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"


# -- statistics -------------------------------------------------------------------------
class SequenceTracker:
    """Packet loss of one MAVLink sender from its sequence numbers (0..255, wrapping).

    A packet up to :attr:`REORDER_WINDOW` numbers behind the last one is a late or
    duplicated packet: counted in :attr:`reordered`, and taken back out of :attr:`lost`
    if its gap had been counted. Any other jump of k (mod 256) counts k lost packets,
    so bursts of up to 255 - REORDER_WINDOW lost packets are counted exactly; longer
    outages (and sender restarts) are undercounted modulo 256 - use the last-heard age
    for those.
    """

    REORDER_WINDOW = 8
    """How far behind (in sequence numbers) a packet may arrive and count as late."""

    __slots__ = ("last", "received", "lost", "reordered")

    def __init__(self) -> None:
        self.last: int | None = None
        """Last in-order sequence number, or None before the first packet."""
        self.received = 0
        """Packets seen."""
        self.lost = 0
        """Packets missing (estimated from gaps)."""
        self.reordered = 0
        """Packets that arrived late or twice."""

    def update(self, seq: int) -> None:
        """Account for one packet with sequence number ``seq``."""
        self.received += 1
        last = self.last
        if last is None:
            self.last = seq
            return
        gap = (seq - last - 1) & 0xFF
        if gap == 0:
            self.last = seq
        elif 256 - gap <= self.REORDER_WINDOW:  # seq is 0..7 behind last: late or duplicate
            self.reordered += 1
            if self.lost > 0 and gap != 255:  # gap 255 is a duplicate of last
                self.lost -= 1
        else:
            self.lost += gap
            self.last = seq

    @property
    def loss_fraction(self) -> float:
        """lost / (received + lost), 0 when nothing was received."""
        total = self.received + self.lost
        return self.lost / total if total else 0.0


class RateMeter:
    """Messages per second over a sliding window of monotonic receive times."""

    __slots__ = ("window_s", "_times")

    def __init__(self, window_s: float = 1.0) -> None:
        if window_s <= 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s = window_s
        """Window length, s."""
        self._times: deque[float] = deque()

    def add(self, t_mono: float) -> None:
        """Count one message received at ``t_mono`` (time.monotonic() s).

        Times older than the window are dropped in bulk, once the oldest is two windows
        old (:meth:`rate` trims exactly): one comparison per message, at most two
        windows of times kept."""
        times = self._times
        times.append(t_mono)
        if times[0] <= t_mono - 2.0 * self.window_s:
            self._trim(t_mono)

    def _trim(self, now: float) -> None:
        times, cut = self._times, now - self.window_s
        while times and times[0] <= cut:
            times.popleft()

    def rate(self, now: float | None = None) -> float:
        """Messages per second over the window ending at ``now`` (default: now)."""
        self._trim(time.monotonic() if now is None else now)
        return len(self._times) / self.window_s


@dataclass(frozen=True)
class LinkStats:
    """Link statistics of one vehicle component (a snapshot)."""

    sysid: int
    """MAVLink system id."""
    compid: int
    """MAVLink component id."""
    messages: int
    """Messages received."""
    rate_hz: float
    """Messages per second over the sliding window."""
    lost: int
    """Packets lost according to sequence numbers."""
    reordered: int
    """Packets that arrived late or twice."""
    loss_fraction: float
    """lost / (received + lost)."""
    last_heard_age_s: float
    """Seconds since the last message (inf if none)."""


@dataclass
class _Component:
    seq: SequenceTracker
    rate: RateMeter
    last_mono: float = -math.inf


# -- the vehicle --------------------------------------------------------------------------
REBOOT_STEP_MS = 1000
"""A step back of time_boot_ms larger than this (ms) may be a vehicle reboot (no link
re-orders telemetry by a second): the same threshold as the clock's
:attr:`gcs.mavlink.timesync.VehicleClock.reboot_step_s`."""


def _newer(prev_ms: int | None, new_ms: int) -> bool:
    """Accept a sample unless it is a late duplicate (older by less than 10 s); a large
    step back is a vehicle reboot and is accepted. (A smaller step back that the
    vehicle's TIMESYNC clock confirms is accepted too: :meth:`VehicleTelemetry._fresh`.)"""
    return prev_ms is None or new_ms >= prev_ms or prev_ms - new_ms > 10_000


class VehicleTelemetry:
    """Everything received from one vehicle (one sysid, its autopilot compid).

    Fed by the router in the event loop thread (:meth:`handle`); read by the station
    in the same thread.
    """

    def __init__(
        self,
        sysid: int,
        compid: int = 1,
        *,
        origin: MissionOrigin | None = None,
        rate_window_s: float = 1.0,
        name: str | None = None,
    ) -> None:
        if not 1 <= sysid <= 255 or not 0 <= compid <= 255:
            raise ValueError(f"bad MAVLink ids sysid={sysid} compid={compid}")
        self.sysid = sysid
        """MAVLink system id of the vehicle."""
        self.compid = compid
        """Component id whose messages make the state (the autopilot, normally 1)."""
        self.origin = origin
        """Mission ENU origin used by :meth:`state_enu` when none is given."""
        self.name = name or f"vehicle {sysid}"
        """Name in messages."""
        self.heartbeat: Heartbeat | None = None
        """Last HEARTBEAT."""
        self.attitude: Attitude | None = None
        """Last ATTITUDE."""
        self.local_position: LocalPositionNed | None = None
        """Last LOCAL_POSITION_NED."""
        self.global_position: GlobalPosition | None = None
        """Last GLOBAL_POSITION_INT with a position (lat = lon = 0 is none)."""
        self.zero_global_positions = 0
        """GLOBAL_POSITION_INT messages with lat = lon = 0 (no position yet), ignored."""
        self.extended_sys_state: ExtendedSysState | None = None
        """Last EXTENDED_SYS_STATE."""
        self.sys_status: SysStatus | None = None
        """Last SYS_STATUS."""
        self.home: HomePosition | None = None
        """Last HOME_POSITION."""
        self.gps_origin: GpsGlobalOrigin | None = None
        """Last GPS_GLOBAL_ORIGIN (origin of LOCAL_POSITION_NED)."""
        self.autopilot_version: AutopilotVersion | None = None
        """Last AUTOPILOT_VERSION."""
        self.status_texts: deque[StatusText] = deque(maxlen=STATUSTEXT_KEPT)
        """The newest STATUSTEXT messages, oldest first."""
        self.clock = VehicleClock()
        """Vehicle time to station time (TIMESYNC offset, reboot detection)."""
        self.last: dict[str, Received] = {}
        """The last message of every type from the autopilot component."""
        self.counts: dict[str, int] = {}
        """Messages per type from the autopilot component."""
        self._window = rate_window_s
        self._components: dict[int, _Component] = {}
        self._waiters: dict[str, list[tuple[Callable[[Any], bool] | None, asyncio.Future[Received]]]] = {}

    # -- input -------------------------------------------------------------------------
    def _component(self, compid: int) -> _Component:
        c = self._components.get(compid)
        if c is None:
            c = self._components[compid] = _Component(SequenceTracker(), RateMeter(self._window))
        return c

    def handle(self, rx: Received) -> None:
        """Take one message from this vehicle (any of its components).

        Only the autopilot component (:attr:`compid`) updates the state; the others
        count in the per-component statistics only (a gimbal's or companion's messages
        must not overwrite the vehicle's).
        """
        msg, t, mono = rx
        header = msg._header  # (pymavlink's get_srcComponent, get_seq and get_type read these)
        compid = header.srcComponent
        comp = self._components.get(compid) or self._component(compid)
        comp.seq.update(header.seq)
        comp.rate.add(mono)
        comp.last_mono = mono
        if compid != self.compid:
            return
        mtype = msg._type
        self.last[mtype] = rx
        counts = self.counts
        counts[mtype] = counts.get(mtype, 0) + 1
        handler = _HANDLERS.get(mtype)
        if handler is not None:
            handler(self, msg, t, mono)
        waiters = self._waiters.get(mtype)
        if waiters:
            keep = []
            for pred, fut in waiters:
                if fut.done():
                    continue
                try:
                    ok = pred is None or pred(msg)
                except Exception as err:  # noqa: BLE001 - a bad predicate fails its own waiter
                    fut.set_exception(err)
                    continue
                if ok:
                    fut.set_result(rx)
                else:
                    keep.append((pred, fut))
            if keep:
                self._waiters[mtype] = keep
            else:
                del self._waiters[mtype]

    def _on_heartbeat(self, m: Any, t: float, mono: float) -> None:
        self.heartbeat = Heartbeat(
            m.autopilot, m.type, m.base_mode, m.custom_mode, m.system_status, bool(m.base_mode & _ARMED), t, mono
        )

    def _on_attitude(self, m: Any, t: float, mono: float) -> None:
        ms = m.time_boot_ms
        self.clock.observe(ms, mono)
        prev = self.attitude
        if prev is not None and ms < prev.time_boot_ms and not self._fresh(prev.time_boot_ms, ms, mono):
            return
        self.attitude = _record(Attitude, (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed, ms, t, mono))

    def _on_local(self, m: Any, t: float, mono: float) -> None:
        ms = m.time_boot_ms
        self.clock.observe(ms, mono)
        prev = self.local_position
        if prev is not None and ms < prev.time_boot_ms and not self._fresh(prev.time_boot_ms, ms, mono):
            return
        self.local_position = _record(LocalPositionNed, (m.x, m.y, m.z, m.vx, m.vy, m.vz, ms, t, mono))

    def _on_global(self, m: Any, t: float, mono: float) -> None:
        ms = m.time_boot_ms
        self.clock.observe(ms, mono)
        lat, lon = m.lat, m.lon
        if lat == 0 and lon == 0:
            # no position yet: ArduPilot streams zeros until its first fix (SITL: for 9 s)
            self.zero_global_positions += 1
            return
        prev = self.global_position
        if prev is not None and ms < prev.time_boot_ms and not self._fresh(prev.time_boot_ms, ms, mono):
            return
        hdg = m.hdg
        self.global_position = _record(
            GlobalPosition,
            (
                lat * 1e-7,
                lon * 1e-7,
                m.alt * 1e-3,
                m.relative_alt * 1e-3,
                m.vx * 0.01,
                m.vy * 0.01,
                m.vz * 0.01,
                None if hdg == 65535 else hdg * 0.01,
                ms,
                t,
                mono,
            ),
        )

    def _fresh(self, prev_ms: int | None, new_ms: int, mono: float) -> bool:
        """Whether a sample replaces the previous one: newer, a reboot (``_newer``), or a
        step back of more than REBOOT_STEP_MS whose own time the re-converged TIMESYNC
        clock maps to at most ``max_delay_s`` before its arrival -- a fresh sample of a
        rebooted vehicle, not a packet seconds late (which the clock would refuse)."""
        if prev_ms is None or _newer(prev_ms, new_ms):
            return True
        return prev_ms - new_ms > REBOOT_STEP_MS and self.clock.plausible(new_ms, mono)

    def _on_timesync(self, m: Any, t: float, mono: float) -> None:
        if m.tc1 != 0:  # an answer (tc1 = 0 is the vehicle asking us)
            self.clock.estimator.answer(int(m.tc1), int(m.ts1), int(round(mono * 1e9)))

    def sample_time(self, rec: Attitude | LocalPositionNed | GlobalPosition) -> SampleTime:
        """When the sample ``rec`` was taken, in station monotonic time (s): its
        ``time_boot_ms`` mapped through :attr:`clock` when the link delay is known and
        significant, else its arrival (:meth:`gcs.mavlink.timesync.VehicleClock.sample_time`)."""
        return self.clock.sample_time(rec.time_boot_ms, rec.monotonic)

    def _on_ext(self, m: Any, t: float, mono: float) -> None:
        self.extended_sys_state = ExtendedSysState(m.vtol_state, m.landed_state, t, mono)

    def _on_sys_status(self, m: Any, t: float, mono: float) -> None:
        self.sys_status = SysStatus(
            m.onboard_control_sensors_present,
            m.onboard_control_sensors_enabled,
            m.onboard_control_sensors_health,
            m.load * 0.1,
            None if m.voltage_battery == 65535 else m.voltage_battery * 1e-3,
            None if m.current_battery == -1 else m.current_battery * 0.01,
            None if m.battery_remaining == -1 else int(m.battery_remaining),
            m.drop_rate_comm * 0.01,
            t,
            mono,
        )

    def _on_home(self, m: Any, t: float, mono: float) -> None:
        self.home = HomePosition(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, m.x, m.y, m.z, t, mono)

    def _on_origin(self, m: Any, t: float, mono: float) -> None:
        self.gps_origin = GpsGlobalOrigin(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3, t, mono)

    def _on_statustext(self, m: Any, t: float, mono: float) -> None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii", "replace")
        self.status_texts.append(StatusText(int(m.severity), text.rstrip("\x00").strip(), t, mono))

    def status_texts_since(self, monotonic: float, max_severity: int = 7) -> list[StatusText]:
        """STATUSTEXT received at or after station time ``monotonic`` (s) with severity
        at most ``max_severity`` (lower is more severe), oldest first."""
        return [s for s in self.status_texts if s.monotonic >= monotonic and s.severity <= max_severity]

    def _on_version(self, m: Any, t: float, mono: float) -> None:
        self.autopilot_version = AutopilotVersion(
            m.capabilities,
            m.flight_sw_version,
            m.os_sw_version,
            m.board_version,
            m.vendor_id,
            m.product_id,
            m.uid,
            t,
            mono,
        )

    # -- waiting ---------------------------------------------------------------------------
    async def wait_for(self, mtype: str, timeout: float, predicate: Callable[[Any], bool] | None = None) -> Received:
        """Wait for the next ``mtype`` message from the autopilot accepted by ``predicate``.

        Raises :class:`TelemetryUnavailable` naming the vehicle after ``timeout`` s.
        """
        fut: asyncio.Future[Received] = asyncio.get_running_loop().create_future()
        self._waiters.setdefault(mtype, []).append((predicate, fut))
        try:
            async with asyncio.timeout(timeout):
                return await fut
        except TimeoutError:
            raise TelemetryUnavailable(f"{self.name}: no {mtype} within {timeout:g} s") from None
        finally:
            fut.cancel()

    # -- statistics ---------------------------------------------------------------------------
    def last_heard_age(self, now: float | None = None) -> float:
        """Seconds since the last message from the autopilot component (inf if never)."""
        c = self._components.get(self.compid)
        if c is None:
            return math.inf
        return (time.monotonic() if now is None else now) - c.last_mono

    def stats(self, compid: int | None = None, now: float | None = None) -> LinkStats:
        """Link statistics of the autopilot component (or of ``compid``)."""
        cid = self.compid if compid is None else compid
        now = time.monotonic() if now is None else now
        c = self._components.get(cid)
        if c is None:
            return LinkStats(self.sysid, cid, 0, 0.0, 0, 0, 0.0, math.inf)
        return LinkStats(
            self.sysid,
            cid,
            c.seq.received,
            c.rate.rate(now),
            c.seq.lost,
            c.seq.reordered,
            c.seq.loss_fraction,
            now - c.last_mono,
        )

    def components(self) -> list[int]:
        """Component ids heard from this system."""
        return sorted(self._components)

    # -- state in the mission frame ----------------------------------------------------------
    def position_enu(self, origin: MissionOrigin | None = None, source: str = "global") -> tuple[float, float, float]:
        """Position (east, north, up) in metres about the mission origin.

        ``source`` "global" uses GLOBAL_POSITION_INT; "local" uses LOCAL_POSITION_NED with
        the vehicle's GPS_GLOBAL_ORIGIN.
        """
        org = self._origin(origin)
        if source == "global":
            gp = self._need(self.global_position, "GLOBAL_POSITION_INT")
            return geodetic_to_enu(gp.lat_deg, gp.lon_deg, gp.alt_m, org)
        if source == "local":
            lp = self._need(self.local_position, "LOCAL_POSITION_NED")
            vo = self._need(self.gps_origin, "GPS_GLOBAL_ORIGIN")
            return local_ned_to_enu(lp.x, lp.y, lp.z, (vo.lat_deg, vo.lon_deg, vo.alt_m), org)
        raise ValueError(f"source must be 'global' or 'local', got {source!r}")

    def velocity_enu(self, source: str = "global") -> tuple[float, float, float]:
        """Velocity (east, north, up) in m/s."""
        if source == "global":
            gp = self._need(self.global_position, "GLOBAL_POSITION_INT")
            return gp.v_east, gp.v_north, -gp.v_down
        if source == "local":
            lp = self._need(self.local_position, "LOCAL_POSITION_NED")
            return lp.vy, lp.vx, -lp.vz
        raise ValueError(f"source must be 'global' or 'local', got {source!r}")

    def state_enu(
        self,
        origin: MissionOrigin | None = None,
        *,
        source: str = "global",
        max_age_s: float | None = None,
        psi_center: float = 0.0,
        now: float | None = None,
    ) -> np.ndarray:
        """The 10-state ``(x, xdot, theta, y, ydot, phi, z, zdot, psi, r)`` in the mission
        ENU frame (m, m/s, rad, rad/s; see the module docstring for every conversion).

        ``psi`` is wrapped into ``[psi_center - pi, psi_center + pi)`` (pass the heading
        demand to avoid a 2*pi jump in the tracking error). Raises
        :class:`TelemetryUnavailable` naming the vehicle and the message if the position
        or attitude never arrived, or is older than ``max_age_s`` seconds.
        """
        att = self._need(self.attitude, "ATTITUDE")
        if max_age_s is not None:
            now = time.monotonic() if now is None else now
            pos_rec = self.global_position if source == "global" else self.local_position
            for rec, label in ((att, "ATTITUDE"), (pos_rec, "position")):
                if rec is not None and now - rec.monotonic > max_age_s:
                    raise TelemetryUnavailable(
                        f"{self.name}: {label} is {now - rec.monotonic:.2f} s old (limit {max_age_s:g} s)"
                    )
        return measured_state_scalar(
            self.position_enu(origin, source),
            self.velocity_enu(source),
            att.roll,
            att.pitch,
            att.yaw,
            att.yawspeed,
            psi_center,
        )

    def _origin(self, origin: MissionOrigin | None) -> MissionOrigin:
        org = origin or self.origin
        if org is None:
            raise ValueError(f"{self.name}: no mission origin given")
        return org

    def _need(self, rec: Any, label: str) -> Any:
        if rec is None:
            raise TelemetryUnavailable(f"{self.name}: no {label} received yet")
        return rec

    def __repr__(self) -> str:
        return f"VehicleTelemetry(sysid={self.sysid}, compid={self.compid})"


_HANDLERS: dict[str, Callable[[VehicleTelemetry, Any, float, float], None]] = {
    "HEARTBEAT": VehicleTelemetry._on_heartbeat,
    "ATTITUDE": VehicleTelemetry._on_attitude,
    "LOCAL_POSITION_NED": VehicleTelemetry._on_local,
    "GLOBAL_POSITION_INT": VehicleTelemetry._on_global,
    "EXTENDED_SYS_STATE": VehicleTelemetry._on_ext,
    "SYS_STATUS": VehicleTelemetry._on_sys_status,
    "HOME_POSITION": VehicleTelemetry._on_home,
    "GPS_GLOBAL_ORIGIN": VehicleTelemetry._on_origin,
    "AUTOPILOT_VERSION": VehicleTelemetry._on_version,
    "TIMESYNC": VehicleTelemetry._on_timesync,
    "STATUSTEXT": VehicleTelemetry._on_statustext,
}


def send_timesync(link: Any, vehicles: list[VehicleTelemetry], now_ns: int | None = None) -> int:
    """Send one TIMESYNC request (``tc1 = 0``, ``ts1`` = station monotonic time, ns) on
    ``link`` and expect its answer from each of ``vehicles`` (those on that link: the
    message has no target, every vehicle on the link answers). Returns ``ts1``.

    ``now_ns`` defaults to ``time.monotonic_ns()`` read just before the send, the same
    clock as the receive stamps of :class:`gcs.mavlink.link.Received`.
    """
    now = time.monotonic_ns() if now_ns is None else int(now_ns)
    ts1 = max([now, 1] + [v.clock.estimator.last_ts1 + 1 for v in vehicles])
    for v in vehicles:
        v.clock.estimator.expect(ts1)
    link.send(link.mav.timesync_encode(0, ts1))
    return ts1
