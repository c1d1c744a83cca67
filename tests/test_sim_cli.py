"""`gcs sim` as a user runs it: a real subprocess writing a real results folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

ROOT = Path(__file__).resolve().parents[1]


def _gcs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("mission", ["paper", "waypoints"])
def test_sim_writes_results_folder(tmp_path, mission):
    out = tmp_path / "res"
    p = _gcs("sim", str(ROOT / "missions" / f"{mission}.yaml"), "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "TATD" in p.stdout
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "tatd_x_m",
        "tatd_3d_m",
        "formation_deviation_m",
        "control_effort",
        "saturated_share",
        "team_cost",
        "player_costs",
    ):
        assert key in m
    assert 0 < m["tatd_x_m"] < 0.1 and 0 < m["tatd_3d_m"] < 0.2
    for png in ("xy_paths.png", "drone1_x.png", "drone1_x_start.png", "drone1_x_turn.png", "formation_error.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "trajectories.csv").stat().st_size > 1000


def test_sim_bad_mission_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        (ROOT / "missions" / "paper.yaml")
        .read_text()
        .replace("alpha: [0.2, 0.2, 0.2, 0.2, 0.2]", "alpha: [0.5, 0.2, 0.2, 0.2, 0.2]")
    )
    p = _gcs("sim", str(bad), cwd=tmp_path)
    assert p.returncode == 2
    assert "bad.yaml" in p.stderr and "team.alpha" in p.stderr
    assert "Traceback" not in p.stderr


def test_unstable_sampled_plan_is_refused(tmp_path):
    """The paper's continuous design sampled at 50 Hz is unstable: refused before anything runs."""
    p = _gcs("sim", str(ROOT / "missions" / "paper.yaml"), "--rate", "50", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert p.returncode == 2
    assert "unstable" in p.stderr and "design=continuous" in p.stderr
