"""MAVLink 2 packets of the mock's streamed messages, without pymavlink's message objects.

pymavlink's encoder builds a message object, a header object and two bytearrays for
every packet (~25 us in pure Python); a mock vehicle streams ~160 packets/s. A
:class:`Packed` holds a message's field values, and ``MAVLink.send(packed)`` (it calls
:meth:`Packed.pack`, then writes, counts and advances the sequence number as for any
message) gets exactly the bytes of pymavlink's ``MAVLink_message._pack``:

* the payload: the fields in wire order (``ordered_fieldnames``, arrays spread) through
  the message's own ``struct`` format, trailing zero bytes stripped (MAVLink 2, at
  least one byte kept);
* the header ``0xFD len incompat_flags=0 compat_flags=0 seq sysid compid msgid(24 bit)``;
* the CRC-16/MCRF4XX (:func:`gcs.mavlink.wire.mcrf4xx`, pymavlink's ``x25crc``) of
  header (without the magic byte) and payload, then the message's CRC extra.

A link that signs, and a MAVLink 1 packet, take pymavlink's own path (its message
object packs and signs, with its signing timestamp), so the bytes are pymavlink's
there too. tests/test_mock_wire.py compares the two byte for byte.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from ..mavlink.wire import HEADER_V2 as _HEADER, MAGIC_V2 as _MAGIC_V2, mcrf4xx

__all__ = ["Layout", "Packed"]

_CRC = struct.Struct("<H")


class Layout:
    """How one message type is laid out on the wire, read off pymavlink's generated class
    (numeric fields and arrays; a message with a text field raises ``ValueError``)."""

    __slots__ = ("cls", "crc_extra", "msgid", "plain", "struct", "wire")

    def __init__(self, cls: Any) -> None:
        if "char" in cls.fieldtypes:
            raise ValueError(f"{cls.msgname}: text fields are not laid out here (pymavlink converts them)")
        self.cls = cls
        """The pymavlink message class (constructor takes the fields in ``fieldnames`` order)."""
        self.msgid: int = cls.id
        self.crc_extra = bytes((cls.crc_extra,))
        self.struct: struct.Struct = cls.unpacker
        names = list(cls.fieldnames)
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (wire order)
        self.wire = tuple((names.index(n), lengths[n]) for n in cls.ordered_fieldnames)
        """(constructor argument index, array length or 0) per field in wire order."""
        self.plain = all(i == k and n == 0 for k, (i, n) in enumerate(self.wire))
        """True when the constructor order is the wire order and no field is an array."""

    def payload(self, fields: tuple[Any, ...]) -> bytes:
        """The full (untruncated) payload of ``fields``, given in constructor order."""
        if self.plain:
            return self.struct.pack(*fields)
        flat: list[Any] = []
        for i, n in self.wire:
            if n:
                v = fields[i]
                flat.extend(v[k] for k in range(n))
            else:
                flat.append(fields[i])
        return self.struct.pack(*flat)


class Packed:
    """One message to send, as a layout and its field values (constructor order, as the
    pymavlink ``*_encode`` method takes them). Quacks like a pymavlink message for
    ``MAVLink.send``."""

    __slots__ = ("fields", "layout")

    def __init__(self, layout: Layout, *fields: Any) -> None:
        self.layout = layout
        self.fields = fields

    def message(self) -> Any:
        """The equivalent pymavlink message object."""
        return self.layout.cls(*self.fields)

    def get_type(self) -> str:
        """The message name, e.g. ``"ATTITUDE"``."""
        return str(self.layout.cls.msgname)

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        """The packet with ``mav``'s sequence number and ids: pymavlink's bytes."""
        if force_mavlink1 or mav.signing.sign_outgoing:
            return bytes(self.message().pack(mav, force_mavlink1=force_mavlink1))
        lay = self.layout
        payload = lay.payload(self.fields)
        payload = payload.rstrip(b"\x00") or payload[:1]
        msgid = lay.msgid
        buf = (
            _HEADER.pack(
                _MAGIC_V2, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16
            )
            + payload
        )
        return buf + _CRC.pack(mcrf4xx(lay.crc_extra, mcrf4xx(buf[1:])))
