"""What a decoded tlog holds for identification: per vehicle, the commands the station
sent and the vehicle's response, on one clock, in the model's frames.

Input is a :class:`gcs.replay.decode.LogData` (the fast tlog reader); nothing here
opens a file. Per vehicle (system id that SET_ATTITUDE_TARGETs are addressed to):

* commands: SET_ATTITUDE_TARGET record (send) times, s since the epoch; roll, pitch
  (FRD) and heading demand from the quaternion (:func:`gcs.mavlink.frames.quaternion_to_euler`);
  the tilt demand turned into the model's world-frame (theta_d, phi_d) with the
  vehicle's measured heading at the send time (:func:`gcs.mavlink.frames.body_to_tilt`),
  as the vehicle itself does; thrust 0..1, and the thrust that acts vertically
  (times cos(roll) cos(pitch) where the station compensated the tilt);
  the FRD roll and pitch are kept too (for vehicles whose attitude loop acts in body axes);
* response: ATTITUDE (world tilt theta, phi, and FRD roll, pitch; heading psi = pi/2 - yaw_NED unwrapped,
  r = -yawspeed, ENU) and LOCAL_POSITION_NED (vertical velocity up, m/s), stamped at
  the vehicle's sample time ``time_boot_ms`` mapped to the station's clock
  (:func:`clock_map`): with the TIMESYNC exchanges of the log where there are some
  (the minimum-round-trip offset of each 2 s stretch, as :mod:`gcs.mavlink.timesync`
  filters), else with the smallest arrival lag of each stretch;
* the window: from the mission start (``mission_start_unix`` of summary.json, else the
  first command after the level lead-in) to the last command; the commands start with
  the one in force at the window start, so the held input is known from its first
  instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..mavlink.frames import body_to_tilt, quaternion_to_euler, yaw_ned_to_enu_unwrapped
from ..model import GRAVITY
from ..replay.decode import LogData

__all__ = [
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "VehicleSeries",
    "CLOCK_BIN_S",
    "CLOCK_JUMP_TOL_S",
    "clock_map",
    "commanded_sysids",
    "vehicle_series",
]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
"""HEARTBEAT.autopilot of ArduPilot: its angle boost compensates tilt itself."""

_LEVEL_TOL = 1e-6


@dataclass(frozen=True)
class VehicleSeries:
    """One vehicle's commands and response in the identification window (times in s
    since the epoch, station clock; angles rad ENU world frame unless named FRD)."""

    sysid: int
    t_cmd: np.ndarray
    """Command send times."""
    theta_d: np.ndarray
    """World-frame pitch-axis tilt demand (x' ' = g theta)."""
    phi_d: np.ndarray
    """World-frame roll-axis tilt demand (y'' = -g phi)."""
    psi_d: np.ndarray
    """Heading demand, ENU, unwrapped."""
    roll_d: np.ndarray
    """Commanded roll, FRD (from the quaternion)."""
    pitch_d: np.ndarray
    """Commanded pitch, FRD."""
    thrust: np.ndarray
    """Normalized thrust as sent."""
    thrust_vertical: np.ndarray
    """Thrust that acts vertically: ``thrust cos(roll) cos(pitch)`` if the station compensated tilt."""
    t_att: np.ndarray
    """ATTITUDE sample times (vehicle time mapped)."""
    theta: np.ndarray
    phi: np.ndarray
    roll: np.ndarray
    """Measured roll, FRD (ATTITUDE)."""
    pitch: np.ndarray
    """Measured pitch, FRD."""
    psi: np.ndarray
    """Heading, ENU, unwrapped on the demand's branch."""
    r: np.ndarray
    """Yaw rate, ENU, rad/s."""
    t_pos: np.ndarray
    """LOCAL_POSITION_NED sample times (vehicle time mapped)."""
    vz: np.ndarray
    """Vertical velocity, m/s up."""
    clock: str
    """How vehicle time was mapped: ``timesync`` or ``arrival``."""
    clock_offset_s: float
    """Station epoch time minus vehicle time, s (median over the flight)."""
    tilt_compensated: bool
    """Whether ``thrust_vertical`` divides out the station's tilt compensation."""
    autopilot: int | None
    """HEARTBEAT.autopilot, None if no heartbeat."""


def commanded_sysids(log: LogData) -> list[int]:
    """System ids that SET_ATTITUDE_TARGETs are addressed to (by another system)."""
    s = log.series("SET_ATTITUDE_TARGET")
    if len(s) == 0:
        return []
    tgt = s["target_system"].astype(int)
    return sorted(int(v) for v in np.unique(tgt[tgt != s.sysid.astype(int)]) if v > 0)


CLOCK_BIN_S = 2.0
"""Width of the stretches over which the clock offset is taken as constant, s: the
vehicle's clock drifts (tens to hundreds of ppm) and a simulator's jumps when it falls
behind the wall clock (48 ms seen on an ArduCopter SITL under load)."""


def _timesync_offsets(log: LogData, sysid: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(station time of the answer, round trip, offset = station - vehicle) of every
    answered TIMESYNC of ``sysid``, s; record times t1 (request) and t4 (answer),
    offset = (t1 + t4) / 2 - tc1."""
    ts = log.series("TIMESYNC")
    empty = np.zeros(0)
    if not len(ts):
        return empty, empty, empty
    tc1 = ts["tc1"].astype(np.int64)
    ts1 = ts["ts1"].astype(np.int64)
    req = (tc1 == 0) & (ts.sysid != sysid)
    ans = (tc1 != 0) & (ts.sysid == sysid)
    sent = dict(zip(ts1[req].tolist(), ts.time[req].tolist(), strict=True))
    rows = [
        (t4, t4 - sent[k], 0.5 * (sent[k] + t4) - v * 1e-9)
        for k, t4, v in zip(ts1[ans].tolist(), ts.time[ans].tolist(), tc1[ans].tolist(), strict=True)
        if k in sent and t4 >= sent[k]
    ]
    if not rows:
        return empty, empty, empty
    a = np.array(rows)
    return a[:, 0], a[:, 1], a[:, 2]


CLOCK_JUMP_TOL_S = 0.005
"""Two TIMESYNC offsets further apart than their error bounds (rtt / 2 each) plus this
come from different clocks: the vehicle's clock jumped between them."""


def _segment_offsets(t_ans: np.ndarray, rtt: np.ndarray, off: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Answers split at clock jumps; in each segment the offset of the smallest-round-trip
    answer per :data:`CLOCK_BIN_S` stretch: a list of (times, offsets), time order."""
    o = np.argsort(t_ans, kind="stable")
    t_ans, rtt, off = t_ans[o], rtt[o], off[o]
    jump = np.abs(np.diff(off)) > 0.5 * (rtt[1:] + rtt[:-1]) + CLOCK_JUMP_TOL_S
    # a lone outlier is not a jump: a jump is a step that the next answer confirms
    cut = [
        i + 1
        for i in np.nonzero(jump)[0]
        if i + 2 >= off.size or abs(off[i + 2] - off[i + 1]) <= 0.5 * (rtt[i + 2] + rtt[i + 1]) + CLOCK_JUMP_TOL_S
    ]
    segs = []
    for idx in np.split(np.arange(off.size), cut):
        if idx.size == 0:
            continue
        k = np.floor((t_ans[idx] - t_ans[idx[0]]) / CLOCK_BIN_S).astype(np.int64)
        order = np.lexsort((rtt[idx], k))
        first = np.ones(order.size, dtype=bool)
        first[1:] = k[order][1:] != k[order][:-1]
        pick = idx[order[first]]
        segs.append((t_ans[pick], off[pick]))
    return segs


def clock_map(log: LogData, sysid: int, boot_ms: np.ndarray, arrival: np.ndarray) -> tuple[np.ndarray, str]:
    """Station times (s since the epoch) of samples stamped ``boot_ms`` (vehicle
    ``time_boot_ms``) that arrived at ``arrival`` (s since the epoch), and the method.

    ``timesync``: the TIMESYNC answers split where the vehicle's clock jumped (two
    offsets further apart than their error bounds, confirmed by the next answer); in
    each part the offset of the smallest-round-trip answer per :data:`CLOCK_BIN_S`
    stretch (the NTP minimum filter), interpolated linearly to each sample's arrival. A
    sample near a jump takes, of the parts before, at and after it, the one that gives
    it the smallest delay not below minus half the jump (TIMESYNC offsets carry a few
    ms of asymmetry; jumps are tens of ms). ``arrival``: without answers, the
    smallest ``arrival - vehicle time`` per stretch. A sample is never placed after it
    arrived. ``boot_ms + 0.5`` ms is the sample time (time_boot_ms truncates).
    """
    vt = (boot_ms.astype(np.float64) + 0.5) * 1e-3
    if arrival.size == 0:
        return vt, "timesync"
    t_ans, rtt, off = _timesync_offsets(log, sysid)
    method = "timesync"
    if t_ans.size == 0:
        method = "arrival"
        lag = arrival - vt
        k = np.floor((arrival - arrival.min()) / CLOCK_BIN_S).astype(np.int64)
        order = np.lexsort((lag, k))
        first = np.ones(order.size, dtype=bool)
        first[1:] = k[order][1:] != k[order][:-1]
        pick = order[first]
        segs = [(arrival[pick], lag[pick])]
    else:
        segs = _segment_offsets(t_ans, rtt, off)
    starts = np.array([s[0][0] for s in segs])
    cand = [vt + np.interp(arrival, tc, oc) for tc, oc in segs]
    j = np.clip(np.searchsorted(starts, arrival, side="right") - 1, 0, len(segs) - 1)
    mapped = np.choose(j, cand) if len(segs) > 1 else cand[0]
    if len(segs) > 1:
        # near a jump: the part before or after replaces the sample's own part if it gives
        # a smaller delay not below minus half that jump, or the own part's delay is below
        # it (TIMESYNC offsets carry a few ms of asymmetry; the jumps are tens of ms)
        jumps = np.array([abs(segs[i + 1][1][0] - segs[i][1][-1]) for i in range(len(segs) - 1)])
        for step in (-1, 1):
            jj = np.clip(j + step, 0, len(segs) - 1)
            other = np.choose(jj, cand)
            floor = -0.5 * jumps[np.minimum(j, jj).clip(0, len(jumps) - 1)]
            d_own, d_other = arrival - mapped, arrival - other
            take = (jj != j) & (d_other >= floor) & ((d_own < floor) | (d_other < d_own))
            mapped = np.where(take, other, mapped)
    return np.minimum(mapped, arrival), method


def _window_start(t_cmd: np.ndarray, roll: np.ndarray, pitch: np.ndarray, thrust: np.ndarray) -> float:
    """First command after a leading run of level setpoints at one thrust (the lead-in)."""
    level = (np.abs(roll) < _LEVEL_TOL) & (np.abs(pitch) < _LEVEL_TOL) & (np.abs(thrust - thrust[0]) < _LEVEL_TOL)
    if not level[0]:
        return float(t_cmd[0])
    k = int(np.argmin(level)) if not level.all() else 0
    return float(t_cmd[k])


def _unique_sorted(t: np.ndarray, boot: np.ndarray) -> np.ndarray:
    """Rows in increasing vehicle time, duplicates (same time_boot_ms) dropped."""
    order = np.argsort(boot, kind="stable")
    b = boot[order]
    keep = np.ones(b.size, dtype=bool)
    keep[1:] = np.diff(b) > 0
    return order[keep]


def vehicle_series(
    log: LogData, sysid: int, *, start_unix: float | None = None, tilt_compensation: bool | None = None
) -> VehicleSeries:
    """The identification data of one vehicle (module doc). ``start_unix``: the mission
    start (s since the epoch), None to find it from the lead-in. ``tilt_compensation``:
    None decides by HEARTBEAT.autopilot (ArduPilot compensates itself: False)."""
    s = log.series("SET_ATTITUDE_TARGET")
    m = (s["target_system"].astype(int) == sysid) & (s.sysid.astype(int) != sysid)
    s = s.select(m)
    hb = log.series("HEARTBEAT").source(sysid)
    autopilot = int(hb["autopilot"][0]) if len(hb) else None
    if tilt_compensation is None:
        tilt_compensation = autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA
    q = s["q"].astype(np.float64).reshape(-1, 4)
    t_cmd = s.time.astype(np.float64)
    order = np.argsort(t_cmd, kind="stable")
    t_cmd, q = t_cmd[order], q[order]
    thrust = s["thrust"].astype(np.float64)[order]
    if t_cmd.size:
        roll, pitch, yaw_ned = (np.atleast_1d(np.asarray(a, dtype=float)) for a in quaternion_to_euler(q))
    else:
        roll = pitch = yaw_ned = np.zeros(0)

    att = log.series("ATTITUDE").source(sysid, 1)
    boot = att["time_boot_ms"].astype(np.int64)
    rows = _unique_sorted(att.time, boot)
    t_att_all, clock = clock_map(log, sysid, boot, att.time)
    t_att = t_att_all[rows]
    offset = float(np.median(t_att - boot[rows] * 1e-3)) if rows.size else 0.0
    a_roll = att["roll"].astype(np.float64)[rows]
    a_pitch = att["pitch"].astype(np.float64)[rows]
    a_yaw = att["yaw"].astype(np.float64)[rows]
    psi = yaw_ned_to_enu_unwrapped(a_yaw)
    r = -att["yawspeed"].astype(np.float64)[rows]
    theta, phi = (np.asarray(v, dtype=float) for v in body_to_tilt(a_roll, a_pitch, psi, GRAVITY))

    psi_d = yaw_ned_to_enu_unwrapped(yaw_ned)
    if t_att.size and psi_d.size:  # the demand on the measured heading's branch
        psi_at = np.interp(t_cmd, t_att, psi)
        psi_d += 2 * math.pi * np.round(np.median(psi_at - psi_d) / (2 * math.pi))
        theta_d, phi_d = (np.asarray(v, dtype=float) for v in body_to_tilt(roll, pitch, psi_at, GRAVITY))
    else:
        theta_d = phi_d = np.zeros(t_cmd.size)
    t_vert = thrust * np.cos(roll) * np.cos(pitch) if tilt_compensation else thrust.copy()

    lp = log.series("LOCAL_POSITION_NED").source(sysid, 1)
    lboot = lp["time_boot_ms"].astype(np.int64)
    lrows = _unique_sorted(lp.time, lboot)
    t_pos = clock_map(log, sysid, lboot, lp.time)[0][lrows]
    vz = -lp["vz"].astype(np.float64)[lrows]

    # the window
    if t_cmd.size:
        t0 = start_unix if start_unix is not None else _window_start(t_cmd, roll, pitch, thrust)
        t1 = float(t_cmd[-1])
    else:
        t0, t1 = math.inf, -math.inf
    # commands from the one in force at the window start on (the fits hold it until the
    # next), responses from the window start
    k0 = max(int(np.searchsorted(t_cmd, t0, side="right")) - 1, 0)
    c = (np.arange(t_cmd.size) >= k0) & (t_cmd <= t1)
    a = (t_att >= t0) & (t_att <= t1)
    p = (t_pos >= t0) & (t_pos <= t1)
    return VehicleSeries(
        sysid,
        t_cmd[c],
        theta_d[c],
        phi_d[c],
        psi_d[c],
        roll[c],
        pitch[c],
        thrust[c],
        t_vert[c],
        t_att[a],
        theta[a],
        phi[a],
        a_roll[a],
        a_pitch[a],
        psi[a],
        r[a],
        t_pos[p],
        vz[p],
        clock,
        offset,
        bool(tilt_compensation),
        autopilot,
    )
