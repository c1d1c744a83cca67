"""The fast planning paths equal the exact per-tick recursions (no timing here)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from gcs.games import pareto_axis_problem
from gcs.lq import continuous_tracking, sampled_tracking
from gcs.model import AXES, AXIS_STATES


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


# --- round 2 fast paths (issue 14): each against the path it replaces ----------------------


def test_unrolled_sampled_kernels_are_bit_equal_to_the_generic_one():
    """The kernels compiled for k = 3 and k = 2 modes give the generic kernel's laws bit for
    bit (heterogeneous random-graph team: modes that settle early, late and never)."""
    from gcs.games import _modal_problem
    from gcs.lq import sampled_laws
    from gcs.studies.scale import team_of, team_plan

    plan = team_plan(12, "random", True, hold_s=0.5)
    team, models = team_of(12, "random", True)
    for axis in AXES:
        pr, basis = _modal_problem(team, models, axis, None)
        ref = basis.reference_blocks(plan.formation.states(list(AXIS_STATES[axis])))
        (fast,), P_fast = sampled_laws(pr, plan.h, [ref], basis)
        (generic,), P_generic = sampled_laws(pr, plan.h, [ref], basis, unrolled=False)
        for name in ("G_steady", "G_tail", "g"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(generic, name))
        np.testing.assert_array_equal(P_fast, P_generic)
        np.testing.assert_array_equal(fast.g, plan.law.laws[axis].g)  # and it is the plan's law
        assert fast.G_tail.shape[0] > 1


def test_mirrored_x_and_y_share_one_riccati_pass_bit_for_bit():
    """x and y mirror each other (pitch and roll act with opposite signs): solved as one
    problem with two references, y's law equals its own solve bit for bit; z and heading
    (different plants) are no such pair."""
    from gcs.games import _modal_problem, mirror_of, mirrored_modes, mirrored_pareto_laws, pareto_axis_law
    from gcs.model import VehicleModel
    from gcs.studies.scale import team_of, team_plan

    plan = team_plan(40, "random", True, hold_s=0.5)
    team, models = team_of(40, "random", True)
    refs = tuple(plan.formation.states(list(AXIS_STATES[a])) for a in ("x", "y"))
    mirrored = mirrored_modes(team, models, ("x", "y"))
    assert mirrored is not None
    pair = mirrored_pareto_laws(mirrored, plan.h, refs)
    for axis, ref in zip(("x", "y"), refs, strict=True):
        alone = pareto_axis_law(team, models, axis, "sampled", plan.h, ref)
        for name in ("G_steady", "G_tail", "g", "settle"):
            np.testing.assert_array_equal(getattr(pair[axis], name), getattr(alone, name))
        # each block stores only its own transient: fewer rows than blocks x ticks
        assert 0 < alone.G_tail.shape[0] < alone.n_ticks * alone.basis.shape[0]
        assert len(set(alone.settle.tolist())) > 1
    z, heading = (_modal_problem(team, models, a, None) for a in ("z", "heading"))
    assert z is not None and heading is not None and mirror_of(z[0], heading[0]) is None
    x, y = (_modal_problem(team, models, a, None) for a in ("x", "y"))
    assert x is not None and y is not None
    s, sigma = mirror_of(x[0], y[0]) or (None, None)
    assert s is not None and s.tolist() == [1.0, 1.0, -1.0] and sigma == -1.0
    # drones of different models: no modal split, no pair (x and y stay apart, on two threads)
    mixed = [VehicleModel(a_theta=8.0 + i % 3) for i in range(40)]
    assert mirrored_modes(team, mixed, ("x", "y")) is None


def test_shared_riccati_groups_and_references_are_bit_equal():
    """sampled_laws: blocks with equal problems share one Riccati pass, several references
    share it too; every law equals the one solved alone, bit for bit."""
    from gcs.lq import BlockProblem, sampled_law, sampled_laws
    from gcs.modal import per_drone_basis
    from gcs.model import VehicleModel, axis_drone_matrices

    n, k = 6, 3
    a, b = axis_drone_matrices([VehicleModel()] * n, "x")
    Q = np.repeat(np.diag([5.0, 1.0, 0.5])[None], n, 0)
    Q[4] *= 2.0  # two distinct problems among the six blocks
    pr = BlockProblem(a, b, Q, np.ones((n, 1, 1)), Q.copy())
    basis = per_drone_basis(n, k)
    refs = [_ref(400, n * k, seed).reshape(401, n, k) for seed in (1, 2)]
    laws, P0 = sampled_laws(pr, 0.02, refs, basis)
    for ref, law in zip(refs, laws, strict=True):
        alone, P0_alone = sampled_law(pr, 0.02, ref, basis)
        ungrouped = sampled_laws(pr, 0.02, [ref], basis, dedup=False)[0][0]
        for other in (alone, ungrouped):
            np.testing.assert_array_equal(law.g, other.g)
            np.testing.assert_array_equal(law.K, other.K)
            assert law.k_steady == other.k_steady
        np.testing.assert_array_equal(P0, P0_alone)
    assert not np.array_equal(laws[0].g, laws[1].g)


@pytest.mark.slow
def test_tridiagonal_eigen_path_matches_numpy_eigh():
    """A chain's D^-1 Lbar D^-1 is tridiagonal: the tridiagonal solver's decomposition is the
    congruence of gcs.modal to rounding, and its laws equal those of numpy's eigh."""
    from gcs.games import pareto_axis_law
    from gcs.modal import ModalBasis, modal_basis, symmetric_eigh
    from gcs.model import VehicleModel
    from gcs.reference import FormationReference
    from gcs.studies.scale import graph_edges
    from gcs.team import Team

    n = 40
    edges = tuple((i - 1, j - 1) for i, j in graph_edges(n, "chain"))
    W = np.zeros((n, len(edges)))
    for e, (i, j) in enumerate(edges):
        W[i, e] = W[j, e] = 5.0
    rng = np.random.default_rng(5)
    team = Team(
        alpha=np.full(n, 1.0 / n),
        R=np.repeat(10 ** rng.uniform(0, 1, (n, 1)), 4, 1),
        edges=edges,
        weights=W,
        leader=0,
        q=5.0,
        offsets=rng.normal(size=(n, 3)),
    )
    L, r = team.team_laplacian(), team.alpha * team.R[:, 0]
    d = np.sqrt(r)
    M = L / d[:, None] / d[None, :]
    assert not np.any(np.triu(M, 2)) and np.all(np.diagonal(M, 1) != 0)  # the tridiagonal path
    lam, _U = symmetric_eigh(0.5 * (M + M.T))
    lam_np, U_np = np.linalg.eigh(0.5 * (M + M.T))
    np.testing.assert_allclose(lam, lam_np, rtol=0, atol=1e-13 * lam.max())
    basis, lam_b = modal_basis(L, r, 3)
    np.testing.assert_array_equal(lam_b, lam)
    T = basis.T
    np.testing.assert_allclose(T.T @ L @ T, np.diag(lam), atol=1e-12 * lam.max())
    np.testing.assert_allclose(T.T @ np.diag(r) @ T, np.eye(n), atol=1e-12)
    models = [VehicleModel()] * n
    t = np.linspace(0, 8, 401)[:, None]
    ref = FormationReference(np.hstack([np.sin(t), np.cos(t), 0.1 * t]), rng.normal(size=(n, 3)))
    via_tridiagonal = pareto_axis_law(team, models, "x", "sampled", 0.02, ref)
    T_np = U_np / d[:, None]
    bases = {r.tobytes(): (ModalBasis(T_np, U_np.T * d[None, :], 3), lam_np)}
    via_eigh = pareto_axis_law(team, models, "x", "sampled", 0.02, ref, bases)
    assert np.abs(via_tridiagonal.K - via_eigh.K).max() <= 1e-12 * np.abs(via_eigh.K).max()
    assert np.abs(via_tridiagonal.k - via_eigh.k).max() <= 1e-12 * np.abs(via_eigh.k).max()


@pytest.mark.parametrize("knows", [True, False])
def test_batched_modal_predictor_equals_tick_stepping(knows):
    """N >= BATCHED_MIN_N: runs of ticks mapped to the drones with one product each, stopped at
    every clipped tick, give the tick-by-tick prediction (clipping, the terminal transient and
    the ticks past the horizon included)."""
    import dataclasses

    from gcs.predictor import BATCHED_MIN_N
    from gcs.strategy import predict
    from gcs.studies.scale import team_plan

    n = BATCHED_MIN_N + 6
    plan = team_plan(n, "tree", True, hold_s=0.5)
    stepped = dataclasses.replace(plan, predictor=None)
    rng = np.random.default_rng(11)
    clipped_somewhere = False
    for k0, kick in ((0, 1.0), (plan.n_ticks // 2, 0.05), (plan.n_ticks - 60, 0.3)):
        x0 = plan.ref[k0] + rng.normal(scale=kick, size=plan.ref[k0].shape)
        x0[: n // 3, [2, 5]] += 3 * kick  # pitched and rolled: those drones clip for a while
        steps = 90
        a = predict(plan, k0, x0, steps, knows)
        b = predict(stepped, k0, x0, steps, knows)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-9 * np.abs(b.u).max())
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9 * np.abs(b.x).max())
        clipped_somewhere |= bool(np.any(np.isclose(b.u, plan.bounds.lower) | np.isclose(b.u, plan.bounds.upper)))
    assert clipped_somewhere
