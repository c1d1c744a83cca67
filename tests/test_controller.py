"""The flight-time controller's semi-open switch: at once, or blended over a few ticks."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.scale import team_plan
from gcs.station.controller import FlightController
from gcs.strategy import predict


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
    assert np.max(np.abs(np.diff(got[:B + 1], axis=0))) < 0.25 * jump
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
