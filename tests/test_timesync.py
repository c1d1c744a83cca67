"""The TIMESYNC clock-offset estimator and the telemetry clock (gcs.mavlink.timesync):
pure unit tests on synthetic exchanges with known clocks."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.mavlink.timesync import ClockOffsetEstimator, TimesyncSample, VehicleClock

BOOT = 0.5
"""Station time (s) at which the synthetic vehicle booted: its clock is station - BOOT."""


def exchange(
    est: ClockOffsetEstimator, t1: float, up: float, down: float, boot: float = BOOT, rate: float = 1.0
) -> str:
    """One request at station time t1 (s), answered after ``up`` s, back ``down`` s later,
    by a vehicle whose clock reads (t - boot) * rate."""
    ts1 = est.request(int(round(t1 * 1e9)))
    t2 = ((t1 + up) - boot) * rate
    return est.answer(int(round(t2 * 1e9)), ts1, int(round((t1 + up + down) * 1e9)))


def test_symmetric_delay_gives_the_exact_offset_and_rtt():
    est = ClockOffsetEstimator()
    assert est.offset_s is None and est.to_station(1.0) is None
    assert exchange(est, 100.0, 0.1, 0.1) == "accepted"
    assert est.offset_s == pytest.approx(-BOOT, abs=1e-9)
    assert est.rtt_s == pytest.approx(0.2, abs=1e-9) and est.uncertainty_s == pytest.approx(0.1, abs=1e-9)
    assert est.to_station(10.0) == pytest.approx(BOOT + 10.0, abs=1e-9)


def test_error_is_bounded_by_half_the_rtt_whatever_the_asymmetry():
    for up, down in ((0.0, 0.2), (0.2, 0.0), (0.03, 0.17)):
        s = TimesyncSample(50.0, 50.0 + up - BOOT, 50.0 + up + down)
        assert abs(s.offset_s + BOOT) <= s.bound_s + 1e-12
        assert abs(s.offset_s + BOOT) == pytest.approx(abs(up - down) / 2)


def test_minimum_rtt_filter_beats_the_mean_under_jitter():
    """100 ms each way plus 0..100 ms of downlink jitter (the mock's fault): the
    minimum-RTT answer is within a few ms, the mean of the answers ~25 ms off."""
    rng = np.random.default_rng(3)
    est = ClockOffsetEstimator(window=16)
    offs = []
    for i in range(40):
        jitter = rng.random() * 0.1
        assert exchange(est, 10.0 + 0.25 * i, 0.1, 0.1 + jitter) in ("accepted",)
        offs.append((10.0 + 0.25 * i + 0.1 - BOOT) - (10.0 + 0.25 * i + (0.2 + jitter) / 2))
    err = abs(est.offset_s + BOOT)
    assert err < 0.006, err
    assert abs(np.mean(offs[-16:]) + BOOT) > 0.015
    assert est.rtt_s == pytest.approx(0.2 + 2 * err, abs=1e-9)  # the error is half the best sample's jitter


def test_unknown_duplicate_late_and_slow_answers_are_ignored():
    est = ClockOffsetEstimator(max_outstanding=4, max_rtt_s=1.0)
    ts1 = est.request(1_000_000_000)
    t2 = int((1.1 - BOOT) * 1e9)
    assert est.answer(t2, ts1, 1_200_000_000) == "accepted"
    assert est.answer(t2, ts1, 1_201_000_000) == "ignored"  # duplicate
    assert est.answer(t2, 777, 1_200_000_000) == "ignored"  # not ours (another station's request)
    assert est.answer(0, est.request(2_000_000_000), 2_000_100_000) == "ignored"  # a request, not an answer
    slow = est.request(3_000_000_000)
    assert est.answer(int((4.0 - BOOT) * 1e9), slow, 4_500_000_000) == "ignored"  # 1.5 s round trip
    old = est.request(5_000_000_000)
    for k in range(4):
        est.request(6_000_000_000 + k)
    assert est.answer(int((5.1 - BOOT) * 1e9), old, 5_200_000_000) == "ignored"  # forgotten (4 newer)
    assert est.accepted == 1 and est.ignored == 5
    # request ids are unique and increasing even when the clock does not move
    a, b = est.request(7_000_000_000), est.request(7_000_000_000)
    assert b > a >= 7_000_000_000


def test_one_stray_answer_is_not_a_reboot_but_three_agreeing_ones_are():
    est = ClockOffsetEstimator(reset_after=3)
    for i in range(5):
        exchange(est, 1.0 + 0.25 * i, 0.01, 0.01)
    # a single answer 5 s off (impossible for the same clock): suspect, then the old clock again
    assert exchange(est, 3.0, 0.01, 0.01, boot=BOOT - 5) == "suspect"
    assert exchange(est, 3.25, 0.01, 0.01) == "accepted"
    assert est.offset_s == pytest.approx(-BOOT, abs=1e-6) and est.resets == 0
    # the vehicle rebooted at station time 3.4: three answers from the new clock replace the estimate
    new_boot = 3.4
    verdicts = [exchange(est, 3.5 + 0.25 * i, 0.01, 0.01, boot=new_boot) for i in range(3)]
    assert verdicts == ["suspect", "suspect", "reset"]
    assert est.resets == 1 and est.offset_s == pytest.approx(-new_boot, abs=1e-6)
    assert exchange(est, 5.0, 0.01, 0.01, boot=new_boot) == "accepted"


def test_drift_is_followed_through_the_window():
    """A vehicle clock 50 ppm fast over 10 min: the window's estimate stays within a
    tolerance of the true offset at the time (no reset), because old answers age out."""
    est = ClockOffsetEstimator(window=16, max_age_s=20.0)
    rate = 1 + 50e-6
    for i in range(2400):
        t1 = 100.0 + 0.25 * i
        assert exchange(est, t1, 0.005, 0.005, rate=rate) == "accepted"
    t = 100.0 + 0.25 * 2399 + 0.01
    true_off = (t - BOOT) * rate - t
    assert abs(est.offset_s - true_off) < 1e-3 and est.resets == 0


def test_window_ages_out():
    est = ClockOffsetEstimator(window=8, max_age_s=2.0)
    exchange(est, 1.0, 0.001, 0.001)  # the best answer (2 ms RTT)
    for i in range(3):
        exchange(est, 1.5 + 0.25 * i, 0.02, 0.02)
    assert est.rtt_s == pytest.approx(0.002, abs=1e-9)
    exchange(est, 3.5, 0.02, 0.02)  # 2.5 s after the best one: it is dropped
    assert est.rtt_s == pytest.approx(0.04, abs=1e-9)


# -- the telemetry clock ------------------------------------------------------------------


def converged_clock(delay: float, boot: float = BOOT, **kw) -> VehicleClock:
    clock = VehicleClock(**kw)
    for i in range(8):
        exchange(clock.estimator, 10.0 + 0.25 * i, delay, delay, boot=boot)
    return clock


def feed(clock: VehicleClock, t_station: float, delay: float, boot: float = BOOT) -> int:
    """A sample taken at station time t_station by a vehicle booted at ``boot``, arriving
    ``delay`` later; returns its time_boot_ms."""
    ms = int((t_station - boot) * 1000)
    clock.observe(ms, t_station + delay)
    return ms


def test_delayed_link_samples_are_stamped_with_their_vehicle_time():
    clock = converged_clock(0.1)
    for i in range(20):
        feed(clock, 12.0 + 0.02 * i, 0.1)
    assert clock.delayed and clock.delay_s == pytest.approx(0.1, abs=1e-3)
    ms = feed(clock, 12.5, 0.1)
    st = clock.sample_time(ms, 12.6)
    assert st.mapped and st.t_s == pytest.approx(12.5, abs=1e-3) and st.delay_s == pytest.approx(0.1, abs=1e-3)


def test_a_local_link_keeps_arrival_stamps():
    """Sub-millisecond delay (and a few late samples): not worth compensating, the
    sample keeps its arrival time (the measurement model of an undelayed link)."""
    clock = converged_clock(0.0003)
    for i in range(50):
        feed(clock, 12.0 + 0.02 * i, 0.0008 if i % 10 else 0.012)
    assert not clock.delayed and clock.delay_s < 0.002
    ms = feed(clock, 13.5, 0.0008)
    st = clock.sample_time(ms, 13.5008)
    assert not st.mapped and st.t_s == 13.5008 and st.delay_s == pytest.approx(0.0008, abs=1e-3)


def test_reboot_in_the_telemetry_resets_the_clock_and_bounds_every_advance():
    """The vehicle reboots (time_boot_ms from 0, new clock): its next sample resets the
    estimate, samples keep their arrival time (no advance from a wrong clock, which
    would be BOOT seconds), and the clock re-converges on answers from the new clock."""
    clock = converged_clock(0.1, max_delay_s=0.5)
    for i in range(20):
        feed(clock, 12.0 + 0.02 * i, 0.1)
    assert clock.delayed
    new_boot = 13.0
    ms = feed(clock, 13.2, 0.1, boot=new_boot)
    assert clock.reboots == 1 and clock.estimator.offset_s is None
    st = clock.sample_time(ms, 13.3)
    assert not st.mapped and st.t_s == 13.3 and st.delay_s is None
    # an answer from the old clock still on its way: it cannot move the stamps past the bound
    exchange(clock.estimator, 12.9, 0.1, 0.4)
    for i in range(10):
        ms = feed(clock, 13.3 + 0.02 * i, 0.1, boot=new_boot)
        st = clock.sample_time(ms, 13.4 + 0.02 * i)
        assert not st.mapped and st.t_s == pytest.approx(13.4 + 0.02 * i)
    assert clock.implausible >= 10
    # the new clock's answers: three in a row agree, the estimate moves to the new clock
    for i in range(3):
        exchange(clock.estimator, 13.5 + 0.25 * i, 0.1, 0.1, boot=new_boot)
    assert clock.estimator.offset_s == pytest.approx(-new_boot, abs=1e-3)
    for i in range(20):
        feed(clock, 14.5 + 0.02 * i, 0.1, boot=new_boot)
    ms = feed(clock, 15.0, 0.1, boot=new_boot)
    st = clock.sample_time(ms, 15.1)
    assert st.mapped and st.t_s == pytest.approx(15.0, abs=1e-3)


def test_a_mapped_time_beyond_the_plausible_delay_is_refused():
    clock = converged_clock(0.1, max_delay_s=0.5)
    for i in range(20):
        feed(clock, 12.0 + 0.02 * i, 0.1)
    st = clock.sample_time(int((12.0 - BOOT) * 1000), 12.0 + 3.0)  # a 3 s old sample
    assert not st.mapped and st.t_s == 15.0 and st.delay_s == pytest.approx(3.0, abs=1e-3)
    st = clock.sample_time(int((14.0 - BOOT) * 1000), 13.0)  # from the future
    assert not st.mapped and clock.implausible == 2


def test_time_boot_resolution_is_centred():
    """time_boot_ms truncates: a sample is on average half a millisecond after its stamp."""
    assert VehicleClock.vehicle_s(1000) == pytest.approx(1.0005)


def test_cached_best_follows_every_change_of_the_window():
    """best() is cached; after every answer, age-out, window overflow, clock jump and
    reset it is still the window's minimum-RTT sample."""
    rng = np.random.default_rng(7)
    est = ClockOffsetEstimator(window=5, max_age_s=2.0)
    offset, t = 100.0, 0.0

    def check() -> None:
        want = min(est.samples, key=lambda q: q.rtt_s) if est.samples else None
        assert est.best() is want
        assert est.offset_s == (None if want is None else want.offset_s)

    for i in range(400):
        t += float(rng.uniform(0.01, 0.6))  # gaps long enough to age samples out now and then
        if i in (150, 300):
            offset += 50.0  # a reboot: three agreeing answers replace the window
        if i == 250:
            est.reset()
            check()
        up, down = rng.uniform(0.001, 0.05, 2)
        est.add(TimesyncSample(t, t + up + offset, t + up + down))
        check()
    assert est.resets >= 2
