"""`gcs study` and `gcs tune` on a real Dask distributed cluster (``--scheduler``).

The test starts a real ``distributed.LocalCluster`` (two worker processes, one
thread each), runs a small sweep through the CLI as a subprocess against it and the
same sweep on the local process pool, and checks the numbers are the same and that
the runs were executed by the cluster's workers (the scheduler's task stream). The
small mission is the one of tests/test_studies.py (seconds per sweep).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.mission import load_mission
from gcs.studies.select import build_study

pytestmark = pytest.mark.slow  # real processes (gcs, mocks, a cluster): not the core loop

ROOT = Path(__file__).resolve().parents[1]
TIMING = {"plan_time_s", "sim_time_s"}  # wall times differ between any two runs


@pytest.fixture(scope="module")
def warm_cluster(cluster):
    """conftest's ``cluster``, its workers importing the studies while the first local
    reference runs (not needed, only faster)."""
    c, client = cluster
    warm = [
        client.submit(importlib.import_module, "gcs.studies.paper", workers=[w], pure=False)
        for w in client.scheduler_info()["workers"]
    ]
    yield c, client
    del warm


def _gcs(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


def _tasks(client, since: float, prefix: str) -> list[dict]:
    return [t for t in client.get_task_stream(start=since) if str(t["key"]).startswith(prefix)]


def _without_timing(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_study_on_cluster_matches_local_pool(small, warm_cluster, tmp_path):
    c, client = warm_cluster
    args = ("study", "Ts", str(small), "--plant", "linear", "--values", "0.5,5", "--no-progress")
    local = _gcs(*args, "--workers", "2", "--out", str(tmp_path / "local"), cwd=tmp_path)
    assert local.returncode == 0, local.stderr
    since = time.time()
    dist = _gcs(*args, "--scheduler", c.scheduler_address, "--out", str(tmp_path / "dask"), cwd=tmp_path)
    assert dist.returncode == 0, dist.stderr
    a = json.loads((tmp_path / "local" / "Ts.json").read_text())
    b = json.loads((tmp_path / "dask" / "Ts.json").read_text())
    assert len(a["rows"]) == len(b["rows"]) > 0
    assert _without_timing(b["rows"]) == _without_timing(a["rows"])  # the same numbers, exactly
    # every point of the study ran as a task on one of the cluster's worker processes
    n_points = len(build_study("Ts", load_mission(small), "linear", [0.5, 5.0]).points)
    tasks = _tasks(client, since, "evaluate_point")
    assert len(tasks) == n_points
    assert {t["worker"] for t in tasks} <= set(client.scheduler_info()["workers"])
    pids = client.run(os.getpid)
    assert len(pids) == 2 and os.getpid() not in pids.values()


def test_tune_on_cluster_matches_local_pool(small, warm_cluster, tmp_path):
    c, client = warm_cluster
    args = ("tune", str(small), "--objective", "tatd", "--budget", "6", "--no-progress")
    local = _gcs(*args, "--workers", "2", "--out", str(tmp_path / "local"), cwd=tmp_path)
    assert local.returncode == 0, local.stderr
    since = time.time()
    dist = _gcs(*args, "--scheduler", c.scheduler_address, "--out", str(tmp_path / "dask"), cwd=tmp_path)
    assert dist.returncode == 0, dist.stderr
    a = json.loads((tmp_path / "local" / "history.json").read_text())
    b = json.loads((tmp_path / "dask" / "history.json").read_text())
    strip = lambda h: [(e["alpha"], e["R"], e["objective"], e["status"]) for e in h]  # noqa: E731
    assert strip(b["history"]) == strip(a["history"])
    assert b["best"]["objective"] == a["best"]["objective"]
    # the baseline runs in the CLI process; every other run of the search went to the cluster
    assert len(_tasks(client, since, "evaluate_job")) == len(b["history"]) - 1


def test_unreachable_scheduler_is_a_usage_error(small, tmp_path):
    t0 = time.perf_counter()
    p = _gcs(
        "study",
        "Ts",
        str(small),
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--scheduler-timeout",
        "1",
        "--out",
        str(tmp_path / "never"),
        cwd=tmp_path,
        timeout=60,
    )
    assert p.returncode == 2, p.stderr
    assert "--scheduler tcp://127.0.0.1:9" in p.stderr and "cannot connect" in p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "never").exists()
    assert time.perf_counter() - t0 < 30
    p = _gcs("tune", str(small), "--scheduler", "nonsense://x", cwd=tmp_path, timeout=60)
    assert p.returncode == 2 and "--scheduler nonsense://x" in p.stderr, p.stderr
