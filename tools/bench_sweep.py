#!/usr/bin/env python
"""Benchmark of a Monte Carlo sweep spread over processes (issue 14). Not a test.

    python tools/bench_sweep.py [--flights 10000] [--workers 2] [--repeat 3] [--serial 2000]
                                [--per-flight 10000] [--out runs/bench_sweep.json]

One mission (missions/waypoints.yaml cut to a 1 m leg and a 1 s hold at 10 Hz: 30 ticks,
a few ms per flight), ``--flights`` flights with 0.1 m initial position errors, in one run:

* ``serial``: ``--serial`` flights in this process (the per-core reference);
* ``pool chunked`` / ``dask chunked``: :func:`gcs.studies.montecarlo.run_sweep` on the local
  process pool and on a ``distributed.LocalCluster`` with the same number of worker processes
  (one thread each), default chunks; ``--repeat`` rounds, interleaved, medians;
* ``pool per-flight`` / ``dask per-flight``: the same sweep as one future per flight (chunk 1,
  the plan still cached per worker), and ``dask per-flight+plan``: one future per flight with
  the plan pickled into each (the shape the sweep avoids); once each, on ``--per-flight`` flights.

Every case checks its figures are the serial ones, bit for bit. Flights/s, flights/s per
worker, ratios to the pool's chunked run and to the serial run, the tasks' own CPU seconds
(thread CPU time: what a flight costs whatever else loads the machine), the share of the
workers' wall time spent inside tasks (busy) and on the CPU, the flights each process flew,
and ``uptime`` before and after each case. The Dask cluster is warmed first (imports, numba cache, the plan in each
worker); its cold first sweep is reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from gcs.mission import load_mission  # noqa: E402
from gcs.studies import montecarlo as mc  # noqa: E402
from gcs.studies.sweep import default_workers, run_parallel  # noqa: E402


def short_mission(folder: Path) -> Path:
    """missions/waypoints.yaml with a 1 m leg at 0.5 m/s and a 1 s hold, at 10 Hz (3 s, 30 ticks)."""
    d = yaml.safe_load((ROOT / "missions" / "waypoints.yaml").read_text())
    d["name"] = "short"
    d["controller"].update(command_rate_hz=10, tatd_start_s=1.0)
    d["path"].update(waypoints=[[0, 0, 1.5], [1.0, 0, 1.5]], speed=0.5, hold_s=1.0)
    p = folder / "short.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def uptime() -> str:
    """The load averages (1, 5, 15 min)."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip().split("load average:")[-1].strip()


def flight_with_plan(job: tuple[mc.SweepSpec, object, int]) -> list[float]:
    """One flight whose task carries the plan itself (the naive shape)."""
    spec, plan, seed = job
    with np.errstate(all="ignore"):
        return mc.flight_figures(spec.mission, plan, mc.fly(spec, plan, seed))  # type: ignore[arg-type]


def case(name: str, flights: int, workers: int, fn) -> dict:
    """Run ``fn() -> (figures, SweepResult | None, elapsed_s)``; throughput and load around it."""
    before = uptime()
    figures, result, elapsed = fn()
    rec = {
        "case": name,
        "flights": flights,
        "workers": workers,
        "elapsed_s": elapsed,
        "flights_per_s": flights / elapsed,
        "flights_per_s_per_worker": flights / elapsed / workers,
        "load_before": before,
        "load_after": uptime(),
        "_figures": figures,
    }
    if result is not None:
        cpu = sum(t["cpu_s"] for t in result.tasks)
        busy = sum(t["fly_s"] + t["plan_s"] for t in result.tasks)
        per_worker: dict[str, int] = {}
        for t in result.tasks:
            per_worker[t["worker"]] = per_worker.get(t["worker"], 0) + t["stop"] - t["start"]
        rec.update(
            chunk=result.chunk,
            tasks=len(result.tasks),
            task_cpu_s=cpu,
            flights_per_cpu_s=flights / cpu,
            task_wall_s=busy,
            busy_share=busy / (elapsed * workers),
            cpu_share=cpu / (elapsed * workers),
            flights_per_process=sorted(per_worker.values()),
            processes=len(per_worker),
            plans_solved=sum(1 for t in result.tasks if t["planned"]),
        )
    print(
        f"  {name:<24} {flights:>6} flights {elapsed:8.2f} s {rec['flights_per_s']:9.1f} flights/s "
        f"{rec['flights_per_s_per_worker']:8.1f} /s/worker"
        + (
            f"  chunk {rec['chunk']:>5} x {rec['tasks']:>5} tasks, {rec['flights_per_cpu_s']:.0f} flights/CPU-s, "
            f"busy {100 * rec['busy_share']:.0f} %, CPU {100 * rec['cpu_share']:.0f} % of the workers' wall, "
            f"flights per process {rec['flights_per_process']}"
            if result is not None
            else ""
        )
        + f"  (load {before} -> {rec['load_after']})",
        flush=True,
    )
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--repeat", type=int, default=3, help="rounds of the chunked cases (interleaved)")
    ap.add_argument("--serial", type=int, default=2000, help="flights of the one-process reference")
    ap.add_argument("--per-flight", type=int, default=10_000, help="flights of the one-future-per-flight cases")
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench_sweep.json"))
    a = ap.parse_args()
    import distributed

    from gcs.studies.executors import open_executor

    W = a.workers
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    mission = load_mission(short_mission(tmp))
    spec = mc.sweep_spec(mission, a.flights, position_std_m=0.1)
    plan, _ = mc.cached_plan(spec)
    sizes = {
        "task_chunk_bytes": len(pickle.dumps(mc.make_chunks(spec, 1)[0])),
        "plan_bytes": len(pickle.dumps(plan)),
        "result_bytes_per_flight": len(pickle.dumps(mc.run_chunk(mc.Chunk(spec, 0, 1000)))) / 1000,
    }
    print(
        f"sweep benchmark: mission {mission.spec.name} ({plan.n_ticks} ticks at {1 / plan.h:g} Hz, "
        f"{mission.n} drones, strategy {spec.strategy}), {a.flights} flights, {W} workers, "
        f"{os.cpu_count()} cores; load {uptime()}"
    )
    print(
        f"  pickled: task {sizes['task_chunk_bytes']} B (mission + seed range), plan {sizes['plan_bytes']} B, "
        f"result {sizes['result_bytes_per_flight']:.1f} B per flight",
        flush=True,
    )
    rows: list[dict] = []

    def sweep(s, **kw):
        def go():
            r = mc.run_sweep(s, progress=False, **kw)
            return r.figures, r, r.elapsed_s

        return go

    serial_spec = mc.sweep_spec(mission, a.serial, position_std_m=0.1)
    rows.append(case("serial (1 process)", a.serial, 1, sweep(serial_spec, workers=1)))
    ref = rows[0]["_figures"]
    cluster = distributed.LocalCluster(
        n_workers=W,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_port=0,
        host="127.0.0.1",
        silence_logs=40,
    )
    try:
        with open_executor(cluster.scheduler_address) as ex:
            cold = case(
                "dask chunked, cold",
                40 * W,
                W,
                sweep(mc.sweep_spec(mission, 40 * W, position_std_m=0.1), executor=ex, chunk=40),
            )
            cold["note"] = "first sweep of fresh workers: imports, numba cache load, one plan solve each"
            rows.append(cold)
            for _ in range(a.repeat):
                rows.append(case("pool chunked", a.flights, W, sweep(spec, workers=W)))
                rows.append(case("dask chunked", a.flights, W, sweep(spec, executor=ex)))
            pf = mc.sweep_spec(mission, a.per_flight, position_std_m=0.1)
            rows.append(case("pool per-flight", a.per_flight, W, sweep(pf, workers=W, chunk=1)))
            rows.append(case("dask per-flight", a.per_flight, W, sweep(pf, executor=ex, chunk=1)))

            def naive():
                t0 = time.perf_counter()
                out = run_parallel(flight_with_plan, [(pf, plan, s) for s in pf.seeds], W, ex, progress=False)
                return np.array(out), None, time.perf_counter() - t0

            rows.append(case("dask per-flight+plan", a.per_flight, W, naive))
    finally:
        cluster.close()
    for r in rows:  # every case flew the same flights: the same figures, bit for bit
        n = min(len(ref), r["flights"])
        r["same_bits_as_serial"] = bool(r["_figures"][:n].tobytes() == ref[:n].tobytes())
        del r["_figures"]
    med = {}
    for name in ("pool chunked", "dask chunked"):
        v = [r["flights_per_s"] for r in rows if r["case"] == name]
        c = [r["flights_per_cpu_s"] for r in rows if r["case"] == name]
        med[name] = {
            "median_flights_per_s": statistics.median(v),
            "min": min(v),
            "max": max(v),
            "runs": len(v),
            "median_flights_per_s_per_worker": statistics.median(v) / W,
            "median_flights_per_cpu_s": statistics.median(c),
        }
    serial = rows[0]["flights_per_s"]
    pool = med["pool chunked"]["median_flights_per_s"]
    one = {r["case"]: r["flights_per_s"] for r in rows if r["case"] not in med}
    ratios = {
        "dask_chunked_over_pool_chunked": med["dask chunked"]["median_flights_per_s"] / pool,
        "pool_chunked_per_worker_over_serial": pool / W / serial,
        "dask_chunked_per_worker_over_serial": med["dask chunked"]["median_flights_per_s"] / W / serial,
        "pool_per_flight_over_pool_chunked": one["pool per-flight"] / pool,
        "dask_per_flight_over_dask_chunked": one["dask per-flight"] / med["dask chunked"]["median_flights_per_s"],
        "dask_per_flight_plan_over_dask_chunked": one["dask per-flight+plan"]
        / med["dask chunked"]["median_flights_per_s"],
    }
    print("medians (flights/s, per worker, per task CPU-s):")
    for name, m in med.items():
        print(
            f"  {name:<14} {m['median_flights_per_s']:8.1f} ({m['min']:.1f}..{m['max']:.1f}, {m['runs']} runs)  "
            f"{m['median_flights_per_s_per_worker']:7.1f} /s/worker  {m['median_flights_per_cpu_s']:6.0f} /CPU-s"
        )
    print("ratios:")
    for k, v in ratios.items():
        print(f"  {k:<42} {v:6.3f}")
    print("same bits as the serial run in every case:", all(r["same_bits_as_serial"] for r in rows))
    doc = {
        "mission": mission.spec.name,
        "ticks": plan.n_ticks,
        "rate_hz": 1 / plan.h,
        "drones": mission.n,
        "strategy": spec.strategy,
        "flights": a.flights,
        "workers": W,
        "cores": os.cpu_count(),
        "sizes": sizes,
        "rows": rows,
        "medians": med,
        "ratios": ratios,
        "load_end": uptime(),
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"written {a.out}")


if __name__ == "__main__":
    main()
