"""MAVLink's framing on the wire, the one home of its constants and checksum.

* MAVLink 2: magic :data:`MAGIC_V2`, a 10-byte header (length, incompat and compat
  flags, sequence, system, component, 24-bit message id), the payload (trailing zero
  bytes truncated), the CRC, and with :data:`SIGNED` in the incompat flags a
  :data:`SIGNATURE_LEN`-byte signature.
* MAVLink 1: magic :data:`MAGIC_V1`, a 6-byte header, the payload, the CRC.
* The CRC is CRC-16/MCRF4XX (X.25) of the header without its magic byte, the payload and
  the message's CRC_EXTRA byte: :func:`mcrf4xx`, the routine pymavlink's own ``x25crc``
  runs; :func:`frame_v2` frames a payload as pymavlink does (the fast packers of the
  station's commands and tick records and of the mock's telemetry).
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing_extensions import Buffer

MAGIC_V1 = 0xFE
"""First byte of a MAVLink 1 packet."""
MAGIC_V2 = 0xFD
"""First byte of a MAVLink 2 packet."""
SIGNED = 0x01
"""MAVLink 2 incompat flag: the packet carries a signature."""
SIGNATURE_LEN = 13
"""Bytes of a MAVLink 2 signature (link id, 48-bit timestamp, 48-bit signature)."""
HEADER_V2 = struct.Struct("<BBBBBBBHB")
"""MAVLink 2 header: magic, length, incompat and compat flags, sequence, system,
component, message id (low 16 bits, then high 8)."""
HEADER_V1 = struct.Struct("<BBBBBB")
"""MAVLink 1 header: magic, length, sequence, system, component, message id."""

try:  # pymavlink >= 2.4.4x computes X.25 with fastcrc (one of its dependencies)
    from fastcrc.crc16 import mcrf4xx  # mcrf4xx(data, initial=0xFFFF) -> int
except ImportError:  # pragma: no cover - an older pymavlink: its own CRC class

    def mcrf4xx(data: Buffer, initial: int | None = None) -> int:
        """CRC-16/MCRF4XX of ``data``, continuing from ``initial`` (default: a fresh CRC, 0xFFFF)."""
        from .dialect import mavlink

        c = mavlink.x25crc()
        c.crc = 0xFFFF if initial is None else initial
        c.accumulate(bytes(data))
        return int(c.crc)


_CRC = struct.Struct("<H")


def frame_v2(payload: bytes, msgid: int, crc_extra: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """An unsigned MAVLink 2 packet of the full ``payload`` (its trailing zero bytes are
    truncated here, at least one byte kept), sequence number ``seq`` and source
    ``sysid``/``compid``: the bytes pymavlink's ``MAVLink_message.pack`` writes.
    ``crc_extra`` is the message's CRC_EXTRA as one byte."""
    body = payload.rstrip(b"\x00") or payload[:1]
    buf = HEADER_V2.pack(MAGIC_V2, len(body), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16) + body
    return buf + _CRC.pack(mcrf4xx(crc_extra, mcrf4xx(buf[1:])))


__all__ = ["HEADER_V1", "HEADER_V2", "MAGIC_V1", "MAGIC_V2", "SIGNATURE_LEN", "SIGNED", "frame_v2", "mcrf4xx"]
