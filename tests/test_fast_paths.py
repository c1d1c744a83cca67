"""The fast planning paths equal the exact per-tick recursions (no timing here)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from gcs.games import axis_reference, pareto_axis_problem
from gcs.lq import continuous_tracking, sampled_tracking
from gcs.model import AXES


def _ref(n_ticks: int, n_states: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_ticks + 1)[:, None]
    return np.sin(6 * t + rng.uniform(0, 3, n_states)) + 0.3 * t * rng.normal(size=n_states)


def test_held_steady_state_solves_the_algebraic_riccati_equation(team, models):
    """Far from the terminal the held s equals scipy's continuous ARE solution."""
    pr = pareto_axis_problem(team, models, "x")
    ref = _ref(3000, pr.A.shape[0])
    law, s, _ = continuous_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, 0.02, ref)
    care = solve_continuous_are(pr.A, pr.B, pr.Q, pr.R)
    assert np.abs(s[0] - care).max() <= 1e-9 * np.abs(care).max()
    assert 0 < law.k_steady < 3000 and np.all(law.K[: law.k_steady] == law.K[0])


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
