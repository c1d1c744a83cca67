"""The plan check for a vehicle's dead time: the closed loop as the station flies it
(commands computed for the state predicted ``lead`` ticks ahead) on a vehicle whose
response comes ``delay`` ticks late, against a time-domain simulation of that loop."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from flights import ROOT

from gcs.errors import PlanError
from gcs.mission import load_mission
from gcs.model import VehicleModel
from gcs.planning import build_plan, delayed_loop_matrix

SITL = ROOT / "missions" / "sitl-arducopter.yaml"


def _axis(a_theta: float = 5.0, h: float = 0.02):
    from gcs.plant import DiscretePlant

    p = DiscretePlant.build([VehicleModel(a_theta=a_theta, mass=3.0)], h)
    return p.ad["x"][0], p.bd["x"][0]


def _simulate(ad, bd, adt, bdt, K, lead, delay, steps=600, seed=0):
    """The loop in the time domain: the vehicle applies each command ``delay`` ticks
    late, the station predicts ``lead`` ticks ahead through the commands it sent."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=ad.shape[0])
    sent = [np.zeros(bd.shape[1]) for _ in range(max(lead, delay) + 1)]  # sent[-j] = u_{k-j}
    norms = []
    for _ in range(steps):
        xh = x.copy()
        for j in range(lead, 0, -1):  # commands u_{k-lead} .. u_{k-1} act over the next lead ticks
            xh = ad @ xh + bd @ sent[-j]
        u = -K @ xh
        sent.append(u)
        x = adt @ x + bdt @ sent[-1 - delay]
        norms.append(np.linalg.norm(np.concatenate([x, *sent[-max(lead, delay, 1) :]])))
    return np.array(norms)


def test_exact_compensation_gives_the_delay_free_loop():
    ad, bd = _axis()
    K = np.array([[0.8, 1.1, 0.9]])
    M = delayed_loop_matrix(ad, bd, ad, bd, K, lead=7, delay=7)
    got = np.linalg.eigvals(M)
    # the other seven are a 7-fold zero (a Jordan block: computed as ~eps^(1/7) = 6e-3)
    big = np.sort(np.abs(got))[-3:]
    np.testing.assert_allclose(big, np.sort(np.abs(np.linalg.eigvals(ad - bd @ K))), rtol=1e-9)
    assert np.sort(np.abs(got))[-4] < 0.02


@pytest.mark.parametrize("lead,delay,slow", [(7, 7, 1.0), (7, 8, 1.0), (0, 7, 1.0), (7, 7, 0.6), (3, 0, 1.0)])
def test_spectral_radius_matches_the_time_domain_growth(lead, delay, slow):
    ad, bd = _axis()
    adt, bdt = _axis(5.0 * slow)
    K = np.array([[0.9, 1.3, 1.2]])
    rho = float(np.max(np.abs(np.linalg.eigvals(delayed_loop_matrix(ad, bd, adt, bdt, K, lead, delay)))))
    norms = _simulate(ad, bd, adt, bdt, K, lead, delay)
    rate = np.exp(np.log(norms[-1] / norms[-201]) / 200)
    assert rate == pytest.approx(rho, rel=2e-2)


def test_sitl_mission_refuses_an_aggressive_law_on_a_late_vehicle():
    """The SITL quad as identified from its excitation flight (35 ms of dead time, two
    ticks): R = 1 loses stability within the margin (one tick more delay, axis y:
    spectral radius 1.01), the shipped law passes."""
    base = load_mission(SITL)
    model = {"a_theta": 6.61, "a_phi": 7.39, "a_r": 4.37, "mass": 3.0, "delay_s": 0.035}
    with pytest.raises(PlanError, match="not robust to the vehicles' response"):
        build_plan(base.with_updates({"vehicle_defaults": {"model": model}, "team": {"R": [1] * 5}}))
    build_plan(base.with_updates({"vehicle_defaults": {"model": model}}))


@pytest.mark.slow
@pytest.mark.xdist_group("flights-3")
def test_dead_time_compensation_on_mocks_with_a_late_uplink(tmp_path):
    """The SITL mission's vehicles on mocks whose links are 140 ms late each way: with
    model.delay_s = 0.14 the station commands each drone for the state it will be in
    when the command arrives, and tracks far better than without (the downlink half is
    the delay-aware measurement's either way)."""
    from flights import fly_on_mocks, write_mission

    short = {
        "path": {"waypoints": [[0.0, 0.0, 1.8], [3.0, 0.0, 1.8]], "hold_s": 1.0},
        "failsafe": {"link_timeout_s": 3.0},
        # no disturbance cancellation, which the replay's re-run does not model
        "controller": {"strategy": "closed", "disturbance_tau_s": 0.0},
    }
    base = write_mission(tmp_path, short, "short.yaml", base=SITL)
    tatd = {
        delay: fly_on_mocks(
            tmp_path, base, f"late-{delay}", {"vehicle_defaults": {"model": {"delay_s": delay}}}, {"latency_ms": 140.0}
        )["figures"]["tatd_3d_m"]
        for delay in (0.14, 0.0)
    }
    assert tatd[0.14] < 0.1 * tatd[0.0], tatd  # measured: 9.1 mm against 0.41 m
    # the replay reads the station's tick records: the figures and, through the lead (the
    # laws ran 7 ticks ahead of the measurement), every command reproduced
    flight = tmp_path / "flight-late-0.14"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "gcs",
            "replay",
            str(flight / "flight.tlog"),
            "--rerun",
            "--out",
            str(tmp_path / "replay"),
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rep = json.loads((tmp_path / "replay" / "metrics.json").read_text())
    assert rep["identification"]["source"] == "station tick records"
    assert rep["figures"]["tatd_3d_m"] == pytest.approx(tatd[0.14], rel=1e-9)
    for v in rep["rerun"]["vehicles"]:
        assert v["reproduced_share"] == 1.0 and max(v["rms"].values()) < 1e-6, v
