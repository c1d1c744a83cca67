"""Telemetry records, statistics and the ENU state vector, with hand-computed cases.

Messages are real MAVLink packets: encoded and parsed with pymavlink, then handed to
VehicleTelemetry exactly as the router does.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pymap3d
import pytest

from gcs.mavlink import frames
from gcs.mavlink.geodesy import MissionOrigin, enu_to_geodetic, geodetic_to_enu, local_ned_to_enu
from gcs.mavlink.link import Received, mavlink
from gcs.mavlink.telemetry import (
    RateMeter,
    SequenceTracker,
    TelemetryUnavailable,
    VehicleTelemetry,
)

ORIGIN = MissionOrigin(47.397742, 8.545594, 488.0)


class Sender:
    """Encodes messages as a vehicle component and parses them as the link would."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.parser = mavlink.MAVLink(None)

    def rx(self, msg, t_mono: float | None = None) -> Received:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        (m,) = self.parser.parse_buffer(buf)
        now = time.monotonic() if t_mono is None else t_mono
        return Received(m, time.time(), now)


def feed(tel: VehicleTelemetry, s: Sender, *msgs, t_mono: float | None = None) -> None:
    for msg in msgs:
        tel.handle(s.rx(msg, t_mono))


def attitude(s: Sender, roll=0.0, pitch=0.0, yaw=0.0, yawspeed=0.0, t_ms=1):
    return s.mav.attitude_encode(t_ms, roll, pitch, yaw, 0.0, 0.0, yawspeed)


def gpos(s: Sender, e, n, u, vn_cms=0, ve_cms=0, vd_cms=0, t_ms=1, origin=ORIGIN):
    lat, lon, alt = enu_to_geodetic(e, n, u, origin)
    return s.mav.global_position_int_encode(
        t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(u * 1000), vn_cms, ve_cms, vd_cms, 65535
    )


# -- tilt: hand-computed cases -------------------------------------------------------
@pytest.mark.parametrize(
    ("roll", "pitch", "yaw_ned", "theta", "phi", "why"),
    [
        # facing north: forward = +y (north), right = +x (east)
        (0.0, -0.1, 0.0, 0.0, -0.1, "nose down -> a_forward = +g*0.1 north -> a_y > 0 -> phi < 0"),
        (0.1, 0.0, 0.0, 0.1, 0.0, "right wing down -> a_right = +g*0.1 east -> theta > 0"),
        # facing east: forward = +x, right = -y (south)
        (0.0, -0.1, math.pi / 2, 0.1, 0.0, "nose down -> east acceleration -> theta > 0"),
        (0.1, 0.0, math.pi / 2, 0.0, 0.1, "right wing down -> south -> a_y < 0 -> phi > 0"),
        # facing south: forward = -y, right = -x (west)
        (0.0, 0.1, math.pi, 0.0, -0.1, "nose up -> backwards = north -> phi < 0"),
        # facing west: forward = -x, right = +y (north)
        (0.1, 0.0, -math.pi / 2, 0.0, -0.1, "right wing down -> north -> phi < 0"),
    ],
)
def test_world_tilt_from_attitude_hand_cases(roll, pitch, yaw_ned, theta, phi, why):
    """The measurement's tilt (gcs.mavlink.frames, the station's and the replay's)."""
    got = frames.attitude_to_state_scalar(roll, pitch, yaw_ned, 0.0)[:2]
    assert got == pytest.approx((theta, phi), abs=1e-12), why
    th, ph, _, _ = frames.attitude_to_state(np.array([roll]), np.array([pitch]), np.array([yaw_ned]), np.zeros(1))
    assert (th[0], ph[0]) == pytest.approx((theta, phi), abs=1e-12), why


# -- state vector ----------------------------------------------------------------------------
def test_state_enu_position_velocity_heading_and_tilt():
    s = Sender()
    tel = VehicleTelemetry(1, origin=ORIGIN)
    with pytest.raises(TelemetryUnavailable, match="vehicle 1: no ATTITUDE"):
        tel.state_enu()
    # facing east (yaw_NED = pi/2), nose down 0.1: accelerates east; yawing right 0.2 rad/s
    feed(tel, s, attitude(s, roll=0.0, pitch=-0.1, yaw=math.pi / 2, yawspeed=0.2))
    with pytest.raises(TelemetryUnavailable, match="GLOBAL_POSITION_INT"):
        tel.state_enu()
    # at E 10, N 20, U 5; moving north 1 m/s, west 0.5 m/s, climbing 0.3 m/s (NED cm/s)
    feed(tel, s, gpos(s, 10.0, 20.0, 5.0, vn_cms=100, ve_cms=-50, vd_cms=-30))
    x = tel.state_enu()
    assert x.shape == (10,)
    expected = [10.0, -0.5, 0.1, 20.0, 1.0, 0.0, 5.0, 0.3, 0.0, -0.2]
    assert x == pytest.approx(expected, abs=0.02)  # degE7 is ~1 cm
    assert x[[2, 5, 8, 9]] == pytest.approx([0.1, 0.0, 0.0, -0.2], abs=1e-6)
    # heading demand near pi: psi wraps around it instead of jumping
    feed(tel, s, attitude(s, yaw=-math.pi / 2 - 0.01, t_ms=2))  # facing west, a bit south
    psi = tel.state_enu(psi_center=math.pi)[8]
    assert psi == pytest.approx(math.pi + 0.01, abs=1e-6)


def test_state_enu_from_local_position_uses_the_vehicles_own_origin():
    s = Sender()
    tel = VehicleTelemetry(1, origin=ORIGIN)
    # the vehicle's EKF origin is 100 m east, 50 m south, 2 m up of the mission origin
    vlat, vlon, valt = enu_to_geodetic(100.0, -50.0, 2.0, ORIGIN)
    feed(
        tel,
        s,
        attitude(s),
        s.mav.gps_global_origin_encode(round(vlat * 1e7), round(vlon * 1e7), round(valt * 1000)),
        s.mav.local_position_ned_encode(1, 1.0, 2.0, -3.0, 0.5, -0.25, 0.1),  # N 1, E 2, D -3
    )
    x = tel.state_enu(source="local")
    assert x[[0, 3, 6]] == pytest.approx([102.0, -49.0, 5.0], abs=0.02)
    assert x[[1, 4, 7]] == pytest.approx([-0.25, 0.5, -0.1])


def test_state_enu_max_age():
    s = Sender()
    tel = VehicleTelemetry(1, origin=ORIGIN)
    old = time.monotonic() - 5.0
    feed(tel, s, attitude(s), gpos(s, 0, 0, 1), t_mono=old)
    assert tel.state_enu(max_age_s=10.0)[6] == pytest.approx(1.0, abs=0.01)
    with pytest.raises(TelemetryUnavailable, match=r"vehicle 1: ATTITUDE is 5\.\d+ s old"):
        tel.state_enu(max_age_s=1.0)


def test_records_units_and_flags():
    s = Sender()
    tel = VehicleTelemetry(1, origin=ORIGIN)
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    feed(
        tel,
        s,
        s.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, armed, 6 << 16, 4),
        s.mav.sys_status_encode(0, 0, 0, 250, 12600, -1, -1, 150, 0, 0, 0, 0, 0),
        s.mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR),
        s.mav.home_position_encode(473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0),
        gpos(s, 0, 0, 0),
    )
    h = tel.heartbeat
    assert (h.autopilot, h.custom_mode, h.armed) == (12, 6 << 16, True)
    ss = tel.sys_status
    assert (ss.voltage_v, ss.current_a, ss.battery_remaining_pct, ss.load_pct) == (12.6, None, None, 25.0)
    assert ss.drop_rate_comm_pct == 1.5
    assert tel.extended_sys_state.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert tel.home.alt_m == 488.0 and tel.home.lat_deg == pytest.approx(47.397742)
    assert tel.global_position.heading_deg is None and tel.global_position.alt_m == pytest.approx(488.0)
    assert tel.counts["HEARTBEAT"] == 1 and "SYS_STATUS" in tel.last


def test_other_components_do_not_overwrite_the_vehicle_state():
    ap, gimbal = Sender(1, 1), Sender(1, 154)
    tel = VehicleTelemetry(1, origin=ORIGIN)
    feed(tel, ap, attitude(ap, roll=0.1))
    feed(tel, gimbal, attitude(gimbal, roll=0.7, t_ms=5))
    assert tel.attitude.roll == pytest.approx(0.1)
    assert tel.components() == [1, 154] and tel.stats(154).messages == 1 and tel.stats().messages == 1


def test_late_duplicate_sample_is_ignored_but_reboot_accepted():
    s = Sender()
    tel = VehicleTelemetry(1)
    feed(tel, s, attitude(s, roll=0.2, t_ms=5000), attitude(s, roll=0.1, t_ms=4990))
    assert tel.attitude.roll == pytest.approx(0.2)  # older sample arrived late
    feed(tel, s, attitude(s, roll=0.3, t_ms=10))  # 5 s back in time: a reboot? no, < 10 s: late
    assert tel.attitude.roll == pytest.approx(0.2)
    feed(tel, s, attitude(s, roll=0.4, t_ms=60_000), attitude(s, roll=0.5, t_ms=100))  # big step back: reboot
    assert tel.attitude.roll == pytest.approx(0.5)


# -- statistics ---------------------------------------------------------------------------------
def test_sequence_tracker_wraparound_gaps_and_reordering():
    t = SequenceTracker()
    for seq in (253, 254, 255, 0, 1):
        t.update(seq)
    assert (t.received, t.lost) == (5, 0)
    t.update(5)  # 2, 3, 4 missing
    assert t.lost == 3
    t.update(3)  # 3 arrives late
    assert (t.lost, t.reordered) == (2, 1)
    t.update(6)
    assert t.lost == 2 and t.loss_fraction == pytest.approx(2 / 10)
    t.update(6)  # a duplicate
    assert (t.lost, t.reordered) == (2, 2)
    t2 = SequenceTracker()
    t2.update(250)
    t2.update(4)  # 251..255, 0..3 missing across the wrap
    assert t2.lost == 9
    # a burst of 200 lost packets is counted, and the stream after it is in order again
    t2.update((4 + 201) % 256)
    for k in range(1, 50):
        t2.update((4 + 201 + k) % 256)
    assert (t2.lost, t2.reordered) == (9 + 200, 0)


def test_rate_meter_sliding_window():
    r = RateMeter(window_s=1.0)
    for k in range(50):
        r.add(100.0 + k * 0.02)  # 50 Hz for 1 s
    assert r.rate(now=100.99) == pytest.approx(50.0)
    assert r.rate(now=101.5) == pytest.approx(25.0, abs=1.0)
    assert r.rate(now=103.0) == 0.0


async def _wait(tel: VehicleTelemetry, s: Sender):
    import asyncio

    async def later():
        await asyncio.sleep(0.05)
        feed(tel, s, attitude(s, roll=0.9, t_ms=9))

    task = asyncio.create_task(later())
    rx = await tel.wait_for("ATTITUDE", 2.0, predicate=lambda m: m.roll > 0.5)
    await task
    with pytest.raises(TelemetryUnavailable, match="vehicle 1: no HOME_POSITION within 0.05 s"):
        await tel.wait_for("HOME_POSITION", 0.05)
    return rx


def test_wait_for_message():
    import asyncio

    s = Sender()
    tel = VehicleTelemetry(1)
    rx = asyncio.run(_wait(tel, s))
    assert rx.msg.roll == pytest.approx(0.9)


# -- geodesy --------------------------------------------------------------------------------------
def test_geodesy_round_trip_and_pymap3d_agreement():
    for e, n, u in [(0, 0, 0), (10.0, -20.0, 3.0), (1500.0, 800.0, -30.0)]:
        lat, lon, alt = enu_to_geodetic(e, n, u, ORIGIN)
        assert geodetic_to_enu(lat, lon, alt, ORIGIN) == pytest.approx((e, n, u), abs=1e-6)
        assert (lat, lon, alt) == pytest.approx(pymap3d.enu2geodetic(e, n, u, *[47.397742, 8.545594, 488.0]))
    # north is +y, east is +x: 1e-4 deg of latitude ~ 11.1 m north
    e, n, u = geodetic_to_enu(47.397842, 8.545594, 488.0, ORIGIN)
    assert abs(e) < 1e-6 and n == pytest.approx(11.12, abs=0.02) and abs(u) < 0.01


def test_geoid_undulation_shifts_msl_altitudes():
    # origin height 535.0 m ellipsoidal; the vehicles report AMSL with N = 47 m
    org = MissionOrigin(47.397742, 8.545594, 535.0, geoid_undulation_m=47.0)
    assert geodetic_to_enu(47.397742, 8.545594, 490.0, org)[2] == pytest.approx(2.0, abs=1e-6)
    assert enu_to_geodetic(0.0, 0.0, 2.0, org)[2] == pytest.approx(490.0, abs=1e-6)
    assert local_ned_to_enu(0.0, 0.0, -1.0, (47.397742, 8.545594, 490.0), org)[2] == pytest.approx(3.0, abs=1e-6)


def test_local_ned_to_enu_equals_the_geodetic_round_trip():
    """The cached affine NED -> ENU map equals pymap3d's ned2geodetic + geodetic2enu."""
    import pymap3d

    org = MissionOrigin(47.397742, 8.545594, 488.0)
    rng = np.random.default_rng(5)
    for _ in range(50):
        vo = (47.397742 + rng.uniform(-0.01, 0.01), 8.545594 + rng.uniform(-0.01, 0.01), 488.0 + rng.uniform(-5, 5))
        n, e, d = rng.uniform(-500, 500, 3)
        lat, lon, h = pymap3d.ned2geodetic(n, e, d, vo[0], vo[1], vo[2] + org.geoid_undulation_m)
        want = pymap3d.geodetic2enu(lat, lon, h, org.lat_deg, org.lon_deg, org.alt_m)
        np.testing.assert_allclose(local_ned_to_enu(n, e, d, vo, org), want, rtol=0, atol=1e-6)
