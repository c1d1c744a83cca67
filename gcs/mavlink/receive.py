"""The station's MAVLink parser for received bytes: pymavlink's result, without its cost.

:class:`PacketParser` turns the bytes of one UDP datagram, or one chunk of a stream,
into pymavlink message objects: the same objects, with the same field values, header,
``_msgbuf``, ``_payload``, ``_crc``, ``_signed`` and ``_link_id``, that pymavlink's
``MAVLink.parse_buffer`` with ``robust_parsing`` gives for the same bytes, and the same
corrupt pieces (``BAD_DATA``) counted. What it does not do is pymavlink's per-byte
buffer bookkeeping, its per-message slicing, re-ordering and ``__init__`` call: at the
station's 3500 messages/s those were most of the station's CPU (docs/performance.md,
"Station throughput").

Exactly as pymavlink (``MAVLink.__parse_char_legacy`` and ``MAVLink.decode``):

* Framing: a byte that is neither 0xFE (MAVLink 1) nor 0xFD (MAVLink 2) starts a corrupt
  piece that runs to the next such byte (one ``BAD_DATA``). A MAVLink 2 packet is
  10 header bytes, ``len`` payload bytes, 2 CRC bytes and 13 signature bytes when
  ``incompat_flags & 1``; any other incompatibility flag makes the whole packet one
  corrupt piece. A MAVLink 1 packet is 6 header bytes, payload, CRC.
* A message id the dialect does not know gives ``MAVLink_unknown`` (CRC and signature
  not checked: the CRC_EXTRA is unknown).
* CRC-16/MCRF4XX over the packet from the length byte to the end of the payload, then
  the message's CRC_EXTRA; a mismatch is a corrupt piece (unless pymavlink's
  ``MAV_IGNORE_CRC`` is set).
* Signing, when the codec has a secret key: the codec's own ``check_signature`` (the
  patched one of :mod:`gcs.mavlink.signing`), then its ``allow_unsigned_callback``
  (:class:`gcs.mavlink.signing.SigningGuard`), with pymavlink's counters
  (``sig_count``, ``goodsig_count``, ``badsig_count``, ``unsigned_count``,
  ``reject_count``) updated in the same order, so the guard's bookkeeping holds. A
  packet not accepted is a corrupt piece.
* Payload: MAVLink 2 trailing zero bytes are truncated on the wire; the payload is
  zero-padded to the message's wire size (and cut to it), unpacked with the message
  class's own ``struct`` unpacker, arrays become lists and ``char[n]`` fields have
  their trailing NULs stripped.

Message objects are built from a per-message-id template (compiled on first sight
and cached): the instance dictionary an ordinary ``__init__`` leaves, plus the
fields. Each template is checked once against the class's own ``__init__`` on a sample
payload; a class whose ``__init__`` does more than assign its fields (STATUSTEXT keeps
``_text_raw`` and decodes ``text``) is built by calling that ``__init__``, as
pymavlink does. ``_msgbuf`` is ``bytes`` (pymavlink's is an equal ``bytearray``): the
datagram itself when it is one whole packet, so the tlog record needs no copy.

Bytes left at the end (a truncated packet) are kept for the next chunk of a stream, and
counted as one corrupt piece and dropped for a datagram (:meth:`PacketParser.parse`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from .dialect import mavlink
from .wire import (
    HEADER_V1 as _H1,
    HEADER_V2 as _H2,
    MAGIC_V1 as _V1,
    MAGIC_V2 as _V2,
    SIGNATURE_LEN as _SIG_LEN,
    SIGNED as _SIGNED,
    mcrf4xx as _mcrf4xx,
)

__all__ = ["MessageCodec", "PacketParser", "codec_of"]

_REJECTED, _LET_THROUGH, _SIGNATURE_OK = 0, 1, 2
"""Signing verdicts of :meth:`PacketParser._accept`."""
_IGNORE_CRC = bool(getattr(mavlink, "MAVLINK_IGNORE_CRC", 0))
_Header = mavlink.MAVLink_header
_new = object.__new__

_BuildFn = Callable[[tuple[Any, ...]], Any]


class _InitMismatch(Exception):
    """The fast build of a class differs from its own ``__init__``."""


class MessageCodec:
    """How one message id is decoded: its class, unpacker, CRC_EXTRA and builder.

    ``build(values)`` takes the unpacked tuple (wire order) and returns the message
    object without header and buffers (:meth:`PacketParser.parse` sets those)."""

    __slots__ = ("cls", "msgid", "name", "unpacker", "size", "crc_extra", "zeros", "fast", "build")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.msgid = int(cls.id)
        self.name = str(cls.msgname)
        self.unpacker: struct.Struct = cls.unpacker
        self.size = int(cls.unpacker.size)
        self.crc_extra = bytes((int(cls.crc_extra),))
        self.zeros = bytes(self.size)
        self.fast = False
        """True if messages are built from the template (checked against ``__init__``)."""
        self.build: _BuildFn = self._make_init_builder()
        try:
            fast = self._make_fast_builder()
            self._check(fast)
        except _InitMismatch:
            return
        self.build, self.fast = fast, True

    # -- pymavlink's own way ----------------------------------------------------------
    def _declared(self) -> Callable[[tuple[Any, ...]], list[Any]]:
        """The unpacked tuple to ``__init__``'s positional arguments, as ``MAVLink.decode``."""
        cls = self.cls
        orders, lengths = list(cls.orders), list(cls.lengths)
        if sum(lengths) == len(lengths):  # no arrays

            def declared(t: tuple[Any, ...]) -> list[Any]:
                out = [t[o] for o in orders]
                for i, v in enumerate(out):
                    if isinstance(v, bytes):
                        out[i] = v.rstrip(b"\x00")
                return out

            return declared
        spans = [(sum(lengths[:o]), lengths[o]) for o in orders]

        def declared_arrays(t: tuple[Any, ...]) -> list[Any]:
            out: list[Any] = []
            for tip, n in spans:
                v = t[tip]
                if n == 1 or isinstance(v, bytes):
                    out.append(v.rstrip(b"\x00") if isinstance(v, bytes) else v)
                else:
                    out.append(list(t[tip : tip + n]))
            return out

        return declared_arrays

    def _make_init_builder(self) -> _BuildFn:
        cls, declared = self.cls, self._declared()

        def build(t: tuple[Any, ...]) -> Any:
            return cls(*declared(t))

        return build

    # -- the template --------------------------------------------------------------------
    def _make_fast_builder(self) -> _BuildFn:
        """A function of the class that sets, in ``__init__``'s order, the attributes an
        ordinary ``__init__`` leaves (values of a sample instance, for those that do not
        depend on the message) and the fields: generated source, as ``dataclasses`` and
        ``namedtuple`` do, so that each is one attribute store."""
        cls = self.cls
        names = [str(n) for n in cls.fieldnames]
        sample = cls(*self._declared()(self.unpacker.unpack(self._sample_payload())))
        if not all(n.isidentifier() for n in sample.__dict__):
            raise _InitMismatch(self.name)
        plain = sum(cls.lengths) == len(cls.lengths) and "s" not in _format(cls)
        constants: dict[str, Any] = {"_new": _new, "_cls": cls, "_declared": self._declared()}
        body = ["    m = _new(_cls)"]
        fields = "t" if plain else "_declared(t)"
        if plain:  # unpacked in wire order: store them by their wire names
            order = {n: i for i, n in enumerate(str(n) for n in cls.ordered_fieldnames)}
        else:
            order = {n: i for i, n in enumerate(names)}
        for k, v in sample.__dict__.items():
            if k in order:
                continue
            c = f"_c{len(constants)}"
            constants[c] = v
            body.append(f"    m.{k} = {c}")
        body.append(f"    v = {fields}")
        body += [f"    m.{n} = v[{order[n]}]" for n in names]
        body.append("    return m")
        src = "def build(t):\n" + "\n".join(body) + "\n"
        exec(compile(src, f"<gcs.mavlink.receive {self.name}>", "exec"), constants)
        build: _BuildFn = constants["build"]
        return build

    def _sample_payload(self) -> bytes:
        """A payload with every byte set (1..251), so that every field is non-zero."""
        return bytes((i % 251) + 1 for i in range(self.size))

    def _check(self, build: _BuildFn) -> None:
        t = self.unpacker.unpack(self._sample_payload())
        ref = self._make_init_builder()(t)
        got = build(t)
        a, b = dict(got.__dict__), dict(ref.__dict__)
        ha, hb = a.pop("_header", None), b.pop("_header", None)
        if a != b or list(a) != list(b) or vars(ha) != vars(hb):
            raise _InitMismatch(self.name)


def _format(cls: Any) -> str:
    fmt = cls.unpacker.format
    return fmt.decode() if isinstance(fmt, bytes | bytearray) else str(fmt)


_CODECS: dict[int, MessageCodec | None] = {}


def codec_of(msgid: int) -> MessageCodec | None:
    """The (cached) codec of a message id, or None if the dialect does not know it."""
    try:
        return _CODECS[msgid]
    except KeyError:
        pass
    cls = mavlink.mavlink_map.get(msgid)
    codec = _CODECS[msgid] = MessageCodec(cls) if cls is not None else None
    return codec


class PacketParser:
    """Parses received bytes for one link's pymavlink codec ``mav`` (module docstring).

    ``mav`` supplies the signing state (``mav.signing``, ``mav.check_signature``) and
    receives pymavlink's receive counters (``total_packets_received``,
    ``total_bytes_received``, ``total_receive_errors``). Not thread-safe: one reader.
    """

    __slots__ = ("mav", "_pending")

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self._pending = b""

    def reset(self) -> None:
        """Forget buffered bytes of an incomplete packet (a stream's)."""
        self._pending = b""

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete packet kept for the next chunk."""
        return len(self._pending)

    def parse(self, data: bytes, datagram: bool, timestamp: float | None = None) -> tuple[list[Any], int]:
        """The messages in ``data`` (file order, ``MAVLink_unknown`` included) and the
        number of corrupt pieces (``BAD_DATA`` in pymavlink's terms).

        ``datagram``: ``data`` is one whole UDP datagram: bytes left at its end count as
        one more corrupt piece and are dropped; otherwise they wait for the next chunk.
        ``timestamp`` (s since the epoch), if given, becomes each message's
        ``_timestamp``. Exceptions of the signing callback propagate (nothing of
        ``data`` is returned then; the caller resets the parser).
        """
        if self._pending:
            data = self._pending + bytes(data)
            self._pending = b""
        elif not isinstance(data, bytes):
            data = bytes(data)
        n = len(data)
        mav = self.mav
        mav.total_bytes_received += n
        out: list[Any] = []
        bad = 0
        i = 0
        signing = mav.signing
        while i < n:
            magic = data[i]
            if magic != _V2 and magic != _V1:
                a = data.find(b"\xfd", i + 1)
                b = data.find(b"\xfe", i + 1)
                j = n if a < 0 and b < 0 else (b if a < 0 else (a if b < 0 else min(a, b)))
                bad += 1
                i = j
                continue
            if n - i < 3:
                break
            mlen = data[i + 1]
            if magic == _V2:
                flags = data[i + 2]
                siglen = _SIG_LEN if flags & _SIGNED else 0
                end = i + 12 + mlen + siglen
                if end > n:
                    break
                if flags & ~_SIGNED:
                    bad += 1
                    i = end
                    continue
                _, _, inc, cmp_, seq, sysid, compid, lo, hi = _H2.unpack_from(data, i)
                msgid = lo | (hi << 16)
                hlen = 10
            else:
                siglen = 0
                end = i + 8 + mlen
                if end > n:
                    break
                _, _, seq, sysid, compid, msgid = _H1.unpack_from(data, i)
                inc = cmp_ = 0
                hlen = 6
            pkt = data if (i == 0 and end == n) else data[i:end]
            start = i
            i = end
            codec = _CODECS.get(msgid) or codec_of(msgid)
            if codec is None:
                out.append(mavlink.MAVLink_unknown(msgid, bytearray(pkt)))
                continue
            crc_at = end - siglen - 2
            crc = data[crc_at] | (data[crc_at + 1] << 8)
            if crc != _mcrf4xx(codec.crc_extra, _mcrf4xx(data[start + 1 : crc_at])) and not _IGNORE_CRC:
                bad += 1
                continue
            sig_ok = False
            if siglen:
                signing.sig_count += 1
            if signing.secret_key is not None:
                verdict = self._accept(pkt, siglen, sysid, compid, msgid)
                if verdict == _REJECTED:
                    bad += 1
                    continue
                sig_ok = verdict == _SIGNATURE_OK
            p = start + hlen
            if mlen >= codec.size:
                t = codec.unpacker.unpack_from(data, p)
            else:
                t = codec.unpacker.unpack(data[p : p + mlen] + codec.zeros[mlen:])
            try:
                m = codec.build(t)
            except Exception:  # noqa: BLE001 - pymavlink: "Unable to instantiate", a corrupt piece
                bad += 1
                continue
            d = m.__dict__
            d["_signed"] = sig_ok
            if sig_ok:
                d["_link_id"] = pkt[-13]
            d["_msgbuf"] = pkt
            d["_payload"] = pkt[6 : len(pkt) - 2 - siglen]
            d["_crc"] = crc
            d["_header"] = _Header(msgid, inc, cmp_, mlen, seq, sysid, compid)
            if timestamp is not None:
                d["_timestamp"] = timestamp
            out.append(m)
        mav.total_packets_received += len(out) + bad
        mav.total_receive_errors += bad
        if i < n:
            if datagram:
                bad += 1
            else:
                self._pending = data[i:]
        return out, bad

    def _accept(self, pkt: bytes, siglen: int, sysid: int, compid: int, msgid: int) -> int:
        """pymavlink's signing decision for a packet, the codec having a secret key, with
        its counters updated in its order: :data:`_REJECTED`, :data:`_SIGNATURE_OK`, or
        :data:`_LET_THROUGH` (accepted by ``allow_unsigned_callback``)."""
        mav = self.mav
        s = mav.signing
        callback = s.allow_unsigned_callback
        if siglen:
            if mav.check_signature(pkt, sysid, compid):
                s.goodsig_count += 1
                return _SIGNATURE_OK
            s.badsig_count += 1
        if callback is None:
            return _REJECTED
        if callback(mav, msgid):
            s.unsigned_count += 1
            return _LET_THROUGH
        s.reject_count += 1
        return _REJECTED
