"""The LQ tracking solvers against references we did not write (scipy's Riccati
solvers, solve_ivp at tight tolerance) and against brute-force optimization."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are, solve_discrete_are
from scipy.signal import cont2discrete

from gcs.games import pareto_axis_problem
from gcs.lq import continuous_tracking, sampled_cost, sampled_tracking, zoh


@pytest.mark.parametrize("axis", ["x", "y", "z", "heading"])
def test_continuous_riccati_tends_to_care(team, models, axis):
    pr = pareto_axis_problem(team, models, axis)
    h, T = 0.01, 20.0
    ref = np.zeros((int(T / h) + 1, pr.A.shape[0]))
    _, s, _ = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    care = solve_continuous_are(pr.A, pr.B, pr.Q, pr.R)
    assert np.max(np.abs(s[0] - care)) <= 1e-8 * np.max(np.abs(care))


@pytest.mark.parametrize("axis", ["x", "z"])
def test_sampled_riccati_tends_to_dare(team, models, axis):
    pr = pareto_axis_problem(team, models, axis)
    h, T = 0.02, 20.0
    ref = np.zeros((int(T / h) + 1, pr.A.shape[0]))
    _, P0 = sampled_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    sc = sampled_cost(pr.A, pr.B, pr.Q, pr.R, h)
    b = sc.blocks()
    dare = solve_discrete_are(sc.Ad, sc.Bd, b["xx"], b["uu"], s=b["xu"])
    assert np.max(np.abs(P0 - dare)) <= 1e-8 * np.max(np.abs(dare))


def test_zoh_matches_scipy(models):
    a, b = models[0].axis_matrices("x")
    Ad, Bd = zoh(a, b, 0.02)
    Ad2, Bd2, *_ = cont2discrete((a, b, np.eye(3), np.zeros((3, 1))), 0.02, method="zoh")
    np.testing.assert_allclose(Ad, Ad2, atol=1e-13)
    np.testing.assert_allclose(Bd, Bd2, atol=1e-13)


def _ode_reference(A, B, Q, R, QT, h, ref, drop_A_term=False):
    """Dense Riccati + affine ODEs by solve_ivp at tight tolerance, r first-order held."""
    m = A.shape[0]
    S = B @ np.linalg.solve(R, B.T)
    K = ref.shape[0] - 1
    T = K * h

    def r_at(t):
        x = min(max(t / h, 0), K)
        k0 = min(int(x), K - 1)
        w = x - k0
        return (1 - w) * ref[k0] + w * ref[k0 + 1]

    def rhs(t, y):  # forward in reversed time tau = T - t
        s = y[: m * m].reshape(m, m)
        p = y[m * m :]
        ds = s @ A + A.T @ s + Q - s @ S @ s
        dp = -(s @ S @ p) - Q @ r_at(T - t) if drop_A_term else (A - S @ s).T @ p - Q @ r_at(T - t)
        return np.concatenate([ds.ravel(), dp])

    y0 = np.concatenate([QT.ravel(), -QT @ ref[-1]])
    ts = np.arange(K, -1, -1) * h
    sol = solve_ivp(rhs, (0, T), y0, t_eval=T - ts, rtol=1e-11, atol=1e-12, method="DOP853")
    Y = sol.y.T[::-1]
    return Y[:, : m * m].reshape(-1, m, m), Y[:, m * m :]


@pytest.mark.slow
def test_affine_term_matches_ode_reference(team, models):
    pr = pareto_axis_problem(team, models, "x")
    h, K = 0.02, 150
    t = np.arange(K + 1) * h
    rng = np.random.default_rng(1)
    ref = np.sin(t[:, None] * rng.uniform(0.5, 2, pr.A.shape[0])) + rng.normal(size=pr.A.shape[0])
    _, s, p = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    s_ref, p_ref = _ode_reference(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    assert np.max(np.abs(s - s_ref)) <= 1e-7 * np.max(np.abs(s_ref))
    assert np.max(np.abs(p - p_ref)) <= 1e-7 * np.max(np.abs(p_ref))


def _closed_loop_error(A, B, R, s, p, h, ref):
    Ad, Bd = zoh(A, B, 1e-3)
    x = ref[0].copy()
    n_sub = int(round(h / 1e-3))
    errs = []
    Rinv_BT = np.linalg.solve(R, B.T)
    for k in range(len(ref) - 1):
        u = -Rinv_BT @ (s[k] @ x + p[k])
        for _ in range(n_sub):
            x = Ad @ x + Bd @ u
        errs.append(np.abs(x - ref[k + 1]))
    return np.max(np.array(errs)[len(errs) // 3 : 2 * len(errs) // 3])


def test_paper_affine_term_gives_metre_level_errors(team, models):
    """The printed (9c) lacks -A^T p: tracking a moving reference then fails."""
    pr = pareto_axis_problem(team, models, "x")
    h, T = 0.01, 30.0
    t = np.arange(int(T / h) + 1) * h
    ref = np.zeros((len(t), pr.A.shape[0]))
    ref[:, 0::3] = 0.2 * t[:, None]  # every drone's x moves at 0.2 m/s
    ref[:, 1::3] = 0.2
    _, s, p = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    _, p_paper = _ode_reference(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref, drop_A_term=True)
    ours = _closed_loop_error(pr.A, pr.B, pr.R, s, p, h, ref)
    paper = _closed_loop_error(pr.A, pr.B, pr.R, s, p_paper, h, ref)
    assert ours < 1e-3
    assert paper > 0.1


def _batch_cost_matrices(sc, QT, ref, h):
    """Cost of the exactly discretized problem as a quadratic in (x0, u_0..u_{K-1})."""
    m, p = sc.m, sc.p
    K = ref.shape[0] - 1
    # x_k = Phi_k x0 + Gam_k u  (u stacked)
    Phi = [np.eye(m)]
    Gam = [np.zeros((m, K * p))]
    for k in range(K):
        Phi.append(sc.Ad @ Phi[-1])
        g = sc.Ad @ Gam[-1]
        g[:, k * p : (k + 1) * p] += sc.Bd
        Gam.append(g)
    return Phi, Gam


def test_sampled_law_minimizes_discretized_cost(team, models):
    """Brute force: the stacked quadratic program's minimizer equals the Riccati law's inputs."""
    pr = pareto_axis_problem(team, models, "heading")
    h, K = 0.05, 40
    rng = np.random.default_rng(2)
    m, p = pr.A.shape[0], pr.B.shape[1]
    t = np.arange(K + 1) * h
    ref = np.cos(t[:, None] + rng.normal(size=m))
    x0 = rng.normal(size=m)
    law, _ = sampled_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref)
    sc = sampled_cost(pr.A, pr.B, pr.Q, pr.R, h)
    Z = sc.Z
    Phi, Gam = _batch_cost_matrices(sc, pr.QT, ref, h)

    def cost(u_flat):
        u = u_flat.reshape(K, p)
        J = 0.0
        for k in range(K):
            xk = Phi[k] @ x0 + Gam[k] @ u_flat
            xi = np.concatenate([xk, u[k], ref[k], (ref[k + 1] - ref[k]) / h])
            J += xi @ Z @ xi
        e = Phi[K] @ x0 + Gam[K] @ u_flat - ref[K]
        return J + e @ pr.QT @ e

    # roll the law out
    x = x0.copy()
    u_opt = []
    for k in range(K):
        u = -(law.K[k] @ x + law.k[k])
        u_opt.append(u)
        x = sc.Ad @ x + sc.Bd @ u
    u_opt = np.concatenate(u_opt)
    # brute force: stack the whole horizon as one quadratic in u and minimize it directly
    n = K * p
    H = np.zeros((n, n))
    g = np.zeros(n)
    for k in range(K):
        Dk = np.zeros((Z.shape[0], n))
        Dk[:m] = Gam[k]
        Dk[m : m + p, k * p : (k + 1) * p] = np.eye(p)
        ck = np.concatenate([Phi[k] @ x0, np.zeros(p), ref[k], (ref[k + 1] - ref[k]) / h])
        H += Dk.T @ Z @ Dk
        g += Dk.T @ Z @ ck
    H += Gam[K].T @ pr.QT @ Gam[K]
    g += Gam[K].T @ pr.QT @ (Phi[K] @ x0 - ref[K])
    u_bf = np.linalg.solve(H, -g)
    np.testing.assert_allclose(u_opt, u_bf, rtol=1e-6, atol=1e-8 * np.max(np.abs(u_bf)))
    J0 = cost(u_opt)
    for _ in range(20):
        assert cost(u_opt + 1e-3 * rng.normal(size=n)) > J0
