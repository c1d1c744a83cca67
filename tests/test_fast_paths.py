"""The fast planning paths equal the exact per-tick recursions (no timing here)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are

from gcs.games import axis_reference, pareto_axis_problem
from gcs.lq import continuous_tracking, sampled_tracking
from gcs.recurrences import affine_backward, affine_forward, riccati_sequence
from gcs.model import AXES


def _ref(n_ticks: int, n_states: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_ticks + 1)[:, None]
    return np.sin(6 * t + rng.uniform(0, 3, n_states)) + 0.3 * t * rng.normal(size=n_states)


def test_affine_backward_equals_the_recursion():
    """Held and time-varying segments, several blocks: the banded solve is the recursion."""
    rng = np.random.default_rng(1)
    b, k, n_held, n_var = 3, 4, 30, 20
    E_held = rng.normal(size=(b, k, k)) * 0.3
    E_var = rng.normal(size=(n_var, b, k, k)) * 0.3
    c = rng.normal(size=(n_held + n_var, b, k))
    y_end = rng.normal(size=(b, k))
    got = affine_backward(c, y_end, E_held, E_var)
    y = y_end
    want = np.empty_like(c)
    for t in range(n_held + n_var - 1, -1, -1):
        E = E_held if t < n_held else E_var[t - n_held]
        y = np.einsum("bij,bj->bi", E, y) + c[t]
        want[t] = y
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_affine_forward_equals_the_recursion():
    rng = np.random.default_rng(4)
    b, k, n = 2, 3, 32
    Phi = rng.normal(size=(b, k, k)) * 0.4
    c = rng.normal(size=(n, b, k))
    y = rng.normal(size=(b, k))
    got = affine_forward(Phi, c, y)
    want = [y]
    for t in range(n):
        y = np.einsum("bij,bj->bi", Phi, y) + c[t]
        want.append(y)
    np.testing.assert_allclose(got, np.stack(want), rtol=1e-12, atol=1e-12)


def test_riccati_sequence_settles_on_the_algebraic_solution(team, models):
    """The held limit solves scipy's continuous algebraic Riccati equation, each block
    holds its own settled value, and the closed-loop steps are the inverses of X_j."""
    pr = pareto_axis_problem(team, models, "x")
    h = 0.02
    H = np.block([[pr.A, -pr.B @ np.linalg.solve(pr.R, pr.B.T)], [-pr.Q, -pr.A.T]])
    Psi = np.linalg.inv(expm(H * h))
    fast = np.linalg.inv(expm(np.block([[pr.A, -pr.B @ np.linalg.solve(10 * pr.R, pr.B.T)], [-pr.Q, -pr.A.T]]) * h))
    seq = riccati_sequence(np.stack([Psi, fast]), np.stack([pr.QT, pr.QT]), 5000)
    assert 100 < seq.n_tail < 5000
    care = solve_continuous_are(pr.A, pr.B, pr.Q, pr.R)
    assert np.abs(seq.limit[0] - care).max() <= 1e-9 * np.abs(care).max()
    assert np.abs(seq.at(np.array(10**6))[0] - seq.limit[0]).max() == 0.0
    m = pr.A.shape[0]
    for j in (0, 7, seq.n_tail):
        X = Psi[:m, :m] + Psi[:m, m:] @ seq.tail[j, 0]
        np.testing.assert_allclose(seq.closed_loop[j, 0] @ X, np.eye(m), atol=1e-9)


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("design", ["continuous", "sampled"])
def test_steady_state_plus_transient_equals_recursion(team, models, axis, design):
    """Holding the converged Riccati value before the terminal transient and solving
    the affine term by back-substitution gives the recursion's law to 1e-10 relative."""
    pr = pareto_axis_problem(team, models, axis)
    h, K = 0.02, 1500  # 30 s: long enough for the steady state to be reached
    ref = _ref(K, pr.A.shape[0])
    fn = continuous_tracking if design == "continuous" else sampled_tracking
    a = fn(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref, method="recursion")[0]
    b = fn(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref, method="fast")[0]
    assert np.abs(b.K - a.K).max() <= 1e-10 * np.abs(a.K).max()
    assert np.abs(b.k - a.k).max() <= 1e-10 * max(np.abs(a.k).max(), 1e-300)


def test_continuous_fast_s_and_p_equal_recursion(team, models):
    pr = pareto_axis_problem(team, models, "z")
    ref = _ref(1200, pr.A.shape[0], seed=3)
    _, s1, p1 = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, 0.02, ref, method="recursion")
    _, s2, p2 = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, 0.02, ref, method="fast")
    assert np.abs(s2 - s1).max() <= 1e-10 * np.abs(s1).max()
    assert np.abs(p2 - p1).max() <= 1e-10 * np.abs(p1).max()
