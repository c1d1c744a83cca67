"""Re-broadcasting a logged flight's telemetry so another ground station can watch it.

The vehicles' packets (not the station's) are sent again, byte for byte as they were
received -- original system and component ids, sequence numbers and signatures --
over any pymavlink connection (``udpout:127.0.0.1:14550`` for QGroundControl or
MAVProxy), with the log's own timing divided by ``speed``: a packet logged t seconds
after the first one selected goes out t / speed seconds after the start. Packets of
one record time go out together; a record time earlier than the one before (the
station's reader threads interleave) is sent at once.

Which packets are the vehicles'? Every system except the station's: a system whose
HEARTBEAT says MAV_TYPE_GCS (6), or that sent SET_ATTITUDE_TARGET or COMMAND_LONG,
is a ground station; ``sysids`` restricts the selection further.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from ..mavlink.link import mavutil
from .decode import LogData, msgid_of

__all__ = ["BroadcastStats", "broadcast", "ground_station_sysids", "vehicle_records"]

_MAV_TYPE_GCS = 6


@dataclass
class BroadcastStats:
    """What a broadcast sent."""

    packets: int = 0
    """Packets written."""
    bytes: int = 0
    """Bytes written."""
    log_span_s: float = 0.0
    """Log time between the first and the last packet sent, s."""
    wall_s: float = 0.0
    """Wall time the broadcast took, s."""
    sysids: list[int] = field(default_factory=list)
    """Systems whose packets were sent."""
    errors: int = 0
    """Writes that failed (counted, not raised)."""


def ground_station_sysids(log: LogData) -> set[int]:
    """Systems that are ground stations (see the module docstring)."""
    hb = log.series("HEARTBEAT")
    gcs = set(np.unique(hb.sysid[hb["type"] == _MAV_TYPE_GCS]).tolist())
    for name in ("SET_ATTITUDE_TARGET", "COMMAND_LONG", "COMMAND_INT"):
        gcs |= set(np.unique(log.records.sysid[log.indices(msgid_of(name))]).tolist())
    return {int(s) for s in gcs}


def vehicle_records(
    log: LogData, sysids: Iterable[int] | None = None, start_s: float = 0.0, duration_s: float | None = None
) -> np.ndarray:
    """Record numbers (file order) of the vehicles' packets, from ``start_s`` s after
    the log's first record for ``duration_s`` s (None: to the end)."""
    rec = log.records
    if len(rec) == 0:
        return np.zeros(0, dtype=np.int64)
    gcs = ground_station_sysids(log)
    keep = ~np.isin(rec.sysid, list(gcs)) if gcs else np.ones(len(rec), dtype=bool)
    if sysids is not None:
        keep &= np.isin(rec.sysid, list(sysids))
    t0 = float(rec.time.min()) + start_s
    keep &= rec.time >= t0
    if duration_s is not None:
        keep &= rec.time < t0 + duration_s
    return np.nonzero(keep)[0]


def broadcast(
    log: LogData,
    url: str,
    speed: float = 1.0,
    *,
    sysids: Iterable[int] | None = None,
    start_s: float = 0.0,
    duration_s: float | None = None,
    progress: Callable[[BroadcastStats], None] | None = None,
    stop: Callable[[], bool] | None = None,
) -> BroadcastStats:
    """Send the vehicles' packets to ``url`` with the log's timing scaled by 1/``speed``.

    ``start_s``/``duration_s`` select a window of the log (s from its first record);
    ``progress`` is called about once a second; ``stop`` returning True ends early.
    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    idx = vehicle_records(log, sysids, start_s, duration_s)
    stats = BroadcastStats(sysids=sorted({int(s) for s in log.records.sysid[idx]}))
    if idx.size == 0:
        return stats
    rec = log.records
    times = rec.time[idx]
    packets = [rec.packet(int(i)) for i in idx]
    conn = mavutil.mavlink_connection(url, source_system=255, source_component=0)
    try:
        t_log0 = float(times[0])
        wall0 = time.monotonic()
        last_report = wall0
        due_prev = 0.0
        for j, buf in enumerate(packets):
            due = max((float(times[j]) - t_log0) / speed, due_prev)
            due_prev = due
            delay = wall0 + due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            try:
                conn.write(buf)
                stats.packets += 1
                stats.bytes += len(buf)
            except OSError:
                stats.errors += 1
            now = time.monotonic()
            if progress is not None and now - last_report >= 1.0:
                last_report = now
                stats.wall_s = now - wall0
                progress(stats)
            if stop is not None and j % 256 == 0 and stop():
                break
        stats.log_span_s = float(times[min(stats.packets + stats.errors, len(times)) - 1] - t_log0)
        stats.wall_s = time.monotonic() - wall0
    finally:
        conn.close()
    return stats
