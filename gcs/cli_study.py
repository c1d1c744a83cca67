"""``gcs study``, ``gcs tune`` and ``gcs results``: the paper's studies from the
command line, the parameter tuner, and the results page.

A study writes ``<name>.csv``, ``<name>.json`` and its PNG figures into its folder
(default ``runs/study-<name>``) and prints its table. Runs go through a process
pool (all cores by default, ``--workers N``), or with ``--scheduler ADDRESS`` through
a Dask distributed cluster (:mod:`gcs.executors`), with a progress bar on stderr.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from .cli_params import FiniteRange, ensure_writable_dir
from .errors import GcsError
from .mission import ALPHA_MIN, R_MAX, R_MIN, Mission, field_bounds, load_mission

if TYPE_CHECKING:
    from .simulate import PlantKind

STUDY_NAMES = ("leader", "alpha", "R", "Ts", "compare")

WORKERS = click.IntRange(1, 256)
"""``--workers``: local worker processes."""

# Modules whose code changes the numbers of a study (for the freshness check of cached results).
_NUMERIC_MODULES = ("games.py", "lq.py", "metrics.py", "mission.py", "model.py", "path.py", "planning.py",
                    "plant.py", "protection.py", "rigid_body.py", "runs.py", "simulate.py", "strategy.py",
                    "studies.py", "team.py")


# --- writing a study ------------------------------------------------------------

def _clean(v: Any) -> Any:
    """JSON-safe: NaN and infinities become None, tuples lists, recursively."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def _csv_cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def write_csv(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Rows as CSV: the table's columns first, then every other key in first-seen order."""
    keys = list(columns)
    for r in rows:
        keys += [k for k in r if k not in keys]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for r in rows:
            w.writerow([_csv_cell(r.get(k)) for k in keys])


def plot_study(spec, path: Path) -> Path:
    """Draw a :class:`gcs.studies.PlotSpec` (lines with their own x values, or grouped bars) to PNG."""
    import matplotlib.pyplot as plt
    import numpy as np

    from . import plots  # noqa: F401  (selects the Agg backend)

    fig, ax = plt.subplots(figsize=(7, 4.3))
    if spec.kind == "bars":
        names = list(spec.lines)
        width = 0.8 / max(len(names), 1)
        for j, name in enumerate(names):
            xs, ys = spec.lines[name]
            ax.bar(np.asarray(xs) + (j - (len(names) - 1) / 2) * width, ys, width, label=name)
        ax.set_xticks(range(len(spec.categories)), spec.categories, rotation=12, fontsize=8)
        ax.axhline(0.0, color="k", lw=0.8)
    else:
        for name, (xs, ys) in spec.lines.items():
            ax.plot(xs, [np.nan if y is None else y for y in ys], "o-", lw=1.2, ms=4, label=name)
        styles = ["--", ":", "-.", (0, (5, 1)), (0, (3, 1, 1, 1))]
        for j, (name, y) in enumerate(spec.hlines.items()):
            if y is not None and math.isfinite(y) and (not spec.logy or y > 0):
                ax.axhline(y, ls=styles[j % len(styles)], lw=1.0, color=f"C{(j + len(spec.lines)) % 10}",
                           label=f"{name} ({y:.3g})")
    if spec.logx:
        ax.set_xscale("log")
    if spec.logy:
        ax.set_yscale("log")
    ax.set_xlabel(spec.xlabel)
    ax.set_ylabel(spec.ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(spec.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table_to_json(table, mission: Mission, extra: dict[str, Any]) -> dict[str, Any]:
    """Everything of a :class:`gcs.studies.StudyTable`, JSON-ready."""
    return _clean({
        "study": table.name, "title": table.title, "mission": mission.spec.name, "source": mission.source,
        "columns": table.columns, "rows": table.rows, "paper": table.paper, "summary": table.summary,
        "notes": table.notes, "params": table.params, "plots": [asdict(p) for p in table.plots], **extra,
    })


def table_from_json(data: dict[str, Any]):
    """Rebuild a :class:`gcs.studies.StudyTable` from :func:`table_to_json` output (None stays None)."""
    from .studies import PlotSpec, StudyTable

    def nan(v: Any) -> Any:
        return math.nan if v is None else v

    rows = [dict(r) for r in data["rows"]]
    for r in rows:
        for k in ("tatd_x_m", "tatd_y_m", "tatd_z_m", "tatd_3d_m", "formation_deviation_m", "team_cost"):
            if k in r:
                r[k] = nan(r[k])
    plots = []
    for p in data["plots"]:
        p = dict(p)
        p["lines"] = {k: (list(v[0]), [nan(y) for y in v[1]]) for k, v in p["lines"].items()}
        p["hlines"] = {k: nan(v) for k, v in p["hlines"].items()}
        plots.append(PlotSpec(**p))
    return StudyTable(name=data["study"], title=data["title"], columns=data["columns"], rows=rows, plots=plots,
                      paper=data["paper"], summary=data["summary"], notes=data["notes"], params=data["params"])


def write_study(table, mission: Mission, out: Path, extra: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``<name>.csv``, ``<name>.json`` and the PNGs of a study into ``out``."""
    from .results import write_json_atomic

    out.mkdir(parents=True, exist_ok=True)
    files = {"csv": out / f"{table.name}.csv", "json": out / f"{table.name}.json"}
    write_csv(files["csv"], table.columns, table.rows)
    for p in table.plots:
        files[p.stem] = plot_study(p, out / f"{p.stem}.png")
    write_json_atomic(files["json"], table_to_json(table, mission, extra or {}))
    return files


def source_fingerprint() -> str:
    """SHA-256 over the code that produces the numbers (not the presentation code)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in _NUMERIC_MODULES:
        p = root / name
        if p.exists():
            h.update(name.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def study_fingerprint(study, source: str) -> str:
    """Key of a study's inputs: its mission, its points (grids, variants) and the code."""
    payload = json.dumps({"mission": study.mission.spec.model_dump(mode="json"),
                          "points": [asdict(p) for p in study.points], "source": source},
                         sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


# --- building studies from the command line -------------------------------------

def _floats(text: str | None, option: str = "--values") -> list[float] | None:
    if not text:
        return None
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=option) from None
    if not vals:
        raise click.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=option)
    if len(vals) > 1000:
        raise click.BadParameter(f"at most 1000 values, got {len(vals)}", param_hint=option)
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise click.BadParameter(f"{bad[0]!r} is not a finite number", param_hint=option)
    return vals


def check_study_values(name: str, mission: Mission, values: list[float] | None, option: str = "--values") -> None:
    """Refuse grid values a study cannot run, naming the option and the allowed range:
    leaders are drone numbers 1..N, leader alphas in [ALPHA_MIN, 1], R and Ts within
    the mission schema's ranges of team.R and controller.Ts."""
    if not values:
        return
    if name == "leader":
        ok = lambda v: v == int(v) and 1 <= v <= mission.n  # noqa: E731
        allowed = f"drone numbers 1..{mission.n}"
    elif name == "alpha":
        ok, allowed = (lambda v: ALPHA_MIN <= v <= 1), f"{ALPHA_MIN:g} <= value <= 1"
    elif name in ("R", "Ts"):
        b = field_bounds("team.R[0]" if name == "R" else "controller.Ts")
        lo, hi = b.get("ge", b.get("gt")), b.get("le", b.get("lt"))
        ok, allowed = (lambda v: lo <= v <= hi), f"{lo:g} <= value <= {hi:g}"
    else:
        return
    bad = [v for v in values if not ok(v)]
    if bad:
        raise click.BadParameter(f"{bad[0]:g} is not allowed for study {name}; allowed: {allowed}", param_hint=option)


def build_study(name: str, mission: Mission, plant: PlantKind | None, values: list[float] | None,
                nonlinear_values: list[float] | None = None, table_vi: bool = True):
    """The :class:`gcs.studies.Study` of a CLI invocation."""
    from . import studies as st

    p = plant or "linear"
    if name == "leader":
        return st.leader_study(mission, [int(v) for v in values] if values else None, plant=p)
    if name == "alpha":
        return st.alpha_study(mission, values, plant=p)
    if name == "R":
        return st.r_study(mission, values, table_vi=table_vi, plant=p)
    if name == "Ts":
        plants = ("linear", "nonlinear") if plant is None else (plant,)
        return st.ts_study(mission, values, plants=plants, nonlinear_grid=nonlinear_values)
    if name == "compare":
        return st.compare_study(mission, plant=p)
    raise click.BadParameter(f"unknown study {name!r}; allowed: {', '.join(STUDY_NAMES)}")


def _mapper(workers: int | None, progress: bool, desc: str, executor=None):
    from .sweep import run_parallel

    def mapper(fn, items, costs=None):
        return run_parallel(fn, items, workers, executor, desc=desc, costs=costs, progress=progress)

    return mapper


def _scheduler_options(f):
    """``--scheduler`` and ``--scheduler-timeout`` (the execution seam of :mod:`gcs.executors`)."""
    f = click.option("--scheduler-timeout", type=FiniteRange(min=0.1, max=3600), default=10.0, show_default=True,
                     help="Seconds to wait for the --scheduler to answer and to have a worker.")(f)
    f = click.option("--scheduler", "scheduler", metavar="ADDRESS", default=None,
                     help="Run on the Dask distributed cluster of this scheduler (e.g. tcp://host:8786; "
                          "every worker needs gcs installed) instead of the local process pool "
                          "(the default, or 'local').")(f)
    return f


def _executor(scheduler: str | None, workers: int | None, timeout_s: float):
    """The executor context of ``--scheduler`` (None inside: the local pool)."""
    from .executors import LOCAL, open_executor

    if scheduler is not None and scheduler.strip().lower() != LOCAL and workers is not None:
        raise click.UsageError("--workers sizes the local pool; with --scheduler the cluster's workers "
                               "run the sweep (give one or the other)")
    return open_executor(scheduler, timeout_s)


def _normalize_study(name: str) -> str:
    for s in STUDY_NAMES:
        if s.lower() == name.lower():
            return s
    raise click.BadParameter(f"unknown study {name!r}; allowed: {', '.join(STUDY_NAMES)}")


@click.command()
@click.argument("name", metavar="leader|alpha|R|Ts|compare")
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default: runs/study-<name>).")
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option("--plant", type=click.Choice(["linear", "nonlinear"]), default=None,
              help="Plant of every run (default linear; for Ts the default flies both series).")
@click.option("--values", default=None,
              help="Comma-separated grid: leaders, leader alphas, R values or Ts values (default: the study's).")
@click.option("--nonlinear-values", default=None, help="Ts study: the nonlinear series' Ts grid (default: --values).")
@click.option("--no-table-vi", is_flag=True, help="R study: skip the paper's Table VI points.")
@_scheduler_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def study(name: str, mission: str, out_dir: str | None, workers: int | None, plant: PlantKind | None,
          values: str | None, nonlinear_values: str | None, no_table_vi: bool, scheduler: str | None,
          scheduler_timeout: float, no_progress: bool) -> None:
    """Run one of the paper's studies on MISSION: leader (Table V), alpha (Fig. 6),
    R (Fig. 9 / Table VI), Ts (Fig. 11) or compare (cooperative vs Nash vs lqr).
    Writes a CSV, a JSON and PNGs, and prints the table."""
    name = _normalize_study(name)
    m = load_mission(mission)
    vals, nl_vals = _floats(values), _floats(nonlinear_values, "--nonlinear-values")
    check_study_values(name, m, vals)
    check_study_values(name, m, nl_vals, "--nonlinear-values")
    from .studies import format_rows, run_study

    s = build_study(name, m, plant, vals, nl_vals, table_vi=not no_table_vi)
    with _executor(scheduler, workers, scheduler_timeout) as ex:
        out = ensure_writable_dir(out_dir or f"runs/study-{name}")  # once the scheduler answered
        t0 = time.perf_counter()
        table = run_study(s, _mapper(workers, not no_progress, f"study {name}", ex))
        elapsed = time.perf_counter() - t0
    meta = {"elapsed_s": elapsed, "fingerprint": study_fingerprint(s, source_fingerprint())}
    files = write_study(table, m, out, meta)
    click.echo(f"{table.title} -- mission {m.spec.name}")
    for note in table.notes:
        click.echo(f"  ({note})")
    click.echo(format_rows(table.columns, table.rows))
    click.echo(f"{len(table.rows)} rows in {elapsed:.1f} s; results in {out}/ "
               f"({', '.join(p.name for p in files.values())})")


# --- tune -----------------------------------------------------------------------

@click.command()
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option("--objective", type=click.Choice(["tatd", "tatd-x", "formation", "team-cost"]), default="tatd",
              show_default=True, help="tatd = 3-D TATD; tatd-x = the paper's x-only TATD; formation = formation "
                                      "deviation; team-cost = sum alpha_i J_i with the mission's own weights.")
@click.option("--budget", type=click.IntRange(min=6, max=100_000), default=60, show_default=True,
              help="Largest number of runs, the baseline included (at least 6: the baseline and a population of 5).")
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Output folder (default: runs/tune-<mission>-<objective>).")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), default=0, show_default=True, help="Seed of the search.")
@click.option("--alpha-min", type=FiniteRange(min=ALPHA_MIN, max=0.19), default=0.02,
              show_default=True, help="Smallest Pareto weight of any drone (below 1/N).")
@click.option("--r-range", nargs=2, type=FiniteRange(min=R_MIN, max=R_MAX), default=(0.1, 1e4), show_default=True,
              help="Bounds LO HI of every R_i (searched on a log scale), LO < HI.")
@_scheduler_options
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def tune(mission: str, objective: str, budget: int, workers: int | None, out_dir: str | None, seed: int,
         alpha_min: float, r_range: tuple[float, float], scheduler: str | None, scheduler_timeout: float,
         no_progress: bool) -> None:
    """Search the team's Pareto weights alpha and control weights R of MISSION for the
    smallest OBJECTIVE (bounded differential evolution), with the mission's strategy.
    Writes best.yaml (a mission file with the tuned team) and history.json."""
    if not r_range[0] < r_range[1]:
        raise click.BadParameter(f"LO {r_range[0]:g} must be below HI {r_range[1]:g}", param_hint="--r-range")
    m = load_mission(mission)
    if alpha_min * m.n >= 1:
        raise click.BadParameter(f"{alpha_min:g} x {m.n} drones >= 1: the weights could not sum to 1; "
                                 f"allowed: {ALPHA_MIN:g} <= value < {1 / m.n:.4g}", param_hint="--alpha-min")
    from .sweep import PoolMap
    from .tune import TuneSettings, tune_mission, write_tune

    settings = TuneSettings(objective=objective, budget=budget, seed=seed, alpha_min=alpha_min,
                            r_bounds=(float(r_range[0]), float(r_range[1])))
    with _executor(scheduler, workers, scheduler_timeout) as ex:
        out = ensure_writable_dir(out_dir or f"runs/tune-{m.spec.name}-{objective}")  # once the scheduler answered
        t0 = time.perf_counter()
        with PoolMap(workers, ex, desc=f"tune {objective}", progress=not no_progress) as pool:
            result = tune_mission(m, settings, pool)
        elapsed = time.perf_counter() - t0
    files = write_tune(result, m, out, elapsed)
    base, best = result.baseline, result.best
    click.echo(f"tune {m.spec.name}: objective {objective} ({result.objective_doc}), strategy {result.strategy}, "
               f"{len(result.history)} runs in {elapsed:.1f} s")
    cols = ("objective", "tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost_mission_weights")
    click.echo(f"  {'':<10}" + "".join(f"{c:>26}" for c in cols))
    for label, ev in (("mission", base), ("best", best)):
        values = [ev.objective] + [ev.figures.get(c, math.nan) for c in cols[1:]]
        click.echo(f"  {label:<10}" + "".join(f"{v:>26.6g}" for v in values))
    click.echo(f"  mission alpha {_fmt(base.alpha)}  R {_fmt(base.R)}")
    click.echo(f"  best    alpha {_fmt(best.alpha)}  R {_fmt(best.R)}")
    gain = (1 - best.objective / base.objective) * 100 if base.objective > 0 and math.isfinite(base.objective) else 0
    click.echo(f"  {'improved by ' + format(gain, '.2f') + ' %' if result.improved else 'no improvement found'}; "
               f"files: {', '.join(str(p) for p in files.values())}")
    failed = [ev for ev in result.history if ev.status != "ok" or not math.isfinite(ev.objective)]
    if result.history and len(failed) == len(result.history):
        first = failed[0]
        raise GcsError(f"tune {m.spec.name}: every one of the {len(failed)} runs failed "
                       f"(first: {first.status}{': ' + first.note if first.note else ''}); nothing was tuned")


def _fmt(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


# --- results --------------------------------------------------------------------

@click.command()
@click.option("--mission", "mission_path", type=click.Path(dir_okay=False), default="missions/paper.yaml",
              show_default=True)
@click.option("--out", "out_md", type=click.Path(dir_okay=False), default="docs/results.md", show_default=True)
@click.option("--workers", type=WORKERS, default=None, help="Worker processes (default: all cores).")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default="runs/results", show_default=True,
              help="Folder of the studies' CSV/JSON; a study whose JSON there is fresh (same mission, grid and "
                   "code) is reused instead of re-run.")
@click.option("--fresh", is_flag=True, help="Re-run every study even if the cache is fresh.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def results(mission_path: str, out_md: str, workers: int | None, cache_dir: str, fresh: bool,
            no_progress: bool) -> None:
    """Run the paper's studies on the paper's mission (grids sized for a few minutes on
    two cores) and write the results page: our numbers beside the paper's, the
    figures (under <out's folder>/img/) and one line per conclusion of the paper."""
    m = load_mission(mission_path)
    cache = ensure_writable_dir(cache_dir, "--cache")
    ensure_writable_dir(Path(out_md).parent, "--out")
    from .results_page import page_studies, write_page
    from .studies import run_studies

    src = source_fingerprint()
    all_studies = page_studies(m)
    tables: dict[str, Any] = {}
    runs: dict[str, dict[str, Any]] = {}
    todo = []
    for s in all_studies:
        fp = study_fingerprint(s, src)
        cached = cache / f"study-{s.name}" / f"{s.name}.json"
        if not fresh and cached.exists():
            data = json.loads(cached.read_text(encoding="utf-8"))
            if data.get("fingerprint") == fp:
                tables[s.name] = table_from_json(data)
                runs[s.name] = dict(data.get("run", {}), source="cache")
                continue
        todo.append((s, fp))
    t0 = time.perf_counter()
    cpu0 = _cpu_seconds()
    if todo:
        click.echo(f"running {', '.join(s.name for s, _ in todo)} "
                   f"({sum(len(s.points) for s, _ in todo)} plans)", err=True)
        done = run_studies([s for s, _ in todo], _mapper(workers, not no_progress, "results"))
        info = {"wall_s": time.perf_counter() - t0, "cpu_s": _cpu_seconds() - cpu0,
                "date": time.strftime("%Y-%m-%d %H:%M"), "workers": workers or _default_workers(),
                "studies": [s.name for s, _ in todo]}
        for (s, fp), table in zip(todo, done, strict=True):
            write_study(table, m, cache / f"study-{s.name}", {"fingerprint": fp, "run": info})
            tables[s.name] = table
            runs[s.name] = dict(info, source="run")
    elapsed = time.perf_counter() - t0
    from .studies import plan_times, unprotected_open_loop

    extras = {"unprotected": unprotected_open_loop(m), "plan_times_s": plan_times(m)}
    out = Path(out_md)
    sitl = out.parent / "sitl-flights.json"  # written by tools/sitl_flights.py
    if sitl.is_file():
        extras["sitl_flights"] = json.loads(sitl.read_text())
    write_page([tables[s.name] for s in all_studies], m, out, runs=runs, extras=extras)
    click.echo(f"wrote {out} and {out.parent / 'img'}/ in {elapsed:.1f} s "
               f"({sum(v['source'] == 'run' for v in runs.values())} studies run, "
               f"{sum(v['source'] == 'cache' for v in runs.values())} from {cache}/)")


def _cpu_seconds() -> float:
    """CPU time (user + system, s) of this process and of its finished children (the pool's workers)."""
    import resource

    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _default_workers() -> int:
    from .sweep import default_workers

    return default_workers()
