"""Bad input: the station's telemetry path and command builder under garbage, NaN and
out-of-range fields; and parameter sets that cannot fly, refused before arming."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
@given(vals=st.lists(any_float, min_size=6, max_size=6), cut=st.integers(0, 60),
       junk=st.binary(max_size=80), tb=st.integers(0, 2**32 - 1))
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
        except Exception:  # the link catches and counts parser exceptions (and resets)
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
    ({"team": {"offsets": [[1.5, 0.0, 0.3], [0.0, 1.5, 0.0], [0.0, -1.5, 0.0], [-1.5, 3.0, -0.3],
                           [-1.5, 3.2, -0.3]]}}, "drones 4 and 5"),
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
    p = subprocess.run([sys.executable, "-m", "gcs", "fly", str(path), "--dry-run", "--out", str(tmp_path / "f")],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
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
    station port, while the mocks also corrupt 5 % of their packets. The station may
    fail safe, but never crashes, and every SET_ATTITUDE_TARGET in its .tlog is protected."""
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
        p = subprocess.run([sys.executable, "-m", "gcs", "fly", str(real), "--out", str(out)], cwd=tmp_path,
                           capture_output=True, text=True, timeout=180)
    finally:
        fuzzer.kill()
        fuzzer.wait()
        mocks.stop()
    text = p.stdout + p.stderr
    assert p.returncode in (0, 3), text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert (out / "summary.json").exists()
    n, bad = fm.protected_commands(out / "flight.tlog")
    assert not bad, bad[:5]
