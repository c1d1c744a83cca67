"""MAVLink 2 signing: key files, the allow-unsigned callback done right, replay, and
intruders over real UDP (the mock in its own process; the intruder is this test process
or a child process)."""

from __future__ import annotations

import json
import math
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink.signing import SigningError, SigningGuard, configure, load_key
from gcs.mock.config import MockConfig
from gcs.mock.spawn import spawn_configs, stop_mocks
from gcs.station.dryrun import free_udp_ports, mock_vehicles

# Flights (a station and five mock processes) run one at a time, on one xdist worker: two
# at once overload a 2-core machine and the timing the tests measure is lost.
pytestmark = pytest.mark.xdist_group("flights-1")

ROOT = Path(__file__).resolve().parents[1]
KEY = bytes(range(32))
WRONG = bytes(reversed(range(32)))


class _Out:
    def __init__(self) -> None:
        self.bufs: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.bufs.append(bytes(b))


def _codec(sysid: int, key: bytes | None, link_id: int = 0) -> tuple[mavlink.MAVLink, _Out]:
    out = _Out()
    mav = mavlink.MAVLink(out, srcSystem=sysid, srcComponent=190)
    if key is not None:
        configure(mav, key, sign_outgoing=True, link_id=link_id)
    return mav, out


def _pack(mav: mavlink.MAVLink, out: _Out, msg) -> bytes:
    mav.send(msg)
    return out.bufs.pop()


def _setpoint(mav, out, target: int = 1) -> bytes:
    return _pack(mav, out, mav.set_attitude_target_encode(0, target, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5))


def _receiver(require: bool) -> tuple[mavlink.MAVLink, SigningGuard]:
    rx = mavlink.MAVLink(None)
    rx.robust_parsing = True
    g = configure(rx, KEY, sign_outgoing=False, guard=SigningGuard(require=require))
    return rx, g


def _types(rx, buf: bytes) -> list[str]:
    return [m.get_type() for m in rx.parse_buffer(buf) or []]


# -- in process -------------------------------------------------------------------------


def test_key_file_forms_and_errors_never_show_the_key(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_key(raw) == KEY and load_key(hexf) == KEY
    import hashlib

    assert load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    with pytest.raises(SigningError) as e:
        load_key(tmp_path / "missing.key")
    assert "missing.key" in str(e.value)
    empty = tmp_path / "empty.key"
    empty.write_text("  \n")
    with pytest.raises(SigningError):
        load_key(empty)


def test_bad_signature_is_rejected_even_when_unsigned_is_allowed():
    """pymavlink asks the allow-unsigned callback about badly signed packets too: the
    guard tells them apart, so allowing unsigned packets never lets a wrong key in."""
    rx, g = _receiver(require=False)
    assert _types(rx, _setpoint(*_codec(250, None))) == ["SET_ATTITUDE_TARGET"]  # unsigned: allowed here
    assert _types(rx, _setpoint(*_codec(250, WRONG))) == ["BAD_DATA"]
    assert _types(rx, _setpoint(*_codec(250, KEY))) == ["SET_ATTITUDE_TARGET"]
    assert g.counts() == {"unsigned_dropped": 0, "bad_signature_dropped": 1, "unsigned_accepted": 1}
    # a naive permissive callback (pymavlink's quirk) would have accepted the wrong key
    naive = mavlink.MAVLink(None)
    naive.robust_parsing = True
    naive.signing.secret_key = KEY
    naive.signing.allow_unsigned_callback = lambda mav, mid: True
    assert _types(naive, _setpoint(*_codec(250, WRONG))) == ["SET_ATTITUDE_TARGET"]


def test_required_signing_drops_unsigned_and_replays():
    rx, g = _receiver(require=True)
    mav, out = _codec(250, KEY)
    good = _setpoint(mav, out)
    assert _types(rx, _setpoint(*_codec(250, None))) == ["BAD_DATA"]
    assert _types(rx, good) == ["SET_ATTITUDE_TARGET"]
    assert _types(rx, good) == ["BAD_DATA"]  # replayed
    assert _types(rx, _setpoint(mav, out)) == ["SET_ATTITUDE_TARGET"]  # the genuine stream goes on
    assert g.unsigned_rejected == 1 and g.bad_signature_rejected == 1


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream():
    """pymavlink records a stream's timestamp before checking the signature; ours does not."""
    rx, _ = _receiver(require=True)
    mav, out = _codec(250, KEY)
    assert _types(rx, _setpoint(mav, out)) == ["SET_ATTITUDE_TARGET"]
    forger, fout = _codec(250, WRONG)
    forger.signing.timestamp = mav.signing.timestamp + 10**9
    assert _types(rx, _setpoint(forger, fout)) == ["BAD_DATA"]
    assert _types(rx, _setpoint(mav, out)) == ["SET_ATTITUDE_TARGET"]


# -- an intruder against a mock in its own process ----------------------------------------


def _named_values(sock, parser, until: float) -> dict[str, int] | None:
    """The next NAMED_VALUE_INT report (SP_OK, SP_REJ) from the mock, or None."""
    got: dict[str, int] = {}
    while time.monotonic() < until:
        r, _, _ = select.select([sock], [], [], 0.2)
        if not r:
            continue
        data, _ = sock.recvfrom(65535)
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "NAMED_VALUE_INT":
                got[m.name] = m.value
                if "SP_OK" in got and "SP_REJ" in got:
                    return got
    return None


def _sp_ok_after(sock, parser, sends: list[bytes], addr) -> int:
    """Send the packets, then the SP_OK of the second report after them (so the mock saw them)."""
    for b in sends:
        sock.sendto(b, addr)
    until = time.monotonic() + 10
    _named_values(sock, parser, until)
    vals = _named_values(sock, parser, until)
    assert vals is not None, "no NAMED_VALUE_INT from the mock"
    return vals["SP_OK"]


@pytest.mark.slow
def test_mock_ignores_unsigned_wrong_key_and_replayed_setpoints(tmp_path):
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o600)
    port = free_udp_ports(1)[0]
    cfg = MockConfig(
        sysid=1, connection=f"udpin:127.0.0.1:{port}", signing_key_file=str(key_file), require_signing=True
    )
    procs = spawn_configs([cfg])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    addr = ("127.0.0.1", port)
    parser = mavlink.MAVLink(None)  # no key: reads the mock's signed telemetry without checking it
    parser.robust_parsing = True
    try:
        plain, plain_out = _codec(250, None)
        hb = _pack(plain, plain_out, plain.heartbeat_encode(6, 8, 0, 0, 4))
        sock.sendto(hb, addr)  # an unsigned sender does not become a peer of the udpin mock
        assert _named_values(sock, parser, time.monotonic() + 1.5) is None
        good_mav, good_out = _codec(250, KEY)
        sock.sendto(_pack(good_mav, good_out, good_mav.heartbeat_encode(6, 8, 0, 0, 4)), addr)  # a signed one does
        assert _sp_ok_after(sock, parser, [], addr) == 0
        assert _sp_ok_after(sock, parser, [_setpoint(plain, plain_out) for _ in range(20)], addr) == 0
        wrong, wrong_out = _codec(250, WRONG)
        assert _sp_ok_after(sock, parser, [_setpoint(wrong, wrong_out) for _ in range(20)], addr) == 0
        good = _setpoint(good_mav, good_out)
        assert _sp_ok_after(sock, parser, [good], addr) == 1
        assert _sp_ok_after(sock, parser, [good] * 10, addr) == 1  # replays rejected
        assert _sp_ok_after(sock, parser, [_setpoint(good_mav, good_out)], addr) == 2
    finally:
        sock.close()
        stop_mocks(procs)


def _acks(sock, parser, until: float) -> list:
    """COMMAND_ACKs received from the mock until monotonic ``until``."""
    got = []
    while time.monotonic() < until:
        r, _, _ = select.select([sock], [], [], 0.1)
        if r:
            data, _ = sock.recvfrom(65535)
            got += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
    return got


@pytest.mark.slow
def test_mock_requiring_signing_ignores_unsigned_and_wrongly_signed_commands(tmp_path):
    """A stranger's ARM and LAND, unsigned or with a wrong key, get no answer and change
    nothing; the same commands signed with the key are acknowledged."""
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o600)
    port = free_udp_ports(1)[0]
    procs = spawn_configs(
        [
            MockConfig(
                sysid=1, connection=f"udpin:127.0.0.1:{port}", signing_key_file=str(key_file), require_signing=True
            )
        ]
    )
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    addr = ("127.0.0.1", port)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        good, good_out = _codec(250, KEY)
        sock.sendto(_pack(good, good_out, good.heartbeat_encode(6, 8, 0, 0, 4)), addr)  # a peer: we hear acks

        def commands(mav, out) -> list[bytes]:
            return [
                _pack(mav, out, mav.command_long_encode(1, 1, c, 0, p1, 0, 0, 0, 0, 0, 0))
                for c, p1 in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), (mavlink.MAV_CMD_NAV_LAND, 0.0))
            ]

        for key in (None, WRONG):
            for b in commands(*_codec(250, key)):
                sock.sendto(b, addr)
        assert _acks(sock, parser, time.monotonic() + 1.5) == []
        for b in commands(good, good_out):
            sock.sendto(b, addr)
        acks = _acks(sock, parser, time.monotonic() + 1.5)
        assert sorted(a.command for a in acks) == [mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    finally:
        sock.close()
        stop_mocks(procs)


# -- an intruder against the station -----------------------------------------------------

INTRUDER = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as mavlink

port, sysid, key_hex = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
class Out:
    def write(self, b): self.b = bytes(b)
out = Out()
mav = mavlink.MAVLink(out, srcSystem=sysid, srcComponent=1)
if key_hex:
    mav.signing.secret_key = bytes.fromhex(key_hex); mav.signing.sign_outgoing = True
    mav.signing.timestamp = int((time.time() - 1420070400) * 1e5) + 10**8  # far future, too
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
t0 = time.monotonic()
while True:
    ms = int((time.monotonic() - t0) * 1000) + 10**7
    for m in (mav.heartbeat_encode(2, 12, 0, 0, 4),
              mav.attitude_encode(ms, 0.6, -0.6, 2.0, 1.0, 1.0, 1.0),
              mav.local_position_ned_encode(ms, 40.0, -40.0, -30.0, 5.0, 5.0, 0.0),
              mav.global_position_int_encode(ms, 473977420 + 4000, 85455940 + 4000, 530000, 30000, 500, 500, 0, 9000)):
        mav.send(m)
        s.sendto(out.b, ("127.0.0.1", port))
    time.sleep(0.01)
"""


@pytest.mark.slow
def test_station_ignores_spoofed_telemetry_of_a_vehicle(tmp_path):
    """Signing on (mission option, mocks require it): intruders send ATTITUDE and
    positions 50 m away with drone 3's sysid, unsigned and with a wrong key, to the
    station's port for drone 3. The station's state does not move: the flight completes
    with the clean TATD, and the dropped packets are counted in summary.json."""
    sys.path.insert(0, str(ROOT / "tools"))
    import fault_matrix as fm

    from gcs.mission import load_mission

    key_file = tmp_path / "fleet.key"
    key_file.write_text("a passphrase only the operator knows\n")
    os.chmod(key_file, 0o600)
    base = fm.short_mission(tmp_path, signing={"key_file": str(key_file), "require": True})
    m = load_mission(base)
    mocks = fm.start_mocks(m, {"signing_key_file": str(key_file), "require_signing": True})
    intruders = []
    try:
        port3 = int(mocks.connections[2].rsplit(":", 1)[1])
        env = dict(os.environ)
        for key_hex in ("", WRONG.hex()):
            intruders.append(subprocess.Popen([sys.executable, "-c", INTRUDER, str(port3), "3", key_hex], env=env))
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
        for q in intruders:
            q.kill()
            q.wait()
        mocks.stop()
    text = p.stdout + p.stderr
    assert p.returncode == 0, text[-3000:]
    assert "passphrase" not in text and KEY.hex() not in text
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "completed"
    assert s["figures"]["tatd_3d_m"] < fm.DEGRADED_TATD  # spoofs 50 m away would give metres
    sig = [e for e in s["events"] if e["kind"] == "signing"]
    assert sig, s["events"]
    counts = dict(kv.split("=") for kv in sig[0]["detail"].split(": ", 1)[1].split(", "))
    assert int(counts["unsigned_dropped"]) > 100 and int(counts["bad_signature_dropped"]) > 100
    # the summary's signing section: the same counts, and the genuine (signed) telemetry accepted
    ss = s["signing"]
    assert ss["enabled"] and ss["require"]
    assert ss["rejected_unsigned"] == int(counts["unsigned_dropped"])
    assert ss["rejected_bad_signature"] == int(counts["bad_signature_dropped"])
    assert ss["rejected"] == ss["rejected_unsigned"] + ss["rejected_bad_signature"]
    assert ss["accepted_unsigned"] == 0 and ss["unsigned"] == ss["rejected_unsigned"]
    assert ss["accepted"] == ss["accepted_signed"] > 100 * s["figures"]["ticks_flown"] / 50  # 5 x ~150 msg/s
    # the recorded state of drone 3 never went near the spoofed 40 m
    import numpy as np

    rec = np.load(out / "flight.npz")
    x3 = rec["x"][:, 2]
    ok = np.all(np.isfinite(x3), axis=1)
    assert np.max(np.abs(x3[ok][:, [0, 3]])) < 10
    n, bad = fm.protected_commands(out / "flight.tlog")
    assert n > 0 and not bad
    assert math.isfinite(s["figures"]["tatd_3d_m"])
