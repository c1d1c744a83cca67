"""ENU/FLU <-> NED/FRD conversions and the attitude command (docs/method.md §2, §7).

Hand-computed cases, round trips, and agreement with pymavlink's own quaternion code
(``pymavlink.quaternion``), which we did not write.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink.quaternion import Quaternion

from gcs.mavlink import frames as F
from gcs.model import VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap

G = 9.81
MODEL = VehicleModel()
LIMITS = ProtectionLimits()
NORTH = math.pi / 2  # yaw_ENU of a vehicle facing north
EAST = 0.0

angles = st.floats(-math.pi, math.pi, allow_nan=False)
small = st.floats(-0.7, 0.7, allow_nan=False)


# --- vectors ---------------------------------------------------------------------


def test_enu_ned_hand_cases() -> None:
    np.testing.assert_allclose(F.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(F.ned_to_enu([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    # 1 m north and 1 m up in ENU is x = 1 north, z = -1 in NED
    np.testing.assert_allclose(F.enu_to_ned([0.0, 1.0, 1.0]), [1.0, 0.0, -1.0])


def test_enu_ned_batched_round_trip() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 7, 3))
    np.testing.assert_allclose(F.ned_to_enu(F.enu_to_ned(v)), v)
    assert F.enu_to_ned(v).shape == v.shape
    with pytest.raises(ValueError):
        F.enu_to_ned(np.zeros(4))


def test_flu_frd() -> None:
    np.testing.assert_allclose(F.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    np.testing.assert_allclose(F.frd_to_flu(F.flu_to_frd([0.3, -0.2, 0.1])), [0.3, -0.2, 0.1])


# --- yaw -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("psi_ned", "psi_enu"),
    [
        (0.0, math.pi / 2),  # north
        (math.pi / 2, 0.0),  # east
        (math.pi, -math.pi / 2),  # south
        (-math.pi / 2, math.pi),  # west: +pi, not -pi
        (3 * math.pi / 4, -math.pi / 4),  # south-east
    ],
)
def test_yaw_hand_cases(psi_ned: float, psi_enu: float) -> None:
    assert F.yaw_ned_to_enu(psi_ned) == pytest.approx(psi_enu, abs=1e-12)
    back = F.yaw_enu_to_ned(psi_enu)
    assert math.isclose(math.cos(back), math.cos(psi_ned), abs_tol=1e-12)
    assert math.isclose(math.sin(back), math.sin(psi_ned), abs_tol=1e-12)


def test_wrap_range() -> None:
    a = np.linspace(-20, 20, 4001)
    w = F.wrap_pi(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert F.wrap_pi(-math.pi) == pytest.approx(math.pi)


@given(angles)
def test_yaw_round_trip(psi: float) -> None:
    assert F.yaw_ned_to_enu(F.yaw_enu_to_ned(psi)) == pytest.approx(F.wrap_pi(psi), abs=1e-9)


def test_yaw_rate_sign() -> None:
    # turning clockwise seen from above is +r in NED and -r in ENU
    assert F.yaw_rate_ned_to_enu(0.5) == -0.5
    assert F.yaw_rate_enu_to_ned(-0.5) == 0.5
    np.testing.assert_allclose(F.yaw_rate_ned_to_enu(np.array([1.0, -2.0])), [-1.0, 2.0])


# --- tilt <-> body ------------------------------------------------------------------


def test_facing_north_theta_gives_roll_right() -> None:
    # theta_d > 0 asks for +x (east) acceleration; facing north east is to the right
    roll, pitch = F.tilt_to_body(0.1, 0.0, NORTH, G)
    assert roll == pytest.approx(0.1)
    assert pitch == pytest.approx(0.0, abs=1e-12)


def test_facing_east_theta_gives_nose_down() -> None:
    roll, pitch = F.tilt_to_body(0.1, 0.0, EAST, G)
    assert pitch == pytest.approx(-0.1)  # nose down, accelerate forward (east)
    assert roll == pytest.approx(0.0, abs=1e-12)


def test_facing_east_phi_gives_roll_left() -> None:
    # phi_d > 0 asks for -y (south) acceleration; facing east, south is to the right
    roll, pitch = F.tilt_to_body(0.0, 0.1, EAST, G)
    assert roll == pytest.approx(0.1)
    assert pitch == pytest.approx(0.0, abs=1e-12)


def test_facing_north_phi_gives_nose_up() -> None:
    # phi_d > 0 is a southward demand: backwards for a vehicle facing north
    roll, pitch = F.tilt_to_body(0.0, 0.1, NORTH, G)
    assert pitch == pytest.approx(0.1)
    assert roll == pytest.approx(0.0, abs=1e-12)


@given(small, small, angles)
def test_tilt_body_round_trip(theta: float, phi: float, psi: float) -> None:
    r, p = F.tilt_to_body(theta, phi, psi, G)
    t2, f2 = F.body_to_tilt(r, p, psi, G)
    assert t2 == pytest.approx(theta, abs=1e-12)
    assert f2 == pytest.approx(phi, abs=1e-12)
    # a rotation: the tilt magnitude does not depend on the heading
    assert math.hypot(r, p) == pytest.approx(math.hypot(theta, phi), abs=1e-12)


def test_tilt_vectorized() -> None:
    th = np.array([0.1, 0.0, 0.1])
    ph = np.array([0.0, 0.1, 0.0])
    psi = np.array([NORTH, EAST, EAST])
    r, p = F.tilt_to_body(th, ph, psi, G)
    np.testing.assert_allclose(r, [0.1, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(p, [0.0, 0.0, -0.1], atol=1e-12)


# --- quaternions ------------------------------------------------------------------


def _same_rotation(q1: np.ndarray, q2: np.ndarray, tol: float = 1e-10) -> bool:
    return bool(abs(abs(float(np.dot(q1, q2))) - 1.0) < tol)


@settings(max_examples=200)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_quaternion_matches_pymavlink(roll: float, pitch: float, yaw: float) -> None:
    ours = F.euler_to_quaternion(roll, pitch, yaw)
    theirs = np.array(Quaternion([roll, pitch, yaw]).q)
    assert np.linalg.norm(ours) == pytest.approx(1.0, abs=1e-12)
    assert _same_rotation(ours, theirs)
    # and back, against pymavlink's Euler extraction
    r2, p2, y2 = F.quaternion_to_euler(ours)
    e = Quaternion(list(theirs)).euler
    assert abs(F.wrap_pi(r2 - e[0])) < 1e-6
    assert p2 == pytest.approx(e[1], abs=1e-6)
    assert abs(F.wrap_pi(y2 - e[2])) < 1e-6


@given(angles, st.floats(-1.5, 1.5), angles)
def test_quaternion_round_trip(roll: float, pitch: float, yaw: float) -> None:
    r2, p2, y2 = F.quaternion_to_euler(F.euler_to_quaternion(roll, pitch, yaw))
    assert math.cos(r2 - roll) == pytest.approx(1.0, abs=1e-9)
    assert p2 == pytest.approx(pitch, abs=1e-9)
    assert math.cos(y2 - yaw) == pytest.approx(1.0, abs=1e-9)


def test_quaternion_hand_cases() -> None:
    np.testing.assert_allclose(F.euler_to_quaternion(0.0, 0.0, 0.0), [1, 0, 0, 0])
    # yaw 90 deg (facing east): rotation about NED z (down)
    h = math.sqrt(0.5)
    np.testing.assert_allclose(F.euler_to_quaternion(0.0, 0.0, math.pi / 2), [h, 0, 0, h], atol=1e-12)
    # pitch 90 deg nose up: rotation about body y (right)
    np.testing.assert_allclose(F.euler_to_quaternion(0.0, math.pi / 2, 0.0), [h, 0, h, 0], atol=1e-12)


def test_quaternion_to_euler_normalizes() -> None:
    q = 3.0 * F.euler_to_quaternion(0.1, -0.2, 0.3)
    r, p, y = F.quaternion_to_euler(q)
    assert (r, p, y) == pytest.approx((0.1, -0.2, 0.3))


def _ned_acceleration(roll: float, pitch: float, yaw_ned: float, thrust_acc: float) -> np.ndarray:
    """Acceleration in NED of a vehicle with the given attitude, thrust along -z_FRD,
    computed with pymavlink's direction cosine matrix (body -> NED)."""
    dcm = Quaternion([roll, pitch, yaw_ned]).dcm
    m = np.array([[dcm.a.x, dcm.a.y, dcm.a.z], [dcm.b.x, dcm.b.y, dcm.b.z], [dcm.c.x, dcm.c.y, dcm.c.z]])
    return m @ np.array([0.0, 0.0, -thrust_acc]) + np.array([0.0, 0.0, G])


def test_pitch_down_accelerates_forward_in_ned() -> None:
    pitch = -0.1  # nose down
    a = _ned_acceleration(0.0, pitch, 0.0, G / math.cos(pitch))  # facing north
    assert a[0] > 0.9  # forward = north = +x NED
    assert abs(a[1]) < 1e-9
    assert a[2] == pytest.approx(0.0, abs=1e-9)  # tilt-compensated thrust holds altitude
    a = _ned_acceleration(0.0, pitch, math.pi / 2, G)  # facing east
    assert a[1] > 0.9 and abs(a[0]) < 1e-9


def test_roll_right_accelerates_right_in_ned() -> None:
    a = _ned_acceleration(0.1, 0.0, 0.0, G)  # facing north, right wing down
    assert a[1] > 0.9  # east


@given(small, small, angles)
def test_small_angle_map_agrees_with_rigid_body(theta: float, phi: float, psi: float) -> None:
    """The FRD attitude from tilt_to_body, flown with pymavlink's rotation, produces the
    demanded world acceleration (to first order in the tilt)."""
    theta, phi = 0.02 * theta, 0.02 * phi
    roll, pitch = F.tilt_to_body(theta, phi, psi, G)
    a_ned = _ned_acceleration(roll, pitch, F.yaw_enu_to_ned(psi), G)
    a_enu = F.ned_to_enu(a_ned)
    assert a_enu[0] == pytest.approx(G * theta, abs=2e-3)
    assert a_enu[1] == pytest.approx(-G * phi, abs=2e-3)


# --- the attitude command ---------------------------------------------------------------


def test_type_mask_is_seven() -> None:
    assert F.attitude_target_type_mask() == 7
    assert not F.attitude_target_type_mask() & F.TYPE_MASK_THROTTLE_IGNORE


@pytest.mark.parametrize("tilt_comp", [True, False])
def test_hover_thrust_at_zero_deviation(tilt_comp: bool) -> None:
    tm = ThrustMap(hover=0.37, slope=22.0, tilt_compensation=tilt_comp)
    cmd = F.build_attitude_command(np.zeros(4), NORTH, NORTH, MODEL, tm, LIMITS)
    assert cmd.thrust == pytest.approx(0.37)
    assert (cmd.roll, cmd.pitch, cmd.yaw_ned) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    np.testing.assert_allclose(cmd.q, [1, 0, 0, 0], atol=1e-12)


def test_thrust_deviation_linear() -> None:
    tm = ThrustMap(hover=0.5)  # slope g / 0.5
    dF = 0.1 * MODEL.mass * G  # +0.1 g
    cmd = F.build_attitude_command(np.array([0, 0, dF, 0]), 0.0, 0.0, MODEL, tm, LIMITS)
    assert cmd.thrust == pytest.approx(0.5 + 0.1 * G / (G / 0.5))


def test_tilt_compensation() -> None:
    u = np.array([0.2, -0.1, 0.0, 0.0])
    on = F.build_attitude_command(u, EAST, EAST, MODEL, ThrustMap(0.5, tilt_compensation=True), LIMITS)
    off = F.build_attitude_command(u, EAST, EAST, MODEL, ThrustMap(0.5, tilt_compensation=False), LIMITS)
    assert off.thrust == pytest.approx(0.5)
    assert on.thrust == pytest.approx(0.5 / (math.cos(on.roll) * math.cos(on.pitch)))
    assert on.thrust > off.thrust


def test_rotation_uses_current_yaw_not_demand() -> None:
    # facing north now, demanding east heading: tilt still maps with the current yaw
    cmd = F.build_attitude_command(np.array([0.1, 0, 0, 0]), EAST, NORTH, MODEL, ThrustMap(), LIMITS)
    assert cmd.roll == pytest.approx(0.1)
    assert cmd.pitch == pytest.approx(0.0, abs=1e-12)
    assert cmd.yaw_ned == pytest.approx(math.pi / 2)


def test_facing_east_accelerate_east_is_nose_down() -> None:
    cmd = F.build_attitude_command(np.array([0.1, 0, 0, 0]), EAST, EAST, MODEL, ThrustMap(), LIMITS)
    assert cmd.pitch == pytest.approx(-0.1)
    r, p, y = F.quaternion_to_euler(np.array(cmd.q))
    assert (r, p, y) == pytest.approx((0.0, -0.1, math.pi / 2), abs=1e-12)


def test_clipping_at_limits() -> None:
    lim = ProtectionLimits(max_tilt=0.3, thrust_min=0.1, thrust_max=0.8)
    cmd = F.build_attitude_command(np.array([2.0, -2.0, 10.0, 0]), EAST, EAST, MODEL, ThrustMap(), lim)
    assert cmd.pitch == pytest.approx(-0.3)
    assert cmd.roll == pytest.approx(-0.3)
    assert cmd.thrust == pytest.approx(0.8)
    low = F.build_attitude_command(np.array([0, 0, -10.0, 0]), EAST, EAST, MODEL, ThrustMap(), lim)
    assert low.thrust == pytest.approx(0.1)


def test_default_protection_is_45_degrees() -> None:
    cmd = F.build_attitude_command(np.array([5.0, 0, 0, 0]), EAST, EAST, MODEL, ThrustMap(), LIMITS)
    assert cmd.pitch == pytest.approx(-math.pi / 4)


@pytest.mark.parametrize("bad", [0, 1, 2])
def test_nan_gives_level_hover(bad: int) -> None:
    u = np.array([0.2, 0.2, 0.01, 0.0])
    u[:3] = np.nan if bad == 0 else u[:3]
    if bad == 1:
        u[:] = np.nan
    cmd_yaw = float("nan") if bad == 2 else NORTH
    if bad == 2:
        u = np.array([np.nan, np.nan, np.nan, np.nan])
    cmd = F.build_attitude_command(u, cmd_yaw, NORTH, MODEL, ThrustMap(hover=0.4), LIMITS)
    assert (cmd.roll, cmd.pitch) == (0.0, 0.0)
    assert cmd.thrust == pytest.approx(0.4)
    assert cmd.yaw_ned == pytest.approx(0.0, abs=1e-12)
    assert all(math.isfinite(v) for v in cmd.q)


def test_nan_current_yaw_uses_demand() -> None:
    cmd = F.build_attitude_command(np.array([0.1, 0, 0, 0]), EAST, float("nan"), MODEL, ThrustMap(), LIMITS)
    assert cmd.pitch == pytest.approx(-0.1)
    assert math.isfinite(cmd.thrust)


@given(small, small, st.floats(-0.02, 0.02), angles, angles)
def test_command_quaternion_unit_and_consistent(theta, phi, dF, psi_d, psi) -> None:
    cmd = F.build_attitude_command(np.array([theta, phi, dF, 0.0]), psi_d, psi, MODEL, ThrustMap(), LIMITS)
    q = np.array(cmd.q)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert _same_rotation(q, np.array(Quaternion([cmd.roll, cmd.pitch, cmd.yaw_ned]).q))
    assert LIMITS.thrust_min <= cmd.thrust <= LIMITS.thrust_max
    assert abs(cmd.roll) <= LIMITS.max_tilt + 1e-12 and abs(cmd.pitch) <= LIMITS.max_tilt + 1e-12


def test_shape_checked() -> None:
    with pytest.raises(ValueError):
        F.build_attitude_command(np.zeros(3), 0.0, 0.0, MODEL, ThrustMap(), LIMITS)
