#!/usr/bin/env python
"""PyDiffGame as an independent reference for gcs's feedback-Nash game (issue 5, item 1).

    python tools/ref_pydiffgame.py [--mission missions/paper.yaml] [--axis x] [--repeat 3]

What is compared. One axis of the mission's team game (docs/method.md §4, the non-cooperative
game of eq. 7): N players, player i drives input i of the axis (column b_i of the
team matrix B), state weight Q_i = L_i ⊗ I_k, scalar input weight R_i[axis], terminal
weight Q_i, horizon T = the mission's command grid (K ticks of h s). Its coupled
feedback-Nash Riccati ODEs,

    -P_i' = A^T P_i + P_i A + Q_i - P_i S_i P_i - sum_{j!=i} (P_i S_j P_j + P_j S_j P_i),  P_i(T) = Q_i,

are solved by :func:`gcs.games.nash_axis_law` (LSODA, rtol 1e-9, atol 1e-11) and by
PyDiffGame's ``ContinuousPyDiffGame`` with ``T_f = T`` and ``P_f = Q_i`` (its finite
horizon: LSODA, rtol 1e-8, atol 1e-10, forward-time form
P_i' = -(A_cl^T P_i + P_i A_cl + Q_i + P_i S_i P_i), A_cl = A - sum_j S_j P_j, which
expands to the same equation). PyDiffGame solves this *finite-horizon* problem
exactly as posed: it is the same problem, not only its steady state. Compared are
the feedback gains K_i(t_k) = R_i^-1 b_i^T P_i(t_k) (units: input per unit of state,
e.g. rad/m for x) on the command grid t_k = k h, k = 0..K-1.

PyDiffGame has no affine (tracking) term: gcs's law also integrates the affine
costates p_i (N m extra ODE states beside the N m^2 of the P_i) in the same solve;
its wall time below includes that, PyDiffGame's does not. For a like-for-like time
gcs is also run on a zero reference ("gcs K only": p stays 0, so the solver's steps
are set by the Riccati part alone; the gains K do not depend on the reference).
PyDiffGame also has an
infinite-horizon mode (coupled algebraic equations reached by repeated backward
integration); :func:`pydiffgame_nash` with ``infinite_horizon=True`` returns those
constant gains, which :func:`main` compares with gcs's gain at t = 0 (the paper's
horizon is long enough that it has settled there).

PyDiffGame 2.0.4 requires only numpy>=1.24, scipy>=1.10, matplotlib>=3.7 and
tqdm>=4.63, so it installs beside gcs (``pip install '.[bench]'``, or
``pip install PyDiffGame==2.0.4``). Both solvers run with BLAS pinned to one thread.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from gcs.games import axis_reference, nash_axis_law  # noqa: E402
from gcs.mission import load_mission  # noqa: E402
from gcs.model import AXES, AXIS_INPUT, AXIS_STATES, Axis, VehicleModel, axis_team_matrices  # noqa: E402
from gcs.path import desired_states  # noqa: E402
from gcs.planning import command_grid, mission_path  # noqa: E402
from gcs.team import Team  # noqa: E402


@dataclass(frozen=True)
class NashAxisProblem:
    """One axis of a mission's feedback-Nash game, on the mission's command grid.

    ``A`` (m, m) and ``B`` (m, N) are the team's axis matrices (m = N k, drones stacked
    drone-major, input i in column i), ``Qs`` (N, m, m) the players' state weights
    (also their terminal weights), ``R`` (N,) their scalar input weights, ``h`` the
    command period in s, ``ref_axis`` (K+1, m) the desired states on the grid (only
    gcs uses it, for its affine term). Horizon T = K h s.
    """

    axis: Axis
    A: np.ndarray
    B: np.ndarray
    Qs: np.ndarray
    R: np.ndarray
    h: float
    ref_axis: np.ndarray
    team: Team
    models: tuple[VehicleModel, ...]

    @property
    def n_ticks(self) -> int:
        """K, the number of command ticks (gains are compared at t_k = k h, k < K)."""
        return self.ref_axis.shape[0] - 1

    @property
    def horizon_s(self) -> float:
        """T = K h in s."""
        return self.n_ticks * self.h


@dataclass(frozen=True)
class NashGains:
    """Feedback-Nash gains of one solver and its wall time."""

    gains: np.ndarray
    """(K, N, m) for a finite horizon: K_i(t_k) with u_i = -K_i x (+ affine term); (N, m) if
    ``infinite_horizon``. Units: the axis input per unit of each state."""
    wall_s: float
    """Wall time of the solve in s (one run)."""
    horizon: str
    """'finite' or 'infinite'."""


def nash_axis_problem(
    mission_path_: str | Path = ROOT / "missions" / "paper.yaml", axis: Axis = "x", rate_hz: float | None = None
) -> NashAxisProblem:
    """Build one axis of the mission's Nash game with gcs's own functions (the
    mission's command rate unless ``rate_hz`` is given)."""
    mission = load_mission(mission_path_)
    team, models = mission.team(), tuple(mission.vehicle_models())
    rate = rate_hz or mission.spec.controller.command_rate_hz
    path = mission_path(mission)
    t = command_grid(path.duration, rate)
    ref = desired_states(path, team.offsets, math.radians(mission.spec.path.heading_deg), t)
    A, B = axis_team_matrices(list(models), axis)
    k = len(AXIS_STATES[axis])
    Qs = np.stack([np.kron(team.player_laplacian(i), np.eye(k)) for i in range(team.n)])
    R = np.asarray(team.R[:, AXIS_INPUT[axis]], dtype=float)
    return NashAxisProblem(axis, A, B, Qs, R, 1.0 / rate, axis_reference(ref, axis), team, models)


def pydiffgame_nash(problem: NashAxisProblem, *, infinite_horizon: bool = False) -> NashGains:
    """Solve ``problem``'s feedback-Nash Riccati equations with PyDiffGame.

    Finite horizon (default): ``ContinuousPyDiffGame(A, objectives, Bs=[b_i], T_f=T,
    P_f=Q_i, L=K+1)``, so that its samples fall on the command grid t_k = k h; returns
    the gains K_i(t_k) = R_i^-1 b_i^T P_i(t_k) for k = 0..K-1, shape (K, N, m), the
    same quantity as ``nash_axis_law(...)[0].K``. ``infinite_horizon=True``: the
    steady-state (coupled algebraic) Nash gains, shape (N, m). ``wall_s`` covers the
    construction and ``solve()`` (no simulation). Raises ImportError if PyDiffGame is
    not installed (``pip install PyDiffGame==2.0.4``).
    """
    from PyDiffGame import ContinuousPyDiffGame, Objective

    n = problem.B.shape[1]
    t0 = time.perf_counter()
    objectives = [Objective(Q=problem.Qs[i], R=np.array([[problem.R[i]]])) for i in range(n)]
    Bs = [problem.B[:, i : i + 1] for i in range(n)]
    if infinite_horizon:
        game = ContinuousPyDiffGame(problem.A, objectives, Bs=Bs)
    else:
        game = ContinuousPyDiffGame(
            problem.A, objectives, Bs=Bs, T_f=problem.horizon_s, P_f=list(problem.Qs), L=problem.n_ticks + 1
        )
    game.solve()
    if infinite_horizon:
        gains = np.stack([np.asarray(k).reshape(-1) for k in game.K])
    else:
        gains = np.asarray(game.K, dtype=float)[:-1, :, 0, :]  # (L, N, 1, m) -> ticks 0..K-1
    return NashGains(gains, time.perf_counter() - t0, "infinite" if infinite_horizon else "finite")


def gcs_nash(problem: NashAxisProblem, *, riccati_only: bool = False) -> NashGains:
    """gcs's :func:`gcs.games.nash_axis_law` on ``problem`` (feedback gains and affine
    term in one solve); gains (K, N, m). ``riccati_only``: on a zero reference (the
    affine term stays 0; the same gains, the time of the Riccati part alone)."""
    ref = np.zeros_like(problem.ref_axis) if riccati_only else problem.ref_axis
    t0 = time.perf_counter()
    law, _, _ = nash_axis_law(problem.team, list(problem.models), problem.axis, problem.h, ref)
    return NashGains(np.asarray(law.K), time.perf_counter() - t0, "finite")


def max_relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max over ticks of max|a_k - b_k| / max|b_k| (a_k, b_k the (N, m) gains of all
    players at one tick; normwise, so that zero entries do not divide)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"shapes differ: {a.shape} vs {b.shape}")
    if a.ndim == 2:
        a, b = a[None], b[None]
    num = np.abs(a - b).reshape(a.shape[0], -1).max(axis=1)
    den = np.abs(b).reshape(b.shape[0], -1).max(axis=1)
    return float(np.max(num / np.where(den > 0, den, 1.0)))


def compare(problem: NashAxisProblem, repeat: int = 3) -> dict:
    """Run gcs and PyDiffGame side by side ``repeat`` times (alternating, BLAS on one
    thread); median wall times in s and the gains' max relative difference."""
    times: dict[str, list[float]] = {"gcs": [], "gcs_riccati": [], "pydiffgame": [], "pydiffgame_steady": []}
    with threadpool_limits(1):
        for _ in range(repeat):
            g = gcs_nash(problem)
            gk = gcs_nash(problem, riccati_only=True)
            p = pydiffgame_nash(problem)
            s = pydiffgame_nash(problem, infinite_horizon=True)
            times["gcs"].append(g.wall_s)
            times["gcs_riccati"].append(gk.wall_s)
            times["pydiffgame"].append(p.wall_s)
            times["pydiffgame_steady"].append(s.wall_s)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "axis": problem.axis,
        "players": problem.B.shape[1],
        "states": problem.A.shape[0],
        "ticks": problem.n_ticks,
        "h_s": problem.h,
        "horizon_s": problem.horizon_s,
        "repeat": repeat,
        "gcs_s": med["gcs"],
        "gcs_riccati_s": med["gcs_riccati"],
        "pydiffgame_s": med["pydiffgame"],
        "pydiffgame_steady_s": med["pydiffgame_steady"],
        "max_rel_diff_gains": max_relative_difference(p.gains, g.gains),
        "max_rel_diff_gains_t0": max_relative_difference(p.gains[0], g.gains[0]),
        "max_rel_diff_gcs_riccati_only": max_relative_difference(gk.gains, g.gains),
        "max_rel_diff_steady_vs_gcs_t0": max_relative_difference(s.gains, g.gains[0]),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", default=str(ROOT / "missions" / "paper.yaml"))
    ap.add_argument("--axis", choices=[*AXES, "all"], default="x")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each solver (medians)")
    args = ap.parse_args(argv)
    try:
        import PyDiffGame
    except ImportError:
        print("PyDiffGame is not installed: pip install PyDiffGame==2.0.4 (or pip install '.[bench]')", file=sys.stderr)
        return 2
    print(
        f"PyDiffGame {PyDiffGame.__version__}, numpy {np.__version__}; feedback Nash, {args.mission}; "
        f"medians of {args.repeat}, BLAS 1 thread"
    )
    print(
        f"{'axis':>7} {'N':>3} {'m':>4} {'ticks':>6} {'gcs ms':>9} {'gcs K only ms':>14} {'PyDiffGame ms':>14} "
        f"{'ratio':>7} "
        f"{'max rel diff K(t)':>18} {'at t=0':>10} {'PDG steady ms':>14} {'steady vs gcs K(0)':>19}"
    )
    for axis in AXES if args.axis == "all" else (args.axis,):
        r = compare(nash_axis_problem(args.mission, axis), args.repeat)
        print(
            f"{axis:>7} {r['players']:>3} {r['states']:>4} {r['ticks']:>6} {r['gcs_s'] * 1e3:>9.1f} "
            f"{r['gcs_riccati_s'] * 1e3:>14.1f} {r['pydiffgame_s'] * 1e3:>14.1f} "
            f"{r['pydiffgame_s'] / r['gcs_s']:>7.2f} "
            f"{r['max_rel_diff_gains']:>18.2e} {r['max_rel_diff_gains_t0']:>10.2e} "
            f"{r['pydiffgame_steady_s'] * 1e3:>14.1f} {r['max_rel_diff_steady_vs_gcs_t0']:>19.2e}"
        )
    print(
        "ratio = PyDiffGame time / gcs time (gcs also integrates the affine tracking term; PyDiffGame has none;\n"
        "'gcs K only' is gcs on a zero reference, the Riccati part's time). max rel diff: max over ticks of\n"
        "max|K_PDG - K_gcs| / max|K_gcs| over all players' gains; "
        "steady: PyDiffGame's infinite-horizon gains vs gcs K(0)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
