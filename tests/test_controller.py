"""The flight-time controller's semi-open switch: at once, or blended over a few ticks."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.station.controller import FlightController
from gcs.strategy import predict
from gcs.studies.scale import team_plan


@pytest.fixture(scope="module")
def plan():
    return team_plan(3, "chain", rate_hz=50.0, design="sampled", hold_s=0.5)


def _switched(plan, blend: int) -> tuple[FlightController, np.ndarray, int]:
    """A semi-open controller (Ts 1 s) that re-planned at tick 50 from a state 0.3 m off
    its prediction (the vehicle drifted from what the model said)."""
    ctl = FlightController(plan, "semi-open", 50, blend_ticks=blend)
    x0 = plan.ref[0].copy()
    ctl.start(x0)
    for k in range(40):
        ctl.command(k, x0)
    drifted = ctl.prediction.x[40 - ctl.prediction.k0].copy()
    drifted[:, 0] += 0.3
    ctl.replan(40, drifted, 50, lambda: 45)
    return ctl, drifted, 50


def test_switch_without_blend_takes_the_new_prediction_at_once(plan):
    ctl, _, k0 = _switched(plan, 0)
    old = ctl.prediction
    u = ctl.command(k0, plan.ref[k0])
    new = ctl.prediction
    assert new is not old and new.k0 == k0
    np.testing.assert_array_equal(u, new.command(k0))
    assert np.max(np.abs(new.command(k0) - old.command(k0))) > 1e-3  # the switch is a jump


def test_blended_switch_moves_linearly_from_old_to_new_commands(plan):
    B = 10
    ctl, _, k0 = _switched(plan, B)
    old = ctl.prediction
    got = np.array([ctl.command(k, plan.ref[k]) for k in range(k0, k0 + B + 3)])
    new = ctl.prediction
    for j, k in enumerate(range(k0, k0 + B + 3)):
        w = min((j + 1) / (B + 1), 1.0)
        want = (1 - w) * old.command(k) + w * new.command(k) if j < B else new.command(k)
        np.testing.assert_allclose(got[j], want, rtol=0, atol=1e-12)
    # steps between ticks are a fraction of the one-tick jump of the unblended switch
    jump = np.max(np.abs(new.command(k0) - old.command(k0)))
    assert np.max(np.abs(np.diff(got[: B + 1], axis=0))) < 0.25 * jump
    # every blended command is inside the protection's box (a convex combination of two inside it)
    lo, hi = plan.bounds.lower, plan.bounds.upper
    assert np.all(got >= lo - 1e-12) and np.all(got <= hi + 1e-12)


def test_blend_does_not_touch_the_closed_loop(plan):
    x = plan.ref[5] + 0.01
    a = FlightController(plan, "closed", 50, blend_ticks=10).command(5, x)
    np.testing.assert_array_equal(a, plan.command(5, x))


def test_first_prediction_is_not_blended(plan):
    ctl = FlightController(plan, "semi-open", 50, blend_ticks=10)
    x0 = plan.ref[0] + 0.05
    ctl.start(x0)
    np.testing.assert_array_equal(ctl.command(0, x0), predict(plan, 0, x0, 150).command(0))


def test_ahead_predicts_through_the_last_commands_exactly():
    """FleetVehicle.ahead: n ticks of exact ZOH, each under one of the last n commands
    (oldest first), checked against scipy's matrix exponential of the augmented system."""
    from collections import deque

    import scipy.linalg

    from gcs.model import VehicleModel
    from gcs.station.fleet import FleetVehicle, zoh_table

    m = VehicleModel(a_theta=5.2, a_phi=5.4, a_r=2.8, mass=3.0)
    v = FleetVehicle.__new__(FleetVehicle)  # the prediction needs only the model and the commands sent
    v.model, v.sent, v.disturbance = m, deque(maxlen=64), np.zeros(3)
    A, b = m.matrices()
    v._zoh = zoh_table(A, b)
    rng = np.random.default_rng(3)
    for i in range(20):
        v.sent.append((0.02 * i, rng.normal(size=4) * 0.1))
    now = 0.02 * 20  # this tick: the 20 commands went out one per tick before it
    x = rng.normal(size=10)
    M = np.zeros((14, 14))
    M[:10, :10], M[:10, 10:] = A, b
    E = scipy.linalg.expm(M * 0.02)
    want = x.copy()
    for _, u in list(v.sent)[-7:]:
        want = E[:10, :10] @ want + E[:10, 10:] @ u
    np.testing.assert_allclose(v.ahead(x, 7, 0.02, now), want, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(v.ahead(x, 0, 0.02, now), x)
    # the general advance through the send times (each acting 7 ticks after it left) agrees
    np.testing.assert_allclose(v.advance(x, now, now + 7 * 0.02, uplink_s=7 * 0.02), want, rtol=0, atol=1e-9)
    # a skipped tick: the general advance through the real send times gives the same
    # as the per-tick product over those times
    irregular = deque(list(v.sent)[:-3] + [(t + 0.02, u) for t, u in list(v.sent)[-3:]], maxlen=64)
    v.sent = irregular
    want = v.advance(x, now + 0.02, now + 0.02 + 7 * 0.02, uplink_s=7 * 0.02)
    np.testing.assert_allclose(v.ahead(x, 7, 0.02, now + 0.02), want, rtol=0, atol=1e-12)
    v.sent = deque(list(irregular), maxlen=64)
    # fewer commands than ticks: zero input before the first one
    v.sent.clear()
    v.sent.append((0.0, np.ones(4) * 0.1))
    want = E[:10, :10] @ (E[:10, :10] @ x)
    want = E[:10, :10] @ want + E[:10, 10:] @ (np.ones(4) * 0.1)
    np.testing.assert_allclose(v.ahead(x, 3, 0.02, 0.02), want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("strategy", ["closed", "open", "semi-open", "nash", "open-nash", "lqr"])
def test_the_strategy_table_decides_the_loop(plan, strategy):
    """gcs.mission.STRATEGIES is the one table: the station's controller, the offline
    strategy objects and the command line's choices all follow it."""
    from typing import get_args

    import click

    from gcs.cli.fly import fly
    from gcs.cli.sim import sim
    from gcs.mission import STRATEGIES, Strategy
    from gcs.planning import make_strategy

    assert tuple(STRATEGIES) == get_args(Strategy)
    kind = STRATEGIES[strategy]
    ctl = FlightController(plan, strategy, 50)
    assert ctl.strategy == kind.loop and ctl.open_loop == (kind.loop != "closed") == kind.open_loop
    assert make_strategy(plan, strategy, 1.0).name == kind.loop
    assert kind.game == ("pareto" if strategy in ("closed", "open", "semi-open") else strategy)
    for command in (fly, sim):
        (opt,) = [p for p in command.params if p.name == "strategy"]
        assert isinstance(opt.type, click.Choice) and list(opt.type.choices) == list(STRATEGIES)
