"""The team games against references: the dense 10N form, python-control's lqr,
and brute-force best responses for the Nash equilibria."""

from __future__ import annotations

import control
import numpy as np
import pytest

from gcs.games import dense_pareto_problem, nash_axis_law, solve_game
from gcs.lq import continuous_tracking, sampled_tracking, zoh
from gcs.model import AXES, AXIS_INPUT, VehicleModel, axis_slice, axis_team_matrices
from gcs.team import Team


def _random_reference(n, K, h, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(K + 1) * h
    return np.sin(t[:, None, None] * rng.uniform(0.2, 1.0, (1, n, 10))) + rng.normal(size=(1, n, 10))


@pytest.mark.parametrize("design", ["continuous", "sampled"])
def test_dense_form_equals_axis_split(team, models, design):
    h, K = 0.02, 100
    ref = _random_reference(5, K, h)
    split = solve_game(team, models, ref, h, game="pareto", design=design)
    A, B, Q, R = dense_pareto_problem(team, models)
    solver = continuous_tracking if design == "continuous" else sampled_tracking
    dense = solver(A, B, Q, R, Q, h, ref.reshape(K + 1, -1))[0]
    Kfull = np.zeros_like(dense.K)
    kfull = np.zeros_like(dense.k)
    for axis in AXES:
        rows = np.arange(5) * 4 + AXIS_INPUT[axis]
        cols = axis_slice(axis, 5)
        Kfull[:, rows[:, None], cols[None, :]] = split.laws[axis].K
        kfull[:, rows] = split.laws[axis].k
    scale = np.max(np.abs(dense.K))
    assert np.max(np.abs(Kfull - dense.K)) <= 1e-9 * scale
    assert np.max(np.abs(kfull - dense.k)) <= 1e-9 * np.max(np.abs(dense.k))


@pytest.mark.parametrize("axis", AXES)
def test_general_optimal_control_is_pythoncontrol_lqr(team, models, axis):
    h, K = 0.01, 2000
    ref = np.zeros((K + 1, 5, 10))
    law = solve_game(team, models, ref, h, game="lqr", design="continuous").laws[axis]
    a, b = models[0].axis_matrices(axis)
    k_ax = a.shape[0]
    Klqr, _, _ = control.lqr(a, b, team.q * np.eye(k_ax), np.array([[team.R[0, AXIS_INPUT[axis]]]]))
    for i in range(5):
        np.testing.assert_allclose(law.K[0][i, i * k_ax : (i + 1) * k_ax], Klqr[0], rtol=1e-7)
    # no team terms: drone i's input ignores every other drone
    off = law.K[0].copy()
    for i in range(5):
        off[i, i * k_ax : (i + 1) * k_ax] = 0
    assert np.max(np.abs(off)) == 0


def _small_team() -> tuple[Team, list[VehicleModel]]:
    W = np.array([[5.0, 0.0], [5.0, 5.0], [0.0, 5.0]])
    team = Team(
        alpha=np.array([0.4, 0.3, 0.3]),
        R=np.array([[1.0] * 4, [2.0] * 4, [0.5] * 4]),
        edges=((0, 1), (1, 2)),
        weights=W,
        leader=0,
        q=5.0,
        offsets=np.zeros((3, 3)),
    )
    return team, [VehicleModel(a_r=4.0), VehicleModel(a_r=5.0), VehicleModel(a_r=6.0)]


def _player_cost(i, team, x, ref, u_i, h, k_ax):
    Q = np.kron(team.player_laplacian(i), np.eye(k_ax))
    e = x - ref
    r = team.R[i, AXIS_INPUT["heading"]]
    run = h * (np.einsum("ka,ab,kb->", e[:-1], Q, e[:-1]) + r * np.sum(u_i**2))
    return run + e[-1] @ Q @ e[-1]


def _best_response_gap(feedback: bool, cheat: bool = False) -> float:
    """Relative cost gap between player 1's equilibrium input and its brute-force best response."""
    team, models = _small_team()
    axis = "heading"
    h, K, i = 0.005, 400, 1
    t = np.arange(K + 1) * h
    k_ax = 2
    ref = np.zeros((K + 1, 3, 10))
    ref[:, :, 8] = 0.3 * np.sin(t)[:, None] + np.array([0.2, -0.1, 0.4])
    ref[:, :, 9] = 0.3 * np.cos(t)[:, None]
    ra = ref[:, :, [8, 9]].reshape(K + 1, -1)
    law, _, _ = nash_axis_law(team, models, axis, h, ra, feedback=feedback)
    A, B = axis_team_matrices(models, axis)
    Ad, Bd = zoh(A, B, h)
    x0 = np.array([0.5, 0.0, -0.3, 0.2, 0.1, 0.0])
    # equilibrium run
    x = x0.copy()
    xs, us = [x], []
    for k in range(K):
        u = -(law.K[k] @ x + law.k[k])
        if cheat:  # player i ignores its neighbours: not a best response
            u[i] = -(law.K[k][i, i * 2 : (i + 1) * 2] @ x[i * 2 : (i + 1) * 2] + law.k[k][i])
        us.append(u)
        x = Ad @ x + Bd @ u
        xs.append(x)
    xs, us = np.array(xs), np.array(us)
    J_eq = _player_cost(i, team, xs, ra, us[:, i], h, k_ax)
    # best response: others keep their strategies (feedback laws, or fixed input trajectories)
    others = [j for j in range(3) if j != i]
    c = x0.copy()
    G = np.zeros((6, K))
    Xc, Xg = [c.copy()], [G.copy()]
    for k in range(K):
        if feedback:
            Acl = Ad - Bd[:, others] @ law.K[k][others]
            drift = -Bd[:, others] @ law.k[k][others]
        else:
            Acl = Ad
            drift = Bd[:, others] @ us[k, others]
        c = Acl @ c + drift
        G = Acl @ G
        G[:, k] += Bd[:, i]
        Xc.append(c.copy())
        Xg.append(G.copy())
    Q = np.kron(team.player_laplacian(i), np.eye(k_ax))
    r = team.R[i, AXIS_INPUT[axis]]
    H = h * r * np.eye(K)
    g = np.zeros(K)
    for k in range(K + 1):
        wgt = h if k < K else 1.0
        e0 = Xc[k] - ra[k]
        H += wgt * Xg[k].T @ Q @ Xg[k]
        g += wgt * Xg[k].T @ Q @ e0
    u_best = np.linalg.solve(H, -g)
    J_best = float(
        u_best @ H @ u_best
        + 2 * g @ u_best
        + sum((h if k < K else 1.0) * (Xc[k] - ra[k]) @ Q @ (Xc[k] - ra[k]) for k in range(K + 1))
    )
    assert J_best <= J_eq * (1 + 1e-9)
    return (J_eq - J_best) / J_best


@pytest.mark.slow
@pytest.mark.parametrize("feedback", [True, False], ids=["feedback-nash", "open-loop-nash"])
def test_nash_player_plays_its_best_response(feedback):
    gap = _best_response_gap(feedback)
    # measured 3e-5 (feedback), 2e-6 (open loop); the equilibrium is continuous-time,
    # the brute force is its 5 ms discretization
    assert gap < 1e-3


@pytest.mark.slow
def test_best_response_check_detects_a_non_equilibrium():
    assert _best_response_gap(True, cheat=True) > 20 * _best_response_gap(True)


def _solve_in_child(team, models, ref, h, q):
    law = solve_game(team, models, ref, h, game="pareto", design="sampled")
    q.put(law.laws["x"].k.tobytes())


def test_a_forked_sweep_worker_solves_after_its_parent_did(team, models):
    """The axes run on a long-lived thread pool; a child forked after the parent used it
    (the sweeps' fork process pool) must not wait on the parent's threads, which it lacks."""
    import multiprocessing as mp

    h, K = 0.02, 50
    ref = _random_reference(5, K, h, seed=3)
    want = solve_game(team, models, ref, h, game="pareto", design="sampled").laws["x"].k.tobytes()
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_solve_in_child, args=(team, models, ref, h, q))
    p.start()
    try:
        assert q.get(timeout=120) == want
    finally:
        p.join(timeout=10)
        if p.is_alive():
            p.kill()
