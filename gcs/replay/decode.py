"""Decoding a scanned tlog into per-message-type, per-vehicle time series.

Only the message types a replay needs are decoded, and each type is decoded for all
its records at once: the payloads are gathered into one zero-padded byte matrix
(MAVLink 2 truncates trailing zero bytes; pymavlink pads them back the same way) and
viewed through a numpy structured dtype built from the dialect's own wire layout
(``unpacker.format`` and ``ordered_fieldnames`` of the pymavlink message class), so
every field has exactly the value pymavlink's parser gives (float32 fields stay
float32 until the caller converts them).

Units are MAVLink's (see :mod:`gcs.mavlink.telemetry` for each message): e.g.
ATTITUDE angles in rad (FRD to NED), LOCAL_POSITION_NED in m NED about the vehicle's
own origin, GLOBAL_POSITION_INT in degE7 / mm / cm/s, SET_ATTITUDE_TARGET ``q``
(w, x, y, z) rotating LOCAL_NED into BODY_FRD and ``thrust`` 0..1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

import numpy as np
from numba import njit

from ..mavlink.link import mavlink
from ..numba_cache import ensure_locator
from .framing import RecordTable, TlogScan, scan_tlog

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too


@njit(cache=True, nogil=True)
def _gather_payloads(buf, offsets, lengths, out):  # pragma: no cover - compiled
    """out[i, :lengths[i]] = buf[offsets[i]:offsets[i] + lengths[i]], the rest of row i
    zero (``out`` comes zeroed): MAVLink 2 truncates a payload's trailing zeros."""
    for i in range(offsets.shape[0]):
        o = offsets[i]
        for j in range(lengths[i]):
            out[i, j] = buf[o + j]


__all__ = ["LogData", "Series", "load_log", "message_dtype", "msgid_of", "name_of"]

_CODES = {
    "b": "i1",
    "B": "u1",
    "h": "<i2",
    "H": "<u2",
    "i": "<i4",
    "I": "<u4",
    "q": "<i8",
    "Q": "<u8",
    "f": "<f4",
    "d": "<f8",
    "c": "S1",
    "?": "u1",
}


def msgid_of(name: str) -> int:
    """Message id of a message name, e.g. ``"ATTITUDE"`` -> 30."""
    return int(getattr(mavlink, f"MAVLINK_MSG_ID_{name}"))


def name_of(msgid: int) -> str:
    """Message name of an id (``UNKNOWN_<id>`` when the dialect does not have it)."""
    cls = mavlink.mavlink_map.get(int(msgid))
    return cls.msgname if cls is not None else f"UNKNOWN_{int(msgid)}"


@cache
def message_dtype(msgid: int) -> np.dtype:
    """Packed little-endian structured dtype of a message's full payload, fields in
    wire order, named as in pymavlink (``char[n]`` fields are ``S<n>``)."""
    cls = mavlink.mavlink_map[msgid]
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes | bytearray) else fmt
    tokens = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<>=!@"))
    names = list(cls.ordered_fieldnames)
    if len(tokens) != len(names):
        raise ValueError(f"{cls.msgname}: cannot map format {fmt!r} onto {names}")
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for (count, code), name in zip(tokens, names, strict=True):
        k = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{k}"))
        elif k == 1:
            fields.append((name, _CODES[code]))
        else:
            fields.append((name, _CODES[code], (k,)))
    dt = np.dtype(fields)
    if dt.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: dtype size {dt.itemsize} != wire size {cls.unpacker.size}")
    return dt


@dataclass(frozen=True)
class Series:
    """All records of one message type (optionally of one source), file order."""

    name: str
    """Message name."""
    index: np.ndarray
    """Record number in the log (file order), int64 (M,)."""
    time: np.ndarray
    """Record time, s since the epoch, (M,)."""
    sysid: np.ndarray
    """Source system, (M,)."""
    compid: np.ndarray
    """Source component, (M,)."""
    fields: np.ndarray
    """Decoded payloads, structured array (M,) with the message's fields."""

    def __len__(self) -> int:
        return int(self.index.size)

    def __getitem__(self, field: str) -> np.ndarray:
        return self.fields[field]

    def select(self, mask: np.ndarray) -> Series:
        """The records where ``mask`` is True."""
        return Series(
            self.name, self.index[mask], self.time[mask], self.sysid[mask], self.compid[mask], self.fields[mask]
        )

    def source(self, sysid: int, compid: int | None = None) -> Series:
        """Only the records of one system (and component)."""
        m = self.sysid == sysid
        if compid is not None:
            m &= self.compid == compid
        return self.select(m)


class LogData:
    """A scanned tlog with lazy, cached per-type decoding."""

    def __init__(self, scan: TlogScan) -> None:
        self.scan = scan
        """The framing result (records and skipped regions)."""
        self.records: RecordTable = scan.table()
        """Header fields of every record."""
        self._buf = np.frombuffer(scan.data, dtype=np.uint8)
        self._cache: dict[int, Series] = {}
        order = np.argsort(self.records.msgid, kind="stable")
        ids, starts = np.unique(self.records.msgid[order], return_index=True)
        ends = np.append(starts[1:], order.size)
        self._by_id = {int(i): order[s:e] for i, s, e in zip(ids, starts, ends, strict=False)}

    @property
    def path(self) -> str:
        """The log's file name."""
        return self.scan.path

    def msgids(self) -> list[int]:
        """Message ids present."""
        return sorted(self._by_id)

    def indices(self, msgid: int) -> np.ndarray:
        """Record numbers of one message id, file order."""
        return self._by_id.get(int(msgid), np.zeros(0, np.int64))

    def series(self, name: str) -> Series:
        """Every record of message ``name`` decoded (empty if none)."""
        mid = msgid_of(name)
        got = self._cache.get(mid)
        if got is None:
            got = self._cache[mid] = self._decode(mid, name)
        return got

    def _decode(self, mid: int, name: str) -> Series:
        idx = self.indices(mid)
        dt = message_dtype(mid)
        r = self.records
        size = dt.itemsize
        if idx.size == 0:
            fields = np.zeros(0, dtype=dt)
        else:
            po = r.payload_offset[idx]
            pl = np.clip(np.minimum(r.payload_length[idx], size), 0, np.maximum(self._buf.size - po, 0))
            raw = np.zeros((idx.size, size), dtype=np.uint8)
            _gather_payloads(
                self._buf, np.ascontiguousarray(po, dtype=np.int64), np.ascontiguousarray(pl, dtype=np.int64), raw
            )
            fields = raw.view(dt).ravel()
        return Series(name, idx, r.time[idx], r.sysid[idx], r.compid[idx], fields)


def load_log(path: str) -> LogData:
    """Scan and index a tlog file."""
    return LogData(scan_tlog(path))
