"""Bad input: the station's telemetry path and command builder under garbage, NaN and
out-of-range fields; and parameter sets that cannot fly, refused before arming."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.mavlink.frames import build_attitude_command, quaternion_to_euler
from gcs.mavlink.link import mavlink
from gcs.mavlink.telemetry import VehicleTelemetry
from gcs.model import VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap
from gcs.station.dryrun import mock_vehicles

# Flights (a station and five mock processes) run one at a time, on one xdist worker: two
# at once overload a 2-core machine and the timing the tests measure is lost.
pytestmark = pytest.mark.xdist_group("flights-1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)
LIMITS = ProtectionLimits()


def _assert_protected(cmd, limits: ProtectionLimits = LIMITS) -> None:
    q = np.asarray(cmd.q, float)
    assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1) < 1e-3
    roll, pitch, _ = quaternion_to_euler(q)
    assert abs(roll) <= limits.max_tilt + 1e-6 and abs(pitch) <= limits.max_tilt + 1e-6
    assert math.isfinite(cmd.thrust) and limits.thrust_min <= cmd.thrust <= limits.thrust_max


@settings(max_examples=300, deadline=None)
@given(u=st.lists(any_float, min_size=4, max_size=4), yaw=any_float, cur=any_float)
def test_any_input_gives_a_protected_command(u, yaw, cur):
    """Whatever the controller or a corrupt state produces (NaN, inf, 1e38), the command
    that leaves the station is within the protection limits."""
    cmd = build_attitude_command(np.array(u, float), yaw, cur, VehicleModel(), ThrustMap(hover=0.5), LIMITS)
    _assert_protected(cmd)


def _encode(msg) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(msg.pack(mav))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    vals=st.lists(any_float, min_size=6, max_size=6),
    cut=st.integers(0, 60),
    junk=st.binary(max_size=80),
    tb=st.integers(0, 2**32 - 1),
)
def test_parser_and_telemetry_never_crash_and_never_give_a_non_finite_state(vals, cut, junk, tb):
    """Random bytes, truncated frames, NaN / out-of-range ATTITUDE and LOCAL_POSITION_NED
    fields: parsing and routing never raise; the state the controller reads is finite or absent."""
    from gcs.mavlink.link import Received
    from gcs.station.fleet import FleetVehicle

    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    tel = VehicleTelemetry(1)
    msgs = [
        mavlink.MAVLink_attitude_message(tb, *vals),
        mavlink.MAVLink_local_position_ned_message(tb, *vals),
        mavlink.MAVLink_gps_global_origin_message(473977420, 85455940, 488000),
    ]
    stream = b""
    for m in msgs:
        stream += _encode(m)
    for data in (junk, stream[:cut], stream, junk + stream):
        try:
            out = rx.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - the link catches and counts parser exceptions (and resets)
            out = []
            rx = mavlink.MAVLink(None)
            rx.robust_parsing = True
        for m in out:
            if m.get_type() != "BAD_DATA":
                tel.handle(Received(m, 1.0, 1.0))
    fv = FleetVehicle.__new__(FleetVehicle)
    fv.telemetry, fv.yaw_demand = tel, 0.0
    x = fv.try_state(1e9, "local")
    assert x is None or np.all(np.isfinite(x))


# -- parameter sets that cannot fly: refused before arming, exit 2, no traceback -----------

REFUSALS = [
    ({"team": {"R": [0, 1, 1, 1, 1]}}, "team.R"),
    ({"team": {"alpha": [0.2, 0.2, 0.2, 0.2, 0.3]}}, "sum to 1"),
    ({"team": {"edges": [[1, 2], [3, 5]]}}, "leader"),
    (
        {
            "team": {
                "offsets": [[1.5, 0.0, 0.3], [0.0, 1.5, 0.0], [0.0, -1.5, 0.0], [-1.5, 3.0, -0.3], [-1.5, 3.2, -0.3]]
            }
        },
        "drones 4 and 5",
    ),
    ({"controller": {"design": "continuous", "strategy": "closed"}}, "unstable"),
]


@pytest.mark.parametrize("updates,needle", REFUSALS, ids=["R", "alpha", "leaderless", "collide", "unstable"])
def test_unflyable_parameters_are_refused_before_arming(tmp_path, updates, needle):
    import yaml

    from gcs.mission import load_mission

    data = load_mission(ROOT / "missions" / "waypoints.yaml").spec.model_dump(mode="json")
    for k, v in updates.items():
        data[k] = {**data[k], **v}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    p = subprocess.run(
        [sys.executable, "-m", "gcs", "fly", str(path), "--dry-run", "--out", str(tmp_path / "f")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    assert needle in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    assert "starting" not in p.stdout  # no mock was started, nothing armed
    assert not (tmp_path / "f" / "flight.tlog").exists()


FUZZER = r"""
import os, random, socket, sys, time
from pymavlink.dialects.v20 import common as mavlink

ports = [int(p) for p in sys.argv[1].split(",")]
rnd = random.Random(7)
class Out:
    def write(self, b): self.b = bytes(b)
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
NAN, INF = float("nan"), float("inf")
t0 = time.monotonic()
while True:
    for i, port in enumerate(ports):
        out = Out()
        mav = mavlink.MAVLink(out, srcSystem=i + 1, srcComponent=1)
        ms = int((time.monotonic() - t0) * 1000) + 10**8
        bad = rnd.choice([NAN, INF, -INF, 1e30, -1e30, 3.0])
        for m in (mav.attitude_encode(ms, bad, bad, bad, bad, bad, bad),
                  mav.local_position_ned_encode(ms, bad, bad, bad, bad, bad, bad),
                  mav.global_position_int_encode(ms, 2**31 - 1, -2**31, 2**31 - 1, -2**31, 32767, -32768, 0, 65535)):
            mav.send(m)
            b = out.b
            k = rnd.random()
            if k < 0.3:
                b = b[: rnd.randrange(1, len(b))]  # truncated
            elif k < 0.5:
                b = os.urandom(rnd.randrange(1, 120))  # random bytes
            s.sendto(b, ("127.0.0.1", port))
    time.sleep(0.02)
"""


@pytest.mark.slow
def test_station_under_fuzzed_telemetry_never_crashes_and_every_command_is_protected(tmp_path):
    """A fuzzer process sends random bytes, truncated frames and NaN / inf / huge ATTITUDE,
    LOCAL_POSITION_NED and GLOBAL_POSITION_INT with the vehicles' own sysids to every
    station port from its own address, while the mocks also corrupt 5 % of their
    packets. Garbage is counted; the fuzzer's packets are delivered only until each
    vehicle's first HEARTBEAT binds its sysid to the mock's address, dropped after
    (test_station_survives_fuzzed_telemetry_from_the_vehicles_own_address fuzzes the
    handlers themselves). The station may fail safe, but never crashes, and every
    SET_ATTITUDE_TARGET in its .tlog is protected."""
    import fault_matrix as fm

    from gcs.mission import load_mission

    base = fm.short_mission(tmp_path)
    m = load_mission(base)
    mocks = fm.start_mocks(m, {"faults": "corrupt=0.05"})
    ports = ",".join(c.rsplit(":", 1)[1] for c in mocks.connections)
    fuzzer = subprocess.Popen([sys.executable, "-c", FUZZER, ports])
    try:
        real = fm.write_mission(tmp_path / "real.yaml", base, {"vehicles": mock_vehicles(m, mocks.connections)})
        out = tmp_path / "flight"
        p = subprocess.run(
            [sys.executable, "-m", "gcs", "fly", str(real), "--out", str(out)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=180,
        )
    finally:
        fuzzer.kill()
        fuzzer.wait()
        mocks.stop()
    text = p.stdout + p.stderr
    assert p.returncode in (0, 3), text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert (out / "summary.json").exists()
    _n, bad = fm.protected_commands(out / "flight.tlog")
    assert not bad, bad[:5]


# -- the mock vehicle under fuzzed commands, setpoints and requests ------------------------

MOCK_COMMANDS = [
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
]
"""Every command the mock acts on (gcs/mock/server.py)."""

nasty = st.sampled_from(
    [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, -1.0, 0.0, 1.0, 4.0, 6.0, 21196.0, 65535.0, 16777216.0, 0.5]
) | st.floats(width=32)
int32 = st.integers(-(2**31), 2**31 - 1)


def _mav_message(draw):
    """One message the mock (or a station) may receive, its fields NaN, inf, huge or negative."""
    kind = draw(st.sampled_from(["long", "int", "att", "pos_local", "pos_global", "param", "timesync", "heartbeat"]))
    p = [draw(nasty) for _ in range(7)]
    cmd = draw(st.sampled_from(MOCK_COMMANDS) | st.integers(0, 65535))
    if kind == "long":
        return mavlink.MAVLink_command_long_message(
            1, draw(st.sampled_from([0, 1, 255])), cmd, draw(st.integers(0, 255)), *p
        )
    if kind == "int":
        return mavlink.MAVLink_command_int_message(
            1, 1, draw(st.integers(0, 255)), cmd, 0, 0, *p[:4], draw(int32), draw(int32), p[6]
        )
    if kind == "att":
        return mavlink.MAVLink_set_attitude_target_message(
            draw(st.integers(0, 2**32 - 1)), 1, 1, draw(st.integers(0, 255)), p[:4], p[4], p[5], p[6], draw(nasty)
        )
    if kind == "pos_local":
        return mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, draw(st.integers(0, 255)), draw(st.integers(0, 65535)), *p, *p[:4]
        )
    if kind == "pos_global":
        return mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, draw(st.integers(0, 255)), draw(st.integers(0, 65535)), draw(int32), draw(int32), *p[2:], *p[:4]
        )
    if kind == "param":
        name = draw(st.binary(min_size=0, max_size=16))
        return draw(
            st.sampled_from(
                [
                    mavlink.MAVLink_param_set_message(1, 1, name, p[0], draw(st.integers(0, 255))),
                    mavlink.MAVLink_param_request_read_message(1, 1, name, draw(st.integers(-32768, 32767))),
                    mavlink.MAVLink_param_request_list_message(1, 1),
                ]
            )
        )
    if kind == "timesync":
        return mavlink.MAVLink_timesync_message(
            draw(st.integers(-(2**63), 2**63 - 1)), draw(st.integers(-(2**63), 2**63 - 1))
        )
    return mavlink.MAVLink_heartbeat_message(
        draw(st.integers(0, 255)),
        draw(st.integers(0, 255)),
        draw(st.integers(0, 255)),
        draw(st.integers(0, 2**32 - 1)),
        draw(st.integers(0, 255)),
        3,
    )


mav_messages = st.composite(lambda draw: [_mav_message(draw) for _ in range(draw(st.integers(1, 6)))])()


class _MockPeer:
    """A real mock process (udpin) and this test's socket talking to it."""

    def __init__(self, tmp: Path) -> None:
        from gcs.mock.config import MockConfig
        from gcs.mock.spawn import spawn_configs
        from gcs.station.dryrun import free_udp_ports

        self.port = free_udp_ports(1)[0]
        self.log = open(tmp / "mock.log", "w")  # noqa: SIM115
        self.procs = spawn_configs([MockConfig(sysid=1, connection=f"udpin:127.0.0.1:{self.port}")], stderr=self.log)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a fuzzed SET_MESSAGE_INTERVAL can make the mock stream at 1 kHz: room for bursts
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.ts = 1

    def send(self, msg) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), ("127.0.0.1", self.port))

    def roundtrip(self, timeout: float = 5.0) -> list:
        """A TIMESYNC request with a fresh ts1; every message received until its answer
        (the mock handles in order: everything sent before was handled). The request is
        repeated every second (a datagram lost on a loaded machine is not a mock failure)."""
        self.ts += 1
        got, deadline, again = [], time.monotonic() + timeout, 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= again:
                self.send(mavlink.MAVLink_timesync_message(0, self.ts))
                again = time.monotonic() + 1.0
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == "TIMESYNC" and m.ts1 == self.ts and m.tc1 != 0:
                    return got
                got.append(m)
        raise AssertionError(f"the mock did not answer TIMESYNC within {timeout} s (alive: {self.alive})")

    @property
    def alive(self) -> bool:
        return self.procs[0].poll() is None

    def close(self) -> None:
        from gcs.mock.spawn import stop_mocks

        self.sock.close()
        stop_mocks(self.procs)
        self.log.close()


@pytest.fixture(scope="module")
def mock_peer(tmp_path_factory):
    peer = _MockPeer(tmp_path_factory.mktemp("fuzzmock"))
    yield peer
    peer.close()


@settings(
    max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(msgs=mav_messages)
def test_mock_survives_any_field_values_and_answers_every_command(mock_peer, msgs):
    """COMMAND_LONG / COMMAND_INT with every command the mock knows (and random ids),
    SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, PARAM_*, TIMESYNC and HEARTBEAT with NaN,
    inf, huge and negative fields: the mock process stays up, answers the next TIMESYNC,
    and acknowledges every command addressed to it (DENIED / FAILED / UNSUPPORTED ... as
    an autopilot would), never silently."""
    for m in msgs:
        mock_peer.send(m)
    got = mock_peer.roundtrip()
    assert mock_peer.alive
    asked = [
        m.command
        for m in msgs
        if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.target_system == 1 and m.target_component in (0, 1)
    ]
    acked = [m.command for m in got if m.get_type() == "COMMAND_ACK"]
    assert sorted(acked) == sorted(asked)


def test_mock_denies_nan_arm_and_in_air_nan_disarm(mock_peer):
    """MAVSDK's in-air disarm carries param2 = NaN: DENIED (not forced), like PX4; a NaN
    param1 names neither arm nor disarm: DENIED. The mock never crashed on either."""
    for params in ((math.nan, 0.0), (0.0, math.nan), (1.0, math.nan)):
        mock_peer.send(
            mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, params[0], params[1], 0, 0, 0, 0, 0
            )
        )
        acks = [m for m in mock_peer.roundtrip() if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1
        if math.isnan(params[0]):
            assert acks[0].result == mavlink.MAV_RESULT_DENIED
        else:
            assert acks[0].result == mavlink.MAV_RESULT_ACCEPTED  # on the ground: arming and disarming work
    assert mock_peer.alive


def test_mock_denies_an_interval_it_could_not_report_and_acks_once(mock_peer):
    """SET_MESSAGE_INTERVAL of 3.4e38 us (found by the fuzz above): DENIED, and the next
    GET_MESSAGE_INTERVAL is answered with exactly one ACK and a MESSAGE_INTERVAL (it used
    to be ACCEPTED, then fail to encode the reply after its ACK: two ACKs)."""
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    for cmd, p2, want in (
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 3.4e38, mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0.0, mavlink.MAV_RESULT_ACCEPTED),
    ):
        mock_peer.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, float(att), p2, 0, 0, 0, 0, 0))
        got = mock_peer.roundtrip()
        assert [(m.command, m.result) for m in got if m.get_type() == "COMMAND_ACK"] == [(cmd, want)]
    assert [m.message_id for m in got if m.get_type() == "MESSAGE_INTERVAL"] == [att]


def test_one_mock_of_count_n_dying_leaves_the_others_flying(tmp_path):
    """`gcs mock --count 3`: one child killed, the other two keep answering and the
    supervisor keeps running them (it reports the dead one)."""
    import os
    import re
    import signal

    from gcs.station.dryrun import free_udp_ports

    base = free_udp_ports(1)[0]
    sup = subprocess.Popen(
        [sys.executable, "-m", "gcs", "mock", "--count", "3", "--listen", "--base-port", str(base)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        pids = []
        while len(pids) < 3:
            line = sup.stdout.readline()
            assert line, sup.stderr.read()
            pids += [int(x) for x in re.findall(r"pid=(\d+)", line)]
        os.kill(pids[1], signal.SIGKILL)
        time.sleep(1.5)
        assert sup.poll() is None
        for i in (0, 2):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind(("127.0.0.1", 0))
            sock.settimeout(0.2)
            peer = _MockPeer.__new__(_MockPeer)
            peer.port, peer.sock, peer.ts, peer.procs = base + i, sock, 1, []
            peer.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            peer.rx = mavlink.MAVLink(None)
            peer.rx.robust_parsing = True
            peer.roundtrip()
            sock.close()
    finally:
        os.killpg(sup.pid, signal.SIGTERM)
        _, err = sup.communicate(timeout=20)
    assert f"sysid 2 (pid {pids[1]}) exited" in err and "the others fly on" in err
    assert sup.returncode != 0  # and it says so when it ends


RELAY = r"""
import math, os, random, select, socket, sys, time
from pymavlink.dialects.v20 import common as mavlink

# relay i: the mock sends to port mock_ports[i]; the relay forwards from that same socket to
# the station's port station_ports[i] (so the station binds the vehicle to the relay's address)
# and back; once the flag file exists it also sends fuzzed messages with the vehicle's sysid
mock_ports, station_ports = ([int(p) for p in a.split(",")] for a in sys.argv[1:3])
flag = sys.argv[3]
rnd = random.Random(11)
socks = []
for port in mock_ports:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    socks.append(s)
mock_addr = [None] * len(socks)
class Out:
    def write(self, b): self.b = bytes(b)
out = Out()
codecs = [mavlink.MAVLink(out, srcSystem=i + 1, srcComponent=1) for i in range(len(socks))]
V = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e9, -1.0, 0.0]
def f(): return rnd.choice(V) if rnd.random() < 0.7 else rnd.uniform(-1e6, 1e6)
def i32(): return rnd.choice([2**31 - 1, -2**31, 0, -1, rnd.randrange(-2**31, 2**31)])
def u(bits): return rnd.choice([0, 2**bits - 1, rnd.randrange(2**bits)])
def fuzzed(mav):
    ms = u(32)
    return rnd.choice([
        lambda: mav.heartbeat_encode(u(8), u(8), u(8), u(32), u(8)),
        lambda: mav.attitude_encode(ms, f(), f(), f(), f(), f(), f()),
        lambda: mav.local_position_ned_encode(ms, f(), f(), f(), f(), f(), f()),
        lambda: mav.global_position_int_encode(ms, i32(), i32(), i32(), i32(), u(16) - 2**15, u(16) - 2**15,
                                               u(16) - 2**15, u(16)),
        lambda: mav.extended_sys_state_encode(u(8), u(8)),
        lambda: mav.sys_status_encode(u(32), u(32), u(32), u(16), u(16), u(16) - 2**15, u(8) - 128, u(16),
                                      u(16), u(16), u(16), u(16), u(16)),
        lambda: mav.home_position_encode(i32(), i32(), i32(), f(), f(), f(), [f(), f(), f(), f()], f(), f(), f()),
        lambda: mav.gps_global_origin_encode(i32(), i32(), i32()),
        lambda: mav.autopilot_version_encode(u(64), u(32), u(32), u(32), u(32), os.urandom(8), os.urandom(8),
                                             os.urandom(8), u(16), u(16), u(64)),
        lambda: mav.timesync_encode(rnd.randrange(-2**63, 2**63), rnd.randrange(-2**63, 2**63)),
        lambda: mav.command_ack_encode(u(16), u(8), u(8), i32(), 255, 190),
        lambda: mav.param_value_encode(b"GUID_OPTIONS", f(), u(8), u(16), u(16)),
        lambda: mav.statustext_encode(u(8), os.urandom(50)),
    ])()
last = 0.0
while True:
    r, _, _ = select.select(socks, [], [], 0.01)
    for i, s in enumerate(socks):
        if s not in r:
            continue
        while True:
            try:
                data, addr = s.recvfrom(65535)
            except BlockingIOError:
                break
            if addr[1] == station_ports[i]:
                if mock_addr[i] is not None:
                    s.sendto(data, mock_addr[i])
            else:
                mock_addr[i] = addr
                s.sendto(data, ("127.0.0.1", station_ports[i]))
            s.setblocking(False)
        s.setblocking(True)
    now = time.monotonic()
    if now - last >= 0.02 and os.path.exists(flag):
        last = now
        for i, s in enumerate(socks):
            for _ in range(3):
                codecs[i].send(fuzzed(codecs[i]))
                s.sendto(out.b, ("127.0.0.1", station_ports[i]))
"""


@pytest.mark.slow
def test_station_survives_fuzzed_telemetry_from_the_vehicles_own_address(tmp_path):
    """A relay between each mock and the station (the address each vehicle is bound to)
    forwards both ways and, from the formation flight on, adds 150 messages/s per
    vehicle of every type the station handles (HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT, EXTENDED_SYS_STATE, SYS_STATUS, HOME_POSITION,
    GPS_GLOBAL_ORIGIN, AUTOPILOT_VERSION, TIMESYNC, COMMAND_ACK, PARAM_VALUE,
    STATUSTEXT) with NaN, inf, huge, negative and random fields. The station takes them
    in (they are in its .tlog), may fail safe, but never crashes, keeps sending its
    HEARTBEAT to the end, and every SET_ATTITUDE_TARGET it sent is protected."""
    import fault_matrix as fm

    from gcs.mavlink.link import mavutil
    from gcs.mission import load_mission
    from gcs.station.dryrun import free_udp_ports

    base = fm.short_mission(tmp_path)
    m = load_mission(base)
    mocks = fm.start_mocks(m)
    mock_ports = [c.rsplit(":", 1)[1] for c in mocks.connections]
    station_ports = [str(p) for p in free_udp_ports(m.n)]
    flag = tmp_path / "fuzz-now"
    relay = subprocess.Popen([sys.executable, "-c", RELAY, ",".join(mock_ports), ",".join(station_ports), str(flag)])
    try:
        conns = tuple(f"udpin:127.0.0.1:{p}" for p in station_ports)
        real = fm.write_mission(tmp_path / "real.yaml", base, {"vehicles": mock_vehicles(m, conns)})
        out = tmp_path / "flight"
        from flights import start_gcs, wait_for_line

        p = start_gcs("fly", str(real), "--out", str(out), cwd=tmp_path)
        try:
            lines = wait_for_line(p, "formation controller in command", 120)
            flag.touch()
            rest, _ = p.communicate(timeout=180)
        finally:
            if p.poll() is None:
                p.kill()
        relay_ran = relay.poll() is None
    finally:
        relay.kill()
        relay.wait()
        mocks.stop()
    text = "".join(lines) + rest
    assert relay_ran, "the relay died: the fuzz is void"
    assert p.returncode in (0, 3), text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    s = json.loads((out / "summary.json").read_text())
    n, bad = fm.protected_commands(out / "flight.tlog")
    assert n > 0 and not bad, bad[:5]
    # the fuzz reached the station (logged as received), and its own HEARTBEAT never stopped
    conn = mavutil.mavlink_connection(str(out / "flight.tlog"))
    nan_attitudes, station_hb = 0, []
    while True:
        msg = conn.recv_msg()
        if msg is None:
            break
        if msg.get_type() == "ATTITUDE" and not math.isfinite(msg.roll):
            nan_attitudes += 1
        elif msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 255:
            station_hb.append(msg._timestamp)
    conn.close()
    assert nan_attitudes > 20, nan_attitudes
    assert max(b - a for a, b in zip(station_hb, station_hb[1:], strict=False)) < 2.5
    assert s["outcome"] in ("completed", "aborted")
