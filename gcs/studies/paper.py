"""The paper's studies (section III: Table V, Figs. 6, 9, 11, Table VI) and a
cooperative-versus-non-cooperative comparison, as pure orchestration.

A study is a list of :class:`Point` (one plan each, plus the runs flown on it: plans
are the expensive part, and closed / open / semi-open loop share the cooperative
game's plan) and a recipe that joins the runs' figures into a :class:`StudyTable`
(rows as dicts, plot series as lists). Nothing here reads or writes files or starts
processes: :func:`run_studies` takes the map to evaluate the points with (for
example :func:`gcs.studies.sweep.run_parallel`), and the caller writes the tables.

Every TATD is in metres from ``controller.tatd_start_s`` (5 s in the paper's
mission); ``tatd_x_m`` is the paper's one-axis figure, ``tatd_3d_m`` the 3-D one.
A point that cannot be planned (``PlanError``, e.g. an unstable sampled closed loop)
or whose run diverges (a TATD beyond :data:`DIVERGED_M` or not finite) is recorded
with that status, never raised.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeGuard

import numpy as np

from .. import metrics
from ..errors import GcsError, MissionError, PlanError
from ..games import Design
from ..mission import STRATEGIES, Mission, Strategy as StrategyName
from ..planning import UnstableLoopError, build_plan
from ..predictor import Predictor
from ..protection import InputBounds
from ..sim.runs import Run, initial_states, run_mission
from ..sim.simulate import PlantKind, simulate
from ..strategy import ClosedLoop, OpenLoop

# --- the paper's numbers (section III), for the tables "ours beside the paper's" ---

PAPER_TABLE_V: tuple[float, ...] = (3.891e-3, 3.959e-3, 358.8e-3, 3.956e-3, 4.013e-3)
"""Closed-loop TATD (x only, m) with leader 1..5, alpha = 0.2 each, R = 1."""
PAPER_LQR_TATD_M = 0.0058
"""General optimal control TATD (x only, m)."""
PAPER_R_OPT: tuple[float, ...] = (5600.0, 1005.0, 1050.0, 1050.0, 2920.0)
"""The paper's optimized open-loop control weights R_1..R_5."""
PAPER_TABLE_VI: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {
    1: ((5580, 5590, 5600, 5610, 5620), (40.8e-3, 39.4e-3, 25.6e-3, 30.2e-3, 31.4e-3)),
    2: ((985, 995, 1005, 1015, 1025), (32.8e-3, 34.3e-3, 27.4e-3, 39.7e-3, 40.5e-3)),
    3: ((1000, 1025, 1050, 1075, 1100), (39.3e-3, 40.2e-3, 25.3e-3, 25.7e-3, 41.3e-3)),
    4: ((1000, 1025, 1050, 1075, 1100), (39.3e-3, 28.8e-3, 27.7e-3, 31.8e-3, 28.5e-3)),
    5: ((2900, 2910, 2920, 2930, 2940), (39.3e-3, 35.1e-3, 30.4e-3, 31.9e-3, 44.3e-3)),
}
"""Table VI: per drone, R_i values (others at :data:`PAPER_R_OPT`) and the open-loop TATD (x only, m)."""
PAPER_R_DIVERGES_BELOW = 500.0
"""The paper: any R_i below this makes the open loop diverge."""
PAPER_OPEN_OVER_CLOSED = 5.0
"""The paper: optimized open-loop TATD is about this many times the closed loop's (R = 1)."""
PAPER_TS10_WITHIN = 0.02
"""The paper: semi-open loop with Ts = 10 s is within this share of the closed loop."""

INPUT_NAMES = ("theta_d", "phi_d", "dF_d", "r_d")
"""Names of the four inputs, in order (for the clipped-inputs column)."""

DIVERGED_M = 1.0
"""A run whose TATD (x only or 3-D) exceeds this many metres has diverged: the team's
RMS position error is then a quarter of the paper's path extent (about 4 m)."""

DEFAULT_LEADERS: tuple[int, ...] = (1, 2, 3, 4, 5)
DEFAULT_ALPHAS: tuple[float, ...] = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)
DEFAULT_R_GRID: tuple[float, ...] = (1, 10, 100, 300, 500, 1000, 3000, 10000)
DEFAULT_TS: tuple[float, ...] = (0.5, 1, 2, 5, 10, 15, 20)
COMPARE_STRATEGIES: tuple[StrategyName, ...] = ("closed", "nash", "open-nash", "lqr")

# Expected cost of a plan and of a simulation, in seconds on the paper's mission
# (64.6 s at 200 Hz, one core); only used to order the work, longest first.
_PLAN_COST = {"pareto": 1.5, "lqr": 1.5, "nash": 55.0, "open-nash": 105.0}
_SIM_COST = {"linear": 1.6, "nonlinear": 16.0}


@dataclass(frozen=True)
class Variant:
    """One run flown on a point's plan."""

    tag: str
    """Series name inside the study, e.g. ``"unaware"``."""
    strategy: StrategyName
    plant: PlantKind = "linear"
    Ts: float | None = None
    """Semi-open period in s (None: the mission's)."""
    knows_protection: bool | None = None
    """Open-loop predictor clips like the vehicle (None: the mission's)."""

    @property
    def predictor(self) -> str:
        """'aware', 'unaware' or '-' (no predictor: closed-loop strategies)."""
        if not STRATEGIES[self.strategy].open_loop:
            return "-"
        return "unaware" if self.knows_protection is False else "aware"


@dataclass(frozen=True)
class Point:
    """One plan (the base mission with ``updates`` applied) and the runs on it."""

    key: str
    """Unique within its study."""
    updates: dict = field(default_factory=dict)
    """Nested mission updates, see :meth:`gcs.mission.Mission.with_updates`."""
    variants: tuple[Variant, ...] = ()
    design: Design | None = None
    """Game design, 'continuous' or 'sampled' (None: the mission's)."""
    refused: str | None = None
    """Why this point cannot be expressed (it is then not run)."""

    def __post_init__(self) -> None:
        games = {STRATEGIES[v.strategy].game for v in self.variants}
        if len(games) > 1:
            raise ValueError(f"point {self.key}: variants play different games {sorted(games)}; one plan each")

    def cost(self, scale: float = 1.0) -> float:
        """Expected seconds to evaluate (for scheduling), ``scale`` = mission ticks / paper's."""
        if self.refused or not self.variants:
            return 0.0
        game = STRATEGIES[self.variants[0].strategy].game
        return scale * (_PLAN_COST[game] + sum(_SIM_COST[v.plant] for v in self.variants))


@dataclass(frozen=True)
class RowSpec:
    """One row of a study's table: its labels and the run (point key, variant tag) it shows."""

    labels: dict
    key: str
    tag: str


@dataclass
class PlotSpec:
    """A figure of a study: lines (x values, y values) per series, or bars."""

    stem: str
    """File name without extension."""
    title: str
    xlabel: str
    ylabel: str
    lines: dict[str, tuple[list[float], list[float]]]
    logx: bool = False
    logy: bool = True
    kind: str = "lines"
    """'lines' or 'bars' (then the x values are category positions and ``categories`` names them)."""
    categories: list[str] = field(default_factory=list)
    hlines: dict[str, float] = field(default_factory=dict)
    """Horizontal reference lines by name (e.g. the closed loop)."""


@dataclass
class StudyTable:
    """A finished study: rows for CSV/JSON, plots, the paper's values and notes."""

    name: str
    title: str
    columns: list[str]
    rows: list[dict]
    plots: list[PlotSpec]
    paper: dict[str, Any]
    """The paper's numbers this study is compared with."""
    summary: dict[str, Any]
    """Derived figures (ratios, thresholds) used by the conclusions."""
    notes: list[str]
    """Assumptions and settings a reader needs (e.g. which R was used)."""
    params: dict[str, Any]
    """The study's inputs (grids, plant), for reproducibility and cache keys."""


@dataclass
class Study:
    """Points to evaluate and the recipe that turns their runs into a table."""

    name: str
    mission: Mission
    points: list[Point]
    rows: list[RowSpec]
    finish: Callable[[list[dict]], StudyTable]
    """Called with the joined rows (labels + run figures), in the order of ``rows``."""


Mapper = Callable[..., list]
"""``mapper(fn, items, costs=...) -> [fn(item) for item in items]``, e.g. :func:`gcs.studies.sweep.run_parallel`."""


# --- evaluating one point -------------------------------------------------------


def run_record(run: Run) -> dict[str, Any]:
    """The figures a study keeps of one run: TATD per axis (m), formation deviation (m),
    team cost, total control effort, largest saturated share, timing (s), and a status
    ('ok' or 'diverged') with the axes that diverged."""
    f = run.figures
    r = run.result
    t0 = run.mission.spec.controller.tatd_start_s
    with np.errstate(all="ignore"):
        per_axis = {a: metrics.tatd(r.x, r.xd, r.t, t0, a) for a in "xyz"}
    rec = {
        "tatd_x_m": per_axis["x"],
        "tatd_y_m": per_axis["y"],
        "tatd_z_m": per_axis["z"],
        "tatd_3d_m": f["tatd_3d_m"],
        "formation_deviation_m": f["formation_deviation_m"],
        "team_cost": f["team_cost"],
        "control_effort": float(np.sum(f["control_effort"])),
        "max_saturated_share": float(np.max(f["saturated_share"])),
        "plan_time_s": f["plan_time_s"],
        "sim_time_s": f["sim_time_s"],
    }
    clipped = np.any(r.saturated, axis=(0, 1))  # per input, over ticks and drones
    ticks = np.nonzero(np.any(r.saturated, axis=(1, 2)))[0]
    rec["clipped_inputs"] = ",".join(name for name, c in zip(INPUT_NAMES, clipped, strict=False) if c)
    rec["last_clip_s"] = float(r.t[ticks[-1]]) if len(ticks) else None
    bad = [a for a, v in per_axis.items() if not (math.isfinite(v) and v <= DIVERGED_M)]
    rec["diverged_axes"] = "".join(bad)
    rec["status"] = "diverged" if bad or not math.isfinite(f["tatd_3d_m"]) else "ok"
    rec["note"] = f"TATD beyond {DIVERGED_M:g} m on axis {', '.join(bad)}" if bad else ""
    return rec


def _failed(status: str, note: str) -> dict[str, Any]:
    nan = float("nan")
    return {
        "tatd_x_m": nan,
        "tatd_y_m": nan,
        "tatd_z_m": nan,
        "tatd_3d_m": nan,
        "formation_deviation_m": nan,
        "team_cost": nan,
        "control_effort": nan,
        "max_saturated_share": nan,
        "plan_time_s": nan,
        "sim_time_s": nan,
        "diverged_axes": "",
        "clipped_inputs": "",
        "last_clip_s": None,
        "status": status,
        "note": note,
    }


def evaluate_point(job: tuple[Mission, Point]) -> list[dict[str, Any]]:
    """Plan the point once and fly each variant on that plan; one record per variant.

    Never raises for a failing point: a :class:`PlanError` gives status
    'plan-error' (for every variant), another gcs or numerical error 'error'.
    """
    base, point = job
    if point.refused is not None:
        return [dict(_failed("refused", point.refused), tag=v.tag) for v in point.variants]
    out: list[dict[str, Any]] = []
    try:
        mission = base.with_updates(point.updates) if point.updates else base
    except MissionError as err:
        return [dict(_failed("refused", _last_line(str(err))), tag=v.tag) for v in point.variants]
    plan = None
    plan_error: str | None = None
    for v in point.variants:
        head = {"tag": v.tag, "strategy": v.strategy, "plant": v.plant, "predictor": v.predictor}
        if plan_error is not None:
            out.append(head | _failed("plan-error", plan_error))
            continue
        try:
            with np.errstate(all="ignore"):
                run = run_mission(
                    mission,
                    v.strategy,
                    plant=v.plant,
                    Ts=v.Ts,
                    design=point.design,
                    knows_protection=v.knows_protection,
                    plan=plan,
                )
            plan = run.plan
            rec = run_record(run)
            rec["Ts_s"] = run.figures["Ts_s"] if v.strategy == "semi-open" else None
            out.append(head | rec)
        except PlanError as err:
            plan_error = str(err)
            out.append(head | _failed("plan-error", plan_error) | _x_alone(mission, point, v, err))
        except (GcsError, ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as err:
            out.append(head | _failed("error", f"{type(err).__name__}: {err}"))
    return out


def _x_alone(mission: Mission, point: Point, v: Variant, err: PlanError) -> dict[str, Any]:
    """For a plan refused because an axis other than x is unstable: the x-only TATD of
    the same plan flown with the stability check limited to x (``tatd_x_alone_m``, m;
    the row keeps its status 'plan-error' and NaN figures), and the
    unstable axes (``unstable_axes``). On the linear plant the axes are exactly
    decoupled (block-diagonal model and law, the protection clips each input on its
    own), so this is the x axis flown alone. Empty for any other refusal or plant."""
    if not isinstance(err, UnstableLoopError):
        return {}
    out: dict[str, Any] = {"unstable_axes": ",".join(err.unstable_axes)}
    if "x" in err.unstable_axes or v.plant != "linear":
        return out
    try:
        with np.errstate(all="ignore"):
            plan = build_plan(mission, strategy=v.strategy, design=point.design, check_axes=("x",))
            run = run_mission(
                mission,
                v.strategy,
                plant=v.plant,
                Ts=v.Ts,
                design=point.design,
                knows_protection=v.knows_protection,
                plan=plan,
            )
    except (GcsError, ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError):
        return out
    t0 = mission.spec.controller.tatd_start_s
    with np.errstate(all="ignore"):
        out["tatd_x_alone_m"] = metrics.tatd(run.result.x, run.result.xd, run.result.t, t0, "x")
    return out


def _last_line(message: str) -> str:
    """The field-level line of a :class:`MissionError` (drop the file header)."""
    return message.strip().splitlines()[-1].strip()


def _tick_scale(mission: Mission) -> float:
    """Mission ticks relative to the paper's 64.6 s at 200 Hz (for cost estimates)."""
    from ..planning import mission_path

    ticks = mission_path(mission).duration * mission.spec.controller.command_rate_hz
    return max(ticks / (64.6 * 200.0), 0.01)


def run_studies(studies: Sequence[Study], mapper: Mapper | None = None) -> list[StudyTable]:
    """Evaluate every point of every study in one map (so the longest points of all
    studies are scheduled first) and build each study's table."""
    jobs: list[tuple[Mission, Point]] = []
    costs: list[float] = []
    where: list[tuple[int, str]] = []
    for si, s in enumerate(studies):
        scale = _tick_scale(s.mission)
        for p in s.points:
            jobs.append((s.mission, p))
            costs.append(p.cost(scale))
            where.append((si, p.key))
    if mapper is None:
        results = [evaluate_point(j) for j in jobs]
    else:
        results = mapper(evaluate_point, jobs, costs=costs)
    by_study: list[dict[tuple[str, str], dict]] = [{} for _ in studies]
    for (si, key), recs in zip(where, results, strict=True):
        for rec in recs:
            by_study[si][(key, rec["tag"])] = rec
    tables = []
    for si, s in enumerate(studies):
        rows = []
        for spec in s.rows:
            got = by_study[si].get((spec.key, spec.tag))
            if got is None:
                got = _failed("error", f"no run for {spec.key}/{spec.tag}")
            rows.append(dict(spec.labels) | got)
        tables.append(s.finish(rows))
    return tables


def run_study(study: Study, mapper: Mapper | None = None) -> StudyTable:
    """:func:`run_studies` for one study."""
    return run_studies([study], mapper)[0]


# --- helpers for the tables -----------------------------------------------------


def _finite(v: Any) -> TypeGuard[float]:
    return isinstance(v, int | float) and math.isfinite(v)


def _ok(row: dict) -> bool:
    return row.get("status") == "ok"


def _ys(rows: Sequence[dict], col: str, only_ok: bool = False) -> list[float]:
    """Column values as floats, NaN where missing (or not 'ok' if ``only_ok``)."""
    out = []
    for r in rows:
        v = r.get(col)
        out.append(float(v) if _finite(v) and (not only_ok or r.get("status") in ("ok", "diverged")) else math.nan)
    return out


def _ratio(a: float, b: float) -> float:
    return a / b if _finite(a) and _finite(b) and b != 0 else math.nan


def format_rows(columns: Sequence[str], rows: Sequence[dict], float_digits: int = 4) -> str:
    """A fixed-width text table of ``rows`` restricted to ``columns`` (for stdout)."""

    def cell(v: Any) -> str:
        if v is None:
            return "-"
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.{float_digits}g}"
        return str(v)

    body = [[cell(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(b[i]) for b in body]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


_RUN_COLUMNS = ["tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost", "status"]


# --- Table V: leader ------------------------------------------------------------


def leader_study(mission: Mission, leaders: Sequence[int] | None = None, plant: PlantKind = "linear") -> Study:
    """Table V: closed-loop TATD with each drone as the leader (others' settings as in the mission)."""
    leaders = tuple(leaders or range(1, mission.n + 1))
    points = [
        Point(f"leader={ld}", {"team": {"leader": int(ld)}}, (Variant("closed", "closed", plant),)) for ld in leaders
    ]
    rows = [RowSpec({"leader": int(ld)}, f"leader={ld}", "closed") for ld in leaders]

    def finish(joined: list[dict]) -> StudyTable:
        paper = PAPER_TABLE_V if mission.n == len(PAPER_TABLE_V) else ()
        for r in joined:
            r["paper_tatd_x_m"] = paper[r["leader"] - 1] if paper and r["leader"] <= len(paper) else None
        xs = [float(r["leader"]) for r in joined]
        lines = {"ours, x only": (xs, _ys(joined, "tatd_x_m")), "ours, 3-D": (xs, _ys(joined, "tatd_3d_m"))}
        if paper:
            lines["paper (x only)"] = (xs, [r["paper_tatd_x_m"] for r in joined])
        ok = [r for r in joined if _ok(r)]
        spread = (max(r["tatd_x_m"] for r in ok) / min(r["tatd_x_m"] for r in ok)) if ok else math.nan
        worst = max(ok, key=lambda r: r["tatd_x_m"])["leader"] if ok else None
        return StudyTable(
            name="leader",
            title="Closed-loop TATD for each choice of leader (Table V)",
            columns=[
                "leader",
                "tatd_x_m",
                "paper_tatd_x_m",
                "tatd_3d_m",
                "formation_deviation_m",
                "team_cost",
                "status",
            ],
            rows=joined,
            plots=[PlotSpec("study-leader", "TATD by leader (closed loop)", "leader", "TATD [m]", lines)],
            paper={"tatd_x_m": list(paper)},
            summary={"max_over_min_x": spread, "worst_leader": worst},
            notes=[f"closed loop, {plant} plant, team alpha and R as in the mission"],
            params={"leaders": list(leaders), "plant": plant},
        )

    return Study("leader", mission, points, rows, finish)


# --- Fig. 6: alpha --------------------------------------------------------------


def leader_alpha(alpha_leader: float, n: int, leader: int) -> list[float]:
    """Pareto weights with the leader (1-based) at ``alpha_leader`` and the rest sharing 1 - alpha_leader."""
    rest = (1.0 - alpha_leader) / (n - 1)
    return [float(alpha_leader) if i == leader - 1 else rest for i in range(n)]


def alpha_study(
    mission: Mission, alphas: Sequence[float] | None = None, plant: PlantKind = "linear", sampled_series: bool = True
) -> Study:
    """Fig. 6: closed-loop TATD against the leader's Pareto weight, the leader tracking
    formation and path or the path only; plus general optimal control (lqr) as a line.

    ``sampled_series`` adds the formation-and-path case with the exact sampled-data
    design, to separate the game's own stability from the emulation design's
    discretization. alpha_l = 1 is refused by the mission schema (the followers'
    weights would be 0 and u_i scales with 1/alpha_i).
    """
    alphas = tuple(alphas or DEFAULT_ALPHAS)
    leader = mission.spec.team.leader
    cases: list[tuple[str, bool, Design | None]] = [("formation+path", True, None), ("path only", False, None)]
    if sampled_series and mission.spec.controller.design != "sampled":
        cases.append(("formation+path, sampled design", True, "sampled"))
    points: list[Point] = []
    rows: list[RowSpec] = []
    for a in alphas:
        for case, tracks, design in cases:
            key = f"alpha={a:g}/{case}"
            upd = {"team": {"alpha": leader_alpha(a, mission.n, leader), "leader_tracks_formation": tracks}}
            refused = None
            try:
                mission.with_updates(upd)
            except MissionError as err:
                refused = _last_line(str(err))
            points.append(Point(key, upd, (Variant("closed", "closed", plant),), design=design, refused=refused))
            rows.append(
                RowSpec(
                    {"alpha_leader": float(a), "case": case, "design": design or mission.spec.controller.design},
                    key,
                    "closed",
                )
            )
    points.append(Point("lqr", {}, (Variant("lqr", "lqr", plant),)))
    rows.append(
        RowSpec(
            {"alpha_leader": None, "case": "general optimal control (lqr)", "design": mission.spec.controller.design},
            "lqr",
            "lqr",
        )
    )

    def finish(joined: list[dict]) -> StudyTable:
        lqr = joined[-1]
        by_case: dict[str, list[dict]] = {}
        for r in joined[:-1]:
            by_case.setdefault(r["case"], []).append(r)
        lines = {}
        for case, rs in by_case.items():
            good = [r for r in rs if _ok(r)]
            lines[case] = ([r["alpha_leader"] for r in good], [r["tatd_x_m"] for r in good])
        summary = _alpha_summary(by_case, lqr)
        return StudyTable(
            name="alpha",
            title="Closed-loop TATD against the leader's Pareto weight (Fig. 6)",
            columns=[
                "alpha_leader",
                "case",
                "design",
                "tatd_x_m",
                "tatd_3d_m",
                "formation_deviation_m",
                "team_cost",
                "status",
                "note",
            ],
            rows=joined,
            plots=[
                PlotSpec(
                    "study-alpha",
                    "TATD (x only) against the leader's weight",
                    "alpha of the leader",
                    "TATD x only [m]",
                    lines,
                    hlines={"general optimal control (lqr)": lqr["tatd_x_m"]},
                )
            ],
            paper={
                "lqr_tatd_x_m": PAPER_LQR_TATD_M,
                "claims": [
                    "formation+path below path only",
                    "TATD falls as the leader's weight grows",
                    "100 % leader weight unstable",
                    "cooperative below lqr",
                ],
            },
            summary=summary,
            notes=[
                f"closed loop, {plant} plant; the other drones share 1 - alpha_l equally; R as in the mission",
                "alpha_l = 1 is refused by the mission schema",
            ],
            params={"alphas": list(alphas), "plant": plant, "sampled_series": len(cases) == 3},
        )

    return Study("alpha", mission, points, rows, finish)


def _alpha_summary(by_case: dict[str, list[dict]], lqr: dict) -> dict[str, Any]:
    """Which of the paper's Fig. 6 claims hold in these rows."""
    fp = {r["alpha_leader"]: r for r in by_case.get("formation+path", [])}
    po = {r["alpha_leader"]: r for r in by_case.get("path only", [])}
    both = [a for a in fp if a in po and _ok(fp[a]) and _ok(po[a])]
    below = [a for a in both if fp[a]["tatd_x_m"] < po[a]["tatd_x_m"]]

    def falls(rows: list[dict]) -> bool | None:
        ys = [r["tatd_x_m"] for r in sorted(rows, key=lambda r: r["alpha_leader"]) if _ok(r)]
        return None if len(ys) < 2 else all(b <= a * (1 + 1e-9) for a, b in zip(ys, ys[1:], strict=False))

    def first_unstable(rows: list[dict]) -> float | None:
        bad = [r["alpha_leader"] for r in rows if r["status"] in ("plan-error", "diverged")]
        return min(bad) if bad else None

    refused = sorted({r["alpha_leader"] for rs in by_case.values() for r in rs if r["status"] == "refused"})
    refusal = next((r["note"] for rs in by_case.values() for r in rs if r["status"] == "refused"), None)
    coop_ok = [r for rs in by_case.values() for r in rs if _ok(r)]
    best = min(coop_ok, key=lambda r: r["tatd_x_m"]) if coop_ok else None
    return {
        "alphas_compared": len(both),
        "formation_below_path_only": len(below),
        "falls": {case: falls(rs) for case, rs in by_case.items()},
        "first_unstable": {case: first_unstable(rs) for case, rs in by_case.items()},
        "refused_alphas": refused,
        "refusal": refusal,
        "lqr_tatd_x_m": lqr["tatd_x_m"],
        "lqr_formation_deviation_m": lqr["formation_deviation_m"],
        "coop_below_lqr": sum(r["tatd_x_m"] < lqr["tatd_x_m"] for r in coop_ok),
        "coop_runs": len(coop_ok),
        "coop_formation_below_lqr": sum(r["formation_deviation_m"] < lqr["formation_deviation_m"] for r in coop_ok),
        "best": None if best is None else {k: best[k] for k in ("alpha_leader", "case", "tatd_x_m")},
    }


# --- Fig. 9 / Table VI: R -------------------------------------------------------


def r_study(
    mission: Mission,
    grid: Sequence[float] | None = None,
    table_vi: bool = True,
    r_opt: Sequence[float] = PAPER_R_OPT,
    plant: PlantKind = "linear",
    aware_on_table_vi: bool = True,
    table_vi_index: Sequence[int] = (0, 1, 2, 3, 4),
) -> Study:
    """Fig. 9 / Table VI: open-loop TATD with one drone's R_i swept at a time, the
    others at ``r_opt`` (the paper's optimized weights), inclination protection at
    the plant, for the predictor that ignores the protection (the paper's, 'unaware')
    and the one that clips like the vehicle ('aware'). Adds the closed loop with the
    mission's own R (the paper's R = 1 reference of the "about 5x" claim) and with
    ``r_opt``. ``aware_on_table_vi=False`` flies only the unaware predictor at the
    Table VI points, and ``table_vi_index`` picks which of each row's five points to fly
    (both to save time)."""
    n = mission.n
    r_opt = [float(r) for r in r_opt]
    if len(r_opt) != n:
        raise ValueError(f"r_opt needs {n} values, got {len(r_opt)}")
    grid = tuple(float(g) for g in (grid or DEFAULT_R_GRID))
    both = (
        Variant("unaware", "open", plant, knows_protection=False),
        Variant("aware", "open", plant, knows_protection=True),
    )
    points: dict[str, Point] = {}
    rows: list[RowSpec] = []

    def key_of(R: list[float]) -> str:
        return "R=" + ",".join(f"{r:g}" for r in R)

    for i in range(n):
        row_vi = PAPER_TABLE_VI.get(i + 1, ((), ()))[0] if table_vi and n == len(PAPER_R_OPT) else ()
        tv = tuple(row_vi[j] for j in table_vi_index if j < len(row_vi))
        values = sorted(set(grid) | {float(v) for v in tv} | {r_opt[i]})  # r_opt: the sweep's common point
        for v in values:
            R = list(r_opt)
            R[i] = v
            key = key_of(R)
            on_grid = v in grid or v == r_opt[i]
            variants = both if on_grid or aware_on_table_vi else both[:1]
            old = points.get(key)
            if old is None or len(old.variants) < len(variants):
                points[key] = Point(key, {"team": {"R": R}}, variants)
            paper_v = None
            if v in tv:
                paper_v = PAPER_TABLE_VI[i + 1][1][list(row_vi).index(v)]
            for tag in [x.tag for x in variants]:
                rows.append(
                    RowSpec({"drone": i + 1, "R_i": v, "table_vi": v in tv, "paper_tatd_x_m": paper_v}, key, tag)
                )
    ref_key = "closed, mission R"
    points[ref_key] = Point(ref_key, {}, (Variant("closed", "closed", plant),))
    opt_key = key_of(r_opt)  # the closed loop with r_opt shares the plan of the sweep's common point
    closed = Variant("closed", "closed", plant)
    if opt_key in points:
        points[opt_key] = Point(opt_key, points[opt_key].updates, points[opt_key].variants + (closed,))
    else:
        points[opt_key] = Point(opt_key, {"team": {"R": r_opt}}, (closed,))
    rows.append(
        RowSpec(
            {
                "drone": None,
                "R_i": None,
                "table_vi": False,
                "paper_tatd_x_m": None,
                "reference": "closed loop, mission R",
            },
            ref_key,
            "closed",
        )
    )
    rows.append(
        RowSpec(
            {
                "drone": None,
                "R_i": None,
                "table_vi": False,
                "paper_tatd_x_m": None,
                "reference": "closed loop, optimized R",
            },
            opt_key,
            "closed",
        )
    )
    mission_R = [r if not isinstance(r, list) else r[0] for r in mission.spec.team.R]

    def finish(joined: list[dict]) -> StudyTable:
        for r in joined:
            r.setdefault("reference", "")
            r["predictor"] = r.get("predictor") or r.get("tag")
        sweep = [r for r in joined if r["drone"] is not None]
        closed_ref, closed_opt = joined[-2], joined[-1]
        plots = []
        for tag, label in (
            ("unaware", "predictor ignores the protection (paper)"),
            ("aware", "predictor clips like the vehicle"),
        ):
            lines = {}
            for i in range(n):
                rs = sorted((r for r in sweep if r["drone"] == i + 1 and r["tag"] == tag), key=lambda r: r["R_i"])
                lines[f"R_{i + 1}"] = ([r["R_i"] for r in rs], _ys(rs, "tatd_x_m", only_ok=True))
            plots.append(
                PlotSpec(
                    f"study-R-{tag}",
                    f"open loop, {label}",
                    "R_i (others at the paper's optimum)",
                    "TATD x only [m]",
                    lines,
                    logx=True,
                    hlines={"closed loop, mission R": closed_ref["tatd_x_m"], "divergence threshold": DIVERGED_M},
                )
            )
        summary = _r_summary(sweep, n, r_opt, closed_ref, closed_opt)
        return StudyTable(
            name="R",
            title="Open-loop TATD against each drone's control weight R_i (Fig. 9, Table VI)",
            columns=[
                "drone",
                "R_i",
                "predictor",
                "tatd_x_m",
                "paper_tatd_x_m",
                "tatd_3d_m",
                "diverged_axes",
                "clipped_inputs",
                "last_clip_s",
                "status",
                "reference",
            ],
            rows=joined,
            plots=plots,
            paper={
                "r_opt": list(PAPER_R_OPT),
                "table_vi": {str(k): [list(a), list(b)] for k, (a, b) in PAPER_TABLE_VI.items()},
                "diverges_below": PAPER_R_DIVERGES_BELOW,
                "open_over_closed": PAPER_OPEN_OVER_CLOSED,
            },
            summary=summary,
            notes=[
                f"open loop, {plant} plant, protection always applied at the plant; the others' R at "
                f"{r_opt}; closed-loop references with the mission's R {mission_R} and with the optimized R"
            ],
            params={
                "grid": list(grid),
                "table_vi": table_vi,
                "r_opt": r_opt,
                "plant": plant,
                "aware_on_table_vi": aware_on_table_vi,
                "table_vi_index": list(table_vi_index),
            },
        )

    return Study("R", mission, list(points.values()), rows, finish)


def _x_ok(row: dict) -> bool:
    """The run flew and its x-only TATD stayed below :data:`DIVERGED_M`."""
    return (
        row.get("status") in ("ok", "diverged")
        and "x" not in row.get("diverged_axes", "x")
        and _finite(row.get("tatd_x_m"))
    )


def _r_summary(sweep: list[dict], n: int, r_opt: list[float], closed_ref: dict, closed_opt: dict) -> dict[str, Any]:
    """Divergence thresholds per drone and predictor, the best R_i, the open/closed ratio."""
    out: dict[str, Any] = {
        "closed_mission_R_tatd_x_m": closed_ref["tatd_x_m"],
        "closed_r_opt_tatd_x_m": closed_opt["tatd_x_m"],
    }
    for tag in ("unaware", "aware"):
        thr, best = {}, {}
        for i in range(n):
            rs = sorted((r for r in sweep if r["drone"] == i + 1 and r["tag"] == tag), key=lambda r: r["R_i"])
            # the paper's study is on the x axis: a run counts as diverged when x does
            bad = [r["R_i"] for r in rs if not _x_ok(r)]
            good = [r for r in rs if _x_ok(r)]
            # the largest R_i that diverged, and the smallest at or above it that did not
            thr[i + 1] = {
                "largest_diverged": max(bad) if bad else None,
                "smallest_stable_above": min((r["R_i"] for r in good if not bad or r["R_i"] > max(bad)), default=None),
            }
            b = min(good, key=lambda r: r["tatd_x_m"]) if good else None
            best[i + 1] = None if b is None else {"R_i": b["R_i"], "tatd_x_m": b["tatd_x_m"]}
        out[tag] = {"threshold": thr, "best": best}
    base = [r for r in sweep if r["R_i"] == r_opt[r["drone"] - 1]]
    for tag in ("unaware", "aware"):
        at = next((r for r in base if r["tag"] == tag), None)
        out[f"{tag}_at_r_opt"] = (
            None
            if at is None
            else {
                "tatd_x_m": at["tatd_x_m"],
                "tatd_3d_m": at["tatd_3d_m"],
                "status": at["status"],
                "diverged_axes": at["diverged_axes"],
                "clipped_inputs": at["clipped_inputs"],
                "last_clip_s": at["last_clip_s"],
                "over_closed_mission_R": _ratio(at["tatd_x_m"], closed_ref["tatd_x_m"]),
                "over_closed_r_opt": _ratio(at["tatd_x_m"], closed_opt["tatd_x_m"]),
            }
        )
    return out


# --- Fig. 11: Ts ----------------------------------------------------------------

TS_SERIES: dict[str, tuple[PlantKind, bool]] = {
    "linear plant, unaware predictor": ("linear", False),
    "nonlinear plant, aware predictor": ("nonlinear", True),
}
"""The Ts study's series: (plant, predictor knows the protection). The first is the
paper's predictor on the model it was designed on; the second isolates model mismatch."""


def ts_study(
    mission: Mission,
    Ts_grid: Sequence[float] | None = None,
    r_opt: Sequence[float] | None = PAPER_R_OPT,
    plants: Sequence[str] = ("linear", "nonlinear"),
    nonlinear_grid: Sequence[float] | None = None,
    one_tick: bool = True,
) -> Study:
    """Fig. 11: semi-open-loop TATD against the period Ts, with the closed loop and the
    open loop of the same plant and predictor as reference lines.

    ``r_opt``: the control weights used (the paper's optimized open-loop R, as the
    paper does; None keeps the mission's). ``plants`` selects the series of
    :data:`TS_SERIES`; ``nonlinear_grid`` (default: ``Ts_grid``) can be shorter since
    a nonlinear run costs about ten linear ones. ``one_tick`` adds Ts = one command
    period to the linear series, which must equal the closed loop.
    """
    Ts_grid = tuple(float(t) for t in (Ts_grid or DEFAULT_TS))
    nl_grid = tuple(float(t) for t in (nonlinear_grid or Ts_grid))
    upd = {"team": {"R": [float(r) for r in r_opt]}} if r_opt is not None else {}
    tick = 1.0 / mission.spec.controller.command_rate_hz
    points: list[Point] = []
    rows: list[RowSpec] = []
    for name, (plant, knows) in TS_SERIES.items():
        if plant not in plants:
            continue
        grid = Ts_grid if plant == "linear" else nl_grid
        if plant == "linear" and one_tick:
            grid = (tick,) + tuple(t for t in grid if t != tick)
        refs = [
            Variant(f"{name}|closed", "closed", plant),
            Variant(f"{name}|open", "open", plant, knows_protection=knows),
        ]
        semis = [Variant(f"{name}|Ts={t:g}", "semi-open", plant, Ts=t, knows_protection=knows) for t in grid]
        # one plan per chunk of runs worth about four linear simulations
        per = 1 if plant == "nonlinear" else 4
        runs = refs + semis
        for c in range(0, len(runs), per):
            chunk = tuple(runs[c : c + per])
            key = f"{name}|chunk{c // per}"
            points.append(Point(key, upd, chunk))
            for v in chunk:
                if v.strategy == "semi-open":
                    lab = {"series": name, "Ts_s": v.Ts, "reference": ""}
                else:
                    lab = {"series": name, "Ts_s": None, "reference": f"{v.strategy} loop"}
                rows.append(RowSpec(lab | {"plant": plant, "one_tick": plant == "linear" and v.Ts == tick}, key, v.tag))

    def finish(joined: list[dict]) -> StudyTable:
        summary: dict[str, Any] = {}
        lines, hl = {}, {}
        lines3 = {}
        for name in TS_SERIES:
            rs = [r for r in joined if r["series"] == name]
            if not rs:
                continue
            closed = next(r for r in rs if r["reference"] == "closed loop")
            opened = next(r for r in rs if r["reference"] == "open loop")
            semi = sorted((r for r in rs if not r["reference"]), key=lambda r: r["Ts_s"])
            for r in rs:
                r["over_closed_x"] = _ratio(r["tatd_x_m"], closed["tatd_x_m"]) - 1.0
                r["over_closed_3d"] = _ratio(r["tatd_3d_m"], closed["tatd_3d_m"]) - 1.0
            shown = [r for r in semi if not r["one_tick"]]
            lines[name] = ([r["Ts_s"] for r in shown], _ys(shown, "tatd_x_m", only_ok=True))
            lines3[name] = ([r["Ts_s"] for r in shown], _ys(shown, "tatd_3d_m", only_ok=True))
            hl[f"closed loop, {closed['plant']} plant"] = closed["tatd_x_m"]
            hl[f"open loop, {name}"] = opened["tatd_x_m"]
            summary[name] = _ts_summary(semi, closed, opened)
        return StudyTable(
            name="Ts",
            title="Semi-open-loop TATD against the re-planning period Ts (Fig. 11)",
            columns=[
                "series",
                "Ts_s",
                "reference",
                "tatd_x_m",
                "over_closed_x",
                "tatd_3d_m",
                "over_closed_3d",
                "max_saturated_share",
                "diverged_axes",
                "status",
            ],
            rows=joined,
            plots=[
                PlotSpec(
                    "study-Ts",
                    "semi-open loop: TATD (x only) against Ts",
                    "Ts [s]",
                    "TATD x only [m]",
                    lines,
                    hlines=hl,
                ),
                PlotSpec(
                    "study-Ts-3d",
                    "semi-open loop: TATD (3-D) against Ts",
                    "Ts [s]",
                    "TATD 3-D [m]",
                    lines3,
                    hlines=dict(_hl3(joined)),
                ),
            ],
            paper={
                "ts10_within": PAPER_TS10_WITHIN,
                "claims": [
                    "shorter Ts, lower TATD",
                    "bounded below by closed loop, above by open loop",
                    "Ts = 10 s within 2 % of closed loop",
                ],
            },
            summary=summary,
            notes=[
                (
                    "control weights R = " + str([float(r) for r in r_opt]) + " (the paper's optimized open-loop R, "
                    "as the paper uses for its semi-open study)"
                )
                if r_opt is not None
                else "mission's R",
                f"one command tick = {tick:g} s",
            ],
            params={
                "Ts": list(Ts_grid),
                "nonlinear_Ts": list(nl_grid),
                "plants": list(plants),
                "r_opt": None if r_opt is None else [float(r) for r in r_opt],
                "one_tick": one_tick,
            },
        )

    return Study("Ts", mission, points, rows, finish)


def _hl3(joined: list[dict]) -> dict[str, float]:
    out = {}
    for r in joined:
        if r["reference"] == "closed loop":
            out[f"closed loop, {r['plant']} plant"] = r["tatd_3d_m"]
        elif r["reference"]:
            out[f"open loop, {r['series']}"] = r["tatd_3d_m"]
    return out


def _ts_summary(semi: list[dict], closed: dict, opened: dict) -> dict[str, Any]:
    """Monotonicity in Ts, the bounds, Ts = 10 s against the closed loop, one tick = closed."""
    shown = [r for r in semi if not r["one_tick"]]

    def monotone(col: str) -> bool | None:
        ys = [r[col] for r in shown]
        if not ys or not all(_finite(y) for y in ys):
            return None
        return all(b >= a * (1 - 1e-9) for a, b in zip(ys, ys[1:], strict=False))

    tick = next((r for r in semi if r["one_tick"]), None)
    ts10 = next((r for r in shown if r["Ts_s"] == 10.0), None)
    within = [r["Ts_s"] for r in shown if _finite(r["over_closed_x"]) and r["over_closed_x"] <= PAPER_TS10_WITHIN]
    lo = closed["tatd_x_m"]
    hi = opened["tatd_x_m"]
    return {
        "closed_x": lo,
        "open_x": hi,
        "closed_3d": closed["tatd_3d_m"],
        "open_3d": opened["tatd_3d_m"],
        "monotone_x": monotone("tatd_x_m"),
        "monotone_3d": monotone("tatd_3d_m"),
        "above_closed_x": all(_finite(r["tatd_x_m"]) and r["tatd_x_m"] >= lo * (1 - 1e-9) for r in shown),
        "below_open_x": all(_finite(r["tatd_x_m"]) and r["tatd_x_m"] <= hi * (1 + 1e-9) for r in shown),
        "below_open_3d": all(
            _finite(r["tatd_3d_m"]) and r["tatd_3d_m"] <= opened["tatd_3d_m"] * (1 + 1e-9) for r in shown
        ),
        "ts10_over_closed_x": None if ts10 is None else ts10["over_closed_x"],
        "ts10_over_closed_3d": None if ts10 is None else ts10["over_closed_3d"],
        "largest_Ts_within_2pct_x": max(within) if within else None,
        "one_tick_minus_closed_x": None if tick is None else abs(tick["tatd_x_m"] - lo),
        "one_tick_minus_closed_3d": None if tick is None else abs(tick["tatd_3d_m"] - closed["tatd_3d_m"]),
    }


# --- cooperative vs Nash vs lqr -------------------------------------------------


def compare_study(
    mission: Mission, strategies: Sequence[StrategyName] = COMPARE_STRATEGIES, plant: PlantKind = "linear"
) -> Study:
    """Cooperative (Pareto) closed loop against feedback Nash, open-loop Nash and
    general optimal control (independent LQR), all in closed loop on the mission as given."""
    points = [Point(s, {}, (Variant(s, s, plant),)) for s in strategies]
    rows = [RowSpec({"controller": _CONTROLLER_NAMES.get(s, s)}, s, s) for s in strategies]

    def finish(joined: list[dict]) -> StudyTable:
        ref = next((r for r in joined if r["strategy"] == "closed"), None)
        for r in joined:
            for col in ("tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost"):
                r[f"{col}_vs_coop"] = _ratio(r[col], ref[col]) - 1.0 if ref else math.nan
        cats = [r["controller"] for r in joined]
        pos = [float(i) for i in range(len(joined))]
        lines = {
            label: (pos, [100.0 * v for v in _ys(joined, f"{col}_vs_coop")])
            for label, col in (
                ("TATD x only", "tatd_x_m"),
                ("TATD 3-D", "tatd_3d_m"),
                ("formation deviation", "formation_deviation_m"),
                ("team cost", "team_cost"),
            )
        }
        ok = [r for r in joined if _ok(r)]
        best = {
            col: min(ok, key=lambda r: r[col])["controller"] if ok else None
            for col in ("tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost")
        }
        return StudyTable(
            name="compare",
            title="Cooperative game against Nash games and general optimal control",
            columns=[
                "controller",
                "tatd_x_m",
                "tatd_3d_m",
                "formation_deviation_m",
                "team_cost",
                "control_effort",
                "plan_time_s",
                "status",
            ],
            rows=joined,
            plots=[
                PlotSpec(
                    "study-compare",
                    "closed loop: each controller relative to the cooperative game",
                    "",
                    "difference to the cooperative game [%]",
                    lines,
                    logy=False,
                    kind="bars",
                    categories=cats,
                )
            ],
            paper={
                "lqr_tatd_x_m": PAPER_LQR_TATD_M,
                "claims": ["cooperative significantly better than non-cooperative and general optimal control"],
            },
            summary={"best": best},
            notes=[
                f"closed loop, {plant} plant, the mission's alpha and R; team cost = sum alpha_i J_i with the "
                "mission's weights for every controller (one yardstick)"
            ],
            params={"strategies": list(strategies), "plant": plant},
        )

    return Study("compare", mission, points, rows, finish)


_CONTROLLER_NAMES = {
    "closed": "cooperative (Pareto)",
    "nash": "feedback Nash",
    "open-nash": "open-loop Nash",
    "lqr": "general optimal control (lqr)",
}

STUDIES: dict[str, Callable[..., Study]] = {
    "leader": leader_study,
    "alpha": alpha_study,
    "R": r_study,
    "Ts": ts_study,
    "compare": compare_study,
}
"""Study builders by name."""


# --- figures of the page outside the sweeps -------------------------------------


def unprotected_open_loop(mission: Mission) -> dict[str, Any]:
    """The paper's Figs. 7-8 contrast on the mission as given: its open loop (the paper's
    predictor (10d-f), unaware of any clipping) flown once with the protection and once
    with the inputs unbounded (:meth:`InputBounds.unbounded`, in the predictor and at the
    linear plant), beside the closed loop with the same unbounded inputs.

    Returns TATD in m from ``controller.tatd_start_s`` (``*_tatd_x_m`` x only,
    ``*_tatd_3d_m`` 3-D) for ``open_protected``, ``open_unbounded`` and
    ``closed_unbounded``, and ``max_state_difference`` (largest |open - closed| over
    every state of every drone and tick, unbounded inputs; m, m/s, rad).
    Analysis only: nothing that flies a vehicle uses unbounded inputs.
    """
    plan = build_plan(mission, strategy="open")
    free = InputBounds.unbounded(mission.n)
    plan_free = dataclasses.replace(plan, bounds=free, predictor=Predictor(plan.law, plan.plant, free))
    x0 = initial_states(mission, plan)
    t0 = mission.spec.controller.tatd_start_s
    out: dict[str, Any] = {}
    xs = {}
    with np.errstate(all="ignore"):
        for name, p, strat in (
            ("open_protected", plan, OpenLoop(plan, knows_protection=False)),
            ("open_unbounded", plan_free, OpenLoop(plan_free, knows_protection=False)),
            ("closed_unbounded", plan_free, ClosedLoop(plan_free)),
        ):
            r = simulate(p, strat, x0)
            xs[name] = r.x
            out[f"{name}_tatd_x_m"] = metrics.tatd(r.x, r.xd, r.t, t0, "x")
            out[f"{name}_tatd_3d_m"] = metrics.tatd(r.x, r.xd, r.t, t0, "xyz")
    out["max_state_difference"] = float(np.max(np.abs(xs["open_unbounded"] - xs["closed_unbounded"])))
    return out


def plan_times(mission: Mission, repeats: int = 5) -> list[float]:
    """Wall times in s of ``repeats`` calls of :func:`gcs.planning.build_plan` on the
    mission (its own strategy and design, stability check and predictor included),
    after one untimed warm-up call (numba kernels loaded), sorted."""
    build_plan(mission)
    out = []
    for _ in range(max(int(repeats), 1)):
        t = time.perf_counter()
        build_plan(mission)
        out.append(time.perf_counter() - t)
    return sorted(out)
