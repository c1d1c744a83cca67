"""The flight's measurements from the station's own tick records.

A log written by this station holds, before each command tick's commands, what the
laws were given at that tick (:mod:`gcs.mavlink.tick_records`). When those records are
there, the replay takes the flight's measurements from them, exactly, instead of
reconstructing them from the telemetry and the command timing
(:func:`gcs.replay.rerun.identify_measurements`, which stays for logs of other
stations and for ``--ignore-tick-records``). This covers what the reconstruction
does not model: measurements from the vehicles' own clocks, stale vehicles seen on
their slots, the dead-time lead. Not covered yet: the re-run recomputes the laws'
inputs without the disturbance cancellation of a flight with
``controller.disturbance_tau_s`` > 0 (its estimates are not in the records).
"""

from __future__ import annotations

import numpy as np

from ..mavlink import tick_records
from .decode import LogData
from .rerun import Identification
from .states import CommandLog, TickStates


def station_records(log: LogData, cmds: CommandLog) -> tick_records.TickRecords | None:
    """The tick records of the system that sent the mission's commands, or None if the
    log has none (a log of another station, or of a station before the records)."""
    senders = np.unique(cmds.source)
    if senders.size != 1:
        return None
    s = log.series("DEBUG_FLOAT_ARRAY").source(int(senders[0]), tick_records.TICK_COMPONENT)
    if len(s) == 0:
        return None
    rec = tick_records.decode(s.index, s["time_usec"], s["name"], s["array_id"], s["data"].reshape(len(s), -1))
    return rec if len(rec) else None


def identification_from_records(
    ts: TickStates, rec: tick_records.TickRecords, replans: list[dict] | None
) -> Identification:
    """The flight's measurements at every mission burst of ``ts``: each burst takes the
    records logged just before its first command (a tick without a burst, every vehicle
    landing, is overwritten by the next tick's records). ``raw`` holds the states the
    laws were given (used as they are: ``advanced`` False), ``x`` the measured states.
    Bursts without a record keep the timing rule's states."""
    F, N = ts.raw.shape[:2]
    raw, x, ticks = ts.raw.copy(), ts.x.copy(), ts.ticks.copy()
    u = np.full((F, N, 4), np.nan)
    on_tick = ~rec.start & (rec.drone >= 0) & (rec.drone < N)
    f = np.searchsorted(ts.cut, rec.index[on_tick], side="right")
    ok = f < F
    f, d = f[ok], rec.drone[on_tick][ok]
    sel = np.flatnonzero(on_tick)[ok]
    raw[f, d, :10] = rec.x_law[sel]
    raw[f, d, 10] = np.nan
    x[f, d] = rec.x[sel]
    u[f, d] = rec.u[sel]
    ticks[f] = rec.tick[sel]
    found = np.zeros(F, dtype=bool)
    found[f] = True
    start = rec.start & (rec.drone >= 0) & (rec.drone < N)
    x0 = None
    if start.any():
        x0 = np.array(ts.raw[0, :, :10]) if F else np.zeros((N, 10))
        x0[rec.drone[start]] = rec.x[start]
    # the planner worker's snapshot at a re-plan's measured tick m: the laws' state of
    # the tick whose k + lead is m
    replan_x: dict[int, np.ndarray] = {}
    wanted = {int(e["measured_tick"]) for e in (replans or [])}
    for i in sel:
        m = int(rec.tick[i] + rec.lead[i])
        if m in wanted:
            replan_x.setdefault(m, np.array(ts.raw[0, :, :10]))[rec.drone[i]] = rec.x_law[i]
    n = int(found.sum())
    return Identification(
        raw=raw,
        x=x,
        u=u,
        ticks=ticks,
        changed=np.zeros((F, N), dtype=bool),
        retimed=int(np.sum(ticks != ts.ticks)),
        checked=n,
        matched=n,
        matched_by_timing=int(np.sum(found & (ticks == ts.ticks))),
        advanced=False,
        x0=x0,
        replans=[dict(e) for e in (replans or [])],
        replan_x=replan_x,
        lead=int(rec.lead[sel[0]]) if sel.size else 0,
        source="station tick records",
    )
