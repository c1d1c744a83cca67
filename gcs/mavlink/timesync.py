"""Vehicle clock to station clock: MAVLink TIMESYNC offset estimation (pure, no I/O).

Telemetry carries the autopilot's own time of the sample (``time_boot_ms`` in
ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ...). Mapped to the station's clock
it says when the sample was *taken*, not when it arrived, so the station can advance
the measured state over the whole link delay (see
:meth:`gcs.station.fleet.FleetVehicle.state_now`).

Protocol (TIMESYNC, message 111, as PX4 and ArduPilot answer it)
------------------------------------------------------------------
The station sends ``tc1 = 0, ts1 = t1`` (t1: its own clock, ns). The vehicle answers
``tc1 = t2`` (its clock, ns since boot: the clock of ``time_boot_ms``), ``ts1 = t1``
echoed. The answer arrives at station time t4 (ns). Then, in seconds::

    rtt    = t4 - t1
    offset = t2 - (t1 + t4) / 2          (vehicle clock - station clock)

``offset`` is exact for equal one-way delays; whatever the asymmetry, the vehicle
stamped t2 between t1 and t4, so ``|offset - true offset| <= rtt / 2`` (plus the
clocks' resolution and drift). Queueing and jitter only ever add to the RTT, so the
answers with the smallest RTT are the most accurate (the NTP "minimum filter").

Filter (:class:`ClockOffsetEstimator`)
--------------------------------------
Keep the last ``window`` answers that are at most ``max_age_s`` old; the estimate is
the offset of the one with the smallest RTT, its uncertainty that RTT / 2. An answer
that disagrees with the estimate by more than both error bounds (plus
``tolerance_s``) cannot come from the same clock: after ``reset_after`` such answers
in a row that agree with each other the vehicle's clock has jumped (a reboot) and the
window restarts from them. Answers to unknown or already answered requests
(duplicates, another station's, older than the last ``max_outstanding`` requests) and
answers with an RTT above ``max_rtt_s`` are ignored. Clock drift (tens of ppm: tens
of microseconds over the window) is below the tolerance and not modelled.

Reboots and bounds (:class:`VehicleClock`)
------------------------------------------
A reboot restarts ``time_boot_ms`` from zero: a step back of more than
``reboot_step_s`` in the vehicle time of the telemetry resets the estimator at once
(no answer from the new clock is needed to notice). Until it has re-converged on
answers from the new clock, samples are stamped with their arrival time. Whatever the
estimate, a mapped sample time is used only when the link delay it implies is
plausible: not negative beyond the estimate's error bound (a sample from the future:
a wrong offset) and at most ``max_delay_s``. So the advance a mapped time adds is
bounded by ``max_delay_s``, never the seconds or hours a wrong clock would give.

Significance: the link is taken as delayed, and its samples' mapped times used, only
while the median delay of the last ``delay_window`` samples exceeds ``min_delay_s``.
A link with no delay worth compensating (a local link: a fraction of a millisecond,
with the odd late sample when a process is descheduled) keeps arrival stamps, and the
measurement model it had before. (The error bound rtt / 2 is no test of
significance: on a symmetric link the one-way delay *is* rtt / 2. The delay
estimate assumes symmetric delays, as TIMESYNC does; a link that is fast one way and
slow the other shifts it by half the difference.)

``time_boot_ms`` counts whole milliseconds (truncated): a sample is taken at
``time_boot_ms + 0.5`` ms on average, which is the time mapped. It wraps after 49.7
days; that is taken as a reboot.

Units: seconds (float) everywhere except the TIMESYNC fields, which are integers in
nanoseconds as on the wire. Station times are ``time.monotonic()`` (or
``monotonic_ns()``) of the station; nothing here reads a clock.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import Literal

__all__ = ["ClockOffsetEstimator", "SampleTime", "TimesyncSample", "VehicleClock"]

NS = 1e-9
"""Seconds per nanosecond."""


@dataclass(frozen=True, slots=True)
class TimesyncSample:
    """One answered TIMESYNC request."""

    t_send_s: float
    """Station time the request was sent (t1), s."""
    t_vehicle_s: float
    """Vehicle time in the answer (t2, time since boot), s."""
    t_recv_s: float
    """Station time the answer arrived (t4), s."""

    @property
    def rtt_s(self) -> float:
        """Round-trip time t4 - t1, s."""
        return self.t_recv_s - self.t_send_s

    @property
    def offset_s(self) -> float:
        """Vehicle clock minus station clock, s (exact for symmetric delays)."""
        return self.t_vehicle_s - 0.5 * (self.t_send_s + self.t_recv_s)

    @property
    def bound_s(self) -> float:
        """Largest possible error of :attr:`offset_s`, rtt / 2, s."""
        return 0.5 * self.rtt_s


Verdict = Literal["accepted", "suspect", "reset", "ignored"]


class ClockOffsetEstimator:
    """The vehicle's clock offset from TIMESYNC answers: a minimum-RTT filter over a
    window, with jump (reboot) detection. See the module docstring."""

    def __init__(
        self,
        window: int = 16,
        max_age_s: float = 20.0,
        max_rtt_s: float = 1.0,
        tolerance_s: float = 0.002,
        reset_after: int = 3,
        max_outstanding: int = 16,
    ) -> None:
        if window < 1 or reset_after < 1 or max_outstanding < 1:
            raise ValueError("window, reset_after and max_outstanding must be >= 1")
        if not (max_age_s > 0 and max_rtt_s > 0 and tolerance_s >= 0):
            raise ValueError("max_age_s and max_rtt_s must be > 0, tolerance_s >= 0")
        self.window = window
        """Answers kept."""
        self.max_age_s = max_age_s
        """Answers older than this (s, station time, from the newest) are dropped."""
        self.max_rtt_s = max_rtt_s
        """Answers with a longer round trip (s) are ignored."""
        self.tolerance_s = tolerance_s
        """Slack (s) of the consistency test: clock resolution (1 ms ticks on some autopilots, halved) and drift."""
        self.reset_after = reset_after
        """Mutually consistent answers in a row that disagree with the estimate before it is replaced."""
        self.max_outstanding = max_outstanding
        """Requests remembered for their answers (the oldest are forgotten)."""
        self.samples: deque[TimesyncSample] = deque(maxlen=window)
        """The window, oldest first (change it through :meth:`add` and :meth:`reset`:
        :meth:`best` is cached)."""
        self.resets = 0
        """Times the estimate was thrown away (clock jump, reboot)."""
        self.accepted = 0
        """Answers taken into the window."""
        self.ignored = 0
        """Answers not matched to a request, or with an RTT out of range."""
        self._suspects: deque[TimesyncSample] = deque(maxlen=reset_after)
        self._outstanding: OrderedDict[int, None] = OrderedDict()
        self._last_ts1 = 0
        self._best: TimesyncSample | None = None
        self._best_valid = True

    # -- the protocol --------------------------------------------------------------
    def request(self, now_ns: int) -> int:
        """Register a request sent at station time ``now_ns`` (ns); return its ``ts1``
        (``now_ns``, made larger than every earlier one and non-zero)."""
        ts1 = max(int(now_ns), self._last_ts1 + 1, 1)
        self.expect(ts1)
        return ts1

    def expect(self, ts1_ns: int) -> None:
        """Register a request with exactly this ``ts1`` (ns; one request shared by several
        vehicles on one link)."""
        self._last_ts1 = max(self._last_ts1, int(ts1_ns))
        self._outstanding[int(ts1_ns)] = None
        while len(self._outstanding) > self.max_outstanding:
            self._outstanding.popitem(last=False)

    @property
    def last_ts1(self) -> int:
        """The newest request's ``ts1`` (ns), 0 before the first."""
        return self._last_ts1

    def answer(self, tc1_ns: int, ts1_ns: int, recv_ns: int) -> Verdict:
        """Take an answer (``tc1`` vehicle time, ``ts1`` our request, ns) that arrived
        at station time ``recv_ns`` (ns). Requests (``tc1 == 0``) are not answers."""
        if tc1_ns <= 0 or ts1_ns not in self._outstanding:
            self.ignored += 1
            return "ignored"
        del self._outstanding[ts1_ns]
        s = TimesyncSample(ts1_ns * NS, tc1_ns * NS, recv_ns * NS)
        if not 0.0 <= s.rtt_s <= self.max_rtt_s:
            self.ignored += 1
            return "ignored"
        return self.add(s)

    # -- the filter ----------------------------------------------------------------
    def add(self, s: TimesyncSample) -> Verdict:
        """Take one sample into the filter; say what became of it."""
        self._prune(s.t_recv_s)
        best = self.best()
        if best is None or self._agree(s, best):
            self.samples.append(s)  # may push the oldest out of the window
            self._best_valid = False
            self._suspects.clear()
            self.accepted += 1
            return "accepted"
        if self._suspects and not self._agree(s, min(self._suspects, key=lambda q: q.rtt_s)):
            self._suspects.clear()
        self._suspects.append(s)
        if len(self._suspects) < self.reset_after:
            return "suspect"
        self.samples.clear()
        self.samples.extend(self._suspects)
        self._best_valid = False
        self._suspects.clear()
        self.resets += 1
        self.accepted += len(self.samples)
        return "reset"

    def _agree(self, a: TimesyncSample, b: TimesyncSample) -> bool:
        return abs(a.offset_s - b.offset_s) <= a.bound_s + b.bound_s + self.tolerance_s

    def _prune(self, now_s: float) -> None:
        while self.samples and now_s - self.samples[0].t_recv_s > self.max_age_s:
            self.samples.popleft()
            self._best_valid = False

    def reset(self) -> None:
        """Forget the estimate (the vehicle rebooted); outstanding requests stay valid,
        their answers come from the new clock."""
        if self.samples or self._suspects:
            self.resets += 1
        self.samples.clear()
        self._best_valid = False
        self._suspects.clear()

    def best(self) -> TimesyncSample | None:
        """The window's answer with the smallest RTT, or None. Cached: recomputed only
        after the window changed (a new answer, a pruned one, a reset), not on each of
        the telemetry messages that map their time with it."""
        if not self._best_valid:
            self._best = min(self.samples, key=lambda q: q.rtt_s) if self.samples else None
            self._best_valid = True
        return self._best

    @property
    def offset_s(self) -> float | None:
        """Vehicle clock minus station clock, s; None before the first answer."""
        b = self.best()
        return None if b is None else b.offset_s

    @property
    def rtt_s(self) -> float | None:
        """RTT of the sample behind the estimate, s."""
        b = self.best()
        return None if b is None else b.rtt_s

    @property
    def uncertainty_s(self) -> float | None:
        """Largest error of :attr:`offset_s` (its sample's rtt / 2), s."""
        b = self.best()
        return None if b is None else b.bound_s

    def to_station(self, vehicle_s: float) -> float | None:
        """Station time (s) of vehicle time ``vehicle_s`` (s since boot), or None."""
        off = self.offset_s
        return None if off is None else vehicle_s - off


@dataclass(frozen=True, slots=True)
class SampleTime:
    """When a telemetry sample was taken, in station time."""

    t_s: float
    """Station time of the sample, s: its vehicle time mapped, or its arrival."""
    mapped: bool
    """True if from the vehicle time (the delay is compensated), False: the arrival time."""
    delay_s: float | None
    """Link delay implied by the clock estimate (arrival - mapped time), s; None without one."""


class VehicleClock:
    """Stamps one vehicle's telemetry with station time from its ``time_boot_ms``
    (module docstring: reboot detection, significance and the bounds on the mapped time)."""

    def __init__(
        self,
        estimator: ClockOffsetEstimator | None = None,
        *,
        max_delay_s: float = 0.5,
        min_delay_s: float = 0.005,
        delay_window: int = 50,
        reboot_step_s: float = 1.0,
    ) -> None:
        self.estimator = estimator or ClockOffsetEstimator()
        """The TIMESYNC filter."""
        self.max_delay_s = max_delay_s
        """Largest plausible link delay, s: a mapped time implying more is not used."""
        self.min_delay_s = min_delay_s
        """The median delay must exceed this (s) to be compensated."""
        self.reboot_step_s = reboot_step_s
        """A step back of the vehicle time larger than this (s) is a reboot."""
        self.reboots = 0
        """Reboots seen in the telemetry's vehicle time."""
        self.implausible = 0
        """Calls of :meth:`sample_time` refused a mapped time (a negative or too large delay)."""
        self.delays: deque[float] = deque(maxlen=delay_window)
        """Link delays (s) of the last plausible samples (arrival - mapped time)."""
        self._last_vehicle_s: float | None = None

    @staticmethod
    def vehicle_s(vehicle_ms: int) -> float:
        """Vehicle time (s since boot) of a sample stamped ``vehicle_ms`` (whole ms, truncated)."""
        return (vehicle_ms + 0.5) * 1e-3

    def observe(self, vehicle_ms: int, arrival_s: float | None = None) -> bool:
        """Note a telemetry sample's ``time_boot_ms`` (and its arrival, station s, to
        track the link delay); True if it shows a reboot (the estimate is then reset)."""
        t = self.vehicle_s(vehicle_ms)
        last = self._last_vehicle_s
        if last is not None and t < last - self.reboot_step_s:
            self.reboots += 1
            self.estimator.reset()
            self.delays.clear()
            self._last_vehicle_s = t
            return True
        if last is None or t > last:
            self._last_vehicle_s = t
        if arrival_s is not None:
            d = self._delay(t, arrival_s)
            if d is not None:
                self.delays.append(d)
        return False

    def _delay(self, vehicle_s: float, arrival_s: float) -> float | None:
        """The delay a sample implies, or None without an estimate or if implausible."""
        est = self.estimator
        t = est.to_station(vehicle_s)
        if t is None:
            return None
        d = arrival_s - t
        if d < -((est.uncertainty_s or 0.0) + est.tolerance_s) or d > self.max_delay_s:
            return None
        return d

    def plausible(self, vehicle_ms: int, arrival_s: float) -> bool:
        """True if a sample stamped ``vehicle_ms`` that arrived at ``arrival_s`` (station s)
        was taken at most ``max_delay_s`` before (and not after) its arrival, by the
        current estimate; False without one."""
        return self._delay(self.vehicle_s(vehicle_ms), arrival_s) is not None

    @property
    def delay_s(self) -> float | None:
        """Median link delay of the recent samples, s (None before 10)."""
        n = len(self.delays)
        if n < 10:
            return None
        srt = sorted(self.delays)
        return 0.5 * (srt[(n - 1) // 2] + srt[n // 2])

    @property
    def delayed(self) -> bool:
        """True while the link's delay is significant (module docstring)."""
        d = self.delay_s
        return d is not None and d > self.min_delay_s

    def sample_time(self, vehicle_ms: int, arrival_s: float) -> SampleTime:
        """Station time of a sample taken at vehicle time ``vehicle_ms`` (ms since boot)
        that arrived at station time ``arrival_s`` (s)."""
        est = self.estimator
        t = est.to_station(self.vehicle_s(vehicle_ms))
        if t is None:
            return SampleTime(arrival_s, False, None)
        delay = arrival_s - t
        if self._delay(self.vehicle_s(vehicle_ms), arrival_s) is None:
            self.implausible += 1
            return SampleTime(arrival_s, False, delay)
        if not self.delayed:
            return SampleTime(arrival_s, False, delay)
        return SampleTime(t, True, delay)
