"""Modal decoupling of the cooperative game: an exact congruence, checked against the
dense (undecoupled) problem solved by the textbook per-tick recursion."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import paper_team

from gcs.games import lqr_axis_law, lqr_axis_problem, pareto_axis_law, pareto_axis_problem
from gcs.lq import continuous_tracking, sampled_tracking
from gcs.modal import DenseBasis, ModalBasis, modal_basis
from gcs.model import AXES, AXIS_STATES, VehicleModel


def _ref(n_ticks: int, n_states: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_ticks + 1)[:, None]
    return np.sin(5 * t + rng.uniform(0, 3, n_states)) + 0.5 * t * rng.normal(size=n_states)


def _het_team():
    """Unequal alpha and unequal R per drone and per axis."""
    team = paper_team(alpha=[0.3, 0.1, 0.2, 0.25, 0.15])
    rng = np.random.default_rng(7)
    return team.__class__(**{**team.__dict__, "R": 10 ** rng.uniform(0, 1, size=(5, 4))})


def test_congruence_diagonalizes_both_weights():
    rng = np.random.default_rng(0)
    n = 8
    X = rng.normal(size=(n, n))
    L = X @ X.T + 0.1 * np.eye(n)
    r = rng.uniform(0.2, 5.0, n)
    basis, lam = modal_basis(L, r, 3)
    T = basis.T
    np.testing.assert_allclose(T.T @ L @ T, np.diag(lam), atol=1e-12 * lam.max())
    np.testing.assert_allclose(T.T @ np.diag(r) @ T, np.eye(n), atol=1e-12)
    np.testing.assert_allclose(basis.T_inv @ T, np.eye(n), atol=1e-12)
    x = rng.normal(size=(4, n * 3))
    np.testing.assert_allclose(basis.from_blocks(basis.to_blocks(x)), x, atol=1e-12)


@pytest.mark.parametrize("axis", AXES)
@pytest.mark.parametrize("design", ["sampled", "continuous"])
def test_modal_pareto_law_equals_dense_recursion(axis, design):
    """Heterogeneous alpha_i R_i: the decoupled law equals the dense problem's recursion."""
    team = _het_team()
    models = [VehicleModel() for _ in range(5)]
    h, K = 0.02, 3000  # 60 s: the slow heading modes settle too
    pr = pareto_axis_problem(team, models, axis)
    ref = _ref(K, pr.A.shape[0])
    law = pareto_axis_law(team, models, axis, design, h, ref)
    assert isinstance(law.basis, ModalBasis) and 0 < law.k_steady < K  # both regions present
    fn = sampled_tracking if design == "sampled" else continuous_tracking
    want = fn(pr.A, pr.B, pr.Q, pr.R, pr.QT, h, ref, method="recursion")[0]
    assert np.abs(law.K - want.K).max() <= 1e-9 * np.abs(want.K).max()
    assert np.abs(law.k - want.k).max() <= 1e-9 * max(np.abs(want.k).max(), 1e-300)
    x = np.random.default_rng(1).normal(size=pr.A.shape[0])
    for k in (0, K // 2, K - 1):
        np.testing.assert_allclose(
            law.apply(k, x),
            -(want.K[k] @ x + want.k[k]),
            rtol=0,
            atol=1e-9 * np.abs(want.K).max() * np.abs(x).max() * 10,
        )


def test_different_models_fall_back_to_one_dense_block():
    team = paper_team()
    models = [VehicleModel(a_theta=8.0 + i) for i in range(5)]
    pr = pareto_axis_problem(team, models, "x")
    ref = _ref(400, pr.A.shape[0], seed=2)
    law = pareto_axis_law(team, models, "x", "sampled", 0.02, ref)
    assert isinstance(law.basis, DenseBasis)
    want = sampled_tracking(pr.A, pr.B, pr.Q, pr.R, pr.QT, 0.02, ref, method="recursion")[0]
    assert np.abs(law.K - want.K).max() <= 1e-9 * np.abs(want.K).max()
    assert np.abs(law.k - want.k).max() <= 1e-9 * np.abs(want.k).max()


@pytest.mark.parametrize("design", ["sampled", "continuous"])
def test_lqr_per_drone_law_equals_dense_recursion(design):
    team = _het_team()
    models = [VehicleModel(a_r=4.0 + i) for i in range(5)]  # different models are fine per drone
    pr = lqr_axis_problem(team, models, "heading")
    ref = _ref(600, pr.A.shape[0], seed=5)
    law = lqr_axis_law(team, models, "heading", design, 0.02, ref)
    fn = sampled_tracking if design == "sampled" else continuous_tracking
    want = fn(pr.A, pr.B, pr.Q, pr.R, pr.QT, 0.02, ref, method="recursion")[0]
    assert np.abs(law.K - want.K).max() <= 1e-9 * np.abs(want.K).max()
    assert np.abs(law.k - want.k).max() <= 1e-9 * np.abs(want.k).max()
    assert len(AXIS_STATES["heading"]) == law.basis.shape[1]


def test_team_laplacian_from_edges_equals_the_sum_of_player_laplacians():
    for tracks in (True, False):
        team = paper_team(alpha=[0.3, 0.1, 0.2, 0.25, 0.15], tracks_formation=tracks)
        want = sum(team.alpha[i] * team.player_laplacian(i) for i in range(team.n))
        np.testing.assert_allclose(team.team_laplacian(), want, rtol=0, atol=1e-14)


def test_shared_plant_sampled_cost_equals_one_exponential_per_block():
    from gcs.lq import sampled_cost, sampled_cost_shared

    a, b = VehicleModel().axis_matrices("x")
    rng = np.random.default_rng(3)
    n = 4
    X = rng.normal(size=(n, 3, 3))
    Q = X @ np.swapaxes(X, 1, 2)
    R = rng.uniform(0.5, 2.0, size=(n, 1, 1))
    got = sampled_cost_shared(a, b, Q, R, 0.02)
    want = sampled_cost(np.repeat(a[None], n, 0), np.repeat(b[None], n, 0), Q, R, 0.02)
    np.testing.assert_allclose(got.Z, want.Z, rtol=0, atol=1e-12 * np.abs(want.Z).max())
    np.testing.assert_allclose(got.Ad, want.Ad, atol=1e-14)


@pytest.mark.parametrize("game", ["pareto", "lqr"])
@pytest.mark.parametrize("design", ["sampled", "continuous"])
def test_formation_reference_gives_the_law_of_its_dense_form(game, design):
    """The compact formation reference (one shared series per basis) against the same
    reference as a dense (K+1, N, 10) array; modal, per-drone and dense bases."""
    from gcs.games import solve_game
    from gcs.reference import FormationReference

    rng = np.random.default_rng(3)
    K = 800
    common = _ref(K, 10, seed=4)
    offsets = rng.normal(size=(5, 10))
    form = FormationReference(common, offsets)
    dense = form.dense()
    assert dense.shape == form.shape == (K + 1, 5, 10)
    np.testing.assert_array_equal(dense[:, 2], common + offsets[2])
    for models in ([VehicleModel() for _ in range(5)], [VehicleModel(a_theta=8.0 + i) for i in range(5)]):
        team = _het_team()
        fast = solve_game(team, models, form, 0.02, game, design)
        want = solve_game(team, models, dense, 0.02, game, design)
        for axis in AXES:
            a, b = fast.laws[axis], want.laws[axis]
            assert np.abs(a.k - b.k).max() <= 1e-11 * np.abs(b.k).max(), (axis, models[1].a_theta)
            np.testing.assert_array_equal(a.K, b.K)  # the Riccati part never sees the reference


def test_block_reference_shapes_are_checked():
    from gcs.errors import ShapeError
    from gcs.reference import BlockReference, FormationReference

    r = BlockReference.of(_ref(10, 6).reshape(11, 2, 3))
    assert r.shape == (11, 2, 3)
    np.testing.assert_array_equal(r.dense(), _ref(10, 6).reshape(11, 2, 3))
    with pytest.raises(ShapeError, match="which must index"):
        BlockReference(r.series, r.scale, r.offset, np.array([0, 2]))
    with pytest.raises(ShapeError, match=r"offset \(b, kb\)"):
        BlockReference(r.series, r.scale, np.zeros((2, 2)), r.which)
    with pytest.raises(ShapeError, match="common"):
        FormationReference(np.zeros((5, 3)), np.zeros((2, 4)))
