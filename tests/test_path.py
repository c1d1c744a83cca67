"""Tests of the path manager (docs/method.md §5): fillet geometry, constant speed, continuity,
the shrink rule, degenerate waypoints and the formation's desired states."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.errors import PathError, ShapeError
from gcs.model import POSITION_STATES, VELOCITY_STATES
from gcs.path import CentralPath, desired_states

PAPER = Path(__file__).resolve().parents[1] / "missions" / "paper.yaml"


def paper_path_settings() -> dict:
    return yaml.safe_load(PAPER.read_text(encoding="utf-8"))["path"]


def paper_path() -> CentralPath:
    p = paper_path_settings()
    return CentralPath(np.array(p["waypoints"], dtype=float), p["speed"], p["r_min"], p["hold_s"])


def spatial_path() -> CentralPath:
    """A 3-D path with turns in tilted planes and a sharp (150 deg) turn."""
    wps = [[0, 0, 1], [2, 0, 1.5], [2.5, 2, 2.5], [0.5, 0.8, 2.0], [0.6, 3, 1], [3, 3, 3]]
    return CentralPath(np.array(wps, dtype=float), speed=0.7, r_min=0.4, hold_s=2.0)


PATHS = {"paper": paper_path, "spatial": spatial_path}


def arc_times(path: CentralPath) -> list[tuple[float, float]]:
    """(start, end) times of each fillet, from its midpoint time, radius and angle."""
    out = []
    for turn in path.turns():
        half = 0.5 * turn.radius * turn.angle / path.speed
        out.append((turn.t_mid - half, turn.t_mid + half))
    return out


def distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    lam = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + lam * ab)))


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


# --- geometry -------------------------------------------------------------------------


@pytest.mark.parametrize("name", PATHS)
def test_fillets_are_tangent_to_both_segments(name: str) -> None:
    path = PATHS[name]()
    wps = path.waypoints
    # Every interior waypoint of these paths turns, so fillet k belongs to waypoint k + 1.
    assert len(path.turns()) == len(wps) - 2
    for k, (t0, t1) in enumerate(arc_times(path)):
        a, w, b = wps[k], wps[k + 1], wps[k + 2]
        pos, vel = path.sample(np.array([t0, t1]))
        assert distance_to_segment(pos[0], a, w) < 1e-9, "arc starts off the incoming segment"
        assert distance_to_segment(pos[1], w, b) < 1e-9, "arc ends off the outgoing segment"
        np.testing.assert_allclose(vel[0], path.speed * unit(w - a), atol=1e-9)
        np.testing.assert_allclose(vel[1], path.speed * unit(b - w), atol=1e-9)
        # The tangent points are equidistant from the waypoint: d = r tan(dsigma/2).
        turn = path.turns()[k]
        d = turn.radius * math.tan(turn.angle / 2)
        assert np.linalg.norm(pos[0] - w) == pytest.approx(d, abs=1e-9)
        assert np.linalg.norm(pos[1] - w) == pytest.approx(d, abs=1e-9)


@pytest.mark.parametrize("name", PATHS)
def test_position_and_tangent_continuous_at_every_join(name: str) -> None:
    path = PATHS[name]()
    knots = path.knot_times[1:-1]
    assert len(knots) >= 2 * len(path.turns())
    eps = 1e-9
    p_before, v_before = path.sample(knots - eps)
    p_after, v_after = path.sample(knots + eps)
    assert np.max(np.linalg.norm(p_after - p_before, axis=1)) < 1e-8
    assert np.max(np.linalg.norm(v_after - v_before, axis=1)) < 1e-6


def test_arc_radius_is_r_min_where_there_is_room() -> None:
    path = paper_path()
    r_min = paper_path_settings()["r_min"]
    turns = path.turns()
    assert len(turns) == 8
    for turn in turns:
        assert turn.radius == pytest.approx(r_min, rel=1e-12)
        # Curvature from a finite difference of the velocity: |dv/dt| = v^2 / r.
        h = 1e-4
        _, v = path.sample(np.array([turn.t_mid - h, turn.t_mid + h]))
        a_fd = np.linalg.norm(v[1] - v[0]) / (2 * h)
        assert path.speed**2 / a_fd == pytest.approx(r_min, rel=1e-6)


def test_centripetal_acceleration_on_arcs_zero_on_lines() -> None:
    path = spatial_path()
    arcs = arc_times(path)
    t = np.linspace(0.0, path.travel_time, 5001)
    acc = path.acceleration(t)
    _, vel = path.sample(t)
    on_arc = np.zeros(t.shape, dtype=bool)
    expected = np.zeros(t.shape)
    for (t0, t1), turn in zip(arcs, path.turns(), strict=True):
        inside = (t > t0 + 1e-9) & (t < t1 - 1e-9)
        on_arc |= inside
        expected[inside] = path.speed**2 / turn.radius
    np.testing.assert_allclose(np.linalg.norm(acc[on_arc], axis=1), expected[on_arc], rtol=1e-12)
    assert np.max(np.abs(np.sum(acc * vel, axis=1))) < 1e-12, "acceleration must be normal to velocity"
    lines = (t > 1e-9) & (t < path.travel_time - 1e-9)
    for t0, t1 in arcs:
        lines &= (t < t0 - 1e-9) | (t > t1 + 1e-9)
    assert np.any(lines)
    assert np.max(np.abs(acc[lines])) == 0.0
    # Acceleration equals the finite-difference derivative of the velocity inside arcs.
    h = 1e-5
    ta = t[on_arc]
    _, vp = path.sample(ta + h)
    _, vm = path.sample(ta - h)
    inner = np.ones(ta.shape, dtype=bool)
    for t0, t1 in arcs:
        inner &= ~((np.abs(ta - t0) < 2 * h) | (np.abs(ta - t1) < 2 * h))
    np.testing.assert_allclose(((vp - vm) / (2 * h))[inner], acc[on_arc][inner], atol=1e-6)


# --- timing ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", PATHS)
def test_constant_speed_along_arc_length(name: str) -> None:
    path = PATHS[name]()
    t = np.linspace(0.0, path.travel_time, 200_001)
    pos, vel = path.sample(t)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), path.speed, rtol=1e-12)
    # Arc length of the sampled positions (chords) against time * speed.
    travelled = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))))
    assert np.max(np.abs(travelled - path.speed * t)) < 1e-6
    assert travelled[-1] == pytest.approx(path.length, abs=1e-6)


@pytest.mark.parametrize("name", PATHS)
def test_positions_continuous_under_dense_sampling(name: str) -> None:
    path = PATHS[name]()
    t = np.linspace(-1.0, path.duration + 1.0, 300_001)
    dt = t[1] - t[0]
    pos, _ = path.sample(t)
    jumps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    # A chord is never longer than its arc: any gap in the path would exceed this.
    assert np.max(jumps) <= path.speed * dt * (1 + 1e-9)


@pytest.mark.parametrize("name", PATHS)
def test_velocity_is_derivative_of_position(name: str) -> None:
    path = PATHS[name]()
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(1e-3, path.travel_time - 1e-3, 20_000))
    h = 1e-5
    p_plus, _ = path.sample(t + h)
    p_minus, _ = path.sample(t - h)
    _, vel = path.sample(t)
    fd = (p_plus - p_minus) / (2 * h)
    # Away from the joins the central difference is O(h^2) accurate; across a join
    # (where the acceleration jumps) it is off by at most h * |acceleration|.
    near_join = np.min(np.abs(t[:, None] - path.knot_times[None, :]), axis=1) < h
    a_max = max(path.speed**2 / turn.radius for turn in path.turns())
    np.testing.assert_allclose(fd[~near_join], vel[~near_join], atol=1e-8)
    np.testing.assert_allclose(fd[near_join], vel[near_join], atol=h * a_max)


def test_clamped_before_start_and_held_after_end() -> None:
    path = spatial_path()
    assert path.duration == pytest.approx(path.length / path.speed + 2.0, rel=1e-15)
    t = np.array([-5.0, -1e-9, path.travel_time + 1e-9, path.travel_time + 1.0, path.duration, 1e6])
    pos, vel = path.sample(t)
    np.testing.assert_array_equal(pos[:2], np.tile(path.waypoints[0], (2, 1)))
    np.testing.assert_array_equal(pos[2:], np.tile(path.waypoints[-1], (4, 1)))
    np.testing.assert_array_equal(vel, np.zeros_like(vel))
    np.testing.assert_array_equal(path.acceleration(t), np.zeros_like(vel))
    # At t = 0 the path starts moving along the first segment.
    p0, v0 = path.sample(np.array([0.0]))
    np.testing.assert_allclose(p0[0], path.waypoints[0], atol=1e-15)
    np.testing.assert_allclose(v0[0], path.speed * unit(path.waypoints[1] - path.waypoints[0]), atol=1e-12)
    # The end of travel reaches the last waypoint.
    p_end, _ = path.sample(np.array([path.travel_time]))
    np.testing.assert_allclose(p_end[0], path.waypoints[-1], atol=1e-12)


def test_sampling_100k_times_is_fast() -> None:
    path = paper_path()
    t = np.linspace(-1.0, path.duration + 1.0, 100_000)
    path.sample(t)
    start = time.perf_counter()
    pos, vel = path.sample(t)
    elapsed = time.perf_counter() - start
    assert pos.shape == vel.shape == (100_000, 3)
    assert elapsed < 0.25, f"sampling 100k points took {elapsed:.3f} s"


# --- hand-computed and reference cases ------------------------------------------------


def test_ninety_degree_corner_by_hand() -> None:
    r, v = 0.5, 0.25
    path = CentralPath(np.array([[0.0, 0, 0], [2, 0, 0], [2, 2, 0]]), speed=v, r_min=r)
    (turn,) = path.turns()
    assert turn.angle == pytest.approx(math.pi / 2, abs=1e-15)
    assert turn.radius == r
    # Tangent distance r tan(45 deg) = r: the arc runs from (1.5, 0) to (2, 0.5).
    arc_len = r * math.pi / 2
    assert path.length == pytest.approx(4 - 2 * r + arc_len, abs=1e-12)
    t0, t1 = (2 - r) / v, (2 - r + arc_len) / v
    assert turn.t_mid == pytest.approx((t0 + t1) / 2, abs=1e-12)
    pos, vel = path.sample(np.array([t0, turn.t_mid, t1]))
    centre = np.array([2 - r, r, 0.0])
    np.testing.assert_allclose(pos[0], [2 - r, 0, 0], atol=1e-12)
    np.testing.assert_allclose(pos[1], centre + r * np.array([math.sqrt(0.5), -math.sqrt(0.5), 0]), atol=1e-12)
    np.testing.assert_allclose(pos[2], [2, r, 0], atol=1e-12)
    np.testing.assert_allclose(vel[1], v * np.array([math.sqrt(0.5), math.sqrt(0.5), 0]), atol=1e-12)


def test_paper_waypoints_length_from_segments_minus_fillet_savings() -> None:
    settings = paper_path_settings()
    wps = np.array(settings["waypoints"], dtype=float)
    r = settings["r_min"]
    seg = np.diff(wps, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    u = seg / lengths[:, None]
    dsigma = np.arccos(np.clip(np.sum(u[:-1] * u[1:], axis=1), -1, 1))
    d = r * np.tan(dsigma / 2)
    # Precondition of the formula: every fillet fits (no shrinking on the paper's path).
    on_segment = np.concatenate(([0.0], d)) + np.concatenate((d, [0.0]))
    assert np.all(on_segment <= lengths)
    expected = lengths.sum() - np.sum(2 * d - r * dsigma)
    path = paper_path()
    assert path.length == pytest.approx(expected, abs=1e-12)
    assert 12.5 < path.length < 14.0
    assert path.duration == pytest.approx(expected / settings["speed"] + settings["hold_s"], abs=1e-10)


def test_overlapping_fillets_shrink_on_a_zigzag() -> None:
    # Zig-zag of 90-degree turns on segments of length L = sqrt(2) a; r_min = 2a would
    # need tangent distances 2a > L / 2 on both ends of each inner segment.
    a, r_min = 0.3, 0.6
    wps = np.array([[0, 0, 1], [a, a, 1], [2 * a, 0, 1], [3 * a, a, 1], [4 * a, 0, 1]], dtype=float)
    path = CentralPath(wps, speed=0.2, r_min=r_min)
    L = math.sqrt(2) * a
    turns = path.turns()
    assert len(turns) == 3
    # Rule: each fillet is scaled so the two on an inner segment just meet: d = L / 2.
    for turn in turns:
        assert turn.radius < r_min
        assert turn.radius == pytest.approx(L / 2 / math.tan(math.pi / 4), rel=1e-12)
    assert path.length == pytest.approx(4 * L - 3 * (L - (L / 2) * (math.pi / 2)), abs=1e-12)
    # The fillets do not overlap: each ends no later than the next begins.
    spans = arc_times(path)
    for (_, end), (start, _) in zip(spans[:-1], spans[1:], strict=True):
        assert end <= start + 1e-9
    # And the path still runs at constant speed without gaps.
    t = np.linspace(0, path.travel_time, 50_001)
    pos, vel = path.sample(t)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), path.speed, rtol=1e-12)
    assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) <= path.speed * (t[1] - t[0]) * (1 + 1e-9)


def test_fillet_shrinks_on_short_end_segment_only() -> None:
    # A short first segment limits only the first fillet; the second keeps r_min.
    wps = np.array([[0, 0, 0], [0.2, 0, 0], [0.2, 3, 0], [3, 3, 0]], dtype=float)
    path = CentralPath(wps, speed=1.0, r_min=0.5)
    first, second = path.turns()
    assert first.radius == pytest.approx(0.2, rel=1e-12)  # d = L_0 = 0.2, tan(45 deg) = 1
    assert second.radius == pytest.approx(0.5, rel=1e-12)
    # The first fillet starts at the first waypoint: the path turns right away.
    acc_norm = np.linalg.norm(path.acceleration(np.array([1e-9])))
    assert acc_norm == pytest.approx(1.0**2 / 0.2, rel=1e-12)
    assert first.t_mid == pytest.approx(0.2 * math.pi / 4, rel=1e-12)


def test_repeated_waypoints_are_dropped() -> None:
    clean = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 2], [2, 1, 1]], dtype=float)
    repeated = np.array([clean[0], clean[0], clean[1], clean[1], clean[1], clean[2], clean[3], clean[3]])
    a = CentralPath(clean, 0.3, 0.2, hold_s=1)
    b = CentralPath(repeated, 0.3, 0.2, hold_s=1)
    np.testing.assert_array_equal(b.waypoints, clean)
    assert b.length == a.length
    assert len(b.turns()) == len(a.turns()) == 2
    t = np.linspace(-1, a.duration + 1, 1001)
    for x, y in zip(a.sample(t), b.sample(t), strict=True):
        np.testing.assert_array_equal(x, y)


def test_collinear_waypoints_need_no_fillet() -> None:
    path = CentralPath(np.array([[0, 0, 1], [1, 1, 1], [3, 3, 1], [3.5, 3.5, 1]], dtype=float), 0.5, 0.3)
    assert path.turns() == []
    assert path.length == pytest.approx(3.5 * math.sqrt(2), abs=1e-12)
    t = np.linspace(0, path.travel_time, 101)
    pos, vel = path.sample(t)
    np.testing.assert_allclose(vel, np.tile(0.5 * unit(np.array([1.0, 1, 0])), (101, 1)), atol=1e-15)
    np.testing.assert_allclose(pos, np.array([0, 0, 1]) + t[:, None] * vel, atol=1e-12)


def test_near_reversal_is_well_defined() -> None:
    # A 179-degree turn: the tangent distance r tan(89.5 deg) = 57 r is capped by the
    # segments; the arc is small but finite and the path stays continuous.
    ang = math.radians(179.0)
    wps = np.array([[0, 0, 1], [1, 0, 1], [1 + math.cos(ang), math.sin(ang), 1]])
    path = CentralPath(wps, speed=0.5, r_min=0.5)
    (turn,) = path.turns()
    assert turn.angle == pytest.approx(ang, abs=1e-12)
    assert 0 < turn.radius < 0.5
    assert turn.radius * math.tan(turn.angle / 2) == pytest.approx(1.0, rel=1e-9)
    assert math.isfinite(path.length) and path.length > 0
    t = np.linspace(0, path.travel_time, 100_001)
    pos, vel = path.sample(t)
    assert np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))
    assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) <= path.speed * (t[1] - t[0]) * (1 + 1e-9)


# --- errors ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("waypoints", "speed", "r_min", "hold_s", "match"),
    [
        ([[0, 0, 1]], 0.2, 0.1, 0.0, "at least 2 distinct"),
        ([[1, 2, 3], [1, 2, 3], [1, 2, 3]], 0.2, 0.1, 0.0, "at least 2 distinct"),
        (np.zeros((0, 3)), 0.2, 0.1, 0.0, "at least 2 distinct"),
        ([[0, 0], [1, 0]], 0.2, 0.1, 0.0, r"shape \(W, 3\)"),
        ([[0, 0, 0], [1, 0, math.nan]], 0.2, 0.1, 0.0, "waypoint 1 is not finite"),
        ([[0, 0, 0], [math.inf, 0, 0]], 0.2, 0.1, 0.0, "waypoint 1 is not finite"),
        ([[0, 0, 0], [1, 0, 0]], 0.0, 0.1, 0.0, "speed must be a finite number > 0"),
        ([[0, 0, 0], [1, 0, 0]], -1.0, 0.1, 0.0, "speed"),
        ([[0, 0, 0], [1, 0, 0]], math.nan, 0.1, 0.0, "speed"),
        ([[0, 0, 0], [1, 0, 0]], 0.2, 0.0, 0.0, "r_min must be a finite number > 0"),
        ([[0, 0, 0], [1, 0, 0]], 0.2, math.inf, 0.0, "r_min"),
        ([[0, 0, 0], [1, 0, 0]], 0.2, 0.1, -1.0, "hold_s must be a finite number >= 0"),
        ([[0, 0, 0], [1, 0, 0], [0.5, 0, 0]], 0.2, 0.1, 0.0, "waypoint 1 .* reverses"),
    ],
)
def test_bad_input_raises_path_error(waypoints, speed, r_min, hold_s, match) -> None:
    with pytest.raises(PathError, match=match):
        CentralPath(np.asarray(waypoints, dtype=float), speed, r_min, hold_s)


def test_reversal_message_names_the_original_waypoint_index() -> None:
    # Index 3 in the file (after a repeated point), not 2 in the cleaned list.
    wps = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]], dtype=float)
    with pytest.raises(PathError, match=r"waypoint 3 \[2.0, 0.0, 0.0\] reverses"):
        CentralPath(wps, 0.2, 0.1)


# --- desired states -------------------------------------------------------------------


def test_desired_states_follow_path_plus_offsets() -> None:
    path = paper_path()
    offsets = np.array([[1.0, 4, 3], [-1, -2, 1], [3, 1, -2]])
    t = np.linspace(-1, path.duration + 1, 777)
    heading = 0.7
    xd = desired_states(path, offsets, heading, t)
    assert xd.shape == (777, 3, 10)
    pos, vel = path.sample(t)
    for i in range(3):
        np.testing.assert_array_equal(xd[:, i, list(POSITION_STATES)], pos + offsets[i])
        np.testing.assert_array_equal(xd[:, i, list(VELOCITY_STATES)], vel)
    np.testing.assert_array_equal(xd[:, :, 8], heading)
    np.testing.assert_array_equal(xd[:, :, [2, 5, 9]], 0.0)


def test_desired_states_rejects_bad_offsets() -> None:
    path = paper_path()
    with pytest.raises(ShapeError, match=r"offsets must have shape \(N, 3\)"):
        desired_states(path, np.zeros((5, 2)), 0.0, np.array([0.0]))
    with pytest.raises(ShapeError, match="1-D"):
        path.sample(np.zeros((2, 2)))
