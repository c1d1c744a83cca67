"""The mock's own MAVLink 2 packer (:mod:`gcs.mock.wire`) against pymavlink's encoder,
byte for byte, and the telemetry streams built on it against the frame conversions
of :mod:`gcs.mavlink.frames`.

Byte equality covers the header (sequence number, ids, 24-bit message id), the field
order on the wire, arrays, MAVLink 2's truncation of trailing zero bytes, the CRC with
the CRC extra, and the fallbacks to pymavlink (signing, MAVLink 1).
"""

from __future__ import annotations

import copy
import io
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import frames
from gcs.mavlink.signing import configure
from gcs.mock import telemetry as mt
from gcs.mock.config import MockConfig
from gcs.mock.vehicle import MockAutopilot
from gcs.mock.wire import Layout, Packed

CLASSES = [
    mavlink.MAVLink_attitude_message,
    mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_global_position_int_message,
    mavlink.MAVLink_attitude_target_message,  # wire order differs, an array
    mavlink.MAVLink_heartbeat_message,  # wire order differs
    mavlink.MAVLink_timesync_message,  # 64-bit fields
    mavlink.MAVLink_gimbal_manager_set_attitude_message,  # id > 255, a float array
    mavlink.MAVLink_hygrometer_sensor_message,  # id 12920: a two-byte id
    mavlink.MAVLink_battery_status_message,  # int16/uint16 arrays, extensions
]

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def _scalar(ftype: str) -> st.SearchStrategy:
    """Values of one field type, zeros often (they exercise the truncation)."""
    if ftype == "float":
        return st.one_of(
            st.just(0.0),
            st.just(-0.0),
            st.floats(width=32),
            st.floats(allow_nan=False, width=64, min_value=-1e30, max_value=1e30),
        )
    lo, hi = _INT_RANGES[ftype]
    return st.one_of(st.just(0), st.integers(lo, hi))


def _fields(cls) -> st.SearchStrategy:
    """Constructor arguments of ``cls`` (fieldnames order)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    parts = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if n:
            parts.append(st.lists(_scalar(ftype), min_size=n, max_size=n))
        else:
            parts.append(_scalar(ftype))
    return st.tuples(*parts)


def _pair(sysid: int, compid: int, seq: int) -> tuple[mavlink.MAVLink, mavlink.MAVLink]:
    out = []
    for _ in range(2):
        mav = mavlink.MAVLink(io.BytesIO(), srcSystem=sysid, srcComponent=compid)
        mav.seq = seq
        out.append(mav)
    return out[0], out[1]


@st.composite
def _case(draw):
    cls = draw(st.sampled_from(CLASSES))
    return cls, draw(_fields(cls)), draw(st.integers(1, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 255))


@settings(max_examples=400, deadline=None)
@given(_case())
def test_packed_bytes_are_pymavlinks(case) -> None:
    """MAVLink.send of a Packed writes the bytes of pymavlink's own message, and leaves
    the codec's sequence number and counters the same."""
    cls, fields, sysid, compid, seq = case
    ours, theirs = _pair(sysid, compid, seq)
    ours.send(Packed(Layout(cls), *fields))
    theirs.send(cls(*fields))
    assert ours.file.getvalue() == theirs.file.getvalue()
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == (
        theirs.seq,
        theirs.total_packets_sent,
        theirs.total_bytes_sent,
    )


def test_truncation_keeps_one_byte_and_parses_back() -> None:
    """An all-zero payload is cut to one byte (as pymavlink cuts it); a packet with
    trailing zeros parses back to the same values."""
    lay = Layout(mavlink.MAVLink_local_position_ned_message)
    mav = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    zero = Packed(lay, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    assert zero[1] == 1 and len(zero) == 10 + 1 + 2
    assert zero == mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    buf = Packed(lay, 1234, 1.5, -2.25, 0.0, 0.0, 0.0, 0.0).pack(mav)
    assert buf[1] == 12  # the four trailing zero floats (and the zero top bytes of -2.25) dropped
    parser = mavlink.MAVLink(None)
    (msg,) = parser.parse_buffer(buf)
    assert (msg.time_boot_ms, msg.x, msg.y, msg.z, msg.vz) == (1234, 1.5, -2.25, 0.0, 0.0)


def test_text_fields_are_left_to_pymavlink() -> None:
    """Messages with a char field (pymavlink converts str to bytes) are refused."""
    with pytest.raises(ValueError, match="text"):
        Layout(mavlink.MAVLink_named_value_int_message)


def test_signed_and_mavlink1_packets_are_pymavlinks() -> None:
    """A signing codec, and MAVLink 1, take pymavlink's path: same bytes, same signing
    timestamps."""
    key = bytes(range(32))
    ours, theirs = _pair(3, 1, 250)
    for mav in (ours, theirs):
        configure(mav, key, sign_outgoing=True, timestamp=123456789)
    fields = (1000, 0.25, -0.5, 1.0, 0.0, 0.0, 0.125)
    for _ in range(3):
        ours.send(Packed(Layout(mavlink.MAVLink_attitude_message), *fields))
        theirs.send(mavlink.MAVLink_attitude_message(*fields))
    assert ours.file.getvalue() == theirs.file.getvalue()
    assert ours.signing.timestamp == theirs.signing.timestamp == 123456792
    assert ours.file.getvalue()[2] & mavlink.MAVLINK_IFLAG_SIGNED
    plain, ref = _pair(3, 1, 0)
    lay = Layout(mavlink.MAVLink_attitude_message)
    assert Packed(lay, *fields).pack(plain, force_mavlink1=True) == mavlink.MAVLink_attitude_message(*fields).pack(
        ref, force_mavlink1=True
    )
    assert Packed(lay, *fields).pack(plain, force_mavlink1=True)[0] == 0xFE


def test_out_of_range_fields_raise_as_in_pymavlink() -> None:
    """A value the field cannot hold raises struct.error on both paths (the mock's
    sender encodes before it queues, so nothing half-sent)."""
    lay = Layout(mavlink.MAVLink_global_position_int_message)
    mav = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=1)
    bad = (0, 2**31, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(struct.error):
        Packed(lay, *bad).pack(mav)
    with pytest.raises(struct.error):
        mavlink.MAVLink_global_position_int_message(*bad).pack(mav)


# -- the streams built on it ------------------------------------------------------------


def _flying(noise: float) -> tuple[MockAutopilot, mt.Telemetry, mavlink.MAVLink]:
    """A mock in offboard, climbing and yawing (off every axis), with position noise."""
    cfg = MockConfig(sysid=4, home=(1.0, -2.0, 0.0), yaw_enu=0.3, noise_std=noise, seed=11)
    t = 50.0
    ap = MockAutopilot(cfg, t, np.random.default_rng(cfg.seed))
    mav = mavlink.MAVLink(io.BytesIO(), srcSystem=cfg.sysid, srcComponent=1)
    tel = mt.Telemetry(ap, mav, cfg, np.random.default_rng(5), t)
    q = tuple(float(v) for v in frames.euler_to_quaternion(0.05, -0.08, 1.0))
    for _ in range(60):
        t += 0.02
        ap.attitude_setpoint(7, q, 0.5, t)
    ap.arm_disarm(1, 0, t)
    ap.set_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, t)
    for _ in range(80):
        t += 0.0173
        ap.attitude_setpoint(7, q, 0.6, t)
    assert ap.armed and ap.plant.x[6] > 0.1 and abs(ap.plant.x[1]) > 0.01
    return ap, tel, mav


def _decode(mav: mavlink.MAVLink, msgs: list) -> list:
    parser = mavlink.MAVLink(None)
    out = []
    for m in msgs:
        out += parser.parse_buffer(m.pack(mav))
    return out


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_position_streams_are_the_frames_conversions(noise: float) -> None:
    """LOCAL_POSITION_NED and GLOBAL_POSITION_INT carry, to the bit, the numpy frame
    conversions of the state (frames.enu_to_ned, the ENU -> geodetic one) with the same noise draws."""
    ap, tel, mav = _flying(noise)
    now = ap.now
    ref_rng = copy.deepcopy(tel.rng)

    def noisy() -> np.ndarray:
        pos = ap.plant.position
        return pos + ref_rng.normal(scale=noise, size=3) if noise > 0 else pos

    (lpn,) = _decode(mav, tel.build(mt.LOCAL_POSITION_NED, now))
    ned = frames.enu_to_ned(noisy() - ap.home)
    vel = frames.enu_to_ned(ap.plant.velocity)
    want = struct.unpack("<6f", struct.pack("<6f", *ned, *vel))
    assert (lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz) == want
    assert lpn.time_boot_ms == ap.time_boot_ms

    (gpi,) = _decode(mav, tel.build(mt.GLOBAL_POSITION_INT, now))
    pos = noisy()
    lat, lon, alt = tel._geodetic(float(pos[0]), float(pos[1]), float(pos[2]))  # (checked against pymap3d elsewhere)
    v = frames.enu_to_ned(ap.plant.velocity) * 100.0
    hdg = math.degrees(frames.yaw_enu_to_ned(ap.plant.yaw)) % 360.0
    assert (gpi.lat, gpi.lon, gpi.alt, gpi.relative_alt) == (
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        int(round(alt * 1000)),
        int(round((pos[2] - ap.home[2]) * 1000)),
    )
    assert (gpi.vx, gpi.vy, gpi.vz) == tuple(int(round(c)) for c in v)
    assert gpi.hdg == int(round(hdg * 100)) % 36000
    assert tel.rng.bit_generator.state == ref_rng.bit_generator.state  # the same draws, no more


def test_attitude_streams_are_the_vehicles_attitude() -> None:
    """ATTITUDE and ATTITUDE_TARGET carry the autopilot's attitude and target as float32."""
    ap, tel, mav = _flying(0.0)
    (att,) = _decode(mav, tel.build(mt.ATTITUDE, ap.now))
    f32 = struct.unpack("<6f", struct.pack("<6f", *ap.attitude()))
    assert (att.roll, att.pitch, att.yaw, att.rollspeed, att.pitchspeed, att.yawspeed) == f32
    (tgt,) = _decode(mav, tel.build(mt.ATTITUDE_TARGET, ap.now))
    q, thrust = ap.attitude_target()
    assert list(tgt.q) == list(struct.unpack("<4f", struct.pack("<4f", *q)))
    assert tgt.thrust == struct.unpack("<f", struct.pack("<f", thrust))[0]
    assert tgt.type_mask == frames.TYPE_MASK_ATTITUDE_ONLY


def test_every_stream_packs_as_pymavlink_would() -> None:
    """Each message the telemetry builds (all the streams and AUTOPILOT_VERSION) gives
    the same packet as its pymavlink message object would, in a row of sequence numbers."""
    ap, tel, mav = _flying(0.0)
    ref = mavlink.MAVLink(io.BytesIO(), srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
    ref.seq = mav.seq
    n = 0
    for mid in sorted(mt.REQUESTABLE):
        for m in tel.build(mid, ap.now):
            mav.send(m)
            ref.send(m.message() if isinstance(m, Packed) else m)
            n += isinstance(m, Packed)
    assert n == 4
    assert mav.file.getvalue() == ref.file.getvalue()


# -- datagrams: the packets due together go out in one ------------------------------------------


def test_packets_due_together_are_joined_within_the_limit() -> None:
    from gcs.mock.server import pack_datagrams

    sizes = [40, 52, 300, 900, 1400, 1500, 36, 36, 700, 700, 20]
    packets = [(bytes([i]) * n, i == 7) for i, n in enumerate(sizes)]
    out = pack_datagrams(packets, 1400)
    assert b"".join(out) == b"".join(b for b, _ in packets)  # every byte, in order
    assert [len(d) for d in out] == [40 + 52 + 300 + 900, 1400, 1500, 36, 36, 700 + 700, 20]
    assert bytes([7]) * 36 in out  # the corrupted one alone
    assert pack_datagrams(packets, 0) == [b for b, _ in packets]
    assert pack_datagrams([], 1400) == []


def _datagrams_of_a_mock(tmp_path, **config) -> list[bytes]:
    """What a real mock vehicle sends in 1.5 s, datagram by datagram."""
    import socket
    import time

    from gcs.mock.server import MockVehicle

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    url = f"udpout:127.0.0.1:{sock.getsockname()[1]}"
    mock = MockVehicle(MockConfig(sysid=4, connection=url, seed=4, **config)).start()
    got: list[bytes] = []
    try:
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            try:
                got.append(sock.recvfrom(65535)[0])
            except TimeoutError:
                continue
    finally:
        mock.stop()
        sock.close()
    return got


@pytest.mark.parametrize("limit", [1400, 0])
def test_the_mock_sends_a_ticks_packets_in_one_datagram(tmp_path, limit: int) -> None:
    """Over real UDP: each datagram holds whole packets (nothing corrupt, nothing left
    over), within the limit, the sequence numbers run on without a gap from one datagram
    to the next, and the three 50 Hz streams of a tick share a datagram; with limit 0,
    one packet per datagram as before."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    per_datagram, seqs = [], []
    for d in _datagrams_of_a_mock(tmp_path, datagram_bytes=limit):
        msgs = parser.parse_buffer(d) or []
        assert [m.get_type() for m in msgs if m.get_type() == "BAD_DATA"] == []
        assert parser.buf_len() == 0
        assert len(d) <= (limit or 65535)
        per_datagram.append({m.get_type() for m in msgs})
        seqs += [m.get_seq() for m in msgs]
    assert len(per_datagram) > 50
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    streams = {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"}
    if limit:
        assert sum(streams <= types for types in per_datagram) > 50
    else:
        assert all(len(types) == 1 for types in per_datagram)


def test_a_corrupted_packet_goes_alone(tmp_path) -> None:
    """Corruption stays per packet: a datagram of several packets parses clean."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    joined = corrupt = 0
    for d in _datagrams_of_a_mock(tmp_path, faults="corrupt=0.2", datagram_bytes=1400):
        msgs = parser.parse_buffer(d) or []
        parser.buf, parser.buf_index = bytearray(), 0  # (a datagram's leftovers are dropped)
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        bad = [m for m in msgs if m.get_type() == "BAD_DATA"]
        if len(msgs) - len(bad) > 1:
            joined += 1
            assert bad == []
        corrupt += bool(bad) or not msgs
    assert joined > 20 and corrupt > 5
