"""Splitting a .tlog into its records, and what to do with damaged ones.

A tlog (docs/method.md §8) is a concatenation of records: an 8-byte big-endian receive time in
microseconds since the Unix epoch, then one MAVLink packet exactly as it went over
the wire. MAVProxy and QGroundControl write the same format.

:func:`scan_tlog` walks the records once, in file order, and checks every packet:

* MAVLink 2 (magic 0xFD): 10-byte header, payload of ``len`` bytes (trailing zeros
  may be truncated), 2-byte CRC, 13-byte signature if ``incompat_flags & 1``; other
  incompatibility flags make the packet invalid (the MAVLink spec drops those).
* MAVLink 1 (magic 0xFE): 6-byte header, payload, 2-byte CRC.
* CRC-16/MCRF4XX (X.25) over the packet from the length byte to the end of the payload
  plus the message's CRC_EXTRA, computed by pymavlink's own CRC routine (fastcrc's
  ``mcrf4xx``, the one ``pymavlink``'s ``x25crc`` uses).
* The record time must be plausible: the first between 2000 and 2100, every later one
  within 3 days of the last good record (pymavlink's own window).

A packet whose message id the dialect does not know cannot have its CRC checked; it
is kept as *unverified* only if the record after it is good (or it ends the file),
so that garbage starting with a magic byte cannot shift the framing.

Damage handling: where a record is not valid, the scanner skips forward to the next
offset at which a fully valid record starts (magic byte, known id, CRC, plausible
time) and reports the skipped byte range and why (:class:`SkippedRegion`). A file cut
in the middle of a record ends in a ``truncated`` region. Everything valid before and
after damage is kept.

The scan keeps only the record offsets; header fields are then read for all records
at once with numpy (:class:`RecordTable`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from ..mavlink.link import mavlink
from ..mavlink.wire import MAGIC_V1 as _MAGIC_V1, MAGIC_V2 as _MAGIC_V2, SIGNED as _SIGNED, mcrf4xx as _mcrf4xx
from ..numba_cache import ensure_locator

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too

__all__ = ["RecordTable", "SkippedRegion", "TlogScan", "crc_extra_table", "scan_bytes", "scan_tlog"]

_T_MIN_US = 946_684_800 * 1_000_000
"""2000-01-01 in microseconds since the epoch."""
_T_MAX_US = 4_102_444_800 * 1_000_000
"""2100-01-01."""
_T_WINDOW_US = 3 * 24 * 3600 * 1_000_000
"""Largest jump between consecutive record times (pymavlink's 3 days)."""


def _crc_extra_array(extra: dict[int, bytes]) -> np.ndarray:
    """CRC_EXTRA by message id as an int16 array, -1 for ids the dialect does not know."""
    out = np.full(max(extra) + 1, -1, dtype=np.int16)
    for mid, e in extra.items():
        out[mid] = e[0]
    return out


@njit(cache=True, inline="always")
def _x25(crc, b):  # pragma: no cover - compiled
    """One byte of CRC-16/MCRF4XX (X.25, as pymavlink's x25crc), on uint32."""
    tmp = (b ^ (crc & np.uint32(0xFF))) & np.uint32(0xFF)
    tmp = (tmp ^ (tmp << np.uint32(4))) & np.uint32(0xFF)
    out = (crc >> np.uint32(8)) ^ (tmp << np.uint32(8)) ^ (tmp << np.uint32(3)) ^ (tmp >> np.uint32(4))
    return out & np.uint32(0xFFFF)


@njit(cache=True, nogil=True)
def _scan_fast(d, p, extra, last_us, window, out, count):  # pragma: no cover - compiled
    """The scan's fast path, compiled: from offset ``p`` of the file bytes ``d`` (uint8),
    every record that is an unsigned MAVLink 2 packet of a known id (``extra[id] >= 0``),
    whole, with its time within ``window`` us of the last good one (``last_us`` >= 0) and
    its CRC-16/MCRF4XX good, is appended to ``out[count:]``. Stops at the first record
    that is not (the Python scan then checks it in full). Returns (p, count, last_us)."""
    n = d.shape[0]
    while p < n:
        q = p + 8
        if q + 12 > n or d[q] != 0xFD or d[q + 2] != 0:
            break
        length = np.int64(d[q + 1])
        crc_at = q + 10 + length
        end = crc_at + 2
        mid = np.int64(d[q + 7]) | (np.int64(d[q + 8]) << 8) | (np.int64(d[q + 9]) << 16)
        if end > n or mid >= extra.shape[0] or extra[mid] < 0 or d[p] >= 0x40:
            break  # (a first byte >= 0x40: a time beyond 2^62 us, for the full check)
        t_us = np.int64(0)
        for i in range(p, q):
            t_us = (t_us << 8) | np.int64(d[i])
        if t_us - last_us > window or last_us - t_us > window:
            break
        crc = np.uint32(0xFFFF)
        for i in range(q + 1, crc_at):
            crc = _x25(crc, np.uint32(d[i]))
        crc = _x25(crc, np.uint32(extra[mid]))
        if crc != (np.uint32(d[crc_at]) | (np.uint32(d[crc_at + 1]) << 8)):
            break
        out[count] = p
        count += 1
        last_us = t_us
        p = end
    return p, count, last_us


def crc_extra_table() -> dict[int, bytes]:
    """CRC_EXTRA byte of every message id of the dialect, as 1-byte ``bytes``."""
    return {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}


@dataclass(frozen=True)
class SkippedRegion:
    """Bytes of the file that held no valid record."""

    offset: int
    """Byte offset of the first skipped byte."""
    length: int
    """Number of bytes skipped."""
    reason: str
    """``corrupt`` (bad magic, CRC, flags or time), ``truncated`` (the file ends inside
    a record) or ``unverified-dropped`` (an unknown message id not followed by a good record)."""
    after_time: float | None
    """Record time (s since epoch) of the last good record before the region, None at the start."""


@dataclass
class TlogScan:
    """Result of :func:`scan_tlog`: the valid records and the skipped regions."""

    data: bytes
    """The whole file."""
    offsets: np.ndarray
    """Start offset of every valid record, file order, int64 (R,)."""
    unverified: np.ndarray
    """True where the record's message id is unknown to the dialect (CRC not checked), (R,)."""
    skipped: list[SkippedRegion] = field(default_factory=list)
    """Damaged regions, in file order."""
    path: str = "<bytes>"
    """Where the bytes came from."""

    @property
    def n_records(self) -> int:
        """Number of valid records."""
        return int(self.offsets.size)

    @property
    def skipped_bytes(self) -> int:
        """Total bytes in skipped regions."""
        return sum(r.length for r in self.skipped)

    def table(self) -> RecordTable:
        """Header fields of every valid record (vectorized)."""
        return RecordTable.build(self)


class _Checker:
    """Validates one record at a given offset; holds the scan's time window."""

    __slots__ = ("data", "n", "extra", "last_us")

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.n = len(data)
        self.extra = crc_extra_table()
        self.last_us: int | None = None

    def time_ok(self, p: int) -> bool:
        t = int.from_bytes(self.data[p : p + 8], "big")
        last = self.last_us
        if last is None:
            return _T_MIN_US <= t <= _T_MAX_US
        return abs(t - last) <= _T_WINDOW_US

    def check(self, p: int) -> tuple[int, int]:
        """``(end, status)`` of the record at p: status 1 valid, 2 unknown id (CRC not
        checked), 0 invalid, -1 truncated (the file ends inside the record)."""
        d, n = self.data, self.n
        q = p + 8
        if q >= n:
            return n, -1
        magic = d[q]
        if magic == _MAGIC_V2:
            if q + 3 > n:
                return n, -1
            length = d[q + 1]
            inc = d[q + 2]
            if inc & ~_SIGNED:
                return 0, 0
            end = q + 12 + length + (13 if inc & _SIGNED else 0)
            if end > n:
                return n, -1
            mid = d[q + 7] | (d[q + 8] << 8) | (d[q + 9] << 16)
            crc_at = q + 10 + length
        elif magic == _MAGIC_V1:
            if q + 2 > n:
                return n, -1
            length = d[q + 1]
            end = q + 8 + length
            if end > n:
                return n, -1
            mid = d[q + 5]
            crc_at = q + 6 + length
        else:
            return 0, 0
        if not self.time_ok(p):
            return 0, 0
        extra = self.extra.get(mid)
        if extra is None:
            return end, 2
        crc = _mcrf4xx(extra, _mcrf4xx(d[q + 1 : crc_at], 0xFFFF))
        if crc != (d[crc_at] | (d[crc_at + 1] << 8)):
            return 0, 0
        return end, 1

    def accept(self, p: int) -> int:
        """Take the record at ``p`` as the last good one; returns its timestamp, us."""
        self.last_us = t_us = int.from_bytes(self.data[p : p + 8], "big")
        return t_us

    def resync(self, start: int) -> int:
        """Smallest offset >= start where a fully valid (known id, CRC good) record
        starts, or the file length if there is none."""
        d, n = self.data, self.n
        a = d.find(b"\xfd", start + 8)
        b = d.find(b"\xfe", start + 8)
        while a >= 0 or b >= 0:
            if b < 0 or (0 <= a < b):
                q, a = a, d.find(b"\xfd", a + 1)
            else:
                q, b = b, d.find(b"\xfe", b + 1)
            _, status = self.check(q - 8)
            if status == 1:
                return q - 8
        return n


def scan_bytes(data: bytes, path: str = "<bytes>") -> TlogScan:
    """Split ``data`` (a whole tlog) into valid records; see the module docstring.

    Runs of well-formed records (unsigned MAVLink 2, known id, time in the window, CRC
    good: nearly all of a station's log) go through the compiled :func:`_scan_fast`; every
    other record through the full check in Python."""
    chk = _Checker(data)
    n = len(data)
    buf = np.frombuffer(data, dtype=np.uint8)
    extra_arr = _crc_extra_array(chk.extra)
    offsets = np.empty(n // 20 + 1, dtype=np.int64)  # a record is at least 8 + 12 bytes
    count = 0
    unverified: list[int] = []  # indices into offsets
    skipped: list[SkippedRegion] = []
    pending = -1  # offset of a tentatively accepted unknown-id record
    p = 0
    check = chk.check
    extra_of = chk.extra.get
    from_bytes = int.from_bytes
    d = data
    last_us = -_T_WINDOW_US * 10
    while p < n:
        if pending < 0 and last_us >= 0:
            p2, count, last_us = _scan_fast(buf, p, extra_arr, last_us, _T_WINDOW_US, offsets, count)
            p, count, last_us = int(p2), int(count), int(last_us)
            if p >= n:
                break
        # fast path: an unsigned MAVLink 2 packet of a known id, time in the window
        q = p + 8
        if q + 12 <= n and d[q] == _MAGIC_V2 and d[q + 2] == 0:
            length = d[q + 1]
            crc_at = q + 10 + length
            end = crc_at + 2
            extra = extra_of(d[q + 7] | (d[q + 8] << 8) | (d[q + 9] << 16))
            if end <= n and extra is not None and pending < 0:
                t_us = from_bytes(d[p:q], "big")
                if -_T_WINDOW_US <= t_us - last_us <= _T_WINDOW_US and _mcrf4xx(
                    extra, _mcrf4xx(d[q + 1 : crc_at], 0xFFFF)
                ) == (d[crc_at] | (d[crc_at + 1] << 8)):
                    offsets[count] = p
                    count += 1
                    last_us = t_us
                    p = end
                    continue
        chk.last_us = last_us if last_us >= 0 else None
        end, status = check(p)
        if status == 1:
            if pending >= 0:
                unverified.append(count)
                offsets[count] = pending
                count += 1
                pending = -1
            offsets[count] = p
            count += 1
            last_us = chk.accept(p)
            p = end
            continue
        if status == 2:
            if pending >= 0:  # two unknown ids in a row: keep the first, framing agreed
                unverified.append(count)
                offsets[count] = pending
                count += 1
            pending = p
            p = end
            continue
        # invalid or truncated at p
        last_t = chk.last_us / 1e6 if chk.last_us is not None else None
        if status == -1:  # the file ends inside this record
            if pending >= 0:  # a cut tail says nothing against the unknown-id record before
                unverified.append(count)
                offsets[count] = pending
                count += 1
                pending = -1
            skipped.append(SkippedRegion(p, n - p, "truncated", last_t))
            break
        if pending >= 0:  # the unknown-id record before was not followed by a good one
            p, pending = pending, -1
        nxt = chk.resync(p + 1)
        skipped.append(SkippedRegion(p, nxt - p, "corrupt", last_t))
        p = nxt
    if pending >= 0:  # an unknown id ending the file exactly
        unverified.append(count)
        offsets[count] = pending
        count += 1
    off = offsets[:count].copy()
    unv = np.zeros(off.size, dtype=bool)
    if unverified:
        unv[np.array(unverified, dtype=np.int64)] = True
    return TlogScan(data, off, unv, _merge(skipped), path)


def _merge(regions: list[SkippedRegion]) -> list[SkippedRegion]:
    """Join adjacent skipped regions (a resync that lands on a truncated tail)."""
    out: list[SkippedRegion] = []
    for r in regions:
        if out and out[-1].offset + out[-1].length == r.offset and out[-1].reason == r.reason:
            prev = out.pop()
            r = SkippedRegion(prev.offset, prev.length + r.length, r.reason, prev.after_time)
        out.append(r)
    return out


def scan_tlog(path: str | os.PathLike[str]) -> TlogScan:
    """Read the whole file at ``path`` and scan it (:func:`scan_bytes`)."""
    p = Path(path)
    return scan_bytes(p.read_bytes(), str(p))


@dataclass(frozen=True)
class RecordTable:
    """Header fields of every valid record, file order (arrays of length R)."""

    scan: TlogScan
    """The scan these records come from."""
    offset: np.ndarray
    """Record start offset in the file, int64."""
    time: np.ndarray
    """Record time, s since the epoch (``usec * 1e-6`` as pymavlink computes ``_timestamp``), float64."""
    version: np.ndarray
    """MAVLink version of the packet, 1 or 2, uint8."""
    msgid: np.ndarray
    """Message id, int64."""
    sysid: np.ndarray
    """Source system id, uint8."""
    compid: np.ndarray
    """Source component id, uint8."""
    seq: np.ndarray
    """Sequence number, uint8."""
    payload_offset: np.ndarray
    """File offset of the first payload byte, int64."""
    payload_length: np.ndarray
    """Payload bytes present (MAVLink 2 truncates trailing zeros), int64."""
    signed: np.ndarray
    """MAVLink 2 signed packet, bool."""
    unverified: np.ndarray
    """Unknown message id (CRC not checked), bool."""

    @classmethod
    def build(cls, scan: TlogScan) -> RecordTable:
        """Read the headers of all records of ``scan`` at once."""
        buf = np.frombuffer(scan.data, dtype=np.uint8)
        off = scan.offsets
        if off.size:
            tsb = buf[off[:, None] + np.arange(8)]
            usec = tsb.copy().view(">u8").ravel()
        else:
            usec = np.zeros(0, np.uint64)
        q = off + 8
        magic = buf[q] if off.size else np.zeros(0, np.uint8)
        v2 = magic == _MAGIC_V2

        def at(k2: int, k1: int) -> np.ndarray:
            return np.where(v2, buf[np.minimum(q + k2, buf.size - 1)], buf[np.minimum(q + k1, buf.size - 1)])

        length = buf[q + 1].astype(np.int64) if off.size else np.zeros(0, np.int64)
        mid2 = (
            (
                buf[np.minimum(q + 7, buf.size - 1)].astype(np.int64)
                | (buf[np.minimum(q + 8, buf.size - 1)].astype(np.int64) << 8)
                | (buf[np.minimum(q + 9, buf.size - 1)].astype(np.int64) << 16)
            )
            if off.size
            else length
        )
        mid1 = buf[np.minimum(q + 5, buf.size - 1)].astype(np.int64) if off.size else length
        inc = np.where(v2, buf[np.minimum(q + 2, buf.size - 1)], 0) if off.size else np.zeros(0, np.uint8)
        return cls(
            scan=scan,
            offset=off,
            time=usec.astype(np.float64) * 1.0e-6,
            version=np.where(v2, 2, 1).astype(np.uint8),
            msgid=np.where(v2, mid2, mid1),
            sysid=at(5, 3).astype(np.uint8),
            compid=at(6, 4).astype(np.uint8),
            seq=at(4, 2).astype(np.uint8),
            payload_offset=q + np.where(v2, 10, 6),
            payload_length=length,
            signed=(inc & _SIGNED).astype(bool),
            unverified=scan.unverified,
        )

    def __len__(self) -> int:
        return int(self.offset.size)

    def packet(self, i: int) -> bytes:
        """The raw MAVLink packet of record i (without the 8-byte time)."""
        p = int(self.payload_offset[i])
        v2 = self.version[i] == 2
        start = p - (10 if v2 else 6)
        end = p + int(self.payload_length[i]) + 2 + (13 if self.signed[i] else 0)
        return self.scan.data[start:end]
