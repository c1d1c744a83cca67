"""The vehicles of a flight as the station sees them: link, telemetry, autopilot
profile and the per-vehicle constants that turn model inputs into attitude commands.

The measured state a command tick uses (:meth:`FleetVehicle.state_now`) is the
latest sample advanced through the model to the tick time. From what time depends on
what the station knows of the link (:mod:`gcs.mavlink.timesync`):

* arrival-stamped (no clock offset yet, delay-aware control off, or a link whose
  median delay is too small to matter, under 5 ms): from the sample's arrival, first order, ``x + tau (A x + b u)``
  with the command in force, tau at most one telemetry period (what ``gcs replay``
  reproduces);
* vehicle-time-stamped (delay-aware, the default): from the sample's ``time_boot_ms``
  mapped to station time, so the advance also covers the link delay. That can be a
  tenth of a second and more, where the first-order step is wrong (a_theta tau ~ 1),
  so the advance is exact (zero-order hold, matrix exponential) through the commands
  the vehicle executed meanwhile: those sent since the sample, shifted by the
  estimated uplink delay (half the TIMESYNC round trip). The advance is clamped to
  :data:`MAX_ADVANCE_S`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..lq import zoh
from ..mavlink.commands import attitude_target_packets
from ..mavlink.frames import AttitudeCommand, CommandShape, build_attitude_commands
from ..mavlink.link import Link
from ..mavlink.profiles import AutopilotProfile
from ..mavlink.telemetry import TelemetryUnavailable, VehicleTelemetry
from ..mission import Vehicle as VehicleSpec
from ..model import VehicleModel
from ..protection import ProtectionLimits, ThrustMap
from ..types import FloatArray

ARRIVAL_ADVANCE_MAX_S = 0.1
"""Largest first-order advance of an arrival-stamped sample, s: a few telemetry periods.
Beyond it the step x + tau (A x + b u) is no longer an approximation (a_theta tau ~ 1)
and, over the second before a silent vehicle is declared lost, it ran away; an older
sample is advanced this far and no further (the station stops using it altogether
after ``failsafe.stale_after_s``)."""

VELOCITY_BIAS_WINDOW_S = 1.0
"""Length of the windows over which the reported velocity is compared with the reported
position's change, s."""

VELOCITY_BIAS_MAX = 0.2
"""Largest estimated velocity bias per axis, m/s (a larger one is a fault of the
telemetry, not a bias to fly with)."""

DISTURBANCE_MAX = 1.0
"""Largest estimated disturbance acceleration per axis, m/s^2 (a larger residual is a
fault of the model or the telemetry, not trim or wind)."""

MAX_ADVANCE_S = 0.6
"""Largest advance of a vehicle-time-stamped sample, s: the clock's largest plausible
delay (0.5 s, :class:`gcs.mavlink.timesync.VehicleClock`) plus a telemetry period and
some station lateness. A larger one means a wrong clock, not a real link."""
ADVANCE_GRID_S = 0.0005
"""Time grid of the exact advance, s (its transition matrices are cached per grid step;
0.25 ms of rounding is 0.06 mm at 0.25 m/s)."""
COMMAND_HISTORY = 64
"""Commands remembered for the exact advance (1.3 s at 50 Hz)."""


class ZohTable:
    """Exact zero-order-hold transitions of x' = A x + b u over n steps of
    :data:`ADVANCE_GRID_S`: ``(Phi, Gamma)`` with x(t + n dt) = Phi x + Gamma u.

    ``expm`` (:func:`gcs.lq.zoh`) costs about half a millisecond here, too much for the command tick; the
    steps of 2^k grid steps (k < 12) are computed once, any n is composed from its
    binary digits (a dozen 10 x 10 products, tens of microseconds) and cached.
    """

    BITS = 12

    def __init__(self, A: FloatArray, b: FloatArray) -> None:
        k, m = A.shape[0], b.shape[1]
        self.powers: list[tuple[FloatArray, FloatArray]] = []
        for bit in range(self.BITS):
            phi, gam = zoh(A, b, ADVANCE_GRID_S * (1 << bit))
            self.powers.append((phi.copy(), gam.copy()))
        self._eye, self._zero = np.eye(k), np.zeros((k, m))
        self._cache: dict[int, tuple[FloatArray, FloatArray]] = {}

    def get(self, n: int) -> tuple[FloatArray, FloatArray]:
        """(Phi, Gamma) of n grid steps, 0 <= n < 2^BITS."""
        hit = self._cache.get(n)
        if hit is not None:
            return hit
        if not 0 <= n < (1 << self.BITS):
            raise ValueError(f"advance of {n} grid steps out of range")
        phi, gam = self._eye, self._zero
        for bit, (p, g) in enumerate(self.powers):
            if n >> bit & 1:
                phi, gam = p @ phi, p @ gam + g
        self._cache[n] = (phi, gam)
        return phi, gam


_ZOH_TABLES: dict[bytes, ZohTable] = {}


def zoh_table(A: FloatArray, b: FloatArray) -> ZohTable:
    """The :class:`ZohTable` of (A, b), shared by vehicles with the same model."""
    key = A.tobytes() + b.tobytes()
    t = _ZOH_TABLES.get(key)
    if t is None:
        t = _ZOH_TABLES[key] = ZohTable(A, b)
    return t


def advance_team(
    vehicles: Sequence[FleetVehicle], x: FloatArray, t_from: Sequence[float], t_to: float, uplink_s: Sequence[float]
) -> FloatArray:
    """:meth:`FleetVehicle.advance` of several vehicles at once (the command tick's
    measurement): ``x`` (M, 10) their states at station times ``t_from`` (M,) (s),
    carried exactly to ``t_to`` (s) through the commands each executed, each acting from
    its send time + that vehicle's ``uplink_s`` (M,) (s). Returns (M, 10).

    The pieces of every vehicle's advance (:meth:`FleetVehicle._segments`) are padded
    to the longest (no-op pieces: Phi = I, Gamma = 0) and stepped as one stacked matrix
    product per piece for the vehicles sharing a :class:`ZohTable`, with the same
    transition matrices (``ZohTable.get``) in the same order as one vehicle's
    :meth:`~FleetVehicle.advance`."""
    x = np.array(x, dtype=float)
    m = len(vehicles)
    if m == 0:
        return x.reshape(0, 10)
    grid = ADVANCE_GRID_S
    groups: dict[int, tuple[ZohTable, list[int], list[list[tuple[int, FloatArray]]]]] = {}
    totals = [0] * m
    for i, v in enumerate(vehicles):
        n_total = int(round((t_to - t_from[i]) / grid))
        if n_total <= 0:
            continue
        totals[i] = n_total
        table = v._zoh
        g = groups.get(id(table))
        if g is None:
            g = groups[id(table)] = (table, [], [])
        g[1].append(i)
        g[2].append(v._segments(t_from[i], n_total, uplink_s[i]))
    for table, rows, segs in groups.values():
        width = max(len(sv) for sv in segs)
        kinds: dict[int, int] = {0: 0}  # grid steps -> row of the stacked matrices (0: no-op padding)
        mats = [(table._eye, table._zero)]
        index: list[int] = []
        us: list[FloatArray] = []
        for sv in segs:
            for n, u in sv:
                j = kinds.get(n)
                if j is None:
                    j = kinds[n] = len(mats)
                    mats.append(table.get(n))
                index.append(j)
                us.append(u)
            pad = width - len(sv)
            if pad:
                index.extend([0] * pad)
                us.extend([table._zero[0]] * pad)
        phis = np.stack([p for p, _ in mats])
        gams = np.stack([g for _, g in mats])
        idx = np.array(index).reshape(len(rows), width)
        u_all = np.array(us).reshape(len(rows), width, 4, 1)
        xs = x[rows][:, :, None]
        for j in range(width):
            k = idx[:, j]
            xs = phis[k] @ xs + gams[k] @ u_all[:, j]
        x[rows] = xs[:, :, 0]
    for i, v in enumerate(vehicles):
        if totals[i]:
            x[i] = v._drifted(x[i], totals[i] * grid)
    return x


class CommandQueue(Protocol):
    """Where :func:`send_inputs` queues a tick's commands instead of sending them (a
    :class:`gcs.mavlink.link.SendBatch`)."""

    def add(self, link: Link, msg: Any) -> None:
        """Queue ``msg`` for ``link``."""


@dataclass
class MeasurementStats:
    """How one vehicle's measurements were made during a flight."""

    ticks: int = 0
    """Command ticks measured (:meth:`FleetVehicle.state_now` with a sample)."""
    vehicle_time: int = 0
    """... of which advanced from the sample's vehicle time (delay-aware)."""
    delays_s: list[float] = field(default_factory=list)
    """Link delay of the tick's sample as the clock saw it (arrival - sample time), s;
    one per measured tick once the clock has an estimate (capped at MAX_DELAYS)."""

    MAX_DELAYS = 200_000


@dataclass
class _VelocityWindow:
    """The velocity-bias window under way (:meth:`FleetVehicle.unbiased_velocity`)."""

    t0: float
    """Its start, station monotonic s."""
    p0: FloatArray
    """Position at its start, ENU m."""
    integral: FloatArray
    """Reported velocity integrated since its start, m."""
    t_last: float
    """Time of the last sample, s."""
    v_last: FloatArray
    """Reported velocity of the last sample, ENU m/s."""


@dataclass
class FleetVehicle:
    """One vehicle of the team during a flight."""

    index: int
    """0-based drone number in the team."""
    spec: VehicleSpec
    """Its mission-file entry."""
    link: Link
    """The link it flies on."""
    telemetry: VehicleTelemetry
    """Its routed telemetry."""
    model: VehicleModel
    """Model constants."""
    limits: ProtectionLimits
    """Inclination protection."""
    thrust_map: ThrustMap
    """Normalized-thrust map in force (from the mission; hover may be read from the vehicle)."""
    chosen_profile: AutopilotProfile | None = None
    """Autopilot profile, chosen from its HEARTBEAT (None before it; :attr:`profile`)."""
    delay_s: float = 0.0
    """Dead time from a command leaving the station to the vehicle acting on it, s
    (``model.delay_s``; 0: unknown, half the TIMESYNC round trip is used)."""
    yaw_demand: float = 0.0
    """Heading demand in rad ENU, the integral of the r_d commands."""
    lost: bool = False
    """Silent longer than the link timeout."""
    stale: bool = False
    """No position fresher than ``failsafe.stale_after_s`` at the last command tick (the
    others' laws then take it on its slot)."""
    last_deviation: FloatArray | None = None
    """Its last fresh measured state minus its desired state, (10,)."""
    last_fresh: float = 0.0
    """Station monotonic time of its last fresh measurement, s."""
    stale_periods: int = 0
    """Times it went stale during the mission."""
    last_stale_event: float = -math.inf
    """When its last ``vehicle-stale`` event was recorded, station monotonic s."""
    armed_by_station: bool = False
    """The station armed it (the failsafe acts only on armed vehicles)."""
    out_of_offboard_since: float | None = None
    """Station monotonic time it was first seen out of the offboard mode during the mission, s."""
    out_of_offboard_s: float = 0.0
    """Longest time out of the offboard mode during the mission, s."""
    regain_sent: float = 0.0
    """When the last re-engage command was sent, station monotonic s."""
    landing: bool = False
    """A land command was sent."""
    commands_sent: int = 0
    """SET_ATTITUDE_TARGET messages sent."""
    last_command: AttitudeCommand | None = None
    """The last attitude command sent."""
    notes: list[str] = field(default_factory=list)
    """Human-readable notes from preflight."""
    sent: deque = field(default_factory=lambda: deque(maxlen=COMMAND_HISTORY))
    """(station monotonic time s, model input u (4,)) of the last commands sent."""
    measured: MeasurementStats = field(default_factory=MeasurementStats)
    """How its measurements were made."""

    disturbance: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Estimated constant acceleration disturbance, ENU m/s^2 (:meth:`estimate_disturbance`)."""
    velocity_bias: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Estimated constant bias of the reported velocity against the reported position's
    rate of change, ENU m/s (:meth:`unbiased_velocity`)."""

    def __post_init__(self) -> None:
        self._zoh = zoh_table(*self._ab)  # built here (once per model), not in a command tick
        self._dist_prev: tuple[float, FloatArray, FloatArray] | None = None
        self._bias_window: _VelocityWindow | None = None

    @property
    def profile(self) -> AutopilotProfile:
        """Its autopilot profile; a RuntimeError before it is chosen (at its first HEARTBEAT)."""
        if self.chosen_profile is None:
            raise RuntimeError(f"{self.name}: no autopilot profile yet (chosen from its first HEARTBEAT)")
        return self.chosen_profile

    @property
    def sysid(self) -> int:
        """MAVLink system id."""
        return self.spec.system_id

    @property
    def name(self) -> str:
        """Readable name."""
        return f"drone {self.index + 1} (sysid {self.sysid})"

    def state(self, max_age_s: float | None = None, source: str = "local") -> FloatArray:
        """Measured 10-state in the mission ENU frame (raises TelemetryUnavailable)."""
        return self.telemetry.state_enu(source=source, max_age_s=max_age_s, psi_center=self.yaw_demand)

    def try_state(self, max_age_s: float, source: str = "local") -> FloatArray | None:
        """Measured state, or None if missing or older than ``max_age_s``."""
        try:
            x = self.state(max_age_s, source)
        except (TelemetryUnavailable, ValueError):
            return None
        return x if np.all(np.isfinite(x)) else None

    def position_age(self, now: float, source: str = "local") -> float:
        """Seconds since the position telemetry behind :meth:`state` arrived (monotonic ``now``)."""
        rec = self.telemetry.local_position if source == "local" else self.telemetry.global_position
        return now - rec.monotonic if rec is not None else 0.0

    def state_now(
        self, now: float, u_last: FloatArray | None, max_age_s: float, source: str = "local", delay_aware: bool = False
    ) -> FloatArray | None:
        """The measured state advanced to ``now`` (station monotonic s) through the model
        (module docstring); None if unavailable.

        Arrival-stamped samples: ``x + tau (A x + b u_last)``, tau = now - arrival in
        [0, min(max_age_s, ARRIVAL_ADVANCE_MAX_S)] (tau is normally at most one telemetry
        period, so the neglected terms are of order (a tau)^2 / 2). With ``delay_aware`` and a
        significant delay known from the clock: from the sample's vehicle time mapped to station time, exact, through
        the commands sent (see :meth:`advance`), tau clamped to [0, MAX_ADVANCE_S].
        """
        got = self.sample_now(now, u_last, max_age_s, source, delay_aware)
        if got is None or isinstance(got, np.ndarray):
            return got
        x, t_from, uplink_s = got
        return self.advance(x, t_from, now, uplink_s=uplink_s)

    def sample_now(
        self, now: float, u_last: FloatArray | None, max_age_s: float, source: str = "local", delay_aware: bool = False
    ) -> FloatArray | tuple[FloatArray, float, float] | None:
        """:meth:`state_now` without its exact advance: the state (10,) when it is done
        (arrival-stamped: advanced first order here), or ``(x, t_from, uplink_s)``, the
        sample and its mapped time (station monotonic s) and the uplink delay (s), for
        :meth:`advance` (or :func:`advance_team`, the command tick's) to ``now``; None if
        unavailable. Counts the tick in :attr:`measured`."""
        x = self.try_state(max_age_s, source)
        if x is None:
            return None
        rec = self.telemetry.local_position if source == "local" else self.telemetry.global_position
        st = self.telemetry.sample_time(rec) if rec is not None else None
        ms = self.measured
        ms.ticks += 1
        if st is not None and st.delay_s is not None and len(ms.delays_s) < ms.MAX_DELAYS:
            ms.delays_s.append(st.delay_s)
        if delay_aware and st is not None and st.mapped:
            ms.vehicle_time += 1
            tau = min(max(now - st.t_s, 0.0), MAX_ADVANCE_S)
            rtt = self.telemetry.clock.estimator.rtt_s or 0.0
            return x, now - tau, self.delay_s or 0.5 * rtt
        tau = min(max(self.position_age(now, source), 0.0), max_age_s, ARRIVAL_ADVANCE_MAX_S)
        if tau > 0:
            A, b = self._ab
            x = self._drifted(x + tau * (A @ x + (b @ u_last if u_last is not None else 0.0)), tau)
        return x

    def unbiased_velocity(self, x: FloatArray, t: float, tau_s: float) -> FloatArray:
        """The measured state ``x`` (10,) at station time ``t`` (s) with its velocity's
        estimated bias removed, the estimate first updated from ``x``.

        An autopilot's reported velocity need not be the rate of change of its reported
        position: ArduCopter SITL's EKF reports about -17 mm/s north and east while
        flying. The law then holds the vehicle where the position error balances the
        velocity's (about 25 mm off). Over each window of :data:`VELOCITY_BIAS_WINDOW_S`
        the mean reported velocity (trapezoids over the ticks) minus the position's
        change over the window is the bias, filtered with time constant ``tau_s``.
        :meth:`restart_velocity_window` drops a window broken by a gap in the data."""
        w = self._bias_window
        p, v = x[[0, 3, 6]], x[[1, 4, 7]]
        if w is None or t <= w.t_last:
            self._bias_window = _VelocityWindow(t, p.copy(), np.zeros(3), t, v.copy())
        else:
            w.integral += 0.5 * (v + w.v_last) * (t - w.t_last)
            w.t_last, w.v_last = t, v.copy()
            span = t - w.t0
            if span >= VELOCITY_BIAS_WINDOW_S:
                r = (w.integral - (p - w.p0)) / span
                gain = min(span / tau_s, 1.0)
                self.velocity_bias = np.clip(
                    self.velocity_bias + gain * (r - self.velocity_bias), -VELOCITY_BIAS_MAX, VELOCITY_BIAS_MAX
                )
                self._bias_window = _VelocityWindow(t, p.copy(), np.zeros(3), t, v.copy())
        out = np.array(x, dtype=float)
        out[[1, 4, 7]] -= self.velocity_bias
        return out

    def restart_velocity_window(self) -> None:
        """Forget the velocity-bias window under way (the vehicle's data had a gap)."""
        self._bias_window = None

    def estimate_disturbance(self, x: FloatArray, t: float, tau_s: float) -> FloatArray:
        """Update and return the estimate of a constant acceleration disturbance (ENU
        m/s^2, (3,)) from the measured state ``x`` at station time ``t`` (s).

        The residual between the measured acceleration (the velocity's change since the
        last call) and the model's (``g theta``, ``-g phi``, ``dF / m`` of the command
        in force, :attr:`delay_s` after it was sent) is filtered with time constant
        ``tau_s``; the estimate is clamped to :data:`DISTURBANCE_MAX`."""
        prev = self._dist_prev
        v = x[[1, 4, 7]]
        if prev is not None and t > prev[0]:
            t0, v0, a_model = prev
            dt = t - t0
            r = (v - v0) / dt - a_model
            w = min(dt / tau_s, 1.0)
            self.disturbance = np.clip(self.disturbance + w * (r - self.disturbance), -DISTURBANCE_MAX, DISTURBANCE_MAX)
        m = self.model
        u = self._input_in_force(t)
        self._dist_prev = (t, v.copy(), np.array([m.g * x[2], -m.g * x[5], u[2] / m.mass]))
        return self.disturbance

    def _input_in_force(self, t: float) -> FloatArray:
        """The model input acting at station time ``t``: the last one sent at least
        :attr:`delay_s` before it (zero before any)."""
        for ts, u in reversed(self.sent):
            if ts + self.delay_s <= t + 1e-9:
                return u
        return np.zeros(4)

    def equilibrium(self) -> tuple[FloatArray, FloatArray]:
        """The vehicle's steady hover under the estimated disturbance d (ENU m/s^2): the
        state offset x* (10,) and the input u* (4,) with ``A x* + b u* + E d = 0``.

        x* holds the tilts that balance d: theta* = -d_x / g and phi* = d_y / g (rad),
        zero elsewhere; u* = (theta*, phi*, -m d_z, 0) (rad, rad, N, rad/s). In the
        coordinates x - x*, u - u* the disturbed model is the undisturbed one, so a law
        designed for it acts on ``x - x*`` and u* is added to its command: its tilt
        feedback then no longer pulls against the tilt that holds the vehicle in place
        (cancelling d at the input alone leaves a position offset of k_theta d / (g k_x))."""
        d, m = self.disturbance, self.model
        x_eq = np.zeros(10)
        x_eq[2], x_eq[5] = -d[0] / m.g, d[1] / m.g
        u_eq = np.array([x_eq[2], x_eq[5], -m.mass * d[2], 0.0])
        return x_eq, u_eq

    def ahead(self, x: FloatArray, n: int, h: float, now: float) -> FloatArray:
        """The state ``x`` of this command tick (station time ``now``, s) predicted ``n``
        ticks of ``h`` s ahead, to when the command sent now takes effect, for a dead
        time of n ticks: each of the last n commands acts over one tick, oldest first
        (exact ZOH per tick; before the first command, zero input). When those commands
        did not go out one per tick (a late or skipped tick), the general
        :meth:`advance` follows their real send times instead."""
        if n <= 0:
            return x
        last = list(self.sent)[-n:]
        times = [now - (n - j) * h for j in range(n)][-len(last) :] if last else []
        if any(abs(t - want) > 0.25 * h for (t, _), want in zip(last, times, strict=True)):
            return self.advance(x, now, now + n * h, uplink_s=n * h)
        phi, gam = self._zoh.get(int(round(h / ADVANCE_GRID_S)))
        for _ in range(n - len(last)):
            x = phi @ x
        for _, u in last:
            x = phi @ x + gam @ u
        return self._drifted(x, n * h)

    def advance(self, x: FloatArray, t_from: float, t_to: float, uplink_s: float = 0.0) -> FloatArray:
        """The state ``x`` at station time ``t_from`` carried exactly (ZOH) to ``t_to``
        (s) through the commands the vehicle executed meanwhile: each command of
        :attr:`sent` acts from its send time + ``uplink_s`` (s) to the next one's;
        before the oldest remembered, the oldest is assumed, none sent: zero input."""
        n_total = int(round((t_to - t_from) / ADVANCE_GRID_S))
        if n_total <= 0:
            return x
        for n, u in self._segments(t_from, n_total, uplink_s):
            x = self._phi_gamma(n, x, u)
        return self._drifted(x, n_total * ADVANCE_GRID_S)

    def _segments(self, t_from: float, n_total: int, uplink_s: float) -> list[tuple[int, FloatArray]]:
        """The pieces of :meth:`advance` over ``n_total`` > 0 grid steps from ``t_from``
        (station monotonic s): (grid steps > 0, the input held over them (4,)), in time order."""
        grid = ADVANCE_GRID_S
        sent = self.sent
        segs: list[tuple[int, FloatArray]] = []
        # the commands acting after t_from, found from the newest back (sent is in time
        # order, as send_inputs appends it; the history before them is not scanned)
        later: list[tuple[float, FloatArray]] = []
        u: FloatArray | None = None  # the command in force at t_from: the last one acting before it
        for t, uj in reversed(sent):
            tj = (t + uplink_s - t_from) / grid
            if tj <= 0:
                u = uj
                break
            later.append((tj, uj))
        if u is None:  # none acted before t_from: the oldest is assumed; none sent: zero input
            u = sent[0][1] if sent else np.zeros(4)
        pos = 0  # grid steps done
        for tj, uj in reversed(later):
            step = min(int(round(tj)), n_total)
            if step > pos:
                segs.append((step - pos, u))
                pos = step
            u = uj
            if pos >= n_total:
                break
        if pos < n_total:
            segs.append((n_total - pos, u))
        return segs

    def _drifted(self, x: FloatArray, T: float) -> FloatArray:
        """``x + drift(T)``: ``x`` itself while no disturbance is estimated (the default,
        ``disturbance_tau_s`` 0), without building the zero drift."""
        d = self.disturbance
        if not (d[0] or d[1] or d[2]):
            return x
        return x + self.drift(T)

    def drift(self, T: float) -> FloatArray:
        """What the estimated disturbance d (ENU m/s^2, :meth:`estimate_disturbance`)
        adds to the state over ``T`` s (10,): d T to the velocities and d T^2 / 2 to the
        positions. Exact: in the model d enters only the velocities, which feed only the
        positions. The predictions of the state (:meth:`state_now`, :meth:`advance`,
        :meth:`ahead`) add it, so a vehicle held against d by its commands is not
        predicted to accelerate away."""
        out = np.zeros(10)
        d = self.disturbance
        out[[1, 4, 7]] = d * T
        out[[0, 3, 6]] = 0.5 * d * T * T
        return out

    def _phi_gamma(self, n: int, x: FloatArray, u: FloatArray) -> FloatArray:
        """x after n grid steps under the constant input u (exact ZOH)."""
        phi, gam = self._zoh.get(n)
        return phi @ x + gam @ u

    @property
    def _ab(self) -> tuple[FloatArray, FloatArray]:
        cached = getattr(self, "_ab_cache", None)
        if cached is None:
            cached = self.model.matrices()
            self._ab_cache = cached
        return cached

    def send_input(
        self, u: FloatArray, h: float, current_yaw: float, batch: CommandQueue | None = None
    ) -> AttitudeCommand:
        """Turn the model input u = (theta_d, phi_d, dF_d, r_d) into SET_ATTITUDE_TARGET and send it
        (or queue it in ``batch``, the command tick's, sent when the tick's batch is):
        :func:`send_inputs` for this vehicle alone."""
        return send_inputs([self], np.asarray(u, dtype=float)[None, :], h, [current_yaw], batch)[0]

    def send_level(self, current_yaw: float, batch: CommandQueue | None = None) -> AttitudeCommand:
        """A level hover setpoint at the current heading (the PX4 lead-in before OFFBOARD)."""
        return send_levels([self], [current_yaw], batch)[0]


class _ShapeCache:
    """The :class:`CommandShape` of the last team sent to, rebuilt when any vehicle's
    model, thrust map or limits object is another one (a thrust map replaced by one
    with the hover read from the vehicle); the objects are held, so their ids are
    theirs while they are compared."""

    def __init__(self) -> None:
        self._key: list[tuple[int, int, int]] = []
        self._held: list[tuple[object, object, object]] = []
        self._shape: CommandShape | None = None

    def get(self, vehicles: Sequence[FleetVehicle]) -> CommandShape:
        key = [(id(v.model), id(v.thrust_map), id(v.limits)) for v in vehicles]
        if self._shape is None or key != self._key:
            self._shape = CommandShape.of(
                [v.model for v in vehicles], [v.thrust_map for v in vehicles], [v.limits for v in vehicles]
            )
            self._key = key
            self._held = [(v.model, v.thrust_map, v.limits) for v in vehicles]
        return self._shape


_shapes = _ShapeCache()


def send_inputs(
    vehicles: Sequence[FleetVehicle],
    u: FloatArray,
    h: float,
    current_yaw: Sequence[float] | FloatArray,
    batch: CommandQueue | None = None,
) -> list[AttitudeCommand]:
    """Turn the model inputs ``u`` (len(vehicles), 4) = (theta_d, phi_d, dF_d, r_d) per
    vehicle into SET_ATTITUDE_TARGET commands and send them (or queue them in ``batch``,
    the command tick's), in one vectorized pass for the team.

    Per vehicle, the yaw-rate demand r_d (NaN: 0) is clipped to the protection's
    largest yaw rate and integrated into its heading demand :attr:`FleetVehicle.yaw_demand`
    over the period ``h`` (s); :func:`gcs.mavlink.frames.build_attitude_commands` rotates the
    tilt demands into the measured heading ``current_yaw`` (rad ENU, (N,)) and applies the
    inclination protection (roll, pitch and thrust clipped: no command leaves without it);
    :func:`gcs.mavlink.commands.attitude_target_packets` checks and packs them (a bad one
    raises ``ValueError`` before any is queued). Returns the commands sent, in order."""
    if not vehicles:
        return []
    u = np.asarray(u, dtype=float)
    shape = _shapes.get(vehicles)
    r = np.clip(np.where(np.isfinite(u[:, 3]), u[:, 3], 0.0), -shape.max_yaw_rate, shape.max_yaw_rate)
    dem = np.array([v.yaw_demand for v in vehicles], dtype=float) + r * h
    q, thrust, roll, pitch, yaw_ned = build_attitude_commands(u, dem, np.asarray(current_yaw, dtype=float), shape)
    packets = attitude_target_packets([v.sysid for v in vehicles], q, thrust, vehicles[0].link.time_boot_ms())
    clean = np.nan_to_num(u)
    cmds = []
    for i, (v, pk, d, qi, t, ro, pi, y) in enumerate(
        zip(
            vehicles,
            packets,
            dem.tolist(),
            q.tolist(),
            thrust.tolist(),
            roll.tolist(),
            pitch.tolist(),
            yaw_ned.tolist(),
            strict=True,
        )
    ):
        v.yaw_demand = d
        if batch is not None:
            batch.add(v.link, pk)
        else:
            v.link.send(pk)
        v.sent.append((time.monotonic(), clean[i]))
        v.commands_sent += 1
        v.last_command = cmd = AttitudeCommand(q=(qi[0], qi[1], qi[2], qi[3]), thrust=t, roll=ro, pitch=pi, yaw_ned=y)
        cmds.append(cmd)
    return cmds


def send_levels(
    vehicles: Sequence[FleetVehicle], current_yaw: Sequence[float], batch: CommandQueue | None = None
) -> list[AttitudeCommand]:
    """Level hover setpoints at each vehicle's current heading (rad ENU), its heading
    demand set to it (the PX4 lead-in before OFFBOARD): :func:`send_inputs` of zero inputs."""
    for v, yaw in zip(vehicles, current_yaw, strict=True):
        v.yaw_demand = yaw
    return send_inputs(vehicles, np.zeros((len(vehicles), 4)), 0.0, current_yaw, batch)
