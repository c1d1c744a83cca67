"""Monte Carlo sweeps (`gcs sweep`, gcs/studies/montecarlo.py) on one process, the local
pool and a real Dask ``LocalCluster`` (two worker processes, one thread each).

The mission is missions/waypoints.yaml cut to a 1 m leg and a 1 s hold at 10 Hz (30
ticks, a few ms per flight), so a few hundred flights take seconds. The two tests on the
cluster are marked slow (starting the cluster and its workers' imports: 10-40 s on the
shared machine).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from gcs.mission import load_mission
from gcs.model import POSITION_STATES, STATE_NAMES
from gcs.sim.runs import initial_states, run_mission
from gcs.studies import montecarlo as mc
from gcs.studies.executors import open_executor

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    d = yaml.safe_load((ROOT / "missions" / "waypoints.yaml").read_text())
    d["name"] = "short"
    d["controller"].update(command_rate_hz=10, tatd_start_s=1.0)
    d["path"].update(waypoints=[[0, 0, 1.5], [1.0, 0, 1.5]], speed=0.5, hold_s=1.0)
    p = tmp_path_factory.mktemp("mission") / "short.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def _run_chunk_tasks(client, since: float) -> list[dict]:
    return [t for t in client.get_task_stream(start=since) if str(t["key"]).startswith("run_chunk")]


@pytest.mark.slow
def test_same_bits_on_one_process_pool_and_cluster_whatever_the_chunk(short, cluster):
    c, client = cluster
    spec = mc.sweep_spec(load_mission(short), 120, position_std_m=0.1, noise_std=0.01)
    one = mc.run_sweep(spec, workers=1, progress=False)
    assert one.backend == "one process" and one.figures.shape == (120, len(mc.FIGURES))
    assert np.isfinite(one.figures).all() and len(np.unique(one.column("tatd_3d_m"))) == 120
    pool = mc.run_sweep(spec, workers=2, chunk=7, progress=False)
    assert pool.backend == "local pool" and len(pool.tasks) == 18
    assert len({t["worker"] for t in pool.tasks}) == 2
    assert not any(t["planned"] for t in pool.tasks)  # the forked workers inherit the parent's plan
    runs = []
    since = time.time()
    with open_executor(c.scheduler_address) as ex:
        for chunk in (None, 13):
            r = mc.run_sweep(spec, executor=ex, chunk=chunk, progress=False)
            runs.append(r)
            assert len(r.tasks) == -(-120 // r.chunk)
            assert len({t["worker"] for t in r.tasks}) == 2  # both workers ran chunks of each sweep
    # the scheduler ran every chunk of both sweeps as a task, on both workers (its task
    # stream may log a run's last task a moment after the run has returned)
    want = sum(len(r.tasks) for r in runs)
    deadline = time.monotonic() + 10.0
    while len(tasks := _run_chunk_tasks(client, since)) < want and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(tasks) == want
    assert {t["worker"] for t in tasks} == set(client.scheduler_info()["workers"])
    assert runs[0].backend == "dask" and runs[0].workers == 2 and runs[0].chunk == 15  # 4 chunks per worker
    for r in (pool, *runs):
        assert r.figures.tobytes() == one.figures.tobytes()
    # the plan is solved once per worker process, not per chunk or flight: the cluster's two
    # processes solved it at most once each over both sweeps (11 + 10 chunks)
    procs = {t["worker"] for r in runs for t in r.tasks}
    pids = set(client.run(os.getpid).values())
    assert {int(w.rsplit(":", 1)[1]) for w in procs} == pids and os.getpid() not in pids
    solved = [t["worker"] for r in runs for t in r.tasks if t["planned"]]
    assert len(solved) == len(set(solved)) <= 2


def test_seed_gives_the_same_initial_state_and_flight(short):
    m = load_mission(short)
    spec = mc.sweep_spec(m, 6, position_std_m=0.2, first_seed=40)
    plan, _ = mc.cached_plan(spec)
    nominal = initial_states(m, plan)
    x = mc.flight_initial_state(m, plan, 43, 0.2)
    assert np.array_equal(x, mc.flight_initial_state(m, plan, 43, 0.2))
    assert not np.array_equal(x, mc.flight_initial_state(m, plan, 44, 0.2))
    # only the positions move, by 0.2 x the standard normals of default_rng(seed)
    pos = list(POSITION_STATES)
    other = [i for i in range(len(STATE_NAMES)) if i not in pos]
    assert np.array_equal(x[:, other], nominal[:, other])
    draw = np.random.default_rng(43).normal(0.0, 1.0, (m.n, 3))
    np.testing.assert_allclose(x[:, pos] - nominal[:, pos], 0.2 * draw, rtol=0, atol=1e-15)
    # flight 43 of a sweep of seeds 40..45 is the sweep of seed 43 alone
    whole = mc.run_sweep(spec, workers=1, chunk=4, progress=False)
    alone = mc.run_sweep(mc.sweep_spec(m, 1, position_std_m=0.2, first_seed=43), workers=1, progress=False)
    assert whole.seeds.tolist() == list(range(40, 46))
    assert whole.figures[3].tobytes() == alone.figures[0].tobytes()
    assert whole.column("initial_error_m")[3] == pytest.approx(np.max(np.linalg.norm(0.2 * draw, axis=1)), rel=1e-12)


def test_zero_error_flight_is_run_mission(short):
    m = load_mission(short)
    run = run_mission(m)
    spec = mc.sweep_spec(m, 3)
    plan, _ = mc.cached_plan(spec)
    res = mc.fly(spec, plan, 7)
    assert res.x.tobytes() == run.result.x.tobytes() and res.u.tobytes() == run.result.u.tobytes()
    figs = mc.run_sweep(spec, workers=1, progress=False).figures
    assert (figs == figs[0]).all()  # no error: every seed flies the same flight
    f = dict(zip(mc.FIGURES, figs[0].tolist(), strict=True))
    assert f["initial_error_m"] == 0.0
    assert f["tatd_3d_m"] == run.figures["tatd_3d_m"]
    assert f["formation_deviation_m"] == run.figures["formation_deviation_m"]
    assert f["saturated_share"] == float(np.mean(run.figures["saturated_share"]))
    x = run.result.x
    tilt = np.degrees(np.arccos(np.cos(x[..., 2]) * np.cos(x[..., 5]))).max()
    assert f["max_tilt_deg"] == pytest.approx(tilt, rel=1e-12) and f["max_tilt_deg"] > 1.0


def _gcs(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gcs", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.slow
def test_cli_on_cluster_matches_local_pool(short, cluster, tmp_path):
    c, _ = cluster
    args = ("sweep", str(short), "--flights", "60", "--position-std", "0.15", "--seed", "5", "--no-progress")
    local = _gcs(*args, "--workers", "2", "--chunk", "9", "--out", str(tmp_path / "local"), cwd=tmp_path)
    assert local.returncode == 0, local.stderr
    dist = _gcs(*args, "--scheduler", c.scheduler_address, "--out", str(tmp_path / "dask"), cwd=tmp_path)
    assert dist.returncode == 0, dist.stderr
    a, b = tmp_path / "local", tmp_path / "dask"
    assert (a / "flights.csv").read_bytes() == (b / "flights.csv").read_bytes()
    seeds, figs = mc.read_flights(a / "flights.csv")
    assert seeds.tolist() == list(range(5, 65)) and np.isfinite(figs).all()
    ja, jb = (json.loads((p / "sweep.json").read_text()) for p in (a, b))
    assert ja["summary"] == jb["summary"] and ja["summary"]["tatd_3d_m"]["finite"] == 60
    ea, eb = ja["execution"], jb["execution"]
    assert ea["chunk"] == 9 and ea["tasks"] == 7 and ea["backend"] == "local pool"
    assert eb["backend"] == "dask" and eb["workers"] == 2
    q = ja["summary"]["tatd_3d_m"]
    assert q["min"] <= q["p05"] <= q["p50"] <= q["p95"] <= q["p99"] <= q["max"]
    assert "tatd_3d_m" in local.stdout and "flights/s" in local.stdout


@pytest.mark.parametrize(
    ("args", "option", "allowed"),
    [
        (("--flights", "0"), "--flights", "1<=x<=1000000"),
        (("--position-std", "-0.1"), "--position-std", "0.0<=x<=10.0"),
        (("--position-std", "inf"), "--position-std", "0.0<=x<=10.0"),
        (("--noise-std", "nan"), "--noise-std", "0.0<=x<=1.0"),
        (("--chunk", "0"), "--chunk", "1<=x<=1000000"),
        (("--seed", "-1"), "--seed", "0<=x<=4294967295"),
        (("--workers", "2", "--scheduler", "tcp://127.0.0.1:9"), "--workers", "give one or the other"),
    ],
)
def test_bad_options_are_usage_errors(short, tmp_path, args, option, allowed):
    from gcs.cli import sweep as cli_sweep  # its ranges repeat the library's, to check before heavy imports

    assert (cli_sweep.MAX_FLIGHTS, cli_sweep.MAX_SEED) == (mc.MAX_FLIGHTS, mc.MAX_SEED)
    p = _gcs("sweep", str(short), *args, "--out", str(tmp_path / "never"), cwd=tmp_path, timeout=60)
    assert p.returncode == 2, p.stderr
    assert option in p.stderr and allowed in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "never").exists()
