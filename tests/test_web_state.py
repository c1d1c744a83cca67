"""The web view's JSON (gcs.web.state): frames, layout and the running figures, on
hand-made team states whose numbers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest
from flights import WAYPOINTS

from gcs import metrics
from gcs.mission import load_mission
from gcs.web.server import parse_address
from gcs.web.state import EVENTS_PER_FRAME, FrameInput, VehicleStatus, build_frame, build_layout, running_figures

TEAM = load_mission(WAYPOINTS).team()  # edges (1,2) (1,3) (2,4) (3,5), 0-based here


def _team_state(pos: np.ndarray) -> np.ndarray:
    """(N, 10) states with positions (N, 3) at x, y, z (indices 0, 3, 6), the rest zero."""
    x = np.zeros((len(pos), 10))
    x[:, [0, 3, 6]] = pos
    return x


def _status(n: int) -> list[VehicleStatus]:
    return [
        VehicleStatus(f"drone {i + 1}", "OFFBOARD", True, 50.0, 0.01 * i, i == 4, 90.0, 12.3, "ok") for i in range(n)
    ]


def test_frame_positions_errors_and_edges():
    slots = TEAM.offsets + np.array([1.0, 2.0, 1.5])
    pos = slots.copy()
    pos[0] += [0.03, 0.0, 0.04]  # drone 1 off by 5 cm
    inp = FrameInput("mission", 12.5, 3.25, _team_state(pos), _team_state(slots), _status(5), 0.004, 0.002)
    f = build_frame(inp, TEAM)
    assert f["phase"] == "mission" and f["mission_s"] == 3.25 and f["flight_s"] == 12.5
    v = f["vehicles"]
    assert [d["drone"] for d in v] == [1, 2, 3, 4, 5]
    assert v[0]["error_m"] == pytest.approx(0.05) and v[1]["error_m"] == 0.0
    assert v[0]["pos"] == pytest.approx(list(pos[0])) and v[0]["slot"] == pytest.approx(list(slots[0]))
    assert v[4]["lost"] and not v[3]["lost"] and v[2]["loss"] == 0.02
    # the edges touching drone 1 carry its 5 cm, the others none
    errs = {(e["a"], e["b"]): e["error_m"] for e in f["edges"]}
    assert errs == {(0, 1): pytest.approx(0.05), (0, 2): pytest.approx(0.05), (1, 3): 0.0, (2, 4): 0.0}
    assert f["formation_now_m"] == pytest.approx(np.sqrt(2 * 0.05**2 / 4), abs=1e-5)  # rounded to 10 um
    json.dumps(f, allow_nan=False)  # strict JSON


def test_frame_without_positions_is_strict_json():
    slots = TEAM.offsets.copy()
    x = np.full((5, 10), np.nan)
    x[1:] = _team_state(slots)[1:]
    f = build_frame(FrameInput("takeoff", 3.0, None, x, _team_state(slots), _status(5)), TEAM)
    assert f["vehicles"][0]["pos"] is None and f["vehicles"][0]["error_m"] is None
    assert f["vehicles"][1]["pos"] is not None
    errs = {(e["a"], e["b"]): e["error_m"] for e in f["edges"]}
    assert errs[(0, 1)] is None and errs[(1, 3)] == 0.0
    assert f["mission_s"] is None and f["tatd_m"] is None
    json.dumps(f, allow_nan=False)


def test_frame_repeats_only_the_latest_events_numbered():
    events = [
        {"t_s": 0.1 * k, "flight_s": 10 + k, "phase": "mission", "kind": f"k{k}", "vehicle": None, "detail": str(k)}
        for k in range(EVENTS_PER_FRAME + 7)
    ]
    s = _team_state(TEAM.offsets)
    f = build_frame(FrameInput("mission", 1.0, 1.0, s, s, _status(5), events=events), TEAM)
    assert [e["seq"] for e in f["events"]] == list(range(7, EVENTS_PER_FRAME + 7))
    assert f["events"][-1]["kind"] == f"k{EVENTS_PER_FRAME + 6}"


def test_running_figures_match_the_summary_metrics():
    rng = np.random.default_rng(3)
    F = 400
    t = np.arange(F) * 0.02
    xd = np.repeat(_team_state(TEAM.offsets)[None], F, axis=0)
    x = xd + rng.normal(0, 0.02, xd.shape)
    tatd, fdev = running_figures(x, xd, t, 5.0, TEAM)
    assert np.all(np.isnan(tatd[t < 5.0 - 1e-9])) and np.all(np.isnan(fdev[t < 5.0 - 1e-9]))
    for k in (250, 300, 399):
        assert tatd[k] == pytest.approx(metrics.tatd(x[: k + 1], xd[: k + 1], t[: k + 1], 5.0), rel=1e-12)
        assert fdev[k] == pytest.approx(
            metrics.formation_deviation(x[: k + 1], xd[: k + 1], t[: k + 1], 5.0, TEAM), rel=1e-12
        )


def test_layout():
    path = np.array([[0.0, 0.0, 1.5], [3.5, 0.0, 1.5]])
    h = build_layout(
        TEAM,
        path,
        [f"d{i}" for i in range(5)],
        duration_s=41.06,
        tatd_start_s=5,
        mode="live",
        commands=True,
        mission_name="waypoints",
    )
    assert h["type"] == "hello" and h["n"] == 5 and h["edges"] == [[0, 1], [0, 2], [1, 3], [2, 4]]
    assert h["path"] == [[0.0, 0.0, 1.5], [3.5, 0.0, 1.5]] and h["commands"] is True
    json.dumps(h, allow_nan=False)


@pytest.mark.parametrize(
    "text, want",
    [
        ("127.0.0.1:8080", ("127.0.0.1", 8080)),
        ("127.0.0.1", ("127.0.0.1", 0)),
        (":9000", ("127.0.0.1", 9000)),
        ("0.0.0.0:0", ("0.0.0.0", 0)),
        ("[::1]:8080", ("::1", 8080)),
    ],
)
def test_parse_address(text, want):
    assert parse_address(text) == want


@pytest.mark.parametrize("text", ["127.0.0.1:http", "127.0.0.1:70000", "host:-1"])
def test_parse_address_refuses(text):
    with pytest.raises(ValueError, match="--web"):
        parse_address(text)


def test_running_figures_in_batches_equal_the_whole():
    """The live view's incremental figures, fed in uneven batches, equal the summary's."""
    from gcs.web.state import RunningFigures

    rng = np.random.default_rng(5)
    F = 500
    t = 0.4 + np.arange(F) * 0.02  # the first flown tick need not be at 0
    xd = np.repeat(_team_state(TEAM.offsets)[None], F, axis=0)
    x = xd + rng.normal(0, 0.03, xd.shape)
    rf = RunningFigures(TEAM, 5.0)
    cuts = [0, 3, 4, 100, 251, 252, 380, F]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        rf.add(x[a:b], xd[a:b], t[a:b])
        k = b - 1
        if t[k] < t[0] + 5.0 - 1e-9:
            assert rf.tatd_m is None and rf.formation_dev_m is None
        else:
            assert rf.tatd_m == pytest.approx(metrics.tatd(x[:b], xd[:b], t[:b], 5.0), rel=1e-12)
            assert rf.formation_dev_m == pytest.approx(
                metrics.formation_deviation(x[:b], xd[:b], t[:b], 5.0, TEAM), rel=1e-12
            )


def test_frames_fall_just_after_the_command_ticks():
    """During the formation flight a frame is built 0.3 of a command period after a
    tick (its commands are out), at least one frame period after the last."""
    from gcs.web.live import AFTER_TICK, frame_time

    h, mono0, period = 0.02, 1000.0037, 0.05
    t = mono0 + 0.001
    gaps = []
    for _ in range(200):
        nxt = frame_time(t, period, mono0, h)
        phase = (nxt - mono0) / h - AFTER_TICK
        assert abs(phase - round(phase)) < 1e-6
        assert period - 1e-9 <= nxt - t < period + h
        gaps.append(nxt - t)
        t = nxt
    assert np.mean(gaps[1:]) == pytest.approx(0.06, abs=1e-9)  # every third tick: 16.7 Hz
    assert frame_time(5.0, period, None, h) == 5.05  # before the mission: the plain period
