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
    converges to d, and the cancelled command puts the steady state back."""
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
    c = v.cancel_disturbance(u)
    np.testing.assert_allclose(c[:3] - u[:3], [-d[0] / m.g, d[1] / m.g, -m.mass * d[2]], rtol=2e-2)


@pytest.mark.slow
@pytest.mark.xdist_group("flights-2")
def test_wrong_hover_thrust_is_cancelled_in_flight(tmp_path):
    """Mocks that hover at thrust 0.55 while the mission says 0.5 sink below their slots
    (the law has no integral action); estimating and cancelling the disturbance brings
    them back."""
    from gcs.protection import ThrustMap

    base = short_mission(tmp_path, controller={"strategy": "closed"})
    heavy = {"thrust_map": ThrustMap(hover=0.55, slope=None, tilt_compensation=True)}
    tatd = {}
    for tau in (0.0, 1.0):
        s = fly_on_mocks(tmp_path, base, f"hover-{tau}", {"controller": {"disturbance_tau_s": tau}}, heavy)
        tatd[tau] = s["figures"]["tatd_3d_m"]
        dz = [v["disturbance_m_s2"][2] for v in s["vehicles"]]
    # the estimate: hovering at thrust T = 0.55 the mocks accelerate by (T/0.55 - 1) g = 0
    # where the station's model says (T/0.5 - 1) g: a residual of -0.98 m/s^2 in z
    assert all(-1.05 < z < -0.9 for z in dz), dz
    assert tatd[1.0] < 0.5 * tatd[0.0], tatd  # measured: 8.6-16 mm against 49 mm (loaded machine)
