"""The paper's Figs. 7-8: with R_i = 1 for every drone the open loop diverges under the
inclination protection and converges without it.

"Without it" is expressed through the API: :meth:`InputBounds.unbounded` in the plan's
predictor and at the linear plant. The open loop is then the unclipped prediction
(10d-f) of a model that is the plant itself (the predictor steps the plant's own exact
zero-order-hold matrices), so it must give the unclipped closed loop's trajectory up to
floating-point rounding.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from gcs import metrics
from gcs.mission import load_mission
from gcs.planning import build_plan
from gcs.predictor import Predictor
from gcs.protection import InputBounds
from gcs.sim.runs import initial_states
from gcs.sim.simulate import simulate
from gcs.strategy import ClosedLoop, OpenLoop
from gcs.studies.paper import DIVERGED_M, unprotected_open_loop

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

PAPER = Path(__file__).resolve().parents[1] / "missions" / "paper.yaml"

STATE_TOL = 1e-9
"""Largest allowed |open - closed| over all states and ticks (m, m/s, rad). Both runs
step the same Ad, Bd; the predictor does so in the law's modal block coordinates, the
plant in the drones' own, so they differ by rounding only: measured 7e-13 over the
12,920 ticks of the paper's mission. 1e-9 leaves three orders of margin for other
BLAS builds while any real difference between predictor and plant (a wrong matrix, a
clipped input, a missing costate term) shows at the millimetre level or beyond."""


@pytest.fixture(scope="module")
def paper():
    m = load_mission(PAPER)
    assert np.all(m.team().R == 1.0), "the claim is about R_i = 1 for every drone"
    return m


def test_open_loop_without_protection_is_the_unclipped_closed_loop(paper) -> None:
    plan = build_plan(paper, strategy="open")
    free = InputBounds.unbounded(paper.n)
    plan_free = dataclasses.replace(plan, bounds=free, predictor=Predictor(plan.law, plan.plant, free))
    x0 = initial_states(paper, plan)
    t0 = paper.spec.controller.tatd_start_s

    opened = simulate(plan_free, OpenLoop(plan_free, knows_protection=False), x0)
    closed = simulate(plan_free, ClosedLoop(plan_free), x0)
    protected = simulate(plan, OpenLoop(plan, knows_protection=False), x0)

    # Without the protection nothing is clipped: the open loop's inputs leave the
    # pi/4 tilt bound at the start (drone 3 starts at 3 rad of pitch), so this is
    # a real test of the unclipped path and not of a run that never saturates.
    assert np.max(np.abs(opened.u[:, :, :2])) > np.pi / 4
    assert np.max(np.abs(opened.x - closed.x)) < STATE_TOL
    tatd_open = metrics.tatd(opened.x, opened.xd, opened.t, t0, "x")
    tatd_closed = metrics.tatd(closed.x, closed.xd, closed.t, t0, "x")
    assert tatd_open < 1e-2  # converges: millimetres, like the closed loop
    assert tatd_open == pytest.approx(tatd_closed, rel=1e-9)

    # The same open loop under the protection, with the paper's predictor, diverges.
    assert metrics.tatd(protected.x, protected.xd, protected.t, t0, "x") > DIVERGED_M

    # The results page's figure is this one.
    page = unprotected_open_loop(paper)
    assert page["open_unbounded_tatd_x_m"] == pytest.approx(tatd_open, rel=1e-12)
    assert page["max_state_difference"] < STATE_TOL
    assert page["open_protected_tatd_x_m"] > DIVERGED_M
