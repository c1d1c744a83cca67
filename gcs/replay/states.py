"""Rebuilding what the station measured and commanded at its command ticks.

This is the timing rule: the tick grid and the measurement of each tick reconstructed
from the telemetry and the command timing. A log of this station carries its tick
records, and the replay takes the measurements from those instead
(:mod:`gcs.replay.records`); the timing rule (refined by
:func:`gcs.replay.rerun.identify_measurements`) is for logs of other stations.

The station (``gcs.station.flight``) measures the team at every command tick from the
latest telemetry its event loop has received, computes the commands and then sends
one SET_ATTITUDE_TARGET per vehicle, all in one go. The tlog has every packet in both
directions in the order the station wrote them, so the measurement of a tick is
rebuilt from *the latest telemetry record before the tick's first outgoing
SET_ATTITUDE_TARGET* (file order), with the conversions of
:meth:`gcs.mavlink.telemetry.VehicleTelemetry.state_enu` applied to whole arrays (its
measurement, :func:`gcs.mavlink.frames.measured_state`, in array form):

* position: LOCAL_POSITION_NED about the vehicle's own GPS_GLOBAL_ORIGIN
  (``position_source`` "local") or GLOBAL_POSITION_INT ("global"), to the mission's
  ENU frame (the station's own exact NED -> ENU map; x east, y north, z up, m);
* velocity: the same message's NED velocity as (east, north, up) m/s;
* tilt (theta, phi) from ATTITUDE roll, pitch, yaw (rad) as
  :func:`gcs.mavlink.frames.attitude_to_state`; psi = pi/2 - yaw wrapped about the
  heading demand in force (rad ENU), r = -yawspeed (rad/s);
* the station then advances each vehicle's sample from its arrival to the tick time
  through the model, x + tau (A x + b u_last) (:class:`Advance`; stations from before
  that change used the sample as it is, which :class:`Advance` also covers);
* samples older than the link timeout at the tick, or missing, are not used: the
  vehicle keeps its previous state (the station does the same), and the tick is
  flagged in :attr:`TickStates.held`;
* a sample whose ``time_boot_ms`` steps back by less than 10 s is a late duplicate
  and ignored, as the station's telemetry ignores it.

Command ticks: the SET_ATTITUDE_TARGETs to the mission's vehicles (from any other
system) are grouped into bursts, one per tick. Tick k is the burst sent at about
``mission_start + k h``: ``k = round((t_burst - t0 - d) / h)``, with d the median
send delay of the bursts (a millisecond or two: the station's compute time), never
decreasing. The mission start t0 is ``summary.json``'s ``mission_start_unix`` when
there is one; otherwise it is the first burst after which the commands stop being
level hover setpoints (the PX4-style lead-in the station streams before OFFBOARD
sends exactly roll = pitch = 0 at hover thrust), see :func:`mission_start_from_log`.

The station reads its UDP links in its event loop, and measures, computes and sends a
tick without yielding to it, so the telemetry before a burst in file order is exactly
what the tick's measurement could use. (Logs of stations that read with one thread per
link, before a043084, have a race the log cannot undo: a packet written in the
sub-millisecond between the measurement and the first send appears before the burst
but was not used; those ticks differ by one telemetry sample, 20 ms of motion.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..mavlink.frames import body_to_tilt, measured_state, quaternion_to_euler, yaw_ned_to_enu_unwrapped
from ..mavlink.geodesy import MissionOrigin, geodetic_to_enu_array, local_ned_to_enu_array
from ..mission import Mission
from ..model import GRAVITY
from ..station.fleet import ARRIVAL_ADVANCE_MAX_S
from .decode import LogData, Series

__all__ = [
    "Advance",
    "CommandLog",
    "TickStates",
    "Timeline",
    "VehicleRef",
    "VehicleTrack",
    "command_log",
    "group_bursts",
    "logged_inputs",
    "mission_start_from_log",
    "rebuild_states",
    "station_timeline",
    "vehicle_refs",
]

TLOG_QUANTUM_S = 4e-6
"""Resolution of tlog record times: microseconds with the two low bits cleared, s."""

_DEFAULT_COMPUTE_S = 0.0015
"""Measurement-to-first-send time assumed when the log cannot tell, s (1-2 ms on our flights)."""

_LEVEL_TOL = 1e-6
"""|roll|, |pitch| (rad) and |thrust - hover| below which a setpoint is the level lead-in."""


@dataclass(frozen=True)
class VehicleRef:
    """One mission vehicle as the replay knows it."""

    drone: int
    """0-based drone number."""
    sysid: int
    """MAVLink system id."""
    compid: int = 1
    """Component whose messages make the state (the autopilot)."""


@dataclass(frozen=True)
class CommandLog:
    """The logged SET_ATTITUDE_TARGETs to the mission's vehicles, file order (M,)."""

    index: np.ndarray
    """Record numbers."""
    time: np.ndarray
    """Record (send) times, s since the epoch."""
    drone: np.ndarray
    """0-based drone number of the target."""
    source: np.ndarray
    """Sender system id."""
    q: np.ndarray
    """(M, 4) quaternion (w, x, y, z), LOCAL_NED to BODY_FRD (float32 values as float64)."""
    roll: np.ndarray
    """FRD roll, rad."""
    pitch: np.ndarray
    """FRD pitch, rad."""
    yaw_ned: np.ndarray
    """Heading demand, rad clockwise from north, (-pi, pi]."""
    thrust: np.ndarray
    """Normalized thrust 0..1."""
    type_mask: np.ndarray
    """type_mask as sent."""

    def __len__(self) -> int:
        return int(self.index.size)

    def psi_demand(self) -> np.ndarray:
        """Heading demand in rad ENU, unwrapped per drone (pi/2 - yaw_NED)."""
        out = np.empty_like(self.yaw_ned)
        for i in np.unique(self.drone):
            m = self.drone == i
            out[m] = yaw_ned_to_enu_unwrapped(self.yaw_ned[m])
        return out


def command_log(log: LogData, vehicles: list[VehicleRef]) -> CommandLog:
    """The SET_ATTITUDE_TARGETs addressed to ``vehicles`` and not sent by one of them."""
    s = log.series("SET_ATTITUDE_TARGET")
    drone_of = np.full(256, -1, dtype=np.int64)
    for v in vehicles:
        drone_of[v.sysid] = v.drone
    tgt = s["target_system"].astype(np.int64)
    mask = (drone_of[tgt] >= 0) & (drone_of[s.sysid.astype(np.int64)] < 0)
    s = s.select(mask)
    q = s["q"].astype(np.float64).reshape(-1, 4)
    if len(s):
        roll, pitch, yaw = (np.atleast_1d(np.asarray(a, dtype=float)) for a in quaternion_to_euler(q))
    else:
        roll = pitch = yaw = np.zeros(0)
    return CommandLog(
        s.index,
        s.time,
        drone_of[s["target_system"].astype(np.int64)],
        s.sysid.astype(np.int64),
        q,
        roll,
        pitch,
        yaw,
        s["thrust"].astype(np.float64),
        s["type_mask"].astype(np.int64),
    )


def group_bursts(cmds: CommandLog, h: float) -> list[np.ndarray]:
    """Split the commands into bursts, one per command tick, and return the row
    numbers of each burst in file order.

    The station sends a tick's commands in drone order (1, 2, ..., N, skipping vehicles
    that are landing), so a burst is a run of commands with increasing drone numbers;
    a run also ends after a pause of more than 2 h s (a skipped tick). A send delayed
    inside a tick (a stalled thread) therefore stays in its own tick.
    """
    bursts: list[np.ndarray] = []
    if len(cmds) == 0:
        return bursts
    t, d = cmds.time, cmds.drone
    cut = np.nonzero((d[1:] <= d[:-1]) | (np.diff(t) > 2 * h))[0] + 1
    edges = np.concatenate([[0], cut, [len(cmds)]])
    return [np.arange(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _is_level(cmds: CommandLog, rows: np.ndarray, hover: np.ndarray) -> bool:
    return bool(
        np.all(np.abs(cmds.roll[rows]) < _LEVEL_TOL)
        and np.all(np.abs(cmds.pitch[rows]) < _LEVEL_TOL)
        and np.all(np.abs(cmds.thrust[rows] - hover[cmds.drone[rows]]) < _LEVEL_TOL)
    )


def mission_start_from_log(cmds: CommandLog, bursts: list[np.ndarray], hover: np.ndarray) -> tuple[float, str]:
    """Mission start (s since the epoch) of a log without summary.json, and how it was found.

    The first burst that is not a level hover setpoint for every vehicle, if the log
    starts with level setpoints (the station's lead-in); otherwise the first burst.
    ``hover`` is each drone's hover thrust (0..1).
    """
    if not bursts:
        raise ValueError("the log has no SET_ATTITUDE_TARGET to the mission's vehicles")
    if _is_level(cmds, bursts[0], hover):
        for rows in bursts:
            if not _is_level(cmds, rows, hover):
                return float(cmds.time[rows[0]]), "first SET_ATTITUDE_TARGET burst after the level lead-in"
    return float(cmds.time[bursts[0][0]]), "first SET_ATTITUDE_TARGET burst"


def _accepted(boot_ms: np.ndarray) -> np.ndarray:
    """VehicleTelemetry's rule: drop a sample older than the last accepted one by less than 10 s."""
    b = boot_ms.astype(np.int64)
    if b.size < 2 or np.all(np.diff(b) >= 0):
        return np.ones(b.size, dtype=bool)
    keep = np.ones(b.size, dtype=bool)
    prev = int(b[0])
    for i in range(1, b.size):
        v = int(b[i])
        if v >= prev or prev - v > 10_000:
            prev = v
        else:
            keep[i] = False
    return keep


def _latest(series: Series, cut: np.ndarray, cut_time: np.ndarray | None = None) -> np.ndarray:
    """Row of the latest record before each cut record number (-1 if none) that was
    also received no later than ``cut_time`` (s since the epoch, when given)."""
    j = np.searchsorted(series.index, cut, side="left") - 1
    if cut_time is None or len(series) == 0:
        return j
    # receive times are not sorted in file order: walk back over the (few) late ones
    late = (j >= 0) & (series.time[np.maximum(j, 0)] > cut_time)
    while late.any():
        j[late] -= 1
        late = (j >= 0) & (series.time[np.maximum(j, 0)] > cut_time)
    return j


@dataclass(frozen=True)
class Timeline:
    """The station's command ticks as the replay reconstructs them (one entry per mission burst)."""

    ticks: np.ndarray
    """Tick number the station gave each burst, int64."""
    measured: np.ndarray
    """Wall time by which each tick's measurement had its telemetry (the burst's first
    send), s since the epoch."""
    compute_s: float
    """Typical time from the measurement to the first send, s."""


def station_timeline(
    first_t: np.ndarray,
    prev_last_t: np.ndarray,
    t0: float,
    h: float,
    lateness_s: float = 0.0,
    stall_s: float = 0.005,
    compute_s: float | None = None,
) -> Timeline:
    """When the station measured, and which tick number it gave, for each mission burst
    (``first_t``: its first send; ``prev_last_t``: the previous burst's last send).

    The streamer wakes on a grid ``G_j = t0 + lateness + j h`` (j counts its iterations,
    one burst each; ``lateness`` is its median wake lateness, summary.json's
    ``command_ticks.p50_ms``), or when the previous tick's sends are done if those ran
    past the grid; it measures at once, computes (``compute_s``, by default the median
    of first send - grid) and sends. A burst whose first send comes more than
    ``stall_s`` after that is taken as a late wake-up (the loop was blocked), measured
    ``compute_s`` before its first send. The tick is ``round((now - t0) / h)``, never
    decreasing, as the station computes it; a grid 5 ticks behind restarts at ``now``.

    The measurement's cut is the burst's first send: the station reads its links,
    measures and sends in one thread with no wait in between, so what the log holds
    before the burst had been delivered when it measured (a sample read in the loop
    turn of a late wake-up, after the grid time, was used; cutting at the grid time
    dropped it: 6 % of the ticks of a CI flight, 0.8 % on its formation deviation).
    Times in s since the epoch.
    """
    J = first_t.size
    ticks = np.zeros(J, dtype=np.int64)
    if J == 0:
        return Timeline(ticks, np.zeros(0), 0.0)
    grid = t0 + lateness_s + np.arange(J) * h
    if compute_s is None:
        # before the streamer first falls behind, the first send comes lateness + compute after the grid
        rel = first_t - t0 - np.arange(J) * h
        behind = np.nonzero(rel > 2 * h)[0]
        calm = rel[: behind[0] if behind.size else J]
        if calm.size >= 20:
            resid = (calm + h / 2) % h - h / 2
            compute_s = float(np.clip(np.median(resid) - lateness_s, 0.0, h / 4))
        else:
            compute_s = _DEFAULT_COMPUTE_S
    origin_shift = 0.0
    last_k = 0
    for j in range(J):
        g = grid[j] + origin_shift
        now = max(g, prev_last_t[j]) if j else g
        if first_t[j] - now > compute_s + stall_s:
            now = first_t[j] - compute_s
        if now - g > 5 * h:  # the streamer resynchronizes its grid
            origin_shift += now - g
        k = max(int(round((now - t0) / h)), last_k)
        ticks[j] = last_k = k
    return Timeline(ticks, np.array(first_t, dtype=float), compute_s)


class VehicleTrack:
    """One vehicle's telemetry in the log, ready to be sampled at any instant.

    Holds its ATTITUDE, position (LOCAL_POSITION_NED or GLOBAL_POSITION_INT) and
    GPS_GLOBAL_ORIGIN records from the autopilot component, late duplicates removed.
    """

    def __init__(
        self, log: LogData, v: VehicleRef, source: str, origin: tuple[float, float, float], max_age_s: float
    ) -> None:
        if source not in ("local", "global"):
            raise ValueError(f"position source must be 'local' or 'global', got {source!r}")
        self.vehicle = v
        """Which vehicle."""
        self.source = source
        """Position source."""
        self.origin = origin
        """Mission origin (lat deg, lon deg, alt m)."""
        self._origin = MissionOrigin(*origin)
        self.max_age_s = max_age_s
        """Samples older than this at the measurement are not used, s."""
        att = log.series("ATTITUDE").source(v.sysid, v.compid)
        self.att = att.select(_accepted(att["time_boot_ms"]))
        """ATTITUDE records."""
        pos = log.series("LOCAL_POSITION_NED" if source == "local" else "GLOBAL_POSITION_INT").source(v.sysid, v.compid)
        self.pos = pos.select(_accepted(pos["time_boot_ms"]))
        """Position records."""
        self.org = log.series("GPS_GLOBAL_ORIGIN").source(v.sysid, v.compid)
        """GPS_GLOBAL_ORIGIN records (the origin of LOCAL_POSITION_NED)."""
        idx = np.concatenate([self.att.index, self.pos.index])
        order = np.argsort(idx, kind="stable")
        self._tel_index = idx[order]
        self._tel_time = np.concatenate([self.att.time, self.pos.time])[order]

    def arrivals(self, cut: int, t_max: float, n: int) -> list[float]:
        """Receive times (s since the epoch, newest first, distinct) of the last ``n``
        batches of this vehicle's ATTITUDE/position records before record ``cut`` that
        arrived no later than ``t_max``."""
        j = int(np.searchsorted(self._tel_index, cut, side="left"))
        times = self._tel_time[max(j - 6 * n, 0) : j]
        times = np.unique(times[times <= t_max])[::-1]
        return [float(t) for t in times[:n]]

    def state(
        self, cut: np.ndarray, cut_time: np.ndarray, psi_center: np.ndarray, with_time: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """States (F, 10) from the latest samples before record numbers ``cut`` received
        by ``cut_time`` (s since the epoch), and (F,) whether they were usable (present
        and not older than the link timeout at ``cut_time``). psi is wrapped into
        [psi_center - pi, psi_center + pi) (rad ENU). ``with_time`` appends an 11th
        column: the receive time of the position sample used (s since the epoch)."""
        cut = np.atleast_1d(np.asarray(cut, dtype=np.int64))
        cut_time = np.atleast_1d(np.asarray(cut_time, dtype=float))
        psi_center = np.broadcast_to(np.asarray(psi_center, dtype=float), cut.shape)
        F = cut.size
        x = np.full((F, 11 if with_time else 10), np.nan)
        att, pos = self.att, self.pos
        ia, ip = _latest(att, cut, cut_time), _latest(pos, cut, cut_time)
        ok = (ia >= 0) & (ip >= 0)
        ia_c, ip_c = np.maximum(ia, 0), np.maximum(ip, 0)
        if len(att):
            ok &= cut_time - att.time[ia_c] <= self.max_age_s
        if len(pos):
            ok &= cut_time - pos.time[ip_c] <= self.max_age_s
        if self.source == "local":
            io = _latest(self.org, cut)
            ok &= io >= 0
            if not ok.any():
                return x, ok
            io_c = np.maximum(io, 0)
            org = self.org
            lat0 = org["latitude"][io_c].astype(np.float64) * 1e-7
            lon0 = org["longitude"][io_c].astype(np.float64) * 1e-7
            alt0 = org["altitude"][io_c].astype(np.float64) * 1e-3
            e, n, u = local_ned_to_enu_array(
                pos["x"][ip_c].astype(np.float64),
                pos["y"][ip_c].astype(np.float64),
                pos["z"][ip_c].astype(np.float64),
                (lat0, lon0, alt0),
                self._origin,
            )
            ve, vn = pos["vy"][ip_c].astype(np.float64), pos["vx"][ip_c].astype(np.float64)
            vu = -pos["vz"][ip_c].astype(np.float64)
        else:
            if not ok.any():
                return x, ok
            lat = pos["lat"][ip_c].astype(np.float64) * 1e-7
            lon = pos["lon"][ip_c].astype(np.float64) * 1e-7
            alt = pos["alt"][ip_c].astype(np.float64) * 1e-3
            e, n, u = geodetic_to_enu_array(lat, lon, alt, self._origin)
            ve = pos["vy"][ip_c].astype(np.float64) * 0.01
            vn = pos["vx"][ip_c].astype(np.float64) * 0.01
            vu = -(pos["vz"][ip_c].astype(np.float64) * 0.01)
        roll, pitch, yaw, yawspeed = (att[f][ia_c].astype(np.float64) for f in ("roll", "pitch", "yaw", "yawspeed"))
        x[:, :10] = measured_state((e, n, u), (ve, vn, vu), roll, pitch, yaw, yawspeed, psi_center)
        if with_time:
            x[:, 10] = pos.time[ip_c]
        x[~ok] = np.nan
        return x, ok


class Measure(Protocol):
    """A prepared measurement (:meth:`Advance.prepared`): states from the commands
    ``u_last``, of every row of the leading axis or of the rows ``sub``."""

    def __call__(self, u_last: np.ndarray | None, sub: np.ndarray | None = None) -> np.ndarray: ...


class Advance:
    """The station's measurement model: each vehicle's sample advanced from its arrival
    to the tick time through the model, x + tau (A x + b u_last), tau = tick time -
    arrival of the position sample, clipped to [0, min(stale_after_s, ARRIVAL_ADVANCE_MAX_S)] (gcs.station.fleet
    ``FleetVehicle.state_now``); ``enabled`` False is the plain latest sample (stations
    before that change, and the hand-over measurement of the open-loop start)."""

    def __init__(self, mission: Mission, enabled: bool = True) -> None:
        mats = [m.matrices() for m in mission.vehicle_models()]
        self.A = np.stack([a for a, _ in mats])
        """(N, 10, 10) continuous state matrices."""
        self.b = np.stack([b for _, b in mats])
        """(N, 10, 4) input matrices."""
        self.max_age_s = min(mission.spec.failsafe.stale_after_s, ARRIVAL_ADVANCE_MAX_S)
        """Largest advance, s (the station's: ``FleetVehicle.state_now``)."""
        self.enabled = enabled
        """Whether measurements are advanced at all."""

    def tau(self, tick_time: float | np.ndarray, pos_time: np.ndarray) -> np.ndarray:
        """Advance (s) from the position samples' arrival to the tick times (broadcasting)."""
        if not self.enabled:
            return np.zeros(np.broadcast(tick_time, pos_time).shape)
        t = np.asarray(tick_time, dtype=float)[..., None] if np.ndim(tick_time) < np.ndim(pos_time) else tick_time
        arrival = np.asarray(pos_time) + TLOG_QUANTUM_S / 2  # the tlog truncates its times to 4 us
        return np.nan_to_num(np.clip(t - arrival, 0.0, self.max_age_s), nan=0.0)

    def __call__(self, raw: np.ndarray, tick_time: float | np.ndarray, u_last: np.ndarray | None) -> np.ndarray:
        """States (..., N, 10) from samples ``raw`` (..., N, 11: state and arrival time)
        measured at ``tick_time`` (s since the epoch) after the commands ``u_last`` (..., N, 4)."""
        return self.prepared(raw, tick_time)(u_last)

    def prepared(self, raw: np.ndarray, tick_time: float | np.ndarray) -> Measure:
        """:meth:`__call__` of fixed samples and tick times as a function of ``u_last``
        alone, the parts that do not depend on it computed once (the same arithmetic).
        Its second argument ``sub`` (row numbers of the leading axis, or None) takes those
        rows only, ``u_last`` given for them."""
        x = raw[..., :10]
        tau = self.tau(tick_time, raw[..., 10])[..., None]
        ax = np.einsum("nij,...nj->...ni", self.A, x)
        on = tau > 0

        def measure(u_last: np.ndarray | None, sub: np.ndarray | None = None) -> np.ndarray:
            xs, ts, axs, ons = (x, tau, ax, on) if sub is None else (x[sub], tau[sub], ax[sub], on[sub])
            dx = axs if u_last is None else axs + np.einsum("nij,...nj->...ni", self.b, np.nan_to_num(u_last))
            return np.where(ons, xs + ts * dx, xs)

        return measure


def logged_inputs(
    cmds: CommandLog, rows: np.ndarray, yaw_now: np.ndarray, psi_prev: np.ndarray, mission: Mission, h: float
) -> np.ndarray:
    """The model inputs (..., N, 4) behind the logged commands at CommandLog ``rows``:
    docs/method.md §7 inverted at the measured heading ``yaw_now`` (rad ENU): (theta_d, phi_d) rad
    from roll and pitch, dF_d N from thrust (tilt compensation undone), r_d rad/s from
    the heading demand's step over h s from ``psi_prev``. NaN where rows is -1."""
    models, maps = mission.vehicle_models(), mission.thrust_maps()
    mass = np.array([m.mass for m in models])
    hover = np.array([t.hover for t in maps])
    slope = np.array([t.slope_value(m.g) for t, m in zip(maps, models, strict=True)])
    comp = np.array([t.tilt_compensation for t in maps])
    ok = rows >= 0
    r = np.where(ok, rows, 0)
    roll, pitch, thrust = cmds.roll[r], cmds.pitch[r], cmds.thrust[r]
    th, ph = body_to_tilt(roll, pitch, yaw_now, GRAVITY)
    T = np.where(comp, thrust * np.cos(roll) * np.cos(pitch), thrust)
    dF = (T - hover) * slope * mass
    rd = (cmds.psi_demand()[r] - psi_prev) / h
    u = np.stack([np.asarray(th, float), np.asarray(ph, float), dF, rd], axis=-1)
    u[~ok] = np.nan
    return u


@dataclass
class TickStates:
    """The measured team at each mission burst (command tick), rebuilt from the log."""

    ticks: np.ndarray
    """Tick number of each mission burst, non-decreasing (a repeated tick appears twice), (F,)."""
    h: float
    """Command period, s."""
    t0_unix: float
    """Wall time of tick 0, s since the epoch."""
    t0_source: str
    """Where t0 came from."""
    burst_time: np.ndarray
    """Send time of each tick's first command, s since the epoch, (F,)."""
    measured_time: np.ndarray
    """Estimated wall time of each tick's measurement (see :func:`station_timeline`), (F,)."""
    cut: np.ndarray
    """Record number of each tick's first command (measurements come from records before it), (F,)."""
    raw: np.ndarray
    """(F, N, 11) the samples used: the state from the latest telemetry and, last, the
    arrival time of its position sample (s since the epoch)."""
    x: np.ndarray
    """(F, N, 10) measured states as the station computed them (``advance`` applied with
    the logged commands), mission ENU (see the module docstring)."""
    held: np.ndarray
    """(F, N) True where the telemetry was missing or older than the link timeout
    and the previous state was kept."""
    rows: np.ndarray
    """(F, N) row in the CommandLog of each vehicle's command at the tick (-1 if none)."""
    psi_center: np.ndarray
    """(F, N) heading demand in force before the tick's command (rad ENU, unwrapped)."""
    repeated: int
    """Bursts that fell on an already-flown tick."""
    level_bursts: int
    """Bursts before the mission start (lead-in and hand-over setpoints)."""
    after_bursts: int
    """Bursts after the plan's last tick."""
    compute_s: float
    """Typical time from measurement to first send, s."""
    tracks: list[VehicleTrack]
    """Each vehicle's telemetry (to sample other instants)."""
    advance: Advance
    """The measurement model used for :attr:`x`."""

    @property
    def t(self) -> np.ndarray:
        """Tick times from the mission start, s."""
        return self.ticks * self.h

    def tick_time(self, ticks: np.ndarray | None = None) -> np.ndarray:
        """Wall time of the ticks (default: the entries'), s since the epoch."""
        return self.t0_unix + (self.ticks if ticks is None else ticks) * self.h

    def last_per_tick(self, ticks: np.ndarray | None = None) -> np.ndarray:
        """Entries to keep for per-tick figures: the last burst of each tick (a repeated
        tick overwrites the station's record)."""
        t = self.ticks if ticks is None else ticks
        if t.size == 0:
            return np.zeros(0, dtype=np.int64)
        return np.nonzero(np.append(np.diff(t) != 0, True))[0]

    def merged(self, ticks: np.ndarray | None = None, x: np.ndarray | None = None) -> TickStates:
        """One entry per flown tick (see :meth:`last_per_tick`); ``ticks`` and ``x``
        replace the entries' tick numbers and states first (e.g. identified ones)."""
        t_all = self.ticks if ticks is None else ticks
        x_all = self.x if x is None else x
        keep = self.last_per_tick(t_all)
        return TickStates(
            t_all[keep],
            self.h,
            self.t0_unix,
            self.t0_source,
            self.burst_time[keep],
            self.measured_time[keep],
            self.cut[keep],
            self.raw[keep],
            x_all[keep],
            self.held[keep],
            self.rows[keep],
            self.psi_center[keep],
            self.repeated,
            self.level_bursts,
            self.after_bursts,
            self.compute_s,
            self.tracks,
            self.advance,
        )


def rebuild_states(
    log: LogData,
    mission: Mission,
    cmds: CommandLog,
    *,
    position_source: str,
    t0_unix: float | None,
    n_ticks: int,
    h: float | None = None,
    lateness_s: float = 0.0,
    ref0: np.ndarray | None = None,
    timeline: dict | None = None,
    advance: bool = True,
) -> TickStates:
    """The team's measured state at every command tick the log shows (see the module docstring).

    ``t0_unix`` is the wall time of tick 0 (None: found from the commands); ``n_ticks``
    the number of ticks of the plan; ``h`` the command period (s, default the
    mission's); ``lateness_s`` the streamer's median wake lateness (s); ``ref0`` (N, 10)
    the state used for a vehicle without telemetry at the first tick (the station uses
    the desired state at tick 0); ``timeline`` extra options of :func:`station_timeline`;
    ``advance`` the measurement model (:class:`Advance`).
    """
    vehicles = vehicle_refs(mission)
    N = len(vehicles)
    h = h or 1.0 / mission.spec.controller.command_rate_hz
    bursts = group_bursts(cmds, h)
    hover = np.array([tm.hover for tm in mission.thrust_maps()])
    if t0_unix is None:
        t0_unix, t0_source = mission_start_from_log(cmds, bursts, hover)
    else:
        t0_source = "summary.json mission_start_unix"
    first_t = np.array([cmds.time[b[0]] for b in bursts]) if bursts else np.zeros(0)
    last_t = np.array([cmds.time[b[-1]] for b in bursts]) if bursts else np.zeros(0)
    mission_b = np.nonzero(first_t >= t0_unix - 1e-3)[0]
    level = int(mission_b[0]) if mission_b.size else len(bursts)
    tl = station_timeline(
        first_t[mission_b], np.append(last_t, -np.inf)[mission_b - 1], t0_unix, h, lateness_s, **(timeline or {})
    )
    keep = tl.ticks < n_ticks
    after = int(np.sum(~keep))
    kept = mission_b[keep]
    ks = tl.ticks[keep]
    t_meas = tl.measured[keep]
    repeated = int(np.sum(np.diff(ks) == 0)) if ks.size else 0
    F = ks.size
    rows = np.full((F, N), -1, dtype=np.int64)
    cut = np.zeros(F, dtype=np.int64)
    for f, i in enumerate(kept):
        b = bursts[i]
        rows[f, cmds.drone[b]] = b
        cut[f] = cmds.index[b[0]]
    psi_dem = cmds.psi_demand()
    psi_center = np.zeros((F, N))
    raw = np.full((F, N, 11), np.nan)
    ok = np.zeros((F, N), dtype=bool)
    o = mission.spec.origin
    tracks = [
        VehicleTrack(log, v, position_source, (o.lat, o.lon, o.alt), mission.spec.failsafe.link_timeout_s)
        for v in vehicles
    ]
    for v, tr in zip(vehicles, tracks, strict=True):
        mine = np.nonzero(cmds.drone == v.drone)[0]
        if mine.size:  # heading demand before each tick's command: the drone's previous command's yaw
            prev = np.searchsorted(cmds.index[mine], cut, side="left") - 1
            center = np.where(prev >= 0, psi_dem[mine[np.maximum(prev, 0)]], 0.0)
        else:
            center = np.zeros(F)
        psi_center[:, v.drone] = center
        raw[:, v.drone], ok[:, v.drone] = tr.state(cut, t_meas, center, with_time=True)
    held = ~ok
    for f in range(F):  # hold the previous state where the telemetry was missing or stale
        if held[f].any():
            if f > 0:
                raw[f, held[f]] = raw[f - 1, held[f]]
            elif ref0 is not None:
                raw[f, held[f], :10] = ref0[held[f]]
    adv = Advance(mission, advance)
    tick_time = t0_unix + ks * h
    u_prev = np.zeros((F, N, 4))
    if F > 1:
        u_log = logged_inputs(cmds, rows, raw[:, :, 8], psi_center, mission, h)
        u_prev[1:] = np.nan_to_num(u_log[:-1])
    x = adv(raw, tick_time[:, None] if F else tick_time, u_prev)
    if F:
        x[0] = adv(raw[0], tick_time[0], None)  # the first mission tick follows no mission command
    return TickStates(
        ks.astype(np.int64),
        h,
        float(t0_unix),
        t0_source,
        np.array([cmds.time[bursts[i][0]] for i in kept]),
        t_meas,
        cut,
        raw,
        x,
        held,
        rows,
        psi_center,
        repeated,
        level,
        after,
        tl.compute_s,
        tracks,
        adv,
    )


def vehicle_refs(mission: Mission) -> list[VehicleRef]:
    """The mission's vehicles in drone order."""
    return [VehicleRef(i, v.system_id) for i, v in enumerate(mission.vehicles())]
