"""The mock answers what third-party ground stations ask a PX4 / ArduPilot vehicle, over
real UDP on 127.0.0.1 (the mock in its own process, pymavlink on the station side):
the MISSION_* protocol (no mission, said so at once), the streams real autopilots send
(GPS_RAW_INT, BATTERY_STATUS, VFR_HUD, SYSTEM_TIME, HOME_POSITION), HEARTBEAT.base_mode
and AUTOPILOT_VERSION as the real autopilots fill them, the SYS_STATUS pre-arm bit, and
the return to launch (PX4 AUTO.RTL, ArduPilot RTL, climbing to the return altitude
first), PX4's offboard velocity and position targets (SET_POSITION_TARGET_LOCAL_NED),
and MAVLink FTP answered as an empty read-only file system.
"""

from __future__ import annotations

import math
import threading
import time

import pymap3d
import pytest
from test_mock_vehicle import (
    LEVEL_NORTH,
    LOITER,
    OFFBOARD,
    SYSID,
    M,
    Station,
    enter_offboard,
    fly,  # noqa: F401 - fixture used by heard
    heard,  # noqa: F401 - fixture
    q_of,
    takeoff,
)

from gcs.mavlink.commands import encode_param_value
from gcs.mock.config import DEFAULT_ORIGIN
from gcs.mock.modes import px4_custom_mode

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mission_protocol_is_answered(heard, autopilot: str) -> None:
    st = heard("--autopilot", autopilot)
    mav = st.conn.mav
    for mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE):
        mav.mission_request_list_send(SYSID, 1, mtype)
        c = st.wait("MISSION_COUNT", timeout=2.0)
        assert (c.count, c.mission_type, c.target_system, c.target_component) == (0, mtype, 255, 190)
    mav.mission_count_send(SYSID, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    assert st.wait("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_UNSUPPORTED
    mav.mission_count_send(SYSID, 1, 0, M.MAV_MISSION_TYPE_MISSION)  # an empty upload is a clear
    assert st.wait("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_ACCEPTED
    mav.mission_clear_all_send(SYSID, 1, M.MAV_MISSION_TYPE_ALL)
    ack = st.wait("MISSION_ACK", timeout=2.0)
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_ALL)
    mav.mission_request_int_send(SYSID, 1, 5, M.MAV_MISSION_TYPE_MISSION)
    assert st.wait("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_INVALID_SEQUENCE
    mav.mission_request_list_send(SYSID + 1, 1, 0)  # another vehicle's: not answered
    with pytest.raises(AssertionError):
        st.wait("MISSION_COUNT", timeout=0.5)


def test_streams_real_autopilots_send(heard) -> None:
    home = (3.0, -2.0, 0.0)
    st = heard(home=home)
    wanted = ("GPS_RAW_INT", "BATTERY_STATUS", "VFR_HUD", "SYSTEM_TIME", "HOME_POSITION")
    seen: dict[str, list] = {w: [] for w in wanted}
    end = time.monotonic() + 3.3
    while time.monotonic() < end:
        m = st.conn.recv_match(type=list(wanted), blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == SYSID:
            seen[m.get_type()].append(m)
    assert all(seen.values()), {k: len(v) for k, v in seen.items()}
    gps = seen["GPS_RAW_INT"]
    rate = (len(gps) - 1) / ((gps[-1].time_usec - gps[0].time_usec) * 1e-6)
    assert len(gps) >= 3 and rate == pytest.approx(1.0, rel=0.1)
    g = gps[-1]
    assert g.fix_type == M.GPS_FIX_TYPE_3D_FIX and g.satellites_visible >= 6
    e, n, u = pymap3d.geodetic2enu(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3, *DEFAULT_ORIGIN)
    assert (e, n, u) == pytest.approx(home, abs=0.02)
    hp = seen["HOME_POSITION"][-1]
    e, n, _ = pymap3d.geodetic2enu(hp.latitude * 1e-7, hp.longitude * 1e-7, hp.altitude * 1e-3, *DEFAULT_ORIGIN)
    assert (e, n) == pytest.approx(home[:2], abs=0.02)
    b = seen["BATTERY_STATUS"][-1]
    ss = st.wait("SYS_STATUS")
    assert b.voltages[0] == ss.voltage_battery and b.battery_remaining == ss.battery_remaining == 100
    hud = seen["VFR_HUD"][-1]
    assert hud.groundspeed == 0.0 and hud.alt == pytest.approx(DEFAULT_ORIGIN[2], abs=0.01) and hud.heading == 0
    t = seen["SYSTEM_TIME"][-1]
    assert abs(t.time_unix_usec * 1e-6 - time.time()) < 5.0


def test_heartbeat_base_mode_and_autopilot_version_px4(heard) -> None:
    st = heard()
    hb = st.wait("HEARTBEAT")
    # PX4 in AUTO.LOITER: CUSTOM_MODE | AUTO | GUIDED | STABILIZE (29), armed + 128
    assert hb.base_mode == 29
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.wait("HEARTBEAT", lambda m: m.base_mode & 128, timeout=3.0).base_mode == 157
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = st.wait("AUTOPILOT_VERSION")
    assert av.flight_sw_version == 0x010F00FF  # v1.15.0, FIRMWARE_VERSION_TYPE_OFFICIAL
    bits = ("MAVLINK2", "PARAM_FLOAT", "MISSION_INT", "COMMAND_INT", "SET_ATTITUDE_TARGET", "PARAM_ENCODE_BYTEWISE")
    for bit in bits:
        assert av.capabilities & getattr(M, f"MAV_PROTOCOL_CAPABILITY_{bit}"), bit
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP  # the mock has no FTP server
    ss = st.wait("SYS_STATUS")
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    assert ss.onboard_control_sensors_present & prearm and ss.onboard_control_sensors_enabled & prearm
    assert ss.onboard_control_sensors_health & prearm


def test_heartbeat_base_mode_and_prearm_ardupilot(heard) -> None:
    st = heard("--autopilot", "ardupilot")
    assert st.wait("HEARTBEAT").base_mode == 81  # STABILIZE, disarmed: as ArduCopter SITL
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    assert st.wait("SYS_STATUS").onboard_control_sensors_health & prearm
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED  # LAND: not armable
    st.wait("SYS_STATUS", lambda m: not m.onboard_control_sensors_health & prearm, timeout=3.0)
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED
    assert st.wait("HEARTBEAT", lambda m: m.custom_mode == 4, timeout=3.0).base_mode == 89
    st.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & prearm, timeout=3.0)
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.wait("HEARTBEAT", lambda m: m.base_mode & 128, timeout=3.0).base_mode == 89 | 128
    assert st.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = st.wait("AUTOPILOT_VERSION")
    assert av.flight_sw_version == 0x040500FF
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def _set_param(st: Station, name: str, value: float, ptype: int, encoding: str = "bytewise") -> None:
    raw = value if ptype == M.MAV_PARAM_TYPE_REAL32 else encode_param_value(value, ptype, encoding)
    st.conn.mav.param_set_send(SYSID, 1, name.encode(), raw, ptype)
    st.wait("PARAM_VALUE", lambda m: m.param_id == name)


def _fly_away(st: Station, q: list[float], thrust: float, north_m: float) -> None:
    """Stream a pitched setpoint until the vehicle is ``north_m`` north of home, then level."""
    st.start_stream(q, thrust)
    st.wait("LOCAL_POSITION_NED", lambda m: m.x > north_m, timeout=8.0)
    st.setpoint = (LEVEL_NORTH, thrust, 7)


@pytest.mark.slow
def test_px4_offboard_loss_returns_home_with_com_obl_rc_act_3(heard) -> None:
    st = heard()
    st.conn.mav.param_set_send(
        SYSID, 1, b"COM_OBL_RC_ACT", encode_param_value(3, M.MAV_PARAM_TYPE_INT32, "bytewise"), M.MAV_PARAM_TYPE_INT32
    )
    st.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT")
    _set_param(st, "RTL_RETURN_ALT", 2.0, M.MAV_PARAM_TYPE_REAL32)  # PX4's 60 m would take minutes
    takeoff(st, 1.0)
    enter_offboard(st)
    _fly_away(st, q_of(0.0, -0.15, 0.0), 0.5 / math.cos(0.15), 3.0)
    time.sleep(0.5)
    st.stop_stream()
    st.wait("HEARTBEAT", lambda m: m.custom_mode == px4_custom_mode(4, 5), timeout=3.0)  # AUTO.RTL
    st.wait("STATUSTEXT", lambda m: "return altitude reached" in m.text, timeout=5.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert lp.x > 2.0 and lp.z == pytest.approx(-2.0, abs=0.1)  # up first, still out there
    st.wait("STATUSTEXT", lambda m: "home reached" in m.text, timeout=15.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert math.hypot(lp.x, lp.y) < 0.35 and lp.z == pytest.approx(-2.0, abs=0.15)  # at the return altitude
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=8.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert math.hypot(lp.x, lp.y) < 0.35 and lp.z == pytest.approx(0.0, abs=0.01)


@pytest.mark.slow
def test_ardupilot_rtl_mode_and_command(heard) -> None:
    st = heard("--autopilot", "ardupilot")
    _set_param(st, "RTL_ALT", 200, M.MAV_PARAM_TYPE_INT32, "c_cast")  # cm above home
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED  # GUIDED
    assert st.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_DENIED  # disarmed
    assert st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert st.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_ACCEPTED
    st.wait("LOCAL_POSITION_NED", lambda m: abs(m.z + 1.0) < 0.05 and abs(m.vz) < 0.1, timeout=8.0)
    _fly_away(st, q_of(0.0, -0.15, 0.0), 0.37, 2.0)
    st.stop_stream()
    assert st.command(M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED  # RTL
    st.wait("HEARTBEAT", lambda m: m.custom_mode == 6, timeout=3.0)
    st.wait("STATUSTEXT", lambda m: "return altitude reached" in m.text, timeout=5.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert lp.x > 1.5 and lp.z == pytest.approx(-2.0, abs=0.1)  # climbed to RTL_ALT before returning
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=20.0)
    lp = st.wait("LOCAL_POSITION_NED")
    assert math.hypot(lp.x, lp.y) < 0.35 and lp.z == pytest.approx(0.0, abs=0.01)


class _TargetStream:
    """SET_POSITION_TARGET_LOCAL_NED at 20 Hz from a thread (as MAVSDK's offboard plugin)."""

    def __init__(self, st: Station) -> None:
        self.st = st
        self.args: tuple = ()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def set(self, type_mask: int, frame: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        self.args = (type_mask, frame, pos, vel, yaw)
        if not self._thread.is_alive():
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            mask, frame, pos, vel, yaw = self.args
            with self.st._lock:
                self.st.conn.mav.set_position_target_local_ned_send(
                    0, SYSID, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0, yaw, 0.0
                )
            self._stop.wait(0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


VELOCITY = 0b100111000111  # velocity and yaw used (MAVSDK set_velocity_ned: 2503)
POSITION = 0b100111111000  # position and yaw used


@pytest.mark.slow
def test_px4_offboard_velocity_and_position_targets(heard) -> None:
    st = heard()
    takeoff(st, 1.0)
    targets = _TargetStream(st)
    try:
        targets.set(VELOCITY, M.MAV_FRAME_LOCAL_NED, vel=(1.0, 0.0, 0.0))  # north 1 m/s, facing north
        deadline = time.monotonic() + 5.0
        while st.set_mode(OFFBOARD) != M.MAV_RESULT_ACCEPTED:  # PX4: after > 1 s of targets
            assert time.monotonic() < deadline, "OFFBOARD never accepted"
            time.sleep(0.2)
        st.wait("HEARTBEAT", lambda m: m.custom_mode == OFFBOARD, timeout=3.0)
        lp = st.wait("LOCAL_POSITION_NED", lambda m: m.x > 1.0, timeout=5.0)
        assert lp.vx == pytest.approx(1.0, abs=0.1) and abs(lp.vy) < 0.05 and lp.z == pytest.approx(-1.0, abs=0.1)
        # MPC_XY_VEL_MAX limits the target speed
        st.conn.mav.param_set_send(SYSID, 1, b"MPC_XY_VEL_MAX", 0.5, M.MAV_PARAM_TYPE_REAL32)
        st.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_VEL_MAX")
        targets.set(VELOCITY, M.MAV_FRAME_LOCAL_NED, vel=(0.0, 2.0, 0.0))  # east 2 m/s asked
        time.sleep(3.0)
        lp = st.latest("LOCAL_POSITION_NED")
        assert lp.vy == pytest.approx(0.5, abs=0.05) and abs(lp.vx) < 0.05
        # a position about home, NED, and a heading
        targets.set(POSITION, M.MAV_FRAME_LOCAL_NED, pos=(-1.0, 2.0, -1.5), yaw=math.pi / 2)
        lp = st.wait(
            "LOCAL_POSITION_NED",
            lambda m: math.dist((m.x, m.y, m.z), (-1.0, 2.0, -1.5)) < 0.05 and math.hypot(m.vx, m.vy) < 0.05,
            timeout=15.0,
        )
        assert st.wait("ATTITUDE").yaw == pytest.approx(math.pi / 2, abs=0.02)
        assert st.wait("HEARTBEAT").custom_mode == OFFBOARD
    finally:
        targets.stop()
    st.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER, timeout=3.0)  # offboard loss: hold


@pytest.mark.slow
def test_px4_data_link_loss_returns_with_nav_dll_act_2(heard) -> None:
    st = heard("--gcs-loss-timeout", "1.0")
    return_ = encode_param_value(2, M.MAV_PARAM_TYPE_INT32, "bytewise")
    st.conn.mav.param_set_send(SYSID, 1, b"NAV_DLL_ACT", return_, M.MAV_PARAM_TYPE_INT32)
    st.wait("PARAM_VALUE", lambda m: m.param_id == "NAV_DLL_ACT")
    _set_param(st, "RTL_RETURN_ALT", 1.5, M.MAV_PARAM_TYPE_REAL32)
    takeoff(st, 1.0)
    st.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # then silence
    st.wait("STATUSTEXT", lambda m: "GCS link lost" in m.text and "AUTO.RTL" in m.text, timeout=4.0)
    st.wait("HEARTBEAT", lambda m: m.custom_mode == px4_custom_mode(4, 5), timeout=2.0)
    st.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=10.0)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavlink_ftp_is_answered_as_an_empty_read_only_file_system(heard, autopilot: str) -> None:
    """MAVProxy's param fetch and QGC first ask for files over MAVLink FTP: the mock
    answers at once (NAK FileNotFound for @PARAM/param.pck, ACK ResetSessions), with
    the request's seq_number + 1, session and opcode, so they fall back without
    waiting out their timeouts; a request for another system gets no answer."""
    import struct

    from gcs.mock import ftp

    st = heard("--autopilot", autopilot)

    def request(opcode: int, seq: int, session: int, data: bytes = b"", target: int = SYSID):
        head = struct.pack("<HBBBBBBI", seq, session, opcode, len(data), 0, 0, 0, 0)
        st.conn.mav.file_transfer_protocol_send(0, target, 1, list((head + data).ljust(251, b"\0")))
        m = st.wait("FILE_TRANSFER_PROTOCOL", timeout=2.0)
        assert (m.target_system, m.target_component) == (255, 190)
        return struct.unpack_from("<HBBBBBBI", bytes(m.payload)), bytes(m.payload)[12:]

    (seq, session, op, size, req, *_), data = request(ftp.OPEN_FILE_RO, 41, 3, b"@PARAM/param.pck?withdefaults=1")
    assert (seq, session, op, size, req, data[0]) == (42, 3, ftp.NAK, 1, ftp.OPEN_FILE_RO, ftp.ERR_FILE_NOT_FOUND)
    (seq, session, op, size, req, *_), _ = request(ftp.RESET_SESSIONS, 65535, 0)
    assert (seq, session, op, size, req) == (0, 0, ftp.ACK, 0, ftp.RESET_SESSIONS)
    (_, _, op, _, _, *_), data = request(ftp.CREATE_FILE, 1, 0, b"/fs/x")
    assert (op, data[0]) == (ftp.NAK, ftp.ERR_FILE_PROTECTED)
    (_, _, op, _, _, *_), data = request(ftp.BURST_READ_FILE, 2, 9)
    assert (op, data[0]) == (ftp.NAK, ftp.ERR_INVALID_SESSION)
    with pytest.raises(AssertionError):
        request(ftp.OPEN_FILE_RO, 5, 0, b"@PARAM/param.pck", target=SYSID + 1)
