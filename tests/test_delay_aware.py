"""Delay-aware control (issue 6, item 2): the vehicles' telemetry put on the station's
clock by TIMESYNC, and the measurement advanced over the link delay, with real parts.

* the exact advance of :class:`gcs.station.fleet.FleetVehicle` against a fine-stepped
  reference (a real FleetVehicle on a real, unstarted link);
* TIMESYNC over real UDP against a mock in its own process with a 100 ms link delay
  and duplicated packets, then a "reboot" (a new mock process, same sysid and port:
  time_boot_ms and the TIMESYNC clock restart): the station's clock sees the reboot,
  never stamps a sample with an advance beyond the bound, and re-converges;
* two real flights under the mock's delay fault, delay-aware on and off: the delay-
  aware flight tracks better, by the summary's TATD and by the vehicles' own samples.
"""

from __future__ import annotations

import asyncio
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from gcs.mavlink.link import Link, LinkConfig, open_link
from gcs.mavlink.router import Router
from gcs.mavlink.telemetry import VehicleTelemetry, send_timesync
from gcs.mission import load_mission
from gcs.mock.config import MockConfig
from gcs.mock.spawn import spawn_configs, stop_mocks
from gcs.station.fleet import ADVANCE_GRID_S, MAX_ADVANCE_S, FleetVehicle, ZohTable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

import fault_matrix as fm  # noqa: E402

# -- the exact advance ------------------------------------------------------------------


def _vehicle() -> FleetVehicle:
    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    link = Link("udpin:127.0.0.1:0")  # real, never started: the advance needs no traffic
    tel = VehicleTelemetry(1)
    return FleetVehicle(
        0, m.vehicles()[0], link, tel, m.vehicle_models()[0], m.protection_limits()[0], m.thrust_maps()[0]
    )


def test_zoh_table_equals_the_matrix_exponential():
    v = _vehicle()
    try:
        A, b = v.model.matrices()
        table = ZohTable(A, b)
        k = A.shape[0]
        for n in (1, 3, 40, 200, 1199, 4095):
            M = np.zeros((k + 4, k + 4))
            M[:k, :k], M[:k, k:] = A, b
            E = scipy.linalg.expm(M * n * ADVANCE_GRID_S)
            phi, gam = table.get(n)
            assert np.abs(phi - E[:k, :k]).max() < 1e-12 and np.abs(gam - E[:k, k:]).max() < 1e-12
        with pytest.raises(ValueError):
            table.get(1 << ZohTable.BITS)
    finally:
        v.link.close()


def test_advance_follows_the_commands_the_vehicle_executed():
    """A state 110 ms old advanced through the commands sent every 20 ms, each acting
    100 ms after it was sent (the uplink delay), equals a 0.1 ms step simulation of
    the model to 1e-4; holding the sample would be 5 cm off, the first-order step
    (with the last command) centimetres."""
    v = _vehicle()
    try:
        A, b = v.model.matrices()
        rng = np.random.default_rng(7)
        sent = [(0.02 * j, rng.normal(size=4) * [0.05, 0.05, 0.01, 0.2]) for j in range(80)]
        for t, u in sent:
            v.sent.append((t, u))
        up, t0, t1 = 0.1, 1.013, 1.123
        x0 = rng.normal(size=10) * 0.1
        # reference: fine ZOH steps with the command in force at each instant
        dt = 1e-4
        k = A.shape[0]
        M = np.zeros((k + 4, k + 4))
        M[:k, :k], M[:k, k:] = A, b
        E = scipy.linalg.expm(M * dt)
        x, t = x0.copy(), t0
        while t < t1 - 1e-12:
            acting = [u for ts, u in sent if ts + up <= t + 1e-12]
            x = E[:k, :k] @ x + E[:k, k:] @ (acting[-1] if acting else sent[0][1])
            t += dt
        adv = v.advance(x0, t0, t1, uplink_s=up)
        assert np.abs(adv - x).max() < 1e-4
        assert np.abs(x0 - x).max() > 0.03
        euler = x0 + (t1 - t0) * (A @ x0 + b @ sent[-1][1])
        assert np.abs(euler - x).max() > 10 * np.abs(adv - x).max()
    finally:
        v.link.close()


# -- TIMESYNC over real UDP, and a reboot ---------------------------------------------------


async def _until(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        await asyncio.sleep(0.01)


@pytest.mark.slow
def test_timesync_over_udp_with_a_delayed_mock_and_its_reboot():
    """100 ms each way and 30 % duplicated packets: the estimate's RTT is 200 ms, the
    telemetry's delay 100 ms and its samples are mapped; duplicate answers are ignored.
    A new mock process on the same port (its clock restarts: a reboot) is seen, no
    sample is ever stamped more than max_delay_s before its arrival, and the clock
    converges on the new offset."""

    async def main() -> None:
        # the rebooted vehicle is a new process with a new source port: without signing the
        # station follows it only when the mission allows address changes
        link = await open_link("udpin:127.0.0.1:0", LinkConfig(allow_address_change=True))
        port = link.local_address[1]
        cfg = MockConfig(sysid=1, connection=f"udpout:127.0.0.1:{port}", latency_ms=100.0, faults="dup=0.3")
        router = Router()
        tel = router.add_vehicle(link, 1)
        router.start()
        procs = spawn_configs([cfg])
        stamps: list[tuple[bool, float, float]] = []
        last_rec = [None]

        async def ask() -> None:
            while True:
                send_timesync(link, [tel])
                await asyncio.sleep(0.25)

        async def watch() -> None:  # every new position sample as the station would stamp it
            while True:
                rec = tel.local_position
                if rec is not None and rec is not last_rec[0]:
                    last_rec[0] = rec
                    st = tel.sample_time(rec)
                    stamps.append((st.mapped, st.t_s, rec.monotonic))
                await asyncio.sleep(0.005)

        tasks = [asyncio.ensure_future(ask()), asyncio.ensure_future(watch())]
        clock, est = tel.clock, tel.clock.estimator
        try:
            await _until(lambda: est.accepted >= 4 and clock.delayed, 20, "a converged, delayed clock")
            assert 0.2 <= est.rtt_s < 0.215, est.rtt_s
            assert clock.delay_s == pytest.approx(0.1, abs=0.01)
            await _until(lambda: est.ignored > 0, 10, "a duplicated TIMESYNC answer")
            await _until(lambda: tel.local_position.time_boot_ms > 5000, 20, "5 s of vehicle uptime")
            st = tel.sample_time(tel.local_position)
            assert st.mapped and st.delay_s == pytest.approx(0.1, abs=0.01)
            old_offset = est.offset_s
            n_before = len(stamps)

            stop_mocks(procs)  # the "reboot": a new process, its clock from zero
            procs = spawn_configs([cfg])
            await _until(lambda: clock.reboots >= 1, 20, "the reboot seen in time_boot_ms")
            await _until(
                lambda: est.offset_s is not None and abs(est.offset_s - old_offset) > 1.0 and clock.delayed,
                20,
                "the clock converged on the new boot",
            )
            await _until(lambda: len(stamps) > n_before + 50, 10, "50 samples of the rebooted vehicle")
            # the rebooted vehicle's samples (time_boot_ms from 0, a 5 s step back: under the
            # 10 s late-packet rule) are taken because the new clock vouches for them
            assert tel.local_position.time_boot_ms < 5000
            st = tel.sample_time(tel.local_position)
            assert st.mapped and st.delay_s == pytest.approx(0.1, abs=0.01)
            assert 0.2 <= est.rtt_s < 0.215
        finally:
            for t in tasks:
                t.cancel()
            stop_mocks(procs)
            await router.stop()
            await link.aclose()
            advances = [arr - t for mapped, t, arr in stamps if mapped]
        assert advances and max(advances) <= clock.max_delay_s + 1e-9
        assert min(advances) >= 0.09  # every mapped sample compensates the 100 ms
        # unmapped stamps are arrival times (no advance from a wrong clock)
        assert all(t == arr for mapped, t, arr in stamps if not mapped)

    asyncio.run(asyncio.wait_for(main(), 120))


# -- flights: delay-aware on and off ------------------------------------------------------------

DELAY = {"latency_ms": 100.0, "faults": "jitter_ms=100"}
"""The mock's link: 100 ms each way, plus 0..100 ms on every packet it sends."""


@pytest.mark.slow
@pytest.mark.xdist_group("flights-3")
def test_delay_aware_flight_tracks_better_under_link_delay(tmp_path):
    """The short mission (3 m at 0.25 m/s), five mocks, DELAY. Measured on this 2-core
    machine: summary TATD 6.4 mm delay-aware against 13.3 mm not, the vehicles' own
    samples 6.5 mm against 28.1 mm (the not-delay-aware station measures states 100 ms
    and more old, so its summary understates its own error); clean: 2.2 mm. Asserted
    with margin for a loaded machine: delay-aware below 0.8 x (summary) and 0.5 x
    (samples) of not delay-aware."""
    base = fm.short_mission(tmp_path)
    flights = {}
    for aware in (True, False):
        f = fm.fly(base, tmp_path / f"aware-{aware}", DELAY, {"controller": {"delay_aware": aware}})
        assert f.code == 0 and f.summary["outcome"] == "completed", f.output[-3000:]
        assert f.commands > 0 and not f.violations
        flights[aware] = f
    on, off = flights[True], flights[False]
    meas_on, meas_off = on.summary["measurement"], off.summary["measurement"]
    assert meas_on["delay_aware"] and not meas_off["delay_aware"]
    for v in meas_on["vehicles"]:
        assert v["ticks_vehicle_time"] >= 0.9 * v["ticks_measured"] > 0, v
        assert 100 <= v["delay_ms"]["p50"] <= 200 and v["delay_ms"]["max"] <= 500, v
        # the best round trip of the estimator's window: the link's 2 x 100 ms plus the
        # two processes' scheduling, which reached 32 ms on CI's loaded 2-core machine
        assert 200 <= v["rtt_ms"] < 300 and v["clock_resets"] == 0, v
    assert all(v["ticks_vehicle_time"] == 0 for v in meas_off["vehicles"])
    print(
        f"TATD summary: delay-aware {on.tatd:.4f} m, not {off.tatd:.4f} m; "
        f"vehicles' samples: {on.sample_tatd:.4f} m, {off.sample_tatd:.4f} m"
    )
    assert on.tatd < 0.8 * off.tatd, (on.tatd, off.tatd)
    assert on.sample_tatd < 0.5 * off.sample_tatd, (on.sample_tatd, off.sample_tatd)


def test_the_advance_bound_covers_the_clock_bound():
    """The fleet's clamp is the clock's largest plausible delay plus a period and slack."""
    from gcs.mavlink.timesync import VehicleClock

    assert MAX_ADVANCE_S >= VehicleClock().max_delay_s + 0.02
