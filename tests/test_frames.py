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
from scipy.spatial.transform import Rotation

from gcs.mavlink import frames as F
from gcs.model import GRAVITY, VehicleModel
from gcs.protection import ProtectionLimits, ThrustMap

G = GRAVITY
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


# --- scalar and array forms, against each other and against scipy's rotations -------------

RNG_N = 400


def _samples(seed: int = 11) -> tuple[np.ndarray, ...]:
    """Random tilts in +-0.8 rad and headings far beyond +-pi, and the special angles."""
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(-0.8, 0.8, RNG_N), rng.uniform(-0.8, 0.8, RNG_N)
    psi = np.concatenate(
        [
            rng.uniform(-12.0, 12.0, RNG_N - 8),
            [math.pi, -math.pi, 0.0, -0.0, math.pi / 2, -math.pi / 2, 3 * math.pi, 1e-300],
        ]
    )
    return a, b, psi


def _close(scalar: float, array_value: float) -> bool:
    """The scalar form's value equals the array form's to a few ulp (exactly where math and
    numpy's trigonometry agree, as on this machine)."""
    return abs(scalar - array_value) <= 4e-16 * max(1.0, abs(array_value))


def test_wrap_and_yaw_scalar_forms_equal_array_forms_exactly() -> None:
    _, _, psi = _samples()
    w = F.wrap_pi(psi)
    ne, en = F.yaw_ned_to_enu(psi), F.yaw_enu_to_ned(psi)
    centers = np.linspace(-7.0, 7.0, psi.size)
    wa = F.wrap_angle(psi, centers)
    for i, p in enumerate(psi.tolist()):  # no trigonometry: the same bits
        assert F.wrap_pi_scalar(p) == w[i]
        assert F.yaw_ned_to_enu_scalar(p) == ne[i] and F.yaw_enu_to_ned_scalar(p) == en[i]
        assert F.wrap_angle(p, float(centers[i])) == wa[i]
    assert F.wrap_pi_scalar(-math.pi) == math.pi and F.wrap_pi_scalar(math.pi) == math.pi


def test_wrap_angle_range_about_its_center() -> None:
    a = np.linspace(-20, 20, 4001)
    for c in (0.0, math.pi, -2.5, 10.0):
        w = F.wrap_angle(a, c)
        assert np.all(w >= c - math.pi) and np.all(w < c + math.pi)
        np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    assert F.wrap_angle(math.pi) == -math.pi  # [-pi, pi): the other end than wrap_pi's
    assert F.wrap_angle(3.5 * math.pi) == pytest.approx(-0.5 * math.pi)
    assert F.wrap_angle(-0.9 * math.pi, center=math.pi) == pytest.approx(1.1 * math.pi)


def test_tilt_scalar_forms_equal_array_forms() -> None:
    a, b, psi = _samples()
    r, p = F.tilt_to_body(a, b, psi, G)
    th, ph = F.body_to_tilt(a, b, psi, G)
    for i in range(psi.size):
        r_s, p_s = F.tilt_to_body_scalar(float(a[i]), float(b[i]), float(psi[i]), G)
        t_s, f_s = F.body_to_tilt_scalar(float(a[i]), float(b[i]), float(psi[i]), G)
        assert _close(r_s, r[i]) and _close(p_s, p[i]) and _close(t_s, th[i]) and _close(f_s, ph[i]), i
        assert isinstance(r_s, float) and isinstance(t_s, float)


def test_quaternion_scalar_form_equals_array_form() -> None:
    a, b, psi = _samples()
    rng = np.random.default_rng(3)
    q = F.euler_to_quaternion(a, b, psi) * rng.uniform(0.99, 1.01, (psi.size, 1))  # not quite unit
    q[0] = [0.5, 0.5, 0.5, 0.5]  # pitch at +-pi/2 exactly (gimbal lock): the clip
    q[1] = [0.5, -0.5, 0.5, -0.5]
    r, p, y = F.quaternion_to_euler(q)
    for i in range(psi.size):
        rs, ps, ys = F.quaternion_to_euler_scalar(tuple(float(v) for v in q[i]))
        assert _close(rs, r[i]) and _close(ps, p[i]) and _close(ys, y[i]), i


def test_attitude_measurement_scalar_form_equals_array_form() -> None:
    a, b, yaw = _samples()
    rate = np.linspace(-2.0, 2.0, yaw.size)
    center = np.linspace(-9.0, 9.0, yaw.size)
    th, ph, psi, r = F.attitude_to_state(a, b, yaw, rate, center)
    pos = (np.arange(yaw.size) * 1.0, np.arange(yaw.size) * 2.0, np.arange(yaw.size) * 3.0)
    vel = (-pos[0], -pos[1], -pos[2])
    x = F.measured_state(pos, vel, a, b, yaw, rate, center)
    assert x.shape == (yaw.size, 10)
    for i in range(yaw.size):
        one = F.attitude_to_state_scalar(float(a[i]), float(b[i]), float(yaw[i]), float(rate[i]), float(center[i]))
        assert all(_close(s_, v[i]) for s_, v in zip(one, (th, ph, psi, r), strict=True)), i
        xs = F.measured_state_scalar(
            tuple(float(c[i]) for c in pos),
            tuple(float(c[i]) for c in vel),  # type: ignore[arg-type]
            float(a[i]),
            float(b[i]),
            float(yaw[i]),
            float(rate[i]),
            float(center[i]),
        )
        assert xs.shape == (10,) and all(_close(float(s_), float(v)) for s_, v in zip(xs, x[i], strict=True)), i


def test_measured_state_layout_and_conventions() -> None:
    """Facing east (yaw_NED = pi/2), nose down 0.1 rad, yawing right 0.2 rad/s: theta = 0.1
    (accelerating east), psi = 0 (east), r = -0.2 (ENU); the position and velocity land in
    (x, xdot, ., y, ydot, ., z, zdot)."""
    x = F.measured_state_scalar((10.0, 20.0, 5.0), (-0.5, 1.0, 0.3), 0.0, -0.1, math.pi / 2, 0.2)
    np.testing.assert_allclose(x, [10.0, -0.5, 0.1, 20.0, 1.0, 0.0, 5.0, 0.3, 0.0, -0.2], atol=1e-15)
    # the tilt of the measurement is body_to_tilt at yaw_ENU = pi/2 - yaw_NED, and
    # tilt_to_body (the command side) inverts it
    a, b, yaw = _samples()
    th, ph, psi, _ = F.attitude_to_state(a, b, yaw, np.zeros_like(yaw), 1.0)
    t2, f2 = F.body_to_tilt(a, b, math.pi / 2 - yaw, G)
    np.testing.assert_allclose(th, t2, atol=1e-12)
    np.testing.assert_allclose(ph, f2, atol=1e-12)
    r2, p2 = F.tilt_to_body(th, ph, psi, G)
    np.testing.assert_allclose(r2, a, atol=1e-12)
    np.testing.assert_allclose(p2, b, atol=1e-12)
    assert np.all(psi >= 1.0 - math.pi) and np.all(psi < 1.0 + math.pi)


def test_heading_unwrapped_is_continuous() -> None:
    yaw_true = np.linspace(0.0, 6 * math.pi, 500)  # three turns clockwise
    psi = F.yaw_ned_to_enu_unwrapped(F.wrap_pi(yaw_true))
    np.testing.assert_allclose(psi, math.pi / 2 - yaw_true, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_quaternions_agree_with_scipy(roll: float, pitch: float, yaw: float) -> None:
    """An independent reference: scipy's intrinsic ZYX (yaw about NED down, then pitch,
    then roll), the rotation taking body FRD axes to NED."""
    ref = Rotation.from_euler("ZYX", [yaw, pitch, roll])
    ours = F.euler_to_quaternion(roll, pitch, yaw)
    assert _same_rotation(ours, ref.as_quat(scalar_first=True))
    q = tuple(float(v) for v in ref.as_quat(scalar_first=True))
    y_ref, p_ref, r_ref = ref.as_euler("ZYX")
    for r2, p2, y2 in (F.quaternion_to_euler(np.array(q)), F.quaternion_to_euler_scalar(q)):  # type: ignore[arg-type]
        assert p2 == pytest.approx(p_ref, abs=1e-9)
        if abs(abs(p_ref) - math.pi / 2) > 1e-4:  # away from gimbal lock roll and yaw are unique
            assert abs(F.wrap_pi(r2 - r_ref)) < 1e-9 and abs(F.wrap_pi(y2 - y_ref)) < 1e-9


@settings(max_examples=300, deadline=None)
@given(small, small, angles)
def test_tilt_agrees_with_scipy_rotation(roll: float, pitch: float, yaw_enu: float) -> None:
    """body_to_tilt is the first-order horizontal acceleration of thrust g along -z_FRD
    rotated into NED by scipy (theta = a_east / g, phi = -a_north / g)."""
    roll, pitch = 0.01 * roll, 0.01 * pitch
    R = Rotation.from_euler("ZYX", [F.yaw_enu_to_ned_scalar(yaw_enu), pitch, roll])
    a_n, a_e, _ = R.apply([0.0, 0.0, -G])
    for theta, phi in (F.body_to_tilt(roll, pitch, yaw_enu, G), F.body_to_tilt_scalar(roll, pitch, yaw_enu, G)):
        assert theta == pytest.approx(a_e / G, abs=2e-4)  # second order in 0.01 rad
        assert phi == pytest.approx(-a_n / G, abs=2e-4)


def test_simulator_rigid_body_tilt_is_the_same_convention() -> None:
    """gcs.sim.rigid_body (FLU pitch, roll; the sim layer cannot import gcs.mavlink) maps
    world tilts as tilt_to_body does: FLU pitch = -FRD pitch, FLU roll = FRD roll."""
    from gcs.sim.rigid_body import body_to_world_tilt, world_tilt_to_body

    a, b, psi = _samples()
    pitch_flu, roll_flu = world_tilt_to_body(a, b, psi)
    roll, pitch = F.tilt_to_body(a, b, psi, G)
    np.testing.assert_allclose(pitch_flu, -np.asarray(pitch), atol=1e-15)
    np.testing.assert_allclose(roll_flu, roll, atol=1e-15)
    th, ph = body_to_world_tilt(-np.asarray(pitch), np.asarray(roll), psi)
    np.testing.assert_allclose(th, a, atol=1e-15)
    np.testing.assert_allclose(ph, b, atol=1e-15)
