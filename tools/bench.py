#!/usr/bin/env python
"""Benchmark harness for planning and re-planning (issue 5). Not a test.

    python tools/bench.py [--repeat 5] [--out runs/bench.json] [--large] [--no-naive] [--nash AXES]
                          [--sim [--sim-ref DIR]] [--cold [--cold-repeat 3] [--cold-ref DIR]]
                          [--replay TLOG [--replay-ref DIR] [--replay-repeat 3] [--replay-other TLOG2]] [--only]
                          [--large-ref DIR [--large-ref-repeat 3]]

Each case runs ``--repeat`` times in this process (median, min, max in ms);
references (the naive dense ODE solve, scipy's CARE, the per-tick numpy recursion) run
side by side, and ratios are printed against them. ``--large`` adds the N = 100
heterogeneous and N = 1000 homogeneous teams (plan, re-plan, peak traced memory), with
in-process references: the generic (not unrolled) sampled kernel for the plan's kernels
and the tick-by-tick compiled predictor for the re-plan. ``--sim`` times
``gcs sim missions/waypoints.yaml`` (plots included) in subprocesses; ``--cold`` times the
first plan and prediction of a process with an empty numba cache (a fresh install) against
one with the cache filled. Wall times on a shared machine: medians, with CPU seconds beside.
``--large-ref DIR`` times the N = 1000 plan and re-plan of this tree and of the gcs package in
DIR (e.g. main's tree) in subprocesses, run after run (a ratio in the same conditions).
``--replay TLOG`` times
``gcs replay TLOG`` end to end in subprocesses (the report from the station's tick records,
and with ``--ignore-tick-records``; ``--replay-other TLOG2``: a log of another station, no tick
records, e.g. tools/make_big_tlog.py's), with ``--replay-ref``
the same commands of the gcs package in another tree run after run (a ratio in the same
conditions); ``--only`` runs only the ``--replay``, ``--large-ref``, ``--sim`` and ``--cold``
cases. ``--nash x,heading`` compares the Nash solver with PyDiffGame on those axes
(tools/ref_pydiffgame.py; ``pip install '.[bench]'``). The last table sets every
figure beside its target (issue 5).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.linalg import solve_continuous_are  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from gcs.games import axis_reference, dense_pareto_problem, pareto_axis_problem, solve_game  # noqa: E402
from gcs.lq import continuous_tracking  # noqa: E402
from gcs.mission import load_mission  # noqa: E402
from gcs.model import AXES, AXIS_INPUT, axis_slice  # noqa: E402
from gcs.path import formation_reference  # noqa: E402
from gcs.planning import build_plan, command_grid, mission_path  # noqa: E402
from gcs.strategy import predict  # noqa: E402


def timed(fn, repeat: int) -> dict:
    """Run fn ``repeat`` times; median/min/max wall time in ms (and the median CPU time of
    the process, all threads) and the last result."""
    ts, cs, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        ts.append((time.perf_counter() - t0) * 1e3)
        cs.append((time.process_time() - c0) * 1e3)
    return {
        "median_ms": statistics.median(ts),
        "min_ms": min(ts),
        "max_ms": max(ts),
        "runs": len(ts),
        "cpu_median_ms": statistics.median(cs),
        "_out": out,
    }


def children_cpu_s() -> float:
    """User + system CPU seconds of the waited-for child processes so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def timed_subprocess(
    cmd: list[str], repeat: int, env: dict | None = None, fresh_cache: bool = False, cwd: Path = ROOT
) -> dict:
    """Run cmd ``repeat`` times (in ``cwd``, by default the repository); wall and CPU seconds
    (children) per run. ``fresh_cache``: every run gets its own empty NUMBA_CACHE_DIR (a fresh install)."""
    walls, cpus, last = [], [], ""
    for _ in range(repeat):
        e = dict(os.environ if env is None else env)
        with tempfile.TemporaryDirectory() as cache:
            if fresh_cache:
                e["NUMBA_CACHE_DIR"] = cache
            c0, t0 = children_cpu_s(), time.perf_counter()
            done = subprocess.run(cmd, cwd=cwd, env=e, capture_output=True, text=True)
            walls.append(time.perf_counter() - t0)
            cpus.append(children_cpu_s() - c0)
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed: {done.stderr[-2000:]}")
        last = done.stdout
    return {
        "median_ms": 1e3 * statistics.median(walls),
        "min_ms": 1e3 * min(walls),
        "max_ms": 1e3 * max(walls),
        "runs": repeat,
        "cpu_median_ms": 1e3 * statistics.median(cpus),
        "_out": last,
    }


FIRST_PLAN = """
import sys, time
t0 = time.perf_counter()
from gcs.mission import load_mission
m = load_mission("missions/waypoints.yaml")
t1 = time.perf_counter()
if sys.argv[1:] == ["warmup"]:
    from gcs import warmup
    warm = warmup.start_for(m)
else:
    warm = None
from gcs.planning import build_plan
from gcs.strategy import predict
if warm is not None:
    warm.wait()
plan = build_plan(m)
predict(plan, 0, plan.ref[0], 10, True)
print(time.perf_counter() - t1, flush=True)
if warm is not None and warm.child is not None:
    warm.child.wait()  # the child filling the cache ends before the next run starts
"""
"""The first plan and prediction of a process (waypoints mission), after loading the
mission (the planner's imports included), with argument ``warmup`` after :mod:`gcs.warmup`
(as ``gcs fly`` and ``gcs sim`` start it: with an empty cache the numpy twins plan while a
child process compiles the kernels; the process waits for that child after printing, so
that it never overlaps the next run)."""


LARGE_CHILD = """
import json, statistics, time
import numpy as np
from threadpoolctl import threadpool_limits
from gcs.studies.scale import team_plan, TS
from gcs.strategy import predict
with threadpool_limits(1):
    team_plan(1000, "chain", False)
    out = {"plan": [], "plan_cpu": [], "replan": [], "replan_cpu": []}
    for i in range(5):
        t0, c0 = time.perf_counter(), time.process_time()
        pl = team_plan(1000, "chain", False)
        out["plan"].append(time.perf_counter() - t0)
        out["plan_cpu"].append(time.process_time() - c0)
    kmid = pl.n_ticks // 2
    x0 = pl.ref[kmid] + 0.05 * np.random.default_rng(0).normal(size=pl.ref[kmid].shape)
    n_next = int(round(TS / pl.h))
    predict(pl, kmid, x0, n_next, True)
    for i in range(9):
        t0, c0 = time.perf_counter(), time.process_time()
        predict(pl, kmid, x0, n_next, True)
        out["replan"].append(time.perf_counter() - t0)
        out["replan_cpu"].append(time.process_time() - c0)
print(json.dumps({k: statistics.median(v) for k, v in out.items()}))
"""
"""The N = 1000 plan (5 runs) and re-plan (9 runs, mid-mission, 100 ticks, as ``--large``) of
one process, medians in s (wall and CPU of the process), BLAS on one thread."""


def grid_ref(mission, rate_hz: float):
    """(team, models, formation reference, h): the reference as the plan builds it (central
    path plus offsets); ``.dense()`` is the (K+1, N, 10) array the references use."""
    team = mission.team()
    path = mission_path(mission)
    t = command_grid(path.duration, rate_hz)
    ref = formation_reference(path, team.offsets, math.radians(mission.spec.path.heading_deg), t)
    return team, mission.vehicle_models(), ref, 1.0 / rate_hz


def naive_dense_solve(team, models, ref, h, rtol: float):
    """The straightforward port: the dense 10N Riccati and affine ODEs together, backward
    in time with solve_ivp (DOP853), sampled on the command grid. Returns s(0..K) gains."""
    A, B, Qbar, R = dense_pareto_problem(team, models)
    n = A.shape[0]
    S = B @ np.linalg.solve(R, B.T)
    r = ref.reshape(ref.shape[0], -1)
    K = r.shape[0] - 1
    T = K * h

    def r_at(t):
        x = min(max(t / h, 0.0), K)
        k0 = min(int(x), K - 1)
        w = x - k0
        return (1 - w) * r[k0] + w * r[k0 + 1]

    def rhs(tau, y):  # tau = T - t; d/dtau = -d/dt
        s = y[: n * n].reshape(n, n)
        p = y[n * n :]
        ds = s @ A + A.T @ s + Qbar - s @ S @ s
        dp = (A - S @ s).T @ p - Qbar @ r_at(T - tau)
        return np.concatenate([ds.ravel(), dp])

    y0 = np.concatenate([Qbar.ravel(), -Qbar @ r[-1]])
    taus = np.arange(K + 1) * h
    sol = solve_ivp(rhs, (0.0, T), y0, method="DOP853", t_eval=taus, rtol=rtol, atol=rtol * 1e-2)
    Y = sol.y.T[::-1]  # k = 0..K
    Rinv_BT = np.linalg.solve(R, B.T)
    s_all = Y[:, : n * n].reshape(K + 1, n, n)
    return np.einsum("pm,kmn->kpn", Rinv_BT, s_all[:-1]), Y[:, n * n :]


def dense_gains_from_axes(law, n_drones: int, k_idx) -> np.ndarray:
    """Assemble the dense (4N, 10N) gain at the ticks k_idx from the per-axis laws."""
    out = np.zeros((len(k_idx), 4 * n_drones, 10 * n_drones))
    for axis in AXES:
        cols = axis_slice(axis, n_drones)
        rows = np.arange(n_drones) * 4 + AXIS_INPUT[axis]
        out[np.ix_(np.arange(len(k_idx)), rows, cols)] = law.laws[axis].K[k_idx]
    return out


def rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def _targets(rows: list[dict], figures: dict) -> None:
    """Print every measured figure beside its issue-5 target."""
    med = {r["case"]: r["median_ms"] for r in rows}

    def find(prefix: str) -> float | None:
        return next((v for k, v in med.items() if k.startswith(prefix)), None)

    checks = [
        ("paper full plan, ms (BLAS 1 thread)", find("paper solve_game continuous 200 Hz (BLAS 1"), 20.0, "<="),
        ("naive / fast solve ratio", figures.get("ratio_naive_over_fast_solve"), 300.0, ">="),
        (
            "gains vs per-tick recursion, max rel.",
            max((a["K_fast_vs_recursion"] for a in figures.get("accuracy_paper_200Hz", {}).values()), default=None),
            1e-8,
            "<=",
        ),
        ("re-plan 5 drones 200 Hz to next re-plan, ms", find("paper re-plan 200 Hz: mid-mission to next"), 2.0, "<="),
        (
            "re-plan 5 drones 50 Hz to next re-plan, ms",
            find("paper re-plan 50 Hz sampled: mid-mission to next"),
            2.0,
            "<=",
        ),
        ("N=100 heterogeneous plan, ms", find("N=100 heterogeneous chain plan"), 2000.0, "<="),
        ("N=100 heterogeneous re-plan, ms", find("N=100 heterogeneous chain re-plan"), 50.0, "<="),
        ("N=1000 homogeneous plan, ms", find("N=1000 homogeneous chain plan"), 500.0, "<="),
        ("N=1000 homogeneous re-plan (100 ticks), ms", find("N=1000 homogeneous chain re-plan to next"), 50.0, "<="),
        ("gcs sim waypoints (plots), ms", find("gcs sim missions/waypoints.yaml"), 2000.0, "<="),
        ("first plan, empty numba cache (warm-up), s", figures.get("first_plan_s_empty_warm-up"), 3.0, "<="),
        ("gcs replay, tick records, ms", find("gcs replay (tick records)"), 5000.0, "<="),
        ("gcs replay, --ignore-tick-records, ms", find("gcs replay (--ignore-tick-records)"), 10000.0, "<="),
        ("gcs replay, another station's log, ms", find("gcs replay (another station's log)"), 10000.0, "<="),
        ("N=100 peak traced memory, MiB", figures.get("peak_traced_mib_N100"), 1024.0, "<="),
    ]
    print(f"\n{'figure':<48} {'measured':>12} {'target':>10}  met")
    out = []
    for name, got, target, op in checks:
        if got is None:
            continue
        met = got <= target if op == "<=" else got >= target
        out.append({"figure": name, "measured": got, "target": f"{op} {target:g}", "met": met})
        print(f"{name:<48} {got:12.4g} {op + ' ' + format(target, 'g'):>10}  {'yes' if met else 'NO'}")
    figures["targets"] = out


def bench_large_ref(ref_tree: Path, repeat: int, add, figures: dict) -> None:
    """The N = 1000 plan and re-plan (:data:`LARGE_CHILD`) of this tree and ``ref_tree`` in
    subprocesses, run after run; adds the cases and the ratios to ``figures``."""
    trees = [("", ROOT), (" reference tree", ref_tree)]
    got: dict[str, list[dict]] = {}
    for _ in range(repeat):
        for label, cwd in trees:
            r = timed_subprocess([sys.executable, "-c", LARGE_CHILD], 1, cwd=cwd)
            got.setdefault(label, []).append(json.loads(r["_out"].strip().splitlines()[-1]))
    for label, rs in got.items():
        for what, name in (
            ("plan", "N=1000 homogeneous chain plan (subprocess)"),
            ("replan", "N=1000 homogeneous chain re-plan, 100 ticks (subprocess)"),
        ):
            walls = [1e3 * r[what] for r in rs]
            res = {
                "median_ms": statistics.median(walls),
                "min_ms": min(walls),
                "max_ms": max(walls),
                "runs": len(rs),
                "cpu_median_ms": statistics.median(1e3 * r[what + "_cpu"] for r in rs),
            }
            add(name + label, res, "median of each process's medians; CPU of the process")
    for what in ("plan", "replan"):
        for kind in ("", "_cpu"):
            figures[f"ratio_N1000_{what}{kind}_reference_over_this"] = statistics.median(
                r[what + kind] for r in got[" reference tree"]
            ) / statistics.median(r[what + kind] for r in got[""])


def bench_replay(
    tlog: Path,
    ref_tree: Path | None,
    repeat: int,
    add,
    figures: dict,
    which: list[str] | None = None,
    other: Path | None = None,
) -> None:
    """``gcs replay TLOG`` end to end (a subprocess each: imports, reading, states,
    identification, report and plots), from the station's tick records and with
    ``--ignore-tick-records``, and ``gcs replay OTHER`` (``other``: a log of another
    station, no tick records, e.g. tools/make_big_tlog.py's: every tick's measurement
    identified from the commands); this tree and ``ref_tree`` run after run. Adds the
    cases, the report's own stage timings (metrics.json ``timings_s``) and the ratios to
    ``figures``."""
    trees = [("", ROOT)] + ([(" reference tree", ref_tree)] if ref_tree else [])
    modes = [
        m
        for m, key in (
            (("tick records", tlog, []), "records"),
            (("--ignore-tick-records", tlog, ["--ignore-tick-records"]), "identify"),
            (("another station's log", other, []), "other"),
        )
        if (which is None or key in which) and m[1] is not None
    ]
    runs: dict[str, list[dict]] = {}
    stages: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _, cwd in trees:  # once unmeasured: each tree's numba cache filled
            timed_subprocess([sys.executable, "-m", "gcs", "replay", str(tlog), "--out", tmp], 1, cwd=cwd)
        for _ in range(repeat):
            for mode, log, extra in modes:
                for label, cwd in trees:
                    out = Path(tmp) / "report"
                    r = timed_subprocess(
                        [sys.executable, "-m", "gcs", "replay", str(log), "--out", str(out)] + extra, 1, cwd=cwd
                    )
                    key = f"gcs replay ({mode}){label}"
                    runs.setdefault(key, []).append(r)
                    stages.setdefault(key, []).append(json.loads((out / "metrics.json").read_text())["timings_s"])
    for key, rs in runs.items():
        walls = [r["median_ms"] for r in rs]
        r = {
            "median_ms": statistics.median(walls),
            "min_ms": min(walls),
            "max_ms": max(walls),
            "runs": len(rs),
            "cpu_median_ms": statistics.median(r["cpu_median_ms"] for r in rs),
        }
        st = {k: statistics.median(s[k] for s in stages[key]) for k in stages[key][0]}
        add(
            key,
            r,
            "wall; CPU of the child; stages " + ", ".join(f"{k[:-2]} {v:.2f}" for k, v in st.items()),
            stages_s=st,
        )
    if ref_tree:
        for mode, _, _ in modes:
            key = "".join(c if c.isalnum() else "_" for c in mode.strip("-")).replace("__", "_")
            figures[f"ratio_replay_{key}_reference_over_this"] = statistics.median(
                r["median_ms"] for r in runs[f"gcs replay ({mode}) reference tree"]
            ) / statistics.median(r["median_ms"] for r in runs[f"gcs replay ({mode})"])
    figures["replay_log"] = {"path": str(tlog), "bytes": tlog.stat().st_size}
    if other is not None:
        figures["replay_other_log"] = {"path": str(other), "bytes": other.stat().st_size}


def bench_sim_cold(args, add, figures: dict) -> None:
    """``--sim`` (``gcs sim`` of this tree and of ``--sim-ref``, run after run) and ``--cold``
    (the first plan of a fresh install against one with the cache filled, and ``--cold-ref``)."""
    if args.sim:  # this tree and, with --sim-ref, another one, run after run
        gcs_cli = [sys.executable, "-m", "gcs", "sim", "missions/waypoints.yaml"]
        trees = [("", ROOT)] + ([(" reference tree", Path(args.sim_ref).resolve())] if args.sim_ref else [])
        sims: dict[str, list[dict]] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for _label, cwd in trees:  # once unmeasured: each tree's numba cache filled
                # byte-compiled as an installed package is (with PYTHONDONTWRITEBYTECODE=1 a
                # tree without .pyc files would compile its sources at every run)
                subprocess.run([sys.executable, "-m", "compileall", "-q", "gcs"], cwd=cwd, check=True)
                timed_subprocess(gcs_cli + ["--out", tmp], 1, cwd=cwd)
            for _ in range(max(3, args.repeat)):
                for label, cwd in trees:
                    sims.setdefault(label, []).append(timed_subprocess(gcs_cli + ["--out", tmp], 1, cwd=cwd))
        for label, rs in sims.items():
            walls = [r["median_ms"] for r in rs]
            r = {
                "median_ms": statistics.median(walls),
                "min_ms": min(walls),
                "max_ms": max(walls),
                "runs": len(rs),
                "cpu_median_ms": statistics.median(r["cpu_median_ms"] for r in rs),
            }
            add(f"gcs sim missions/waypoints.yaml (subprocess, plots){label}", r, "wall; CPU of the children")
        if args.sim_ref:
            figures["ratio_sim_reference_over_this"] = statistics.median(
                r["median_ms"] for r in sims[" reference tree"]
            ) / statistics.median(r["median_ms"] for r in sims[""])
        r = timed_subprocess([sys.executable, "-c", "import gcs.cli.main"], max(3, args.repeat))
        add("reference: python -c 'import gcs.cli.main' (subprocess)", r)

    if args.cold:  # alternating runs with and without the warm-up, each cold one with an empty cache
        timed_subprocess([sys.executable, "-c", FIRST_PLAN], 1)  # fill the tree's own cache ("filled")
        first: dict[str, list[float]] = {}
        res: dict[str, list[dict]] = {}
        for _ in range(args.cold_repeat):
            for cache in ("empty", "filled"):
                for how in ("warm-up", "lazy"):
                    cmd = [sys.executable, "-c", FIRST_PLAN] + (["warmup"] if how == "warm-up" else [])
                    r = timed_subprocess(cmd, 1, fresh_cache=cache == "empty")
                    first.setdefault(f"{cache} {how}", []).append(float(r["_out"].split()[-1]))
                    res.setdefault(f"{cache} {how}", []).append(r)
            if args.cold_ref:  # another tree (e.g. main before the change), lazy, empty cache
                ref = Path(args.cold_ref).resolve()  # python -c imports gcs from its working folder
                r = timed_subprocess([sys.executable, "-c", FIRST_PLAN], 1, fresh_cache=True, cwd=ref)
                first.setdefault("empty lazy reference tree", []).append(float(r["_out"].split()[-1]))
                res.setdefault("empty lazy reference tree", []).append(r)
        for key, vals in first.items():
            rs = res[key]
            walls = [r["median_ms"] for r in rs]
            r = {
                "median_ms": statistics.median(walls),
                "min_ms": min(walls),
                "max_ms": max(walls),
                "runs": len(rs),
                "cpu_median_ms": statistics.median(r["cpu_median_ms"] for r in rs),
            }
            add(
                f"first plan + predict, numba cache {key} (process)",
                r,
                f"plan+predict {statistics.median(vals):.2f} s after the mission (median of {len(vals)})",
            )
            figures[f"first_plan_s_{key.replace(' ', '_')}"] = statistics.median(vals)
        figures["ratio_first_plan_cold_lazy_over_warmup"] = (
            figures["first_plan_s_empty_lazy"] / figures["first_plan_s_empty_warm-up"]
        )
        if args.cold_ref:
            figures["ratio_first_plan_cold_reference_over_warmup"] = (
                figures["first_plan_s_empty_lazy_reference_tree"] / figures["first_plan_s_empty_warm-up"]
            )
        figures["ratio_first_plan_cold_over_filled_warmup"] = (
            figures["first_plan_s_empty_warm-up"] / figures["first_plan_s_filled_warm-up"]
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench.json"))
    ap.add_argument("--large", action="store_true", help="add N=100 heterogeneous and N=1000 homogeneous")
    ap.add_argument("--no-naive", action="store_true", help="skip the naive dense ODE reference")
    ap.add_argument("--nash", default="", help="comma-separated axes to compare with PyDiffGame, e.g. heading")
    ap.add_argument("--sim", action="store_true", help="time gcs sim missions/waypoints.yaml (subprocesses)")
    ap.add_argument("--cold", action="store_true", help="first plan with an empty numba cache (a fresh install)")
    ap.add_argument(
        "--cold-ref",
        default="",
        metavar="DIR",
        help="with --cold: also time the lazy first plan of the gcs package in DIR (e.g. main's tree)",
    )
    ap.add_argument(
        "--sim-ref",
        default="",
        metavar="DIR",
        help="with --sim: also time gcs sim of the gcs package in DIR (e.g. main's tree), interleaved",
    )
    ap.add_argument("--cold-repeat", type=int, default=3, help="rounds of --cold (each: 4 processes)")
    ap.add_argument(
        "--large-ref",
        default="",
        metavar="DIR",
        help="N=1000 plan and re-plan of this tree and of the gcs package in DIR, run after run",
    )
    ap.add_argument("--large-ref-repeat", type=int, default=3, help="rounds of --large-ref (each: 2 processes)")
    ap.add_argument("--replay", default="", metavar="TLOG", help="time gcs replay TLOG (subprocesses)")
    ap.add_argument(
        "--replay-ref",
        default="",
        metavar="DIR",
        help="with --replay: also time gcs replay of the gcs package in DIR (e.g. main's tree), interleaved",
    )
    ap.add_argument("--replay-repeat", type=int, default=3, help="runs of each --replay case")
    ap.add_argument(
        "--replay-modes",
        default="records,identify,other",
        help="with --replay: records (the station's tick records), identify (--ignore-tick-records), "
        "other (the --replay-other log)",
    )
    ap.add_argument(
        "--replay-other",
        default="",
        metavar="TLOG",
        help="with --replay: also time gcs replay of this log of another station (no tick records: "
        "tools/make_big_tlog.py's), as the replay-modes' 'other'",
    )
    ap.add_argument("--only", action="store_true", help="only the --replay, --large-ref, --sim and --cold cases")
    args = ap.parse_args()
    rows: list[dict] = []
    figures: dict = {"machine": platform.platform(), "python": platform.python_version(), "cases": rows}

    def add(name, res, note="", **extra):
        res = {k: v for k, v in res.items() if k != "_out"}
        rows.append({"case": name, **res, "note": note, **extra})
        cpu = f"{res['cpu_median_ms']:10.2f}" if "cpu_median_ms" in res else f"{'':10}"
        print(
            f"{name:<58} {res['median_ms']:10.2f} {res['min_ms']:10.2f} {res['max_ms']:10.2f} {cpu}  {note}", flush=True
        )

    print(f"{'case':<58} {'median ms':>10} {'min':>10} {'max':>10} {'CPU ms':>10}")
    if args.replay:
        bench_replay(
            Path(args.replay).resolve(),
            Path(args.replay_ref).resolve() if args.replay_ref else None,
            args.replay_repeat,
            add,
            figures,
            args.replay_modes.split(","),
            Path(args.replay_other).resolve() if args.replay_other else None,
        )
    if args.only:
        if args.large_ref:
            bench_large_ref(Path(args.large_ref).resolve(), args.large_ref_repeat, add, figures)
        bench_sim_cold(args, add, figures)
        _targets(rows, figures)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(figures, indent=2))
        print(f"wrote {args.out}")
        return
    paper = load_mission(ROOT / "missions" / "paper.yaml")
    team, models, form200, h200 = grid_ref(paper, 200.0)
    _, _, form50, h50 = grid_ref(paper, 50.0)
    ref200 = form200.dense()

    # --- full plan, paper scenario ---------------------------------------------------
    for label, lim in (("BLAS default threads", None), ("BLAS 1 thread", 1)):
        with threadpool_limits(lim):
            r = timed(lambda: solve_game(team, models, form200, h200, "pareto", "continuous"), args.repeat)
        add(f"paper solve_game continuous 200 Hz ({label})", r, f"K={ref200.shape[0] - 1}")
    with threadpool_limits(1):
        law200 = solve_game(team, models, form200, h200, "pareto", "continuous")
        r = timed(lambda: solve_game(team, models, form50, h50, "pareto", "sampled"), args.repeat)
        add("paper solve_game sampled 50 Hz (BLAS 1 thread)", r, f"K={form50.shape[0] - 1}")
        r = timed(lambda: build_plan(paper), args.repeat)
        add("paper build_plan (continuous 200 Hz, incl. predictor)", r)
        plan = r["_out"]
        r = timed(lambda: build_plan(paper, design="sampled", rate_hz=50.0), args.repeat)
        add("paper build_plan (sampled 50 Hz, incl. predictor)", r)
        plan50 = r["_out"]
        wp = load_mission(ROOT / "missions" / "waypoints.yaml")
        r = timed(lambda: build_plan(wp), args.repeat)
        add("waypoints build_plan (sampled 50 Hz)", r)

        # per-tick recursion reference (the previous planner)
        def recursion():
            for axis in AXES:
                pr = pareto_axis_problem(team, models, axis)
                continuous_tracking(
                    pr.A, pr.B, pr.Q, pr.R, pr.QT, h200, axis_reference(ref200, axis), method="recursion", store_s=False
                )

        r = timed(recursion, max(1, args.repeat // 2))
        add("paper per-tick recursion reference continuous 200 Hz", r)
        rec_ms = r["median_ms"]

        # accuracy: fast vs recursion, and s(0) vs CARE
        acc = {}
        for axis in AXES:
            pr = pareto_axis_problem(team, models, axis)
            ra = axis_reference(ref200, axis)
            a, _s_rec, _p_rec = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h200, ra, method="recursion")
            b, s_fast, _p_fast = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h200, ra, method="fast")
            care = solve_continuous_are(pr.A, pr.B, pr.Q, pr.R)
            acc[axis] = {
                "K_fast_vs_recursion": rel(b.K, a.K),
                "k_fast_vs_recursion": rel(b.k, a.k),
                "s0_vs_care": rel(s_fast[0], care),
            }
        figures["accuracy_paper_200Hz"] = acc
        r = timed(
            lambda: [
                solve_continuous_are(*(lambda p: (p.A, p.B, p.Q, p.R))(pareto_axis_problem(team, models, a)))
                for a in AXES
            ],
            args.repeat,
        )
        add("scipy solve_continuous_are, 4 axes (steady state only)", r)

    # --- naive dense ODE reference -------------------------------------------------------
    if not args.no_naive:
        t0 = time.perf_counter()
        Kn, _ = naive_dense_solve(team, models, ref200, h200, rtol=1e-7)
        naive_ms = (time.perf_counter() - t0) * 1e3
        ks = np.arange(0, ref200.shape[0] - 1, 50)
        Kd = dense_gains_from_axes(law200, team.n, ks)
        err_naive = rel(Kn[ks], Kd)
        rows.append(
            {
                "case": "naive dense solve_ivp (DOP853 rtol 1e-7), 200 Hz grid",
                "median_ms": naive_ms,
                "min_ms": naive_ms,
                "max_ms": naive_ms,
                "runs": 1,
                "note": f"gain rel. err vs exact {err_naive:.1e}",
            }
        )
        print(
            f"{'naive dense solve_ivp (DOP853 rtol 1e-7), 200 Hz grid':<58} {naive_ms:10.1f}"
            f"{'':22}  gain rel. err vs exact {err_naive:.1e}"
        )
        t0 = time.perf_counter()
        Kt, _ = naive_dense_solve(team, models, ref200, h200, rtol=1e-11)
        tight_ms = (time.perf_counter() - t0) * 1e3
        figures["accuracy_paper_200Hz_vs_tight_ode"] = {
            "gain_rel_err_fast_vs_dop853_rtol1e-11": rel(Kd, Kt[ks]),
            "ode_ms": tight_ms,
        }
        solve_ms = next(
            c["median_ms"] for c in rows if c["case"].startswith("paper solve_game continuous 200 Hz (BLAS 1")
        )
        figures["ratio_naive_over_fast_solve"] = naive_ms / solve_ms
    figures["ratio_recursion_over_fast_solve"] = rec_ms / next(
        c["median_ms"] for c in rows if c["case"].startswith("paper solve_game continuous 200 Hz (BLAS 1")
    )

    # --- semi-open re-plan, 5 drones, protection known ------------------------------------
    with threadpool_limits(1):
        for lbl, pl in (("200 Hz", plan), ("50 Hz sampled", plan50)):
            kmid = pl.n_ticks // 2
            rng = np.random.default_rng(0)
            x0 = pl.ref[kmid] + 0.05 * rng.normal(size=pl.ref[kmid].shape)
            n_next = int(round(paper.spec.controller.Ts / pl.h))
            r = timed(lambda: predict(pl, kmid, x0, n_next, True), args.repeat * 4)
            add(f"paper re-plan {lbl}: mid-mission to next re-plan (Ts=10 s)", r, f"{n_next} ticks")
            r = timed(lambda: predict(pl, kmid, x0, pl.n_ticks - kmid, True), args.repeat * 4)
            add(f"paper re-plan {lbl}: mid-mission to end of mission", r, f"{pl.n_ticks - kmid} ticks")

    # --- Nash reference (PyDiffGame) ---------------------------------------------------------
    if args.nash:
        try:
            sys.path.insert(0, str(ROOT / "tools"))
            from ref_pydiffgame import compare, nash_axis_problem
        except ImportError as err:
            print(f"note: Nash reference skipped ({err}; pip install '.[bench]')")
        else:
            figures["nash_vs_pydiffgame"] = []
            for axis in args.nash.split(","):
                c = compare(nash_axis_problem(ROOT / "missions" / "paper.yaml", axis), repeat=1)
                figures["nash_vs_pydiffgame"].append(c)
                print(
                    f"{'Nash ' + axis + ': gcs / PyDiffGame (Riccati only) s':<58} {c['gcs_s']:10.2f} "
                    f"{c['pydiffgame_s']:10.2f} {'':10}  gain rel. diff {c['max_rel_diff_gains']:.1e}"
                )

    # --- large teams ------------------------------------------------------------------------
    if args.large:
        import dataclasses

        from gcs.games import _modal_problem
        from gcs.lq import sampled_laws
        from gcs.predictor import Predictor
        from gcs.studies.scale import TS, team_of, team_plan

        for n, het in ((100, True), (1000, False)):
            label = f"N={n} {'heterogeneous' if het else 'homogeneous'} chain"
            with threadpool_limits(1):
                r = timed(lambda: team_plan(n, "chain", het), max(3, args.repeat))
                add(f"{label} plan 50 Hz sampled", r, f"K={r['_out'].n_ticks}")
                pl = r["_out"]
                kmid = pl.n_ticks // 2
                x0 = pl.ref[kmid] + 0.05 * np.random.default_rng(0).normal(size=pl.ref[kmid].shape)
                n_next = int(round(TS / pl.h))
                r = timed(lambda: predict(pl, kmid, x0, n_next, True), max(5, args.repeat))
                add(f"{label} re-plan to next period (Ts={TS:g} s)", r, f"{n_next} ticks")
                fast = r
                ref_pl = dataclasses.replace(pl, predictor=Predictor(pl.law, pl.plant, pl.bounds, batched_min_n=10**9))
                r = timed(lambda: predict(ref_pl, kmid, x0, n_next, True), max(3, args.repeat // 2))
                add(f"{label} re-plan reference: tick-by-tick predictor", r, f"{n_next} ticks")
                figures[f"ratio_replan_tick_by_tick_over_batched_N{n}"] = r["median_ms"] / fast["median_ms"]
                if n == 1000:  # the plan's kernels against the generic (not unrolled) kernel, x axis
                    team, models = team_of(n, "chain", het)
                    pr, basis = _modal_problem(team, models, "x", None)
                    ref_x = basis.reference_blocks(pl.formation.states([0, 1, 2]))
                    rk = timed(lambda: sampled_laws(pr, pl.h, [ref_x], basis), 3)
                    add(f"{label} x axis sampled kernel, unrolled", rk)
                    rg = timed(lambda: sampled_laws(pr, pl.h, [ref_x], basis, unrolled=False), 3)
                    add(f"{label} x axis sampled kernel reference: generic", rg)
                    figures["ratio_generic_over_unrolled_kernel_N1000"] = rg["median_ms"] / rk["median_ms"]
                del pl, r, ref_pl
                tracemalloc.start()
                team_plan(n, "chain", het)
                peak = tracemalloc.get_traced_memory()[1] / 2**20
                tracemalloc.stop()
            figures[f"peak_traced_mib_N{n}"] = peak
            print(f"{label + ' peak traced memory of the plan (MiB)':<58} {peak:10.1f}", flush=True)

    if args.large_ref:
        bench_large_ref(Path(args.large_ref).resolve(), args.large_ref_repeat, add, figures)

    bench_sim_cold(args, add, figures)

    _targets(rows, figures)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(figures, indent=2))
    print(json.dumps({k: v for k, v in figures.items() if k.startswith(("ratio", "accuracy"))}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
