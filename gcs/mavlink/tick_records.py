"""The station's tick records: what it decided at each command tick, in the flight log.

At every mission tick the station logs, per vehicle, the measurement its laws used, so
a replay reads the flight's measurements instead of reconstructing them from the
telemetry and the command timing. The records are DEBUG_FLOAT_ARRAY messages written
to the tlog only (never sent), from the station's system id and the component
:data:`TICK_COMPONENT`, so they have a sequence counter of their own and do not mix
with the commands' counters. Each is written just before the tick's commands.

One record per vehicle and tick: ``name`` :data:`TICK_NAME` (the hand-over
measurement of an open-loop start: :data:`START_NAME`, tick 0), ``time_usec`` the tick
number, ``array_id`` the drone number (1-based), and ``data`` (float32):

====== ===============================================================================
index  content
====== ===============================================================================
0      flags: 1 stale (no fresh position: seen on its slot plus its fading deviation),
       2 lost, 4 landing (no command sent)
1      lead: ticks the measurement was advanced for the vehicles' dead time
2-21   x, the measured state (10, mission ENU, the model's order), each value as a pair
       (float32 value, float32 remainder) so the float64 state comes back to ~1e-14
22-29  u, the model input sent (4, after any disturbance cancellation), as pairs
30-49  x_law, the state the laws were given (x advanced by ``lead`` ticks), as pairs;
       zeros, which MAVLink 2 does not send, when ``lead`` is 0 (x_law is then x)
====== ===============================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .dialect import mavlink
from .wire import frame_v2

TICK_NAME = "GCS_TICK"
"""``name`` of a mission tick's record."""

START_NAME = "GCS_START"
"""``name`` of the hand-over measurement's record (open-loop start)."""

TICK_COMPONENT = 26
"""Component id of the records (MAV_COMP_ID_USER2: a counter apart from the links')."""

FLAG_STALE, FLAG_LOST, FLAG_LANDING = 1, 2, 4
"""Bits of the flags value."""

_X, _U, _X_LAW = slice(2, 22), slice(22, 30), slice(30, 50)

_DFA = mavlink.MAVLink_debug_float_array_message
_RECORD = np.dtype([("time_usec", "<u8"), ("array_id", "<u2"), ("name", "S10"), ("data", "<f4", (58,))])
"""DEBUG_FLOAT_ARRAY's payload in wire order (``<QH10s58f``, packed), one record per row."""
if _RECORD.itemsize != _DFA.unpacker.size or _DFA.unpacker.format != "<QH10s58f":  # pragma: no cover
    raise ImportError(f"DEBUG_FLOAT_ARRAY layout {_DFA.unpacker.format} is not <QH10s58f")
_DFA_CRC_EXTRA = bytes((_DFA.crc_extra,))


def _pairs(v: np.ndarray) -> np.ndarray:
    """float64 values as (float32 value, float32 remainder) pairs, interleaved."""
    hi = v.astype(np.float32)
    lo = (v - hi.astype(np.float64)).astype(np.float32)
    return np.stack([hi, lo], axis=-1).reshape(*v.shape[:-1], -1)


def _unpairs(p: np.ndarray) -> np.ndarray:
    """The float64 values of :func:`_pairs`' output."""
    q = p.astype(np.float64).reshape(*p.shape[:-1], -1, 2)
    return q[..., 0] + q[..., 1]


def encode(
    mav: Any, name: str, tick: int, x: np.ndarray, x_law: np.ndarray, u: np.ndarray, flags: list[int], lead: int
) -> list[bytes]:
    """Packed records of one tick for every vehicle: ``x``, ``x_law`` (N, 10), ``u``
    (N, 4), ``flags`` (N,), packed for the pymavlink encoder ``mav`` (its srcSystem the
    station's, srcComponent :data:`TICK_COMPONENT`), each with the next number of
    ``mav.seq`` (advanced as pymavlink's ``send`` does; ``pack`` alone does not), so a
    log reader counts no loss in the records' own sequence.

    The bytes are pymavlink's (``debug_float_array_encode(...).pack(mav)``, which a
    signing ``mav`` still runs), framed here from one structured array holding all the
    payloads instead of a message object per record."""
    n = x.shape[0]
    rec = np.zeros(n, dtype=_RECORD)
    data = rec["data"]  # (N, 58) float32, a view
    data[:, 0] = flags
    data[:, 1] = lead
    data[:, _X] = _pairs(np.asarray(x, dtype=np.float64))
    if lead:
        data[:, _X_LAW] = _pairs(np.asarray(x_law, dtype=np.float64))
    data[:, _U] = _pairs(np.nan_to_num(np.asarray(u, dtype=np.float64)))
    if mav.signing.sign_outgoing:
        nm = name.encode()
        out = []
        for i in range(n):
            out.append(mav.debug_float_array_encode(int(tick), nm, i + 1, data[i].tolist()).pack(mav))
            mav.seq = (mav.seq + 1) % 256
        return out
    rec["time_usec"] = int(tick)
    rec["array_id"] = np.arange(1, n + 1)
    rec["name"] = name.encode()
    buf = rec.tobytes()
    size = _RECORD.itemsize
    seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
    out = [
        frame_v2(buf[i * size : (i + 1) * size], _DFA.id, _DFA_CRC_EXTRA, (seq + i) % 256, sysid, compid)
        for i in range(n)
    ]
    mav.seq = (seq + n) % 256
    return out


@dataclass(frozen=True)
class TickRecords:
    """The tick records of one log, one row per (tick, vehicle) record, file order."""

    index: np.ndarray
    """Record numbers in the log, (M,)."""
    start: np.ndarray
    """True for the hand-over measurement's records, (M,)."""
    tick: np.ndarray
    """Tick number, int64 (M,)."""
    drone: np.ndarray
    """0-based drone number, int64 (M,)."""
    flags: np.ndarray
    """Flags (see the module docstring), int64 (M,)."""
    lead: np.ndarray
    """Dead-time lead, ticks, int64 (M,)."""
    x: np.ndarray
    """(M, 10) measured states."""
    x_law: np.ndarray
    """(M, 10) states the laws were given."""
    u: np.ndarray
    """(M, 4) model inputs sent."""

    def __len__(self) -> int:
        return int(self.index.size)


def decode(
    index: np.ndarray, time_usec: np.ndarray, name: np.ndarray, array_id: np.ndarray, data: np.ndarray
) -> TickRecords:
    """The tick records among DEBUG_FLOAT_ARRAY fields (already restricted to the
    station's system and :data:`TICK_COMPONENT`): ``name`` as bytes (``S10``), ``data``
    (M, 58) float32."""
    nm = np.char.rstrip(np.asarray(name, dtype="S10"), b"\0")
    start = nm == START_NAME.encode()
    keep = start | (nm == TICK_NAME.encode())
    d = np.asarray(data)[keep]
    lead = d[:, 1].astype(np.int64)
    x = _unpairs(d[:, _X])
    x_law = np.where(lead[:, None] > 0, _unpairs(d[:, _X_LAW]), x)
    return TickRecords(
        np.asarray(index)[keep],
        start[keep],
        np.asarray(time_usec)[keep].astype(np.int64),
        np.asarray(array_id)[keep].astype(np.int64) - 1,
        d[:, 0].astype(np.int64),
        lead,
        x,
        x_law,
        _unpairs(d[:, _U]),
    )
