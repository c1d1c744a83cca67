"""Tests of the shipped mission files and of the mission schema's error messages."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.errors import MissionError
from gcs.mission import Mission, load_mission
from gcs.model import POSITION_STATES, VELOCITY_STATES
from gcs.path import CentralPath, desired_states

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PAPER = MISSIONS / "paper.yaml"
WAYPOINTS = MISSIONS / "waypoints.yaml"

MIN_ALTITUDE = 1.0
"""Lowest allowed desired altitude of any drone, m (docs/method.md §1)."""
MIN_SEPARATION = 1.5
"""Smallest allowed distance between two drones, m (docs/method.md §1)."""


def central_path(mission: Mission) -> CentralPath:
    p = mission.spec.path
    return CentralPath(np.array(p.waypoints, dtype=float), p.speed, p.r_min, p.hold_s)


def desired_team_positions(mission: Mission, dt: float = 0.05) -> np.ndarray:
    """(K, N, 3) desired positions, ENU m, every ``dt`` s over the whole mission."""
    path = central_path(mission)
    t = np.arange(0.0, path.duration + dt, dt)
    xd = desired_states(path, np.array(mission.spec.team.offsets), math.radians(mission.spec.path.heading_deg), t)
    return xd[:, :, list(POSITION_STATES)]


def min_altitude_and_separation(mission: Mission) -> tuple[float, float]:
    pos = desired_team_positions(mission)
    n = pos.shape[1]
    i, j = np.triu_indices(n, 1)
    gaps = np.linalg.norm(pos[:, i, :] - pos[:, j, :], axis=-1)
    return float(pos[:, :, 2].min()), float(gaps.min())


def raw(path: Path) -> dict:
    return yaml.safe_load(path.read_text(encoding="utf-8"))


def write(tmp: Path, data: Any, name: str = "mission.yaml") -> Path:
    f = tmp / name
    f.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return f


# --- the shipped missions -------------------------------------------------------------


def test_paper_mission_loads_with_the_papers_scenario() -> None:
    m = load_mission(PAPER)
    assert m.n == 5
    team = m.team()
    assert team.leader == 0
    np.testing.assert_allclose(team.alpha, 0.2)
    assert team.edges == ((0, 1), (0, 2), (1, 3), (2, 4))
    np.testing.assert_array_equal(m.initial_states()[2], [0, 3, 3, 4, -2, 0, 0, 3, 1, 1])
    assert central_path(m).length == pytest.approx(12.912, abs=1e-3)


def test_paper_mission_is_not_flyable() -> None:
    # The flyability check can fail: drone 5 of the paper flies below the ground.
    low, _ = min_altitude_and_separation(load_mission(PAPER))
    assert low < 0.0


def test_waypoints_mission_loads_with_the_requested_settings() -> None:
    m = load_mission(WAYPOINTS)
    s = m.spec
    assert m.n == 5
    assert [v.connection for v in m.vehicles()] == [f"udpin:0.0.0.0:{14540 + i}" for i in range(1, 6)]
    assert all(v.profile == "auto" for v in m.vehicles())
    team = m.team()
    assert team.leader == 0 and team.q == 5
    np.testing.assert_allclose(team.alpha, 0.2)
    np.testing.assert_array_equal(team.R, 1.0)
    assert team.edges == ((0, 1), (0, 2), (1, 3), (2, 4))
    assert s.team.weights == 5
    c = s.controller
    assert (c.strategy, c.Ts, c.command_rate_hz, c.design) == ("semi-open", 2.0, 50, "sampled")
    path = central_path(m)
    assert 8.0 <= path.length <= 10.0
    assert 40.0 <= path.duration <= 60.0


def test_waypoints_mission_is_flyable_along_the_whole_desired_path() -> None:
    low, gap = min_altitude_and_separation(load_mission(WAYPOINTS))
    assert low >= MIN_ALTITUDE, f"a drone's desired altitude drops to {low:.3f} m"
    assert gap >= MIN_SEPARATION, f"two drones come within {gap:.3f} m"


def test_waypoints_homes_on_the_ground_below_the_slots() -> None:
    m = load_mission(WAYPOINTS)
    homes = np.array([v.home for v in m.vehicles()], dtype=float)
    slots = np.array(m.spec.path.waypoints[0]) + np.array(m.spec.team.offsets)
    np.testing.assert_array_equal(homes[:, 2], 0.0)
    np.testing.assert_allclose(homes[:, :2], slots[:, :2], atol=1e-12)
    i, j = np.triu_indices(m.n, 1)
    assert np.linalg.norm(homes[i] - homes[j], axis=1).min() >= MIN_SEPARATION


def test_waypoints_initial_states_hover_near_the_slots() -> None:
    m = load_mission(WAYPOINTS)
    x0 = m.initial_states()
    slots = np.array(m.spec.path.waypoints[0]) + np.array(m.spec.team.offsets)
    err = x0[:, list(POSITION_STATES)] - slots
    assert np.abs(err).max() <= 0.1, "initial errors should be a few cm"
    assert np.abs(err).max() > 0.0, "the offline sim needs something to correct"
    np.testing.assert_array_equal(x0[:, list(VELOCITY_STATES)], 0.0)
    np.testing.assert_array_equal(x0[:, [2, 5, 9]], 0.0)  # level, no yaw rate
    assert np.abs(x0[:, 8]).max() <= 0.05  # heading near the path's (0)


# --- error messages -------------------------------------------------------------------


def _drop_alpha(d: dict) -> None:
    del d["team"]["alpha"]


def _q_text(d: dict) -> None:
    d["team"]["q"] = "five"


def _alpha_sum(d: dict) -> None:
    d["team"]["alpha"] = [0.2, 0.2, 0.2, 0.2, 0.3]


def _r_zero(d: dict) -> None:
    d["team"]["R"][2] = 0


def _r_negative(d: dict) -> None:
    d["team"]["R"][4] = -3.0


def _edge_to_nowhere(d: dict) -> None:
    d["team"]["edges"][1] = [1, 9]


def _speed_zero(d: dict) -> None:
    d["path"]["speed"] = 0


def _speed_nan(d: dict) -> None:
    d["path"]["speed"] = float("nan")


def _unknown_field(d: dict) -> None:
    d["path"]["speeed"] = 0.3


@pytest.mark.parametrize(
    ("mutate", "field", "detail"),
    [
        (_drop_alpha, "team.alpha", "Field required"),
        (_q_text, "team.q", "valid number"),
        (_alpha_sum, "team.alpha", "must sum to 1"),
        (_r_zero, "team.R[2]", "allowed: 0.0001 <= value <= 1e+09"),
        (_r_negative, "team.R[4]", "greater than or equal to 0.0001"),
        (_edge_to_nowhere, "team.edges[1]", "(1, 9) must join two different drones in 1..5"),
        (_speed_zero, "path.speed", "allowed: 0.01 <= value <= 20"),
        (_speed_nan, "path.speed", "finite number; allowed: 0.01 <= value <= 20"),
        (_unknown_field, "path.speeed", "Extra inputs are not permitted"),
    ],
)
def test_invalid_field_names_file_and_field(tmp_path: Path, mutate, field: str, detail: str) -> None:
    data = raw(WAYPOINTS)
    mutate(data)
    f = write(tmp_path, data, "broken.yaml")
    with pytest.raises(MissionError) as info:
        load_mission(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: invalid mission")
    line = next((ln for ln in msg.splitlines() if ln.strip().startswith(f"{field}:")), None)
    assert line is not None, f"no line for {field} in:\n{msg}"
    assert detail in line


def test_union_errors_are_one_line_without_pydantic_tags(tmp_path: Path) -> None:
    data = raw(WAYPOINTS)
    data["team"]["R"][2] = 0
    msg = str(pytest.raises(MissionError, load_mission, write(tmp_path, data)).value)
    assert "(1 problem)" in msg
    assert "constrained-float" not in msg
    assert msg.count("team.R[2]") == 1


def test_bad_yaml_file(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("name: x\nteam: [1, 2\npath: {", encoding="utf-8")
    with pytest.raises(MissionError, match=rf"^{f}: not valid YAML"):
        load_mission(f)


def test_yaml_that_is_not_a_mapping(tmp_path: Path) -> None:
    f = write(tmp_path, [1, 2, 3], "list.yaml")
    with pytest.raises(MissionError, match=rf"^{f}: a mission must be a YAML mapping"):
        load_mission(f)


def test_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "nowhere" / "mission.yaml"
    with pytest.raises(MissionError, match=rf"^{f}: cannot read mission file"):
        load_mission(f)


def test_non_utf8_file(tmp_path: Path) -> None:
    f = tmp_path / "latin1.yaml"
    f.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(MissionError, match=str(f)):
        load_mission(f)


def test_infinite_tatd_start_is_rejected(tmp_path: Path) -> None:
    data = raw(WAYPOINTS)
    data["controller"]["tatd_start_s"] = float("inf")
    with pytest.raises(MissionError, match="controller.tatd_start_s"):
        load_mission(write(tmp_path, data))


def test_with_updates_names_the_source_and_field() -> None:
    m = load_mission(WAYPOINTS)
    with pytest.raises(MissionError, match=rf"^{WAYPOINTS}: invalid mission(.|\n)*team\.leader"):
        m.with_updates({"team": {"leader": 9}})


# --- property: every invalid mutation is a MissionError --------------------------------

_UNBOUNDED = (("path", "waypoints"), ("team", "offsets"), ("initial_states",))
"""Fields with a wide range (coordinates within 10 km, offsets 1 km): only nan / inf are surely out of it."""


def _nodes(data: Any, at: tuple = ()) -> list[tuple[tuple, Any]]:
    """Every (location, value) below the root of a YAML tree."""
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        out.append((at + (k,), v))
        out.extend(_nodes(v, at + (k,)))
    return out


def _dotted(loc: tuple) -> str:
    return ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc).replace(".[", "[")


def _bad_values(loc: tuple, value: Any) -> st.SearchStrategy:
    """Values that no schema field at ``loc`` accepts in place of ``value``."""
    wrong_type = st.sampled_from(["not-a-number", {"unexpected": 1}, [["nested"]]])
    if isinstance(value, bool):
        return st.one_of(wrong_type, st.integers(min_value=2, max_value=10**6))
    if isinstance(value, int | float):
        unbounded = loc[:2] in _UNBOUNDED or loc[:1] in _UNBOUNDED or (loc[0] == "vehicles" and "home" in loc)
        out_of_range = st.sampled_from([math.nan, -math.inf])
        if not unbounded:  # every bounded number of the schema has a lower bound above -1e6
            out_of_range = st.one_of(out_of_range, st.floats(min_value=-1e12, max_value=-1e6))
        return st.one_of(wrong_type, out_of_range)
    if isinstance(value, str):
        return st.one_of(st.integers(min_value=2, max_value=10**6), st.just({"unexpected": 1}), st.just([1.5]))
    return st.sampled_from(["not-a-mapping-or-list", 2.5])  # a whole section or list


_VALID = raw(WAYPOINTS)
_NODES = _nodes(_VALID)


@st.composite
def _mutations(draw: st.DrawFn) -> tuple[tuple, Any, dict]:
    loc, value = draw(st.sampled_from(_NODES))
    bad = draw(_bad_values(loc, value))
    data = copy.deepcopy(_VALID)
    node = data
    for part in loc[:-1]:
        node = node[part]
    node[loc[-1]] = bad
    return loc, bad, data


@pytest.mark.slow
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_mutations())
def test_random_invalid_mutation_gives_mission_error(tmp_path: Path, mutation: tuple[tuple, Any, dict]) -> None:
    loc, bad, data = mutation
    f = write(tmp_path, data, "mutated.yaml")
    try:
        load_mission(f)
    except MissionError as err:
        msg = str(err)
    else:
        pytest.fail(f"{_dotted(loc)} = {bad!r} was accepted")
    assert msg.startswith(f"{f}: ")
    assert _dotted(loc) in msg, f"message does not name {_dotted(loc)}:\n{msg}"
