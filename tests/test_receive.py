"""The station's receive parser (gcs.mavlink.receive) against pymavlink's own parser.

pymavlink's ``MAVLink.parse_buffer`` (robust parsing) is the reference: for the same
bytes, :class:`PacketParser` must give the same messages, with the same fields,
header, buffers, CRC and signing flags, and the same number of corrupt pieces; with a
signing key, the same accept / reject decisions and the same counters (pymavlink's and
the :class:`SigningGuard`'s). Then the link over real UDP: every packet logged once,
byte for byte, and the counters of bad CRC, unknown ids and truncated datagrams."""

from __future__ import annotations

import asyncio
import random
import socket
import struct

import pytest
from fastcrc.crc16 import mcrf4xx

from gcs.mavlink.dialect import mavlink
from gcs.mavlink.link import open_link
from gcs.mavlink.receive import PacketParser, codec_of
from gcs.mavlink.router import Router
from gcs.mavlink.signing import SigningGuard, configure
from gcs.mavlink.telemetry import _HANDLERS
from gcs.mavlink.tlog import TlogWriter, read_tlog

KEY = bytes(range(32))
WRONG = bytes(reversed(range(32)))

STATION_TYPES = sorted({*_HANDLERS, "COMMAND_ACK", "PARAM_VALUE"})
"""Every message type the station reads a field of (telemetry handlers, commands)."""
UNKNOWN_ID = 0xABCDE
"""A message id the dialect does not have."""
HOT = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
"""The 50 Hz streams: 83 % of the station's received messages."""


def _packet(
    msgid: int,
    payload: bytes,
    *,
    v1: bool = False,
    seq: int = 7,
    sysid: int = 3,
    compid: int = 1,
    crc_extra: int | None = None,
) -> bytes:
    """A MAVLink packet with exactly ``payload`` (any length: truncated or not)."""
    cls = mavlink.mavlink_map.get(msgid)
    extra = cls.crc_extra if crc_extra is None else crc_extra
    if v1:
        hdr = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, msgid)
    else:
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    body = hdr + payload
    return body + struct.pack("<H", mcrf4xx(bytes((extra,)), mcrf4xx(body[1:])))


def _canon(m) -> tuple:
    """Everything of a parsed message: type, every attribute (buffers as bytes; floats by
    repr, so NaN equals NaN), and the header's fields."""
    d = dict(m.__dict__)
    h = d.pop("_header")
    items = sorted((k, repr(bytes(v) if isinstance(v, bytearray) else v)) for k, v in d.items())
    return m.get_type(), items, sorted(vars(h).items())


def _reference() -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    return mav


def _ref_parse(mav: mavlink.MAVLink, data: bytes, datagram: bool) -> tuple[list, int]:
    """pymavlink's result as the link counted it: messages, and BAD_DATA pieces (plus one
    for bytes left over at the end of a datagram)."""
    msgs = mav.parse_buffer(data) or []
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]
    bad = len(msgs) - len(good)
    if datagram and mav.buf_len() > 0:
        bad += 1
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    return good, bad


def _same(data: bytes, datagram: bool = True, ref=None, fast=None) -> tuple[list, int]:
    ref = ref if ref is not None else _reference()
    fast = fast if fast is not None else PacketParser(mavlink.MAVLink(None))
    want, want_bad = _ref_parse(ref, data, datagram)
    got, got_bad = fast.parse(data, datagram)
    assert [_canon(m) for m in got] == [_canon(m) for m in want]
    assert got_bad == want_bad
    return got, got_bad


# -- every message type, MAVLink 1 and 2, full, truncated, extended --------------------------


def test_every_message_of_the_dialect_decodes_as_pymavlink_decodes_it():
    rng = random.Random(14)
    n = 0
    for msgid, cls in sorted(mavlink.mavlink_map.items()):
        size = cls.unpacker.size
        lengths = [size, min(255, size + 5), 0, 1, rng.randrange(0, size + 1)]
        for k, length in enumerate(lengths):
            payload = bytes(rng.randrange(256) for _ in range(length))
            (got,), bad = _same(_packet(msgid, payload))
            assert bad == 0 and got.get_type() == cls.msgname
            if msgid < 256 and length <= 255 and k < 2:
                (got,), bad = _same(_packet(msgid, payload, v1=True))
                assert bad == 0
            n += 1
    assert n == 5 * len(mavlink.mavlink_map)


def test_the_station_messages_from_pymavlinks_encoders_v1_and_v2():
    """Real values through pymavlink's own encoders (trailing zero fields truncated on
    MAVLink 2), and MAVLink 1 framing of the same messages."""
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    msgs = {
        "HEARTBEAT": tx.heartbeat_encode(2, 12, 209, 6 << 16, 4),
        "ATTITUDE": tx.attitude_encode(123456, 0.01, -0.02, 1.57, 0.001, -0.002, 0.3),
        "LOCAL_POSITION_NED": tx.local_position_ned_encode(123456, 1.5, -2.25, -10.0, 0.5, 0.0, 0.0),
        "GLOBAL_POSITION_INT": tx.global_position_int_encode(
            123456, 473977420, 85455940, 498000, 10000, 50, -20, 0, 65535
        ),
        "EXTENDED_SYS_STATE": tx.extended_sys_state_encode(0, 2),
        "SYS_STATUS": tx.sys_status_encode(1, 2, 3, 500, 12600, -1, -1, 0, 0, 0, 0, 0, 0),
        "HOME_POSITION": tx.home_position_encode(473977420, 85455940, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
        "GPS_GLOBAL_ORIGIN": tx.gps_global_origin_encode(473977420, 85455940, 488000),
        "AUTOPILOT_VERSION": tx.autopilot_version_encode(
            0xFFFF, 1 << 24, 0, 0, 1, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x11, 1234567890123
        ),
        "TIMESYNC": tx.timesync_encode(0, 987654321012),
        "STATUSTEXT": tx.statustext_encode(4, b"Preflight Fail: no offboard setpoints"),
        "COMMAND_ACK": tx.command_ack_encode(400, 0),
        "PARAM_VALUE": tx.param_value_encode(b"MPC_XY_VEL_MAX", 12.0, 9, 900, 17),
    }
    assert sorted(msgs) == STATION_TYPES
    for name, m in msgs.items():
        v2 = bytes(m.pack(tx))
        tx.seq = (tx.seq + 1) % 256
        assert v2[1] <= m.unpacker.size  # (MAVLink 2 truncates trailing zeros)
        (got,), _ = _same(v2)
        assert got.get_type() == name and got.to_dict().keys() == m.to_dict().keys()
        assert got.get_srcSystem() == 7 and got.get_msgbuf() == v2
        v1 = bytes(m.pack(tx, force_mavlink1=True))
        (got,), _ = _same(v1)
        assert got.get_type() == name and got.get_msgbuf() == v1
    for name in HOT:  # the streams are built from the template, not through __init__
        assert codec_of(getattr(mavlink, f"MAVLINK_MSG_ID_{name}")).fast


def test_zero_padded_truncated_payloads():
    """A MAVLink 2 payload cut after its last non-zero byte reads as the full payload."""
    tx = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    m = tx.global_position_int_encode(5, 0, 0, 0, 0, 0, 0, 0, 0)
    buf = bytes(m.pack(tx))
    assert buf[1] == 1  # everything but time_boot_ms's first byte truncated
    (got,), _ = _same(buf)
    assert (got.time_boot_ms, got.lat, got.hdg) == (5, 0, 0)
    empty = _packet(mavlink.MAVLINK_MSG_ID_ATTITUDE, b"")
    (got,), _ = _same(empty)
    assert got.roll == got.yawspeed == 0.0 and got.get_msgbuf() == empty


# -- corrupt bytes -------------------------------------------------------------------------


def test_bad_crc_garbage_flags_and_leftovers_count_as_pymavlink_counts_them():
    good = _packet(mavlink.MAVLINK_MSG_ID_ATTITUDE, bytes(range(28)))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    bad_payload = bytearray(good)
    bad_payload[12] ^= 0x01
    flags = bytearray(good)
    flags[2] = 0x04  # an incompatibility flag nobody knows
    assert UNKNOWN_ID not in mavlink.mavlink_map
    unknown = _packet(UNKNOWN_ID, bytes(8), crc_extra=0)  # not in the dialect: CRC cannot be checked
    cases = {
        "bad CRC": (bytes(bad_crc), 0, 1),
        "bad payload": (bytes(bad_payload), 0, 1),
        "flags": (bytes(flags), 0, 1),
        "garbage then good": (b"\x00\x01garbage" + good, 1, 1),
        "good then truncated": (good + good[:20], 1, 1),
        "two good": (good + good, 2, 0),
        "unknown id": (unknown, 1, 0),
        "marker only": (b"\xfd", 0, 1),
        "bad CRC then good": (bytes(bad_crc) + good, 1, 1),
    }
    for what, (data, n_msgs, n_bad) in cases.items():
        got, bad = _same(data)
        assert (len(got), bad) == (n_msgs, n_bad), what
    (u,), _ = _same(unknown)
    assert u.get_type() == f"UNKNOWN_{UNKNOWN_ID}" and u.get_msgId() < 0


def test_random_streams_in_random_chunks_parse_as_pymavlink_parses_them():
    """Stream links (TCP, serial): packets, garbage and cut packets, split anywhere; the
    parser carries an incomplete packet into the next chunk as pymavlink does."""
    rng = random.Random(5)
    tx = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    pieces = [bytes(tx.attitude_encode(i, 0.1 * i, 0, 0, 0, 0, 0).pack(tx)) for i in range(20)]
    pieces += [bytes(tx.statustext_encode(6, b"hello %d" % i).pack(tx)) for i in range(5)]
    for _ in range(60):
        parts = []
        for _ in range(rng.randrange(5, 30)):
            r = rng.random()
            p = rng.choice(pieces)
            if r < 0.15:
                p = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            elif r < 0.25:
                p = p[: rng.randrange(1, len(p))]
            elif r < 0.3:
                b = bytearray(p)
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                p = bytes(b)
            parts.append(p)
        stream = b"".join(parts)
        cuts = sorted(rng.sample(range(1, len(stream)), min(len(stream) - 1, rng.randrange(0, 12))))
        ref, fast = _reference(), PacketParser(mavlink.MAVLink(None))
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
            _same(stream[a:b], datagram=False, ref=ref, fast=fast)
        assert fast.buffered == ref.buf_len()


# -- signing ---------------------------------------------------------------------------------


def _signed_codec(key: bytes, sysid: int = 3, link_id: int = 0, timestamp: int | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    configure(mav, key, sign_outgoing=True, link_id=link_id, timestamp=timestamp)
    return mav


def _signing_state(mav: mavlink.MAVLink, guard: SigningGuard) -> tuple:
    s = mav.signing
    return (
        s.sig_count,
        s.goodsig_count,
        s.badsig_count,
        s.unsigned_count,
        s.reject_count,
        s.timestamp,
        sorted(s.stream_timestamps.items()),
        guard.counts(),
    )


@pytest.mark.parametrize("require", [True, False])
def test_signed_packets_accepted_and_rejected_exactly_as_pymavlink(require):
    """Good signatures, replays, a wrong key, unsigned packets, a far-future forged
    timestamp and a stale new stream: every decision, flag and counter as pymavlink's
    (with the guard and the patched signature check of gcs.mavlink.signing)."""
    vehicle = _signed_codec(KEY)
    intruder = _signed_codec(WRONG)
    plain = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)
    forger = _signed_codec(WRONG, timestamp=vehicle.signing.timestamp + 10**9)
    stale = _signed_codec(KEY, sysid=9, link_id=5, timestamp=vehicle.signing.timestamp - 10**8)

    def pack(mav, i):
        b = bytes(mav.attitude_encode(i, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return b

    sequence = []
    for i in range(5):
        sequence.append(pack(vehicle, i))
    sequence += [
        sequence[2],
        pack(intruder, 9),
        pack(plain, 10),
        pack(forger, 11),
        pack(vehicle, 12),
        pack(stale, 13),
        sequence[-1],
    ]
    sequence.append(b"".join(pack(vehicle, 20 + i) for i in range(3)))  # three in one datagram
    ts0 = vehicle.signing.timestamp - 10**7
    ref, fast_mav = _reference(), mavlink.MAVLink(None)
    g_ref = configure(ref, KEY, sign_outgoing=False, guard=SigningGuard(require=require), timestamp=ts0)
    g_fast = configure(fast_mav, KEY, sign_outgoing=False, guard=SigningGuard(require=require), timestamp=ts0)
    fast = PacketParser(fast_mav)
    accepted = []
    for data in sequence:
        got, _ = _same(data, ref=ref, fast=fast)
        assert _signing_state(fast_mav, g_fast) == _signing_state(ref, g_ref)
        accepted += [(m.time_boot_ms, m.get_signed(), m.get_link_id()) for m in got]
    genuine = [(i, True, 0) for i in (0, 1, 2, 3, 4, 12, 20, 21, 22)]
    assert accepted == (genuine if require else sorted(genuine + [(10, False, None)]))
    assert g_fast.bad_signature_rejected >= 4  # replay x2, wrong key, forged; (stale stream)


def test_signed_packets_without_our_key_are_accepted_unchecked():
    """No key on the receiving codec: pymavlink accepts a signed packet, unverified
    (``get_signed()`` False), and counts it in ``sig_count``."""
    vehicle = _signed_codec(KEY)
    buf = bytes(vehicle.heartbeat_encode(2, 12, 0, 0, 3).pack(vehicle))
    ref, fast_mav = _reference(), mavlink.MAVLink(None)
    (m,), _ = _same(buf, ref=ref, fast=PacketParser(fast_mav))
    assert not m.get_signed() and fast_mav.signing.sig_count == ref.signing.sig_count == 1


# -- the link, over real UDP ---------------------------------------------------------------------


def test_link_logs_every_received_packet_once_and_counts_the_bad_ones(tmp_path):
    async def main():
        tlog = TlogWriter(tmp_path / "rx.tlog")
        link = await open_link("udpin:127.0.0.1:0", tlog=tlog)
        router = Router()
        tel = router.add_vehicle(link, 3)
        tx = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)

        def pack(m) -> bytes:
            b = bytes(m.pack(tx))
            tx.seq = (tx.seq + 1) % 256
            return b

        hb = pack(tx.heartbeat_encode(2, 12, 0, 0, 3))
        att = [pack(tx.attitude_encode(i, 0.01 * i, 0, 0, 0, 0, 0)) for i in range(50)]
        bad = bytearray(att[0])
        bad[-2] ^= 0xFF
        unknown = _packet(UNKNOWN_ID, bytes(4), sysid=3, crc_extra=0)
        datagrams = [hb, *att[:25], bytes(bad), unknown, att[25] + att[26][:9], b"".join(att[27:])]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for d in datagrams:
                sock.sendto(d, link.local_address)
            for _ in range(300):
                if link.counters.messages_received == 1 + 25 + 1 + 23:
                    break
                await asyncio.sleep(0.01)
            c = link.counters
            assert (c.messages_received, c.bad_packets, c.unknown_message_ids, c.parse_errors) == (50, 2, 1, 0)
            assert tel.counts == {"HEARTBEAT": 1, "ATTITUDE": 49}
            assert tel.attitude.time_boot_ms == 49 and tel.attitude.roll == pytest.approx(0.49)
            await router.stop()
        finally:
            sock.close()
            await link.aclose()
            tlog.close()
        logged = [bytes(m.get_msgbuf()) for _, m in read_tlog(tmp_path / "rx.tlog")]
        assert logged == [hb, *att[:25], unknown, *att[25:26], *att[27:]]

    asyncio.run(main())
