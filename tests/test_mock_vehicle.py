"""The mock vehicle over real UDP on 127.0.0.1, as separate processes, driven by
pymavlink's ``mavutil`` (the station side we did not write). Ports come from the OS
(bind to port 0), never hard-coded, so the file runs under pytest-xdist.

Waiting is for messages, with bounded timeouts; the only sleeps pace the setpoint
stream or fix a measurement window.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pymap3d
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from pymavlink.quaternion import QuaternionBase

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil imported before without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

from gcs.lq import zoh
from gcs.mavlink import frames
from gcs.mock import spawn_mocks, stop_mocks
from gcs.mock.config import DEFAULT_ORIGIN
from gcs.mock.modes import px4_custom_mode
from gcs.mock.plant import Plant
from gcs.model import VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

M = mavutil.mavlink
LOITER = px4_custom_mode(4, 3)
OFFBOARD = px4_custom_mode(6)
SYSID = 7


class Station:
    """A minimal ground station: pymavlink listening with udpin on an OS-chosen port."""

    def __init__(self, port: int = 0) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        self.port: int = self.conn.port.getsockname()[1]
        self.sysid = SYSID
        self._lock = threading.Lock()
        self._stream: threading.Thread | None = None
        self._stream_stop = threading.Event()
        self.setpoint: tuple[list[float], float, int] | None = None
        self.last_setpoint_time = 0.0

    def close(self) -> None:
        self.stop_stream()
        self.conn.close()

    def wait(self, mtype: str | list[str], cond: Callable = lambda m: True, timeout: float = 5.0):
        """First message of ``mtype`` from our vehicle satisfying ``cond``."""
        deadline = time.monotonic() + timeout
        last = None
        while (left := deadline - time.monotonic()) > 0:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.5))
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            last = m
            if cond(m):
                return m
        raise AssertionError(f"no {mtype} satisfying the condition within {timeout} s (last: {last})")

    def latest(self, mtype: str, timeout: float = 2.0):
        """The next ``mtype`` after discarding everything already received."""
        while self.conn.recv_match(blocking=False) is not None:
            pass
        return self.wait(mtype, timeout=timeout)

    def collect(self, mtype: str, duration: float) -> list:
        """All messages of ``mtype`` from our vehicle during ``duration`` s."""
        out = []
        end = time.monotonic() + duration
        while (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=left)
            if m is not None and m.get_srcSystem() == self.sysid:
                out.append(m)
        return out

    def command(self, cmd: int, *params: float, timeout: float = 3.0) -> int:
        """Send COMMAND_LONG (7 params, padded with 0) and return the ACK's MAV_RESULT."""
        p = list(params) + [0.0] * (7 - len(params))
        with self._lock:
            self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout)
        return ack.result

    def set_mode(self, custom: int) -> int:
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def send_setpoint(self, q: list[float], thrust: float, type_mask: int = 7) -> None:
        with self._lock:
            self.conn.mav.set_attitude_target_send(0, self.sysid, 1, type_mask, q, 0.0, 0.0, 0.0, thrust)

    def start_stream(self, q: list[float], thrust: float, type_mask: int = 7, hz: float = 20.0) -> None:
        """Send SET_ATTITUDE_TARGET at ``hz`` from a thread until :meth:`stop_stream`."""
        self.setpoint = (q, thrust, type_mask)
        if self._stream is not None:
            return
        self._stream_stop.clear()

        def run() -> None:
            while not self._stream_stop.is_set():
                q_, t_, mask_ = self.setpoint
                self.send_setpoint(q_, t_, mask_)
                self.last_setpoint_time = time.monotonic()
                self._stream_stop.wait(1.0 / hz)

        self._stream = threading.Thread(target=run, daemon=True)
        self._stream.start()

    def stop_stream(self) -> None:
        self._stream_stop.set()
        if self._stream is not None:
            self._stream.join(2.0)
            self._stream = None

    def named(self, name: str, timeout: float = 3.0) -> int:
        """The next NAMED_VALUE_INT ``name`` of the mock."""
        return self.wait("NAMED_VALUE_INT", lambda m: m.name == name, timeout).value


def q_of(roll: float, pitch: float, yaw_ned: float) -> list[float]:
    """Quaternion by pymavlink, not by our frames module."""
    return [float(v) for v in QuaternionBase([roll, pitch, yaw_ned]).q]


LEVEL_NORTH = q_of(0.0, 0.0, 0.0)


@pytest.fixture
def fly() -> Iterator[Callable[..., Station]]:
    """Start one mock (sysid 7) sending to a fresh Station; returns the Station."""
    started: list = []

    def start(*args: str, listen: bool = False, home: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Station:
        st = Station()
        procs = spawn_mocks(1, st.port, sysid_base=SYSID, homes=[home], args=list(args), listen=listen)
        started.append((st, procs))
        return st

    yield start
    for st, procs in started:
        st.close()
        assert stop_mocks(procs) == [0], "mock did not exit cleanly on SIGTERM"


@pytest.fixture
def heard(fly: Callable[..., Station]) -> Callable[..., Station]:
    """As ``fly``, returning once the mock's first HEARTBEAT has arrived."""

    def start(*args: str, home: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Station:
        st = fly(*args, home=home)
        st.wait("HEARTBEAT")
        return st

    return start


def takeoff(st: Station, alt: float = 1.0) -> None:
    st.wait("HEARTBEAT")  # udpin learns the vehicle's address from its first packet
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    # PX4 reads COMMAND_LONG NAV_TAKEOFF param7 as AMSL
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, DEFAULT_ORIGIN[2] + alt) == 0
    st.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout=8.0)
    st.wait("LOCAL_POSITION_NED", lambda m: abs(m.z + alt) < 0.05 and abs(m.vz) < 0.1, timeout=5.0)


def enter_offboard(st: Station, q: list[float] = LEVEL_NORTH, thrust: float = 0.5) -> None:
    st.start_stream(q, thrust)
    deadline = time.monotonic() + 5.0
    while st.set_mode(OFFBOARD) != M.MAV_RESULT_ACCEPTED:
        assert time.monotonic() < deadline, "OFFBOARD never accepted"
        time.sleep(0.2)
    st.wait("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD, timeout=3.0)


# --- plant (pure) ---------------------------------------------------------------------------


def test_zoh_is_exact_against_fine_integration() -> None:
    from scipy.integrate import solve_ivp

    model = VehicleModel()
    A, B = model.matrices()
    dt = 0.05
    Ad, Bd = zoh(A, B, dt)
    x0 = np.array([1.0, 0.5, 0.1, -1.0, 0.2, -0.05, 2.0, 0.3, 0.4, 0.1])
    u = np.array([0.2, -0.1, 0.01, 1.0])
    sol = solve_ivp(lambda t, x: A @ x + B @ u, (0, dt), x0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, sol.y[:, -1], atol=1e-9)


def test_plant_ground_contact() -> None:
    model = VehicleModel()
    plant = Plant(model, 0.005, np.array([0.0, 0, 0, 0, 0, 0, 0.5, 0, 0, 0]))
    off = np.array([0.3, 0.0, -model.mass * model.g, 0.0])  # motors off, tilted demand
    for _ in range(400):
        plant.step(off)
        assert plant.x[6] >= 0.0
    assert plant.on_ground and plant.x[7] == 0.0
    x_on_ground = plant.x[0]
    for _ in range(200):
        plant.step(off)
    assert plant.x[0] == x_on_ground  # no sliding on the ground
    climb = np.array([0.0, 0.0, 0.2 * model.mass * model.g, 0.0])
    plant.step(climb)
    assert plant.x[6] > 0 and not plant.on_ground


# --- over UDP ---------------------------------------------------------------------------------


def test_heartbeat_identity(fly) -> None:
    st = fly()
    hb = st.wait("HEARTBEAT", timeout=5.0)
    assert hb.get_srcSystem() == SYSID and hb.get_srcComponent() == 1
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER
    assert st.conn.mavlink20()
    es = st.wait("EXTENDED_SYS_STATE")
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    st.wait("SYS_STATUS")


def test_ardupilot_personality(fly) -> None:
    st = fly("--autopilot", "ardupilot")
    hb = st.wait("HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    # ArduCopter takes off only in GUIDED, with param7 relative to home
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_DENIED
    # in GUIDED_NOGPS the takeoff is accepted and ignored (ArduCopter SITL 4.7)
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 20) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    time.sleep(0.5)
    assert st.latest("LOCAL_POSITION_NED").z > -0.01  # still on the ground
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED, no stream needed
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    st.wait("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.0) < 0.05 and abs(m.vz) < 0.1, timeout=8.0)
    # thrust 0.37 is hover and ArduPilot boosts for tilt itself: no vertical acceleration
    # even tilted, while pitching down still accelerates north
    before = st.latest("LOCAL_POSITION_NED")
    st.start_stream(q_of(0.0, -0.1, 0.0), 0.37)
    time.sleep(1.0)
    after = st.latest("LOCAL_POSITION_NED")
    assert abs(after.vz - before.vz) < 0.03
    assert after.vx > 0.5
    hb = st.wait("HEARTBEAT")
    assert hb.custom_mode == 4  # still GUIDED


def test_ardupilot_disarms_when_left_armed_on_the_ground(fly) -> None:
    """As ArduCopter SITL: armed in GUIDED with no takeoff, the vehicle disarms after
    DISARM_DELAY (10 s by default; set to 2 s here through PARAM_SET)."""
    st = fly("--autopilot", "ardupilot")
    st.wait("HEARTBEAT")
    st.conn.mav.param_set_send(SYSID, 1, b"DISARM_DELAY", 2.0, M.MAV_PARAM_TYPE_INT8)
    assert st.wait("PARAM_VALUE", lambda m: m.param_id == "DISARM_DELAY").param_value == 2.0
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    armed_at = time.monotonic()
    st.wait("STATUSTEXT", lambda m: m.text == "Disarming motors", timeout=5.0)
    assert 1.5 < time.monotonic() - armed_at < 4.0
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=3.0)


def test_arm_sets_armed_flag(fly) -> None:
    st = fly()
    st.wait("HEARTBEAT")
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    hb = st.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=3.0)
    assert hb.system_status == M.MAV_STATE_ACTIVE
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=3.0)


def test_takeoff_to_one_metre_and_global_position(fly) -> None:
    home = (3.0, 4.0, 0.0)
    st = fly(home=home)
    takeoff(st, 1.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-1.0, abs=0.05)
    assert abs(lp.x) < 0.02 and abs(lp.y) < 0.02  # the local frame is centred on home
    assert st.wait("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    gp = st.wait("GLOBAL_POSITION_INT")
    e, n, u = pymap3d.geodetic2enu(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, *DEFAULT_ORIGIN)
    assert (e, n, u) == pytest.approx((3.0, 4.0, 1.0), abs=0.05)
    assert gp.relative_alt == pytest.approx(1000, abs=50)
    # a takeoff while disarmed is refused
    st2 = fly()
    st2.wait("HEARTBEAT")
    assert st2.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, DEFAULT_ORIGIN[2] + 1) == M.MAV_RESULT_DENIED


def test_offboard_needs_a_second_of_setpoints(fly) -> None:
    st = fly()
    st.wait("HEARTBEAT")
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.set_mode(OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoints at all
    st.start_stream(LEVEL_NORTH, 0.3)
    t0 = time.monotonic()
    st.wait("NAMED_VALUE_INT", lambda m: m.name == "SP_OK" and m.value > 0, timeout=2.0)
    assert time.monotonic() - t0 < 0.9
    assert st.set_mode(OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED  # stream younger than 1 s
    while time.monotonic() - t0 < 1.3:
        time.sleep(0.05)
    assert st.set_mode(OFFBOARD) == M.MAV_RESULT_ACCEPTED
    st.wait("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD, timeout=2.0)


@pytest.mark.slow
def test_pitch_down_facing_north_accelerates_north(fly) -> None:
    st = fly()
    takeoff(st)
    enter_offboard(st)
    pitch = -0.1  # nose down, heading north (NED yaw 0)
    st.start_stream(q_of(0.0, pitch, 0.0), 0.5 / math.cos(pitch))
    time.sleep(1.0)
    lp = st.latest("LOCAL_POSITION_NED")
    assert lp.vx > 0.5 and lp.x > 0.2, f"pitch down must accelerate north: {lp}"
    assert abs(lp.y) < 0.02 and abs(lp.vy) < 0.05
    assert lp.z == pytest.approx(-1.0, abs=0.05)  # tilt-compensated hover thrust
    att = st.latest("ATTITUDE")
    assert att.pitch == pytest.approx(pitch, abs=0.01) and abs(att.roll) < 0.01 and abs(att.yaw) < 0.01


@pytest.mark.slow
def test_station_command_for_east_rolls_right(fly) -> None:
    """frames.build_attitude_command and the mock agree: theta_d > 0 (east) facing north."""
    st = fly()
    takeoff(st)
    enter_offboard(st)
    cmd = frames.build_attitude_command(
        np.array([0.1, 0.0, 0.0, 0.0]), math.pi / 2, math.pi / 2, VehicleModel(), ThrustMap(0.5), ProtectionLimits()
    )
    assert cmd.roll > 0
    st.start_stream(list(cmd.q), cmd.thrust)
    time.sleep(1.0)
    lp = st.latest("LOCAL_POSITION_NED")
    assert lp.vy > 0.5 and lp.y > 0.2 and abs(lp.x) < 0.02  # east is +y in NED
    assert lp.z == pytest.approx(-1.0, abs=0.05)


@pytest.mark.slow
def test_yaw_tracking_and_heading_frame(fly) -> None:
    """Commanded yaw is tracked (clockwise = +NED yaw); tilt then acts in the new heading."""
    st = fly()
    takeoff(st)
    enter_offboard(st)
    st.start_stream(q_of(0.0, 0.0, math.pi / 2), 0.5)  # turn to face east
    turning = st.wait("ATTITUDE", lambda m: m.yaw > 0.2, timeout=3.0)
    assert turning.yawspeed > 0  # clockwise seen from above
    st.wait("ATTITUDE", lambda m: abs(m.yaw - math.pi / 2) < 0.01 and abs(m.yawspeed) < 0.05, timeout=5.0)
    start = st.latest("LOCAL_POSITION_NED")
    st.start_stream(q_of(0.0, -0.1, math.pi / 2), 0.5 / math.cos(0.1))  # nose down, facing east
    time.sleep(1.0)
    lp = st.latest("LOCAL_POSITION_NED")
    assert lp.vy > 0.5 and lp.y > start.y + 0.2, f"facing east, pitch down must go east: {lp}"
    assert abs(lp.vx - start.vx) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scale", "mask"),
    [(1.01, 7), (1.0, 7 | 64)],
    ids=["non-unit-quaternion", "throttle-ignore"],
)
def test_bad_setpoints_are_ignored(fly, scale: float, mask: int) -> None:
    st = fly()
    takeoff(st)
    enter_offboard(st)
    rejected0 = st.named("SP_REJ")
    bad_q = [scale * v for v in q_of(0.0, -0.3, 0.0)]
    st.start_stream(bad_q, 0.8, type_mask=mask)
    time.sleep(0.6)
    lp = st.latest("LOCAL_POSITION_NED")
    assert abs(lp.vx) < 0.05 and abs(lp.vz) < 0.05, f"an ignored setpoint moved the vehicle: {lp}"
    assert st.named("SP_REJ") >= rejected0 + 5
    # only bad setpoints arrive: the offboard signal is lost and the vehicle holds
    st.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout=3.0)


@pytest.mark.slow
def test_setpoint_loss_returns_to_hold(fly) -> None:
    st = fly()
    takeoff(st)
    enter_offboard(st)
    st.start_stream(q_of(0.0, -0.1, 0.0), 0.5 / math.cos(0.1))
    time.sleep(0.5)
    st.stop_stream()
    t_last = st.last_setpoint_time
    st.wait("STATUSTEXT", lambda m: "offboard lost" in m.text, timeout=3.0)
    assert time.monotonic() - t_last > 0.9  # COM_OF_LOSS_T = 1 s
    st.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout=2.0)
    # it brakes and hovers
    st.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.vx, m.vy) < 0.05 and abs(m.vz) < 0.05, timeout=6.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(-1.0, abs=0.1)


@pytest.mark.slow
def test_land_disarms_on_ground(fly) -> None:
    st = fly()
    takeoff(st)
    assert st.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED  # not while flying
    st.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_LANDING, timeout=2.0)
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=6.0)
    assert st.wait("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    lp = st.wait("LOCAL_POSITION_NED")
    assert lp.z == pytest.approx(0.0, abs=1e-6) and lp.vz == 0.0


def _rate_hz(msgs: list) -> float:
    """Rate of a stream by the vehicle's own timestamps (immune to our scheduling)."""
    assert len(msgs) >= 3, f"only {len(msgs)} messages"
    span = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
    return (len(msgs) - 1) / span


def test_set_message_interval_changes_attitude_rate(fly) -> None:
    st = fly()
    st.latest("ATTITUDE")
    assert _rate_hz(st.collect("ATTITUDE", 1.0)) == pytest.approx(50.0, rel=0.1)
    assert st.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000) == M.MAV_RESULT_ACCEPTED
    st.latest("ATTITUDE")
    assert _rate_hz(st.collect("ATTITUDE", 1.0)) == pytest.approx(10.0, rel=0.1)
    st.conn.mav.command_long_send(
        SYSID, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0
    )
    assert st.wait("MESSAGE_INTERVAL", lambda m: m.message_id == M.MAVLINK_MSG_ID_ATTITUDE).interval_us == 100_000
    assert st.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == M.MAV_RESULT_ACCEPTED
    st.collect("ATTITUDE", 0.1)
    assert st.collect("ATTITUDE", 0.5) == []
    assert st.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) == M.MAV_RESULT_ACCEPTED
    st.latest("ATTITUDE")
    assert _rate_hz(st.collect("ATTITUDE", 0.5)) == pytest.approx(50.0, rel=0.1)  # 0: default again


def test_requested_messages_and_unknown_command(fly) -> None:
    home = (-2.0, 1.0, 0.0)
    st = fly(home=home)
    st.wait("HEARTBEAT")
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = st.wait("AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert st.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
    st.wait("AUTOPILOT_VERSION")
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    hp = st.wait("HOME_POSITION")
    e, n, _ = pymap3d.geodetic2enu(hp.latitude * 1e-7, hp.longitude * 1e-7, hp.altitude * 1e-3, *DEFAULT_ORIGIN)
    assert (e, n) == pytest.approx(home[:2], abs=0.02)
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_DENIED
    assert st.command(M.MAV_CMD_USER_1) == M.MAV_RESULT_UNSUPPORTED


def test_listen_mode(fly) -> None:
    """--listen: the mock binds udpin and answers whoever writes to it."""
    import socket

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    st = Station()
    procs = spawn_mocks(1, port, sysid_base=SYSID, listen=True)
    try:
        out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
        st.conn.close()
        st.conn = out
        out.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = st.wait("HEARTBEAT", timeout=3.0)
        assert hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    finally:
        st.close()
        assert stop_mocks(procs) == [0]


def test_commands_for_other_systems_are_ignored(fly) -> None:
    st = fly()
    st.wait("HEARTBEAT")
    st.conn.mav.command_long_send(SYSID + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(AssertionError):
        st.wait("COMMAND_ACK", timeout=0.5)
    assert not st.latest("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_latency_loss_and_noise_knobs(fly) -> None:
    st = fly("--latency-ms", "100", "--loss", "0.5", "--noise", "0.05", "--seed", "3")
    st.wait("HEARTBEAT", timeout=5.0)
    t0 = time.monotonic()
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED  # ACKs are never dropped
    assert time.monotonic() - t0 >= 0.19  # 100 ms each way
    st.latest("LOCAL_POSITION_NED")
    msgs = st.collect("LOCAL_POSITION_NED", 1.5)
    sent = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 20.0 + 1  # 50 Hz
    assert 0.35 < len(msgs) / sent < 0.65  # half are lost
    xs = np.array([m.x for m in msgs])
    assert 0.03 < xs.std() < 0.07 and abs(xs.mean()) < 0.03  # on the ground, only the noise moves


def test_gust_is_bounded() -> None:
    from gcs.mock.plant import GustModel

    g = GustModel(std=1.0, bound=0.5, rng=np.random.default_rng(0))
    vals = np.array([g.step(0.005) for _ in range(4000)])
    assert np.all(np.abs(vals) <= 0.5) and vals[:, 0].std() > 0.1


def test_mock_vehicle_as_a_thread() -> None:
    """The in-process API the station's --dry-run can use: MockVehicle(...).start()."""
    from gcs.mock import MockConfig, MockVehicle

    st = Station()
    try:
        with MockVehicle(MockConfig(sysid=SYSID, connection=f"udpout:127.0.0.1:{st.port}", home=(1.0, 2.0, 0.0))) as v:
            assert v.running
            hb = st.wait("HEARTBEAT", timeout=3.0)
            assert hb.autopilot == M.MAV_AUTOPILOT_PX4
            assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
            assert v.autopilot.armed
        assert not v.running
    finally:
        st.close()


def _two_stations() -> tuple[Station, Station]:
    """Two Stations listening on consecutive ports (base, base + 1)."""
    for _ in range(20):
        a = Station()
        try:
            return a, Station(a.port + 1)
        except OSError:
            a.close()
    raise RuntimeError("no two consecutive free UDP ports")


def test_cli_runs_a_team_and_stops_cleanly() -> None:
    """`python -m gcs mock --count 2`: one process per vehicle, SIGTERM stops all, exit 0."""
    import signal
    import subprocess
    import sys

    a, b = _two_stations()
    cmd = [
        sys.executable,
        "-m",
        "gcs",
        "mock",
        "--count",
        "2",
        "--base-port",
        str(a.port),
        "--sysid",
        "21",
        "--spacing",
        "3",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(2)]
        assert all(line.startswith("READY sysid=") for line in lines), lines
        pids = [int(line.rsplit("pid=", 1)[1]) for line in lines]
        a.sysid, b.sysid = 21, 22
        assert a.wait("HEARTBEAT", timeout=5.0).get_srcSystem() == 21
        gp = b.wait("GLOBAL_POSITION_INT", timeout=5.0)
        e, n, _ = pymap3d.geodetic2enu(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, *DEFAULT_ORIGIN)
        assert (e, n) == pytest.approx((3.0, 0.0), abs=0.02)  # vehicle 1 at 1 * spacing east
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        for pid in pids:
            with pytest.raises(ProcessLookupError):
                os.kill(pid, 0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        a.close()
        b.close()
