"""Offset-free flight: each vehicle's constant acceleration disturbance (trim, an
attitude bias, a wrong hover thrust) estimated from the model's residual and cancelled
(``controller.disturbance_tau_s``)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from flights import fly_on_mocks, short_mission

from gcs.model import VehicleModel
from gcs.station.fleet import FleetVehicle, zoh_table


def test_estimate_converges_to_a_constant_disturbance():
    """The exact model flown with a constant disturbance d (ENU m/s^2): the estimate
    converges to d, and the equilibrium's input cancels it."""
    m = VehicleModel()
    v = FleetVehicle.__new__(FleetVehicle)
    v.model, v.sent, v.delay_s = m, deque(maxlen=64), 0.0
    v.disturbance, v._dist_prev = np.zeros(3), None
    A, b = m.matrices()
    h = 0.02
    phi, gam = zoh_table(A, b).get(int(round(h / 0.0005)))
    d = np.array([0.03, -0.02, 0.05])
    # the disturbance enters the velocities: x' = A x + b u + E d
    E = np.zeros((10, 3))
    E[1, 0], E[4, 1], E[7, 2] = 1.0, 1.0, 1.0
    M = np.zeros((13, 13))
    M[:10, :10], M[:10, 10:] = A, E
    import scipy.linalg

    Phi_d = scipy.linalg.expm(M * h)[:10, 10:]
    x = np.zeros(10)
    u = np.array([0.01, -0.02, 0.003, 0.0])
    t = 0.0
    for _ in range(1500):
        v.estimate_disturbance(x, t, 2.0)
        v.sent.append((t, u))
        x = phi @ x + gam @ u + Phi_d @ d
        t += h
    np.testing.assert_allclose(v.disturbance, d, rtol=2e-2)
    _, u_eq = v.equilibrium()
    np.testing.assert_allclose(u_eq[:3], [-d[0] / m.g, d[1] / m.g, -m.mass * d[2]], rtol=2e-2)


def test_equilibrium_balances_the_disturbance():
    """x* and u* of FleetVehicle.equilibrium are a steady state of the disturbed model,
    A x* + b u* + E d = 0, and drift(T) is the disturbance's exact effect over T s."""
    import scipy.linalg

    m = VehicleModel()
    v = FleetVehicle.__new__(FleetVehicle)
    v.model, v.disturbance = m, np.array([0.07, -0.04, 0.3])
    A, b = m.matrices()
    E = np.zeros((10, 3))
    E[1, 0], E[4, 1], E[7, 2] = 1.0, 1.0, 1.0
    x_eq, u_eq = v.equilibrium()
    np.testing.assert_allclose(A @ x_eq + b @ u_eq + E @ v.disturbance, 0.0, atol=1e-12)
    assert x_eq[2] != 0 and x_eq[5] != 0  # the tilts that hold the vehicle against d
    T = 0.37
    M = np.zeros((13, 13))
    M[:10, :10], M[:10, 10:] = A, E
    np.testing.assert_allclose(v.drift(T), scipy.linalg.expm(M * T)[:10, 10:] @ v.disturbance, atol=1e-12)


@pytest.mark.slow
@pytest.mark.xdist_group("flights-2")
def test_constant_disturbances_are_cancelled_in_flight(tmp_path):
    """Mocks that hover at thrust 0.55 while the mission says 0.5, in a steady wind
    (0.1 m/s^2 east, -0.08 north), and report their velocity 16 mm/s too low east and
    12 mm/s too high north (as ArduCopter SITL does), fly off their slots (the law has no
    integral action). Estimating the disturbance and flying the law about the disturbed
    equilibrium, and removing the velocity's bias, brings them back. (Cancelling the
    disturbance at the input alone left half the offset: the law's tilt feedback pulled
    against the tilt that balances the wind.)"""
    from gcs.protection import ThrustMap

    base = short_mission(tmp_path, controller={"strategy": "closed"})
    vehicles = {"thrust_map": ThrustMap(hover=0.55, slope=None, tilt_compensation=True), "wind_east": 0.1}
    vehicles.update(wind_north=-0.08, velocity_bias_east=-0.016, velocity_bias_north=0.012)
    tatd, offset = {}, {}
    for tau in (0.0, 1.0):
        name = f"disturbed-{tau}"
        ctl = {"disturbance_tau_s": tau, "velocity_bias_tau_s": 2 * tau}
        s = fly_on_mocks(tmp_path, base, name, {"controller": ctl}, vehicles)
        tatd[tau] = s["figures"]["tatd_3d_m"]
        d = [v["disturbance_m_s2"] for v in s["vehicles"]]
        bias = [v["velocity_bias_m_s"] for v in s["vehicles"]]
        rec = np.load(tmp_path / f"flight-{name}" / "flight.npz")
        late = rec["t"] > 6.0  # the estimate has settled (tau 1 s)
        err = (rec["x"] - rec["ref"])[late]
        offset[tau] = np.abs(np.nanmean(err[:, :, [0, 3, 6]], axis=0)).max()  # worst vehicle and axis, m
    # the estimate: hovering at thrust T = 0.55 the mocks accelerate by (T/0.55 - 1) g = 0
    # where the station's model says (T/0.5 - 1) g: a residual of -0.98 m/s^2 in z
    assert all(-1.05 < z < -0.9 for _, _, z in d), d
    assert all(0.09 < e < 0.11 and -0.09 < n < -0.07 for e, n, _ in d), d
    # the reported velocity's bias, found from the reported positions' change
    np.testing.assert_allclose(bias, [[-0.016, 0.012, 0.0]] * len(bias), atol=2e-3)
    # measured: mean offsets 0.2 mm against 50 mm (z) and 25 mm (x)
    assert tatd[1.0] < 0.3 * tatd[0.0], tatd
    assert offset[1.0] < 2e-3 < 0.1 * offset[0.0], offset
