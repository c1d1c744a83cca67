"""``gcs tune``: search the team's Pareto weights alpha and control weights R.

Parameters (2N numbers for N drones), all bounded:

* alpha on the simplex with every alpha_i >= ``alpha_min``:
  alpha = alpha_min + (1 - N alpha_min) softmax(z), z_i in [-4, 4] (a share ratio up
  to e^8 between two drones; symmetric in the drones, unlike stick-breaking);
* R_i = 10^w_i I_4 with w_i in [log10 R_lo, log10 R_hi] (one scalar per drone).

Search: :func:`scipy.optimize.differential_evolution` (bounded, ``polish=False``,
deferred updating so each generation is one parallel map over the pool), with a
Latin-hypercube initial population whose first member is the mission's own
parameters. The mission itself (unchanged) is run first as the baseline; the best
reported is the best run of all, so it is never worse than the mission's.

Objectives (minimized; all from :func:`gcs.sim.runs.run_mission` with the mission's
strategy): ``tatd`` 3-D TATD (m), ``tatd-x`` the paper's x-only TATD (m),
``formation`` the formation deviation (m), ``team-cost`` sum_i alpha_i J_i evaluated
with the *mission's* alpha and R (a fixed yardstick: with the candidate's own weights
the cost would change with the parameters it is supposed to judge).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.optimize import Bounds, differential_evolution
from scipy.stats import qmc

from .. import metrics
from ..errors import GcsError
from ..mission import Mission
from ..sim.runs import run_mission

OBJECTIVES: dict[str, tuple[str, str]] = {
    "tatd": ("tatd_3d_m", "3-D TATD in m"),
    "tatd-x": ("tatd_x_m", "x-only TATD in m"),
    "formation": ("formation_deviation_m", "formation deviation in m"),
    "team-cost": ("team_cost_mission_weights", "team cost with the mission's alpha and R"),
}
"""Objective name -> (figure minimized, description)."""

PENALTY = 1e6
"""Objective of a candidate that cannot be planned or flown, or whose figure is not finite."""
LOGIT_BOUND = 4.0
"""Bound of the softmax logits of alpha."""


@dataclass(frozen=True)
class TuneSettings:
    """What to search and for how long."""

    objective: str = "tatd"
    budget: int = 60
    """Largest number of runs, the baseline included."""
    seed: int = 0
    alpha_min: float = 0.02
    """Smallest Pareto weight of any drone (u_i scales with 1/alpha_i)."""
    r_bounds: tuple[float, float] = (0.1, 1e4)
    """Bounds of every R_i."""

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {self.objective!r}; allowed: {', '.join(OBJECTIVES)}")
        lo, hi = self.r_bounds
        if not 0 < lo < hi:
            raise ValueError(f"r_bounds must satisfy 0 < lo < hi, got {self.r_bounds}")
        if self.budget < 6:
            raise ValueError(f"budget must be >= 6 (the baseline and a population of 5), got {self.budget}")


@dataclass
class Evaluation:
    """One run of the search."""

    index: int
    """0 is the mission's own parameters; then in the order evaluated."""
    alpha: list[float]
    R: list[float]
    objective: float
    figures: dict[str, Any] = field(default_factory=dict)
    status: str = "ok"
    note: str = ""


@dataclass
class TuneResult:
    """The search's outcome."""

    objective_name: str
    objective_doc: str
    strategy: str
    baseline: Evaluation
    best: Evaluation
    history: list[Evaluation]
    improved: bool
    settings: TuneSettings
    message: str
    """The optimizer's stop message."""


# --- parametrization ------------------------------------------------------------


def decode(z: Sequence[float], n: int, alpha_min: float) -> tuple[list[float], list[float]]:
    """Search vector (N logits, N log10 R) -> (alpha summing to 1, R)."""
    zv = np.asarray(z, dtype=float)
    logits, logr = zv[:n], zv[n:]
    e = np.exp(logits - logits.max())
    share = e / e.sum()
    alpha = alpha_min + (1.0 - n * alpha_min) * share
    alpha = alpha / alpha.sum()  # exact to rounding
    return [float(a) for a in alpha], [float(10.0**w) for w in logr]


def encode(alpha: Sequence[float], R: Sequence[float], alpha_min: float, r_bounds: tuple[float, float]) -> np.ndarray:
    """(alpha, R) -> search vector, clipped into the bounds (inverse of :func:`decode` inside them)."""
    a = np.asarray(alpha, dtype=float)
    n = len(a)
    share = np.clip((a - alpha_min) / (1.0 - n * alpha_min), 1e-12, None)
    logits = np.log(share)
    logits = np.clip(logits - logits.mean(), -LOGIT_BOUND, LOGIT_BOUND)
    logr = np.clip(np.log10(np.asarray(R, dtype=float)), math.log10(r_bounds[0]), math.log10(r_bounds[1]))
    return np.concatenate([logits, logr])


def bounds_of(n: int, settings: TuneSettings) -> list[tuple[float, float]]:
    """DE bounds of the 2N search variables."""
    lo, hi = (math.log10(b) for b in settings.r_bounds)
    return [(-LOGIT_BOUND, LOGIT_BOUND)] * n + [(lo, hi)] * n


def mission_parameters(mission: Mission) -> tuple[list[float], list[float]]:
    """The mission's alpha and a scalar R_i per drone (the mean of its 4 diagonal entries)."""
    t = mission.spec.team
    R = [float(np.mean(r)) if isinstance(r, list) else float(r) for r in t.R]
    return [float(a) for a in t.alpha], R


# --- one evaluation -------------------------------------------------------------


def evaluate(
    mission: Mission, alpha: Sequence[float] | None, R: Sequence[float] | None, objective: str
) -> tuple[float, dict[str, Any], str, str]:
    """Fly the mission with (alpha, R) (None keeps the mission's); return
    (objective value, figures, status, note). Never raises for a bad candidate."""
    fig_name = OBJECTIVES[objective][0]
    try:
        if alpha is None:
            m = mission
        else:
            assert R is not None  # given together with alpha
            m = mission.with_updates({"team": {"alpha": list(alpha), "R": list(R)}})
        with np.errstate(all="ignore"):
            run = run_mission(m)
            base = mission.team()
            costs = metrics.player_costs(run.result.x, run.result.xd, run.result.u, run.plan.h, base)
    except (GcsError, ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as err:
        return PENALTY, {}, "error", f"{type(err).__name__}: {err}"
    f = run.figures
    figures = {k: f[k] for k in ("tatd_x_m", "tatd_3d_m", "formation_deviation_m", "team_cost")}
    figures["team_cost_mission_weights"] = float(np.dot(base.alpha, costs))
    figures["max_saturated_share"] = float(np.max(f["saturated_share"]))
    value = figures[fig_name]
    if not math.isfinite(value):
        return PENALTY, figures, "diverged", f"{fig_name} is not finite"
    return float(min(value, PENALTY)), figures, "ok", ""


def evaluate_job(job: tuple[Mission, str, float, tuple[float, ...]]) -> dict[str, Any]:
    """Pool worker: decode a search vector and :func:`evaluate` it."""
    mission, objective, alpha_min, z = job
    alpha, R = decode(z, mission.n, alpha_min)
    value, figures, status, note = evaluate(mission, alpha, R, objective)
    return {"alpha": alpha, "R": R, "objective": value, "figures": figures, "status": status, "note": note}


class _GenerationMap:
    """The ``workers=`` map given to differential evolution: evaluates a generation
    through ``pool`` and records every run. scipy hands it its wrapper of the scalar
    objective; the same objective is computed here by :func:`evaluate_job` so that
    each run's figures are kept, not only the scalar."""

    def __init__(
        self, mission: Mission, settings: TuneSettings, pool: Callable[..., list], history: list[Evaluation]
    ) -> None:
        self.mission, self.settings, self.pool, self.history = mission, settings, pool, history

    def __call__(self, func: Callable, population) -> list[float]:
        jobs = [
            (self.mission, self.settings.objective, self.settings.alpha_min, tuple(map(float, z))) for z in population
        ]
        out = []
        for rec in self.pool(evaluate_job, jobs):
            self.history.append(Evaluation(index=len(self.history), **rec))
            out.append(rec["objective"])
        return out


def _serial_objective(z: np.ndarray, mission: Mission, settings: TuneSettings) -> float:
    """The scalar objective (what :class:`_GenerationMap` evaluates in the pool)."""
    return evaluate_job((mission, settings.objective, settings.alpha_min, tuple(map(float, z))))["objective"]


def population_size(budget: int, n_params: int) -> tuple[int, int]:
    """(population, generations after the first) so that population * (1 + generations) <= budget."""
    pop = max(5, min(budget // 3, 3 * n_params))
    gens = max(budget // pop - 1, 0)
    if gens == 0:  # one generation only: spend the whole budget on it
        pop = max(5, budget)
    return pop, gens


def tune_mission(mission: Mission, settings: TuneSettings, pool: Callable[..., list] | None = None) -> TuneResult:
    """Run the search; ``pool(fn, items) -> list`` evaluates a generation (default: serially).

    The budget counts the baseline run; the search gets the rest.
    """
    pool = pool or (lambda fn, items: [fn(i) for i in items])
    n = mission.n
    a0, r0 = mission_parameters(mission)
    history: list[Evaluation] = []
    value, figures, status, note = evaluate(mission, None, None, settings.objective)
    baseline = Evaluation(0, a0, r0, value, figures, status, note)
    history.append(baseline)
    bounds = bounds_of(n, settings)
    pop, gens = population_size(settings.budget - 1, 2 * n)
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    init = qmc.scale(qmc.LatinHypercube(d=2 * n, rng=settings.seed).random(pop), lo, hi)
    init[0] = np.clip(encode(a0, r0, settings.alpha_min, settings.r_bounds), lo, hi)
    res = differential_evolution(
        _serial_objective,
        Bounds(lo, hi),
        args=(mission, settings),
        maxiter=gens,
        init=init,
        polish=False,
        updating="deferred",
        workers=_GenerationMap(mission, settings, pool, history),
        rng=settings.seed,
        tol=0.0,
        atol=0.0,
    )
    best = min(history, key=lambda e: (e.objective, e.index))
    improved = best.index != 0 and best.objective < baseline.objective
    if not improved:
        best = baseline
    return TuneResult(
        settings.objective,
        OBJECTIVES[settings.objective][1],
        mission.spec.controller.strategy,
        baseline,
        best,
        history,
        improved,
        settings,
        str(res.message),
    )


# --- output ---------------------------------------------------------------------


def tuned_mission_dict(mission: Mission, best: Evaluation, objective: str) -> dict[str, Any]:
    """The mission file's content with the tuned team block."""
    data = mission.spec.model_dump(mode="json")
    data["name"] = f"{mission.spec.name}-tuned-{objective}"
    data["team"]["alpha"] = [float(a) for a in best.alpha]
    data["team"]["R"] = [float(r) for r in best.R]
    return data


def write_tune(result: TuneResult, mission: Mission, out: Path, elapsed_s: float) -> dict[str, Path]:
    """Write ``best.yaml`` (loads with :func:`gcs.mission.load_mission`) and ``history.json``."""
    from ..fileio import json_safe, write_json_atomic

    out.mkdir(parents=True, exist_ok=True)
    files = {"best": out / "best.yaml", "history": out / "history.json"}
    header = (
        f"# Tuned by `gcs tune` from {mission.source}: objective {result.objective_name} "
        f"({result.objective_doc}), strategy {result.strategy}.\n"
        f"# mission's own: {result.baseline.objective:.6g}; this file: {result.best.objective:.6g}"
        f"{'' if result.improved else ' (no improvement found: the mission own team)'}; "
        f"{len(result.history)} runs, seed {result.settings.seed}.\n"
    )
    body = yaml.safe_dump(tuned_mission_dict(mission, result.best, result.objective_name), sort_keys=False)
    files["best"].write_text(header + body, encoding="utf-8")
    write_json_atomic(
        files["history"],
        json_safe(
            {
                "mission": mission.source,
                "objective": result.objective_name,
                "objective_doc": result.objective_doc,
                "strategy": result.strategy,
                "settings": asdict(result.settings),
                "improved": result.improved,
                "message": result.message,
                "elapsed_s": elapsed_s,
                "written": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "baseline": asdict(result.baseline),
                "best": asdict(result.best),
                "history": [asdict(e) for e in result.history],
            }
        ),
    )
    return files
