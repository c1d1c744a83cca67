"""``gcs bench scale``: plan time, re-plan time and peak memory against team size (issue 5)."""

from __future__ import annotations

import csv
import time
import tracemalloc
from typing import TYPE_CHECKING, TypeVar

import click
import numpy as np

from .params import ensure_writable_dir, schema_range

if TYPE_CHECKING:
    from ..studies.scale import Graph

GRAPHS: tuple[Graph, ...] = ("chain", "tree", "random")
R_KINDS = ("homogeneous", "heterogeneous")
MAX_BENCH_N = 10_000
"""Largest team size of ``gcs bench scale``."""


_Name = TypeVar("_Name", bound=str)


def _names(text: str, allowed: tuple[_Name, ...], option: str) -> list[_Name]:
    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in names if v not in allowed]
    if not names or bad:
        raise click.BadParameter(
            f"{(bad or [text])[0]!r} is not one of {', '.join(allowed)} (comma-separated)", param_hint=option
        )
    return [a for v in names for a in allowed if a == v]  # each name as its allowed value


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated integers, got {text!r}", param_hint="--sizes") from None
    bad = [n for n in sizes if not 2 <= n <= MAX_BENCH_N]
    if not sizes or bad:
        raise click.BadParameter(
            f"{bad[0] if bad else text!r} is not a team size; allowed: 2 <= N <= {MAX_BENCH_N}", param_hint="--sizes"
        )
    return sizes


def _one(n: int, graph: Graph, het: bool, rate_hz: float) -> dict:
    from threadpoolctl import threadpool_limits

    from ..strategy import predict
    from ..studies.scale import TS, team_plan

    with threadpool_limits(1):
        t0 = time.perf_counter()
        plan = team_plan(n, graph, het, rate_hz=rate_hz)
        plan_s = time.perf_counter() - t0  # untraced: tracemalloc slows numpy several-fold
        tracemalloc.start()
        team_plan(n, graph, het, rate_hz=rate_hz)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        k = plan.n_ticks // 2
        x0 = plan.ref[k] + 0.02 * np.random.default_rng(0).normal(size=plan.ref[k].shape)
        n_next = max(int(round(TS / plan.h)), 1)
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            predict(plan, k, x0, n_next, True)
            ts.append(time.perf_counter() - t0)
    return {
        "n": n,
        "graph": graph,
        "R": "heterogeneous" if het else "homogeneous",
        "ticks": plan.n_ticks,
        "plan_s": plan_s,
        "replan_s": float(np.median(ts)),
        "replan_ticks": n_next,
        "peak_mib": peak / 2**20,
        "block_predictor": plan.predictor is not None,
    }


@click.group()
def bench() -> None:
    """Benchmarks (the full harness is tools/bench.py)."""


@bench.command()
@click.option(
    "--sizes", default="5,10,30", show_default=True, help="comma-separated team sizes, e.g. 5,10,30,100,300,1000"
)
@click.option("--graphs", default="chain,tree,random", show_default=True)
@click.option("--r", "rs", default="homogeneous,heterogeneous", show_default=True)
@click.option(
    "--rate",
    type=schema_range("controller.command_rate_hz"),
    default=50.0,
    show_default=True,
    help="command rate in Hz (sampled design)",
)
@click.option("--out", "out_dir", default="runs/scale", show_default=True, type=click.Path(file_okay=False))
def scale(sizes: str, graphs: str, rs: str, rate: float, out_dir: str) -> None:
    """Plan time, re-plan time (mid-mission to the next re-plan, protection known) and peak
    traced memory of build_plan for N drones: CSV and a log-log PNG in OUT."""
    ns, gs, kinds = _sizes(sizes), _names(graphs, GRAPHS, "--graphs"), _names(rs, R_KINDS, "--r")
    out = ensure_writable_dir(out_dir)
    _one(3, "chain", False, rate)  # load the compiled kernels (numba's cache) before timing
    rows = []
    for n in ns:
        for g in gs:
            for r in kinds:
                row = _one(n, g, r == "heterogeneous", rate)
                rows.append(row)
                click.echo(
                    f"N={n:5d} {g:6s} {r:13s} plan {row['plan_s']:8.3f} s  "
                    f"re-plan {row['replan_s'] * 1e3:8.2f} ms"
                    f"  peak {row['peak_mib']:8.1f} MiB"
                )
    with open(out / "scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(13, 4))
    for g, r in sorted({(x["graph"], x["R"]) for x in rows}):
        sel = [x for x in rows if x["graph"] == g and x["R"] == r]
        ns = [x["n"] for x in sel]
        for ax, key, scale_ in zip(axs, ("plan_s", "replan_s", "peak_mib"), (1.0, 1e3, 1.0), strict=True):
            ax.loglog(ns, [x[key] * scale_ for x in sel], "o-", label=f"{g}, {r}")
    for ax, title in zip(
        axs, ("full plan (s)", "re-plan to next period (ms)", "peak traced memory (MiB)"), strict=True
    ):
        ax.set_xlabel("drones N")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "scale.png", dpi=120)
    click.echo(f"wrote {out / 'scale.csv'} and {out / 'scale.png'}")
