"""The mock's physics and its event-driven advance, without sockets.

* :meth:`gcs.mock.plant.Plant.advance` (closed-form zero-order hold) against a fine
  fixed-step RK4 integration of the same linear model and against ``scipy`` ``expm``;
* the float frame helpers of :mod:`gcs.mock.vehicle` against :mod:`gcs.mavlink.frames`;
* :class:`gcs.mock.vehicle.MockAutopilot` advanced only at message times against the
  same flight stepped at the fixed physics rate (the old stepping).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.lq import zoh
from gcs.mavlink import frames
from gcs.mock import vehicle as mv
from gcs.mock.config import MockConfig
from gcs.mock.plant import Plant
from gcs.model import VehicleModel

MODELS = [VehicleModel(), VehicleModel(a_theta=7.0, a_phi=13.0, a_r=3.0, mass=0.05)]


def rk4_reference(
    model: VehicleModel, x0: np.ndarray, u: np.ndarray, T: float, accel: np.ndarray | None = None, h: float = 2e-4
) -> np.ndarray:
    """x' = A x + B u (+ a constant acceleration on the velocities) by classical RK4 at a
    fixed step of at most ``h`` s (local error (a h)^5 / 120 ~ 3e-16 for a = 13 1/s)."""
    A, B = model.matrices()
    c = B @ u
    if accel is not None:
        c = c.copy()
        c[[1, 4, 7]] += accel
    n = max(1, math.ceil(T / h))
    dt = T / n
    x = x0.copy()
    f = lambda s: A @ s + c  # noqa: E731
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("model", MODELS, ids=["crazyflie", "other"])
def test_closed_form_equals_expm(model: VehicleModel) -> None:
    """The closed-form transition is e^{A T} and its input integral, to rounding, for any T."""
    A, B = model.matrices()
    plant = Plant(model, 0.005)
    for T in (1e-9, 1e-6, 1e-3, 0.005, 0.0173, 0.02, 0.25, 1.0, 4.0):
        Ad, Bd = zoh(A, B, T)
        Ad2, Bd2 = plant.transition(T)
        np.testing.assert_allclose(Ad2, Ad, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Bd2, Bd, rtol=1e-12, atol=1e-14 * max(1.0, T * T / model.mass))


@pytest.mark.parametrize("model", MODELS, ids=["crazyflie", "other"])
def test_advance_against_fine_fixed_step_reference(model: VehicleModel) -> None:
    """One exact advance over T equals RK4 at 0.2 ms over the same T: 1e-9 in every state
    (m, m/s, rad, rad/s), with and without a held disturbance, for T from 1 ms to 2 s."""
    rng = np.random.default_rng(3)
    for T in (0.001, 0.005, 0.02, 0.137, 0.5, 2.0):
        for with_accel in (False, True):
            x0 = rng.normal(size=10) * [1, 0.5, 0.1, 1, 0.5, 0.1, 1, 0.5, 0.5, 0.5]
            x0[6] = 50.0  # airborne throughout: no ground contact
            u = rng.normal(size=4) * [0.2, 0.2, 0.02 * model.mass * 9.81, 0.5]
            accel = rng.normal(size=3) * 0.3 if with_accel else None
            plant = Plant(model, 0.005, x0)
            plant.advance(u, T, accel)
            ref = rk4_reference(model, x0, u, T, accel)
            np.testing.assert_allclose(plant.x, ref, rtol=0, atol=1e-9)


def test_advance_composes_and_step_is_one_dt() -> None:
    """Exactness means any split of a held-input interval gives the same state (1e-12),
    and step() is advance() over the nominal dt."""
    model = VehicleModel()
    x0 = np.array([1.0, 0.3, 0.05, -2.0, -0.1, 0.02, 5.0, 0.2, 0.3, -0.1])
    u = (0.1, -0.05, 0.003, 0.4)
    one = Plant(model, 0.005, x0)
    one.advance(u, 0.8)
    split = Plant(model, 0.005, x0)
    for T in (0.0005, 0.3, 0.0123, 0.2, 0.2872):
        split.advance(u, T)
    np.testing.assert_allclose(split.x, one.x, rtol=0, atol=1e-12)
    a, b = Plant(model, 0.005, x0), Plant(model, 0.005, x0)
    a.step(u)
    b.advance(u, 0.005)
    assert np.array_equal(a.x, b.x)


def test_resting_on_the_ground_is_exact_for_any_interval() -> None:
    """On the ground with idle thrust one long advance equals 400 steps of 5 ms: nothing slides."""
    model = VehicleModel()
    x0 = np.array([3.0, 0.0, 0.1, -1.0, 0.0, -0.05, 0.0, 0.0, 0.2, 0.3])
    idle = (0.2, -0.1, -0.5 * model.mass * model.g, 0.0)
    one, many = Plant(model, 0.005, x0), Plant(model, 0.005, x0)
    one.advance(idle, 2.0)
    for _ in range(400):
        many.step(idle)
    assert one.on_ground and many.on_ground
    np.testing.assert_allclose(one.x, many.x, rtol=0, atol=1e-12)
    assert one.x[0] == 3.0 and one.x[3] == -1.0 and one.x[6] == 0.0


# --- the autopilot: advanced at message times vs stepped at the physics rate -------------------

T0 = 100.0


def _script(on_grid: bool) -> list[tuple[float, str, object]]:
    """A whole flight: heartbeats, arm, takeoff, a jittered 50 Hz setpoint stream (attitude,
    thrust and a heading change), OFFBOARD, the stream stopping (offboard loss -> hold),
    land, disarm; and 50 Hz telemetry reads. ``on_grid``: every time on the 200 Hz grid."""
    rng = np.random.default_rng(1)
    ev: list[tuple[float, str, object]] = [(T0 + k + 0.0004, "hb", None) for k in range(31)]
    ev += [
        (T0 + 1.003, "arm", None),
        (T0 + 1.2037, "takeoff", None),
        (T0 + 8.5011, "offboard", None),
        (T0 + 21.0071, "land", None),
    ]
    t = T0 + 7.0
    while t < T0 + 18.0:
        s = t - T0
        w = 0.0 if s < 9 else 1.0
        roll, pitch = w * 0.05 * math.sin(1.3 * (s - 9)), w * 0.08 * math.sin(0.9 * (s - 9))
        q = np.asarray(frames.euler_to_quaternion(roll, pitch, 0.0 if s < 12 else 0.3), dtype=np.float32)
        ev.append((t, "sp", (tuple(float(v) for v in q), float(np.float32(0.5 + w * 0.03 * math.sin(0.7 * (s - 9)))))))
        t += 0.02 + rng.uniform(-0.004, 0.004)
    ev += [(T0 + k * 0.02 + 0.0013, "tel", None) for k in range(1500)]
    if on_grid:
        grid = T0 + 0.005 * np.arange(6400)
        ev = [(float(grid[np.searchsorted(grid, t)]), k, a) for t, k, a in ev]
    return sorted(ev, key=lambda e: e[0])


def _fly(script: list[tuple[float, str, object]], fixed_rate: bool) -> tuple[np.ndarray, list[str], np.ndarray]:
    ap = mv.MockAutopilot(MockConfig(sysid=1, home=(1.0, 2.0, 0.0), seed=0), T0)
    dt = ap.plant.dt
    k = 1
    times, states, modes = [], [], []
    for t, kind, arg in script:
        if fixed_rate:  # as the server's loop: one step per 1 / physics_hz
            while T0 + k * dt <= t:
                ap.step(T0 + k * dt)
                k += 1
        else:
            ap.advance(t)
        if kind == "hb":
            ap.gcs_heartbeat(t)
        elif kind == "arm":
            assert ap.arm_disarm(True, 0.0, t) == mv.ACCEPTED
        elif kind == "takeoff":
            assert ap.takeoff(math.nan, None, t) == mv.ACCEPTED
        elif kind == "sp":
            q, thrust = arg  # type: ignore[misc]
            ap.attitude_setpoint(7, q, thrust, t)
        elif kind == "offboard":
            assert ap.set_mode(1, 6, 0, t) == mv.ACCEPTED
        elif kind == "land":
            ap.land(t)
        else:  # a telemetry read: the state at the message time (fixed rate: since the last step)
            ap.advance(t)
            times.append(t)
            states.append(ap.plant.x.copy())
            modes.append(f"{ap.mode.name}/{ap.behaviour.value}/{ap.armed}")
    return np.array(times), modes, np.array(states)


def test_event_driven_flight_on_the_physics_grid_equals_fixed_rate_stepping() -> None:
    """Advancing only at the 50 Hz message times gives, when those times are on the 200 Hz
    grid, the fixed-rate flight to 1e-12 through every phase (same sub-steps, same inputs)."""
    script = _script(on_grid=True)
    _t, modes_a, xa = _fly(script, fixed_rate=True)
    _, modes_b, xb = _fly(script, fixed_rate=False)
    assert modes_a == modes_b
    assert {
        "AUTO.TAKEOFF/takeoff/True",
        "OFFBOARD/offboard/True",
        "AUTO.LOITER/hold/True",
        "AUTO.LAND/land/True",
    } <= set(modes_a)
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-12)


def test_event_driven_flight_off_the_grid_agrees_with_fixed_rate_stepping() -> None:
    """With arbitrary message times the two differ only by where the vehicle's own 200 Hz
    controllers sample (sub-steps start at the last message instead of on a fixed grid).
    Measured: 7e-7 m while the offboard setpoints fly it at a constant heading, 1e-4 m
    after a 0.3 rad heading step (the heading loop), 0.7 mm in the takeoff climb, 8 mm
    after the offboard loss at 1.2 m/s (the hold position is taken up to one sub-step
    apart), then land. Bounds: 5e-4 m / 2e-5 rad in offboard flight, 2 cm / 0.03 rad
    everywhere; the same mode at every read."""
    script = _script(on_grid=False)
    t, modes_a, xa = _fly(script, fixed_rate=True)
    _, modes_b, xb = _fly(script, fixed_rate=False)
    assert modes_a == modes_b
    d = np.abs(xb - xa)
    s = t - T0
    flying = (s >= 8.6) & (s < 18.0)
    assert d[flying][:, [0, 3, 6]].max() < 5e-4
    assert d[flying][:, [2, 5]].max() < 2e-5
    assert d[:, [0, 3, 6]].max() < 2e-2
    assert d[:, [2, 5, 8]].max() < 3e-2


def test_next_deadline_names_the_timers() -> None:
    ap = mv.MockAutopilot(MockConfig(sysid=1), T0)
    assert ap.next_deadline() == math.inf  # disarmed on the ground
    ap.gcs_heartbeat(T0 + 0.5)
    assert ap.arm_disarm(True, 0.0, T0 + 1.0) == mv.ACCEPTED
    assert ap.takeoff(math.nan, None, T0 + 1.0) == mv.ACCEPTED
    ap.advance(T0 + 2.0)
    assert ap.next_deadline() == pytest.approx(T0 + 0.5 + ap.cfg.gcs_loss_timeout_s)
    ap.advance(T0 + 6.0)  # no heartbeat for 5.5 s: data-link loss, lands
    assert ap.behaviour == mv.Behaviour.LAND


def test_enu_to_geodetic_equals_pymap3d() -> None:
    """The float conversion for GLOBAL_POSITION_INT agrees with pymap3d.enu2geodetic to
    1e-12 deg (0.1 um) and 1e-7 m within 5 km of several origins."""
    import pymap3d

    from gcs.mavlink.geodesy import EnuToGeodetic
    from gcs.mock.config import DEFAULT_ORIGIN

    rng = np.random.default_rng(7)
    for origin in (DEFAULT_ORIGIN, (-33.9, 151.2, 10.0), (0.05, -75.0, 2500.0), (78.2, 15.6, 0.0)):
        conv = EnuToGeodetic(*origin)
        for _ in range(300):
            e, n, u = rng.uniform(-5000, 5000), rng.uniform(-5000, 5000), rng.uniform(-50, 500)
            lat, lon, alt = conv(e, n, u)
            rlat, rlon, ralt = (float(v) for v in pymap3d.enu2geodetic(e, n, u, *origin))
            assert abs(lat - rlat) < 1e-12 and abs(lon - rlon) < 1e-12 and abs(alt - ralt) < 1e-7
