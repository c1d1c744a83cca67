"""A plan refused because one axis's sampled loop is unstable: the refusal names that
axis, and a study still records the x-only figure of the stable x axis.

The paper's mission with the leader's Pareto weight at 0.9 (Fig. 6) is refused at
200 Hz with the continuous design because of the z axis: the followers' weight 0.025
makes their altitude gains, which scale with 1 / (alpha_i m^2), too fast for the
sampling. The mass enters the model on the z axis only (zdot' = dF_d / m), so the same
mission with a 1 kg vehicle has a stable z axis and exactly the same x axis: its
x-only TATD is an independent value for the figure the study computes for the
refused plan.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.errors import PlanError
from gcs.mission import load_mission
from gcs.planning import UnstableLoopError, build_plan
from gcs.sim.runs import run_mission
from gcs.studies.paper import alpha_study, evaluate_point, leader_alpha

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

PAPER = Path(__file__).resolve().parents[1] / "missions" / "paper.yaml"


@pytest.fixture(scope="module")
def refused():
    m = load_mission(PAPER)
    return m.with_updates({"team": {"alpha": leader_alpha(0.9, m.n, m.spec.team.leader)}})


def test_refusal_names_the_unstable_axis(refused) -> None:
    with pytest.raises(UnstableLoopError) as info:
        build_plan(refused)
    err = info.value
    assert isinstance(err, PlanError)  # what the station and `gcs sim` catch
    assert err.unstable_axes == ("z",)
    assert err.rho["z"] >= 1.0 > max(err.rho[a] for a in ("x", "y", "heading"))
    assert "on axis z" in str(err)
    # limited to x, the same plan is accepted (analysis only)
    assert build_plan(refused, check_axes=("x",)).n_ticks > 0


def test_study_records_the_x_axis_of_a_plan_refused_for_z(refused) -> None:
    base = load_mission(PAPER)
    study = alpha_study(base, (0.9,), sampled_series=False)
    point = next(p for p in study.points if p.key == "alpha=0.9/formation+path")
    (rec,) = evaluate_point((base, point))
    assert rec["status"] == "plan-error" and rec["unstable_axes"] == "z"
    assert rec["tatd_x_m"] != rec["tatd_x_m"]  # NaN: the refused run's own figures stay empty

    heavy = refused.with_updates({"vehicle_defaults": {"model": {"mass": 1.0}}})
    x_only = run_mission(heavy, "closed").figures["tatd_x_m"]  # plans and flies: z stable
    assert 0 < rec["tatd_x_alone_m"] < 0.1
    assert rec["tatd_x_alone_m"] == pytest.approx(x_only, rel=1e-12)
