"""Strategies, protection, simulator and metrics on the real paper scenario and on
hand-computed cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs.metrics import formation_errors, player_costs, tatd
from gcs.mission import load_mission
from gcs.planning import build_plan
from gcs.protection import InputBounds, ProtectionLimits, ThrustMap
from gcs.sim.rigid_body import RigidBodyTeam, body_to_world_tilt, world_tilt_to_body
from gcs.sim.simulate import simulate
from gcs.strategy import ClosedLoop, OpenLoop, SemiOpenLoop

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_mission():
    """The paper's team on a short 3-waypoint path, sampled design at 50 Hz."""
    m = load_mission(ROOT / "missions" / "paper.yaml")
    return m.with_updates(
        {
            "path": {"waypoints": [[0, 0, 1], [1.5, 0, 1], [1.5, 1.5, 2]], "hold_s": 1.0},
            "controller": {"design": "sampled", "command_rate_hz": 50},
        }
    )


@pytest.fixture(scope="module")
def short_plan(short_mission):
    return build_plan(short_mission)


def test_semi_open_with_one_tick_period_is_closed_loop(short_mission, short_plan):
    x0 = short_mission.initial_states()
    a = simulate(short_plan, ClosedLoop(short_plan), x0)
    b = simulate(short_plan, SemiOpenLoop(short_plan, period_ticks=1, knows_protection=False), x0)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
    assert len(b.replans) == short_plan.n_ticks


def test_semi_open_beyond_mission_is_open_loop(short_mission, short_plan):
    x0 = short_mission.initial_states()
    a = simulate(short_plan, OpenLoop(short_plan, knows_protection=False), x0)
    b = simulate(short_plan, SemiOpenLoop(short_plan, period_ticks=10 * short_plan.n_ticks, knows_protection=False), x0)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-12)
    assert b.replans == [0]


def test_unaware_predictor_diverges_from_closed_loop_when_protection_acts(short_mission, short_plan):
    """Drone 3 starts pitched 3 rad: the protection clips, and only the aware predictor knows."""
    x0 = short_mission.initial_states()
    closed = simulate(short_plan, ClosedLoop(short_plan), x0)
    aware = simulate(short_plan, OpenLoop(short_plan, knows_protection=True), x0)
    unaware = simulate(short_plan, OpenLoop(short_plan, knows_protection=False), x0)
    assert closed.saturated.any()
    t = closed.t
    # exact model, aware predictor: the prediction is the trajectory
    assert abs(tatd(aware.x, aware.xd, t, 2.0) - tatd(closed.x, closed.xd, t, 2.0)) < 1e-9
    assert tatd(unaware.x, unaware.xd, t, 2.0) > 2 * tatd(closed.x, closed.xd, t, 2.0)


def test_every_applied_input_is_protected(short_mission, short_plan):
    x0 = short_mission.initial_states() * 3  # violent start: lots of clipping
    r = simulate(short_plan, ClosedLoop(short_plan), x0)
    lo, hi = short_plan.bounds.lower, short_plan.bounds.upper
    assert np.all(r.u >= lo - 1e-15) and np.all(r.u <= hi + 1e-15)
    assert r.saturated.any()


def test_protection_clips_and_sanitizes():
    b = InputBounds.from_limits([ProtectionLimits()], [ThrustMap(hover=0.5)], [0.027], 9.81)
    u = np.array([[2.0, -2.0, np.nan, 100.0]])
    c = b.clip(u)
    np.testing.assert_allclose(c, [[np.pi / 4, -np.pi / 4, 0.0, 2 * np.pi]])
    # thrust range from the linear thrust map: T in [0, 1] <-> dF in [-m g, m g]
    np.testing.assert_allclose([b.lower[0, 2], b.upper[0, 2]], [-0.027 * 9.81, 0.027 * 9.81])


def test_tatd_hand_computed():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    x = np.zeros((4, 2, 10))
    xd = np.zeros((4, 2, 10))
    x[:, 0, 0] = [9, 1, 2, 0]  # drone 1 x error
    x[:, 1, 3] = [9, 0, 0, 2]  # drone 2 y error
    # from t = 1: squared errors drone1: 1, 4, 0 ; drone2: 0, 0, 4 -> mean 9/6
    assert tatd(x, xd, t, 1.0) == pytest.approx(np.sqrt(9 / 6))
    assert tatd(x, xd, t, 1.0, axes="x") == pytest.approx(np.sqrt(5 / 6))


def test_formation_error_and_player_cost_hand_computed(team):
    x = np.zeros((2, 5, 10))
    xd = np.zeros((2, 5, 10))
    x[:, 1, 0] = 1.0  # drone 2 off by 1 m in x
    fe = formation_errors(x, xd, team)
    np.testing.assert_allclose(fe[0], [1.0, 0.0, 1.0, 0.0])  # edges (1,2) and (2,4)
    u = np.zeros((1, 5, 4))
    J = player_costs(x, xd, u, 1.0, team)
    # drone 2 weights edges (1,2),(2,4) with 5 each: e^T Q_2 e = 5 + 5 = 10; integral (trapezoid, 1 s) 10, terminal 10
    assert J[1] == pytest.approx(20.0)
    assert J[4] == pytest.approx(0.0)  # drone 5 touches neither edge


def test_tilt_mapping_round_trip():
    rng = np.random.default_rng(0)
    th, ph, psi = rng.normal(size=(3, 50))
    p, r = world_tilt_to_body(th, ph, psi)
    th2, ph2 = body_to_world_tilt(p, r, psi)
    np.testing.assert_allclose([th2, ph2], [th, ph], atol=1e-12)
    # facing east (psi = 0) body and world tilt coincide
    np.testing.assert_allclose(world_tilt_to_body(np.array([0.1]), np.array([0.2]), np.array([0.0])), [[0.1], [0.2]])


def test_nonlinear_plant_agrees_with_linear_for_small_inputs(short_plan, models):
    """Horizontal motion agrees to second order in the tilt; vertically the rigid body
    loses g (1 - cos(pitch) cos(roll)) of lift, which the linear model ignores."""
    x0 = np.zeros((5, 10))
    body = RigidBodyTeam(models, x0)
    x_lin = x0.copy()
    u = np.tile([0.01, -0.01, 0.0, 0.0], (5, 1))  # fixed heading, hover thrust
    n = 50
    for _ in range(n):
        body.step(u, short_plan.h)
        x_lin = short_plan.plant.step(x_lin, u)
    xb = body.state()
    horiz = [0, 1, 2, 3, 4, 5]
    assert np.max(np.abs(xb[:, horiz] - x_lin[:, horiz])) < 1e-3 * np.max(np.abs(x_lin[:, horiz]))
    assert np.all(x_lin[:, 7] == 0)
    # lift loss: zdot ~ -g * int (1 - cos th cos ph) dt, th and ph rising to 0.01 rad
    th = x_lin[:, 2][0]
    assert xb[0, 7] < 0
    assert abs(xb[0, 7]) < 9.81 * th**2 * n * short_plan.h


@pytest.mark.parametrize("knows", [True, False])
@pytest.mark.parametrize("k0", [0, 37, 64])
def test_block_predictor_equals_tick_stepping(short_mission, short_plan, knows, k0):
    """The precomputed block transitions give the same prediction as stepping, clipping included."""
    import dataclasses

    from gcs.strategy import predict

    assert short_plan.predictor is not None
    stepped = dataclasses.replace(short_plan, predictor=None)
    x0 = short_mission.initial_states() * 2  # hard start: the protection clips
    n = short_plan.n_ticks - k0 + 5  # runs past the horizon too
    a = predict(short_plan, k0, x0, n, knows)
    b = predict(stepped, k0, x0, n, knows)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9 * np.abs(b.x).max())
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9 * np.abs(b.u).max())
    lo, hi = short_plan.bounds.lower, short_plan.bounds.upper
    assert np.any(np.isclose(b.u, lo) | np.isclose(b.u, hi))  # the clipping path was exercised


@pytest.mark.parametrize("knows", [True, False])
def test_block_predictor_equals_tick_stepping_across_steady_and_transient(knows):
    """A long mission with unequal R (modal basis): predictions that start in the steady
    region, clip, cross into the terminal transient and run past the horizon."""
    import dataclasses

    from gcs.modal import ModalBasis
    from gcs.strategy import predict

    m = load_mission(ROOT / "missions" / "waypoints.yaml")
    m = m.with_updates({"team": {"R": [1.0, 2.0, 4.0, 1.5, 3.0]}})
    plan = build_plan(m)
    law_x = plan.law.laws["x"]
    assert isinstance(law_x.basis, ModalBasis) and 300 < law_x.k_steady < plan.n_ticks - 300
    stepped = dataclasses.replace(plan, predictor=None)
    rng = np.random.default_rng(3)
    for k0 in (0, 41, law_x.k_steady - 200):
        x0 = plan.ref[k0] + rng.normal(scale=0.5, size=plan.ref[k0].shape)
        x0[:, [2, 5]] += 1.0  # pitched and rolled: the protection clips at the start
        n = plan.n_ticks - k0 + 7
        a = predict(plan, k0, x0, n, knows)
        b = predict(stepped, k0, x0, n, knows)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9 * np.abs(b.x).max())
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9 * np.abs(b.u).max())
        assert np.any(np.isclose(b.u, plan.bounds.lower) | np.isclose(b.u, plan.bounds.upper))
