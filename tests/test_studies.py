"""`gcs study` and `gcs tune` as a user runs them (real subprocesses) on a small
derived mission, plus the pieces they are built from (parallel map, parametrization).

The small mission is the paper's team on a 3-waypoint path (23.5 s at 0.1 m/s),
commanded at 100 Hz with the sampled design (the continuous design is unstable
below about 115 Hz on this model).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.mission import load_mission
from gcs.studies.paper import format_rows, leader_alpha
from gcs.studies.sweep import run_parallel
from gcs.studies.tune import LOGIT_BOUND, decode, encode, evaluate

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def _gcs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=240)


def _study(name: str, mission: Path, out: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict]:
    p = _gcs("study", name, str(mission), "--out", str(out), "--workers", "2", *extra, cwd=out.parent)
    assert p.returncode == 0, p.stderr
    data = json.loads((out / f"{name}.json").read_text())
    with (out / f"{name}.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(data["rows"]) > 0
    for plot in data["plots"]:
        assert (out / f"{plot['stem']}.png").read_bytes()[:8] == PNG
    return p, data


def test_ts_study_orderings(small, tmp_path):
    p, data = _study("Ts", small, tmp_path / "ts", "--plant", "linear", "--values", "0.5,5")
    assert "Fig. 11" in p.stdout and "closed loop" in p.stdout and "over_closed_x" in p.stdout
    rows = data["rows"]
    assert all(r["status"] in ("ok", "diverged") for r in rows)
    assert all(math.isfinite(r["tatd_x_m"]) and math.isfinite(r["tatd_3d_m"]) for r in rows)
    closed = next(r for r in rows if r["reference"] == "closed loop")
    tick = next(r for r in rows if r["one_tick"])
    assert tick["Ts_s"] == pytest.approx(0.01)
    # re-planning every tick is the closed loop
    assert abs(tick["tatd_x_m"] - closed["tatd_x_m"]) <= 1e-9
    assert abs(tick["tatd_3d_m"] - closed["tatd_3d_m"]) <= 1e-9
    semi = {r["Ts_s"]: r for r in rows if not r["reference"]}
    # the paper's (unaware) predictor: a shorter period cannot do worse, and nothing beats the closed loop
    assert semi[0.5]["tatd_3d_m"] <= semi[5.0]["tatd_3d_m"]
    assert semi[0.5]["tatd_x_m"] <= semi[5.0]["tatd_x_m"] + 1e-12
    assert min(r["tatd_3d_m"] for r in semi.values()) >= closed["tatd_3d_m"] - 1e-12
    assert data["summary"]["linear plant, unaware predictor"]["one_tick_minus_closed_3d"] <= 1e-9


def test_alpha_study_records_refused_point(small, tmp_path):
    p, data = _study("alpha", small, tmp_path / "alpha", "--values", "0.5,1")
    rows = data["rows"]
    refused = [r for r in rows if r["alpha_leader"] == 1.0]
    assert refused and all(r["status"] == "refused" for r in refused)
    assert all("team.alpha[" in r["note"] and "allowed: 0.001 <= value <= 1" in r["note"] for r in refused)
    ok = [r for r in rows if r["alpha_leader"] == 0.5]
    assert {r["case"] for r in ok} == {"formation+path", "path only"}
    assert all(r["status"] == "ok" and 0 < r["tatd_x_m"] < 0.1 for r in ok)
    lqr = rows[-1]
    assert lqr["case"].startswith("general optimal control") and lqr["status"] == "ok"
    assert "refused" in p.stdout


def test_r_study_aware_open_loop_is_closed_loop(small, tmp_path):
    _, data = _study("R", small, tmp_path / "R", "--values", "1,1000", "--no-table-vi")
    rows = data["rows"]
    closed_opt = next(r for r in rows if r.get("reference") == "closed loop, optimized R")
    ropt = [5600.0, 1005.0, 1050.0, 1050.0, 2920.0]
    at_opt = [r for r in rows if r["drone"] is not None and r["R_i"] == ropt[r["drone"] - 1]]
    aware = [r for r in at_opt if r["predictor"] == "aware"]
    assert len(aware) == 5
    # with the exact predictor that knows the protection, open loop reproduces the closed loop
    for r in aware:
        assert abs(r["tatd_x_m"] - closed_opt["tatd_x_m"]) <= 1e-9
        assert abs(r["tatd_3d_m"] - closed_opt["tatd_3d_m"]) <= 1e-9
    # R_1 = 1 with the unaware predictor is recorded as diverged in x, not raised
    div = next(r for r in rows if r["drone"] == 1 and r["R_i"] == 1.0 and r["predictor"] == "unaware")
    assert div["status"] == "diverged" and "x" in div["diverged_axes"]
    assert all(r["status"] == "ok" for r in rows if r["predictor"] == "aware")


def test_tune_does_not_worsen_and_writes_loadable_mission(small, tmp_path):
    out = tmp_path / "tune"
    p = _gcs(
        "tune",
        str(small),
        "--objective",
        "tatd",
        "--budget",
        "8",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-progress",
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert "mission" in p.stdout and "best" in p.stdout
    hist = json.loads((out / "history.json").read_text())
    assert 2 <= len(hist["history"]) <= 8
    base, best = hist["baseline"]["objective"], hist["best"]["objective"]
    assert math.isfinite(base) and best <= base
    assert best == min(e["objective"] for e in hist["history"])
    tuned = load_mission(out / "best.yaml")
    assert tuned.spec.team.alpha == pytest.approx(hist["best"]["alpha"], abs=0)
    assert min(tuned.spec.team.alpha) >= 0.02 - 1e-12
    # flying the written file gives the recorded best objective
    value, _figures, status, _ = evaluate(tuned, None, None, "tatd")
    assert status == "ok" and value == pytest.approx(best, rel=1e-9)


def test_alpha_parametrization_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        z = np.concatenate([rng.uniform(-LOGIT_BOUND, LOGIT_BOUND, 5), rng.uniform(-1, 4, 5)])
        alpha, R = decode(z, 5, 0.02)
        assert sum(alpha) == pytest.approx(1.0, abs=1e-12) and min(alpha) >= 0.02 - 1e-12
        assert all(0.1 - 1e-12 <= r <= 1e4 + 1e-6 for r in R)
        a2, R2 = decode(encode(alpha, R, 0.02, (0.1, 1e4)), 5, 0.02)
        assert a2 == pytest.approx(alpha, rel=1e-9) and R2 == pytest.approx(R, rel=1e-9)
    assert decode(encode([0.2] * 5, [1.0] * 5, 0.02, (0.1, 1e4)), 5, 0.02)[0] == pytest.approx([0.2] * 5)
    assert leader_alpha(0.6, 5, 2) == pytest.approx([0.1, 0.6, 0.1, 0.1, 0.1])


def _square(x: int) -> int:
    return x * x


def test_run_parallel_keeps_order_with_costs():
    items = list(range(7))
    costs = [1, 7, 3, 0, 5, 2, 6]
    assert run_parallel(_square, items, workers=2, costs=costs, progress=False) == [i * i for i in items]
    assert run_parallel(_square, items, workers=1, progress=False) == [i * i for i in items]
    with pytest.raises(ValueError):
        run_parallel(_square, items, workers=1, costs=[1], progress=False)


def test_format_rows_marks_missing_values():
    text = format_rows(["a", "b"], [{"a": 1.23456, "b": None}, {"a": float("nan"), "b": "x"}])
    lines = text.splitlines()
    assert lines[0].split() == ["a", "b"] and lines[2].split() == ["1.235", "-"] and lines[3].split() == ["nan", "x"]
