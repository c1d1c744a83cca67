"""The team's games (docs/method.md §3-4), solved over the whole mission horizon per axis.

Every game here has Kronecker structure: player i's state weight is Q_i = L_i ⊗ I_n
(see :mod:`gcs.team`), the plant is block diagonal by drone and the four axes
(x, y, z, heading) are decoupled, so each game splits *exactly* into four games of
sizes 3N, 3N, 2N, 2N. :func:`dense_pareto_problem` keeps the full 10N form as a
test reference.

Games:

* ``pareto`` -- the cooperative game: minimize sum_i alpha_i J_i, one LQ tracking
  problem with Qbar = Lbar ⊗ I_n and R = blockdiag(alpha_i R_i) (hence
  S = sum_i B_i R_i^-1 B_i^T / alpha_i). Solved exactly, continuous-time
  ("emulation") or sampled-data (ZOH) by :mod:`gcs.lq`; when the drones share the
  axis model, each axis further splits exactly into N single-input modes
  (:func:`gcs.modal.modal_basis`), so the cost grows as N, not N^3.
* ``nash`` -- the feedback Nash equilibrium, coupled Riccati ODEs (docs/method.md §4).
* ``open-nash`` -- the open-loop Nash equilibrium.
* ``lqr`` -- general optimal control: each drone tracks its own absolute desired
  trajectory with weight q I_n and R_i, no team terms.

The Nash games have no closed form; their coupled Riccati ODEs are integrated with
an error-controlled solver (LSODA, rtol 1e-9) and sampled at the grid, then the affine
terms, driven by the Riccati solution's dense output (the Riccati part is smooth and
takes long steps; only the N m affine states follow the reference's kinks).
"""

from __future__ import annotations

import itertools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from threadpoolctl import ThreadpoolController

from .law import AffineLaw, TeamLaw
from .lq import BlockProblem, continuous_law, sampled_law, sampled_laws
from .modal import Basis, DenseBasis, ModalBasis, modal_basis, per_drone_basis
from .model import (
    AXES,
    AXIS_INPUT,
    AXIS_STATES,
    N_INPUTS,
    N_STATES,
    Axis,
    VehicleModel,
    axis_drone_matrices,
    axis_team_matrices,
)
from .reference import BlockReference, FormationReference
from .team import Team
from .types import FloatArray, Matrix

Game = Literal["pareto", "nash", "open-nash", "lqr"]

_BLAS = ThreadpoolController()
"""Pins BLAS to one thread while a game is solved (measured: 34 ms with the default
threads against 23 ms with one, paper plan, tools/bench.py)."""


@lru_cache(maxsize=4)
def _axis_pool(workers: int) -> ThreadPoolExecutor:
    """A long-lived pool for the axes: starting threads per plan cost up to 10 ms under load.
    A forked child (the sweeps' process pool) gets new pools: the parent's threads are not in it."""
    return ThreadPoolExecutor(max_workers=workers, thread_name_prefix="gcs-axis")


os.register_at_fork(after_in_child=_axis_pool.cache_clear)

Design = Literal["sampled", "continuous"]


@dataclass(frozen=True)
class AxisProblem:
    """One axis of a single-objective LQ tracking game (Pareto or LQR)."""

    axis: Axis
    A: Matrix
    B: Matrix
    Q: Matrix
    R: Matrix
    QT: Matrix


def axis_reference(ref: FloatArray | FormationReference, axis: Axis) -> FloatArray | FormationReference:
    """The reference restricted to one axis: a (K+1, N, 10) array becomes (K+1, N k),
    stacked drone-major; a formation stays a formation of the axis' k states."""
    idx = list(AXIS_STATES[axis])
    if isinstance(ref, FormationReference):
        return ref.states(idx)
    return ref[:, :, idx].reshape(ref.shape[0], -1)


def _dense_axis(ref_axis: FloatArray | FormationReference) -> FloatArray:
    """(K+1, N k) drone-major."""
    if isinstance(ref_axis, FormationReference):
        return ref_axis.dense().reshape(ref_axis.shape[0], -1)
    return ref_axis


def pareto_axis_problem(team: Team, models: list[VehicleModel], axis: Axis) -> AxisProblem:
    """The cooperative game of one axis: Q = Lbar ⊗ I_k, R = diag(alpha_i R_i[axis])."""
    A, B = axis_team_matrices(models, axis)
    k = len(AXIS_STATES[axis])
    Q = np.asarray(np.kron(team.team_laplacian(), np.eye(k)), dtype=float)
    R = np.diag(team.alpha * team.R[:, AXIS_INPUT[axis]])
    return AxisProblem(axis, A, B, Q, R, Q.copy())


def lqr_axis_problem(team: Team, models: list[VehicleModel], axis: Axis) -> AxisProblem:
    """General optimal control of one axis: Q = q I, R = diag(R_i[axis]), drones decoupled."""
    A, B = axis_team_matrices(models, axis)
    Q = team.q * np.eye(A.shape[0])
    R = np.diag(team.R[:, AXIS_INPUT[axis]])
    return AxisProblem(axis, A, B, Q, R, Q.copy())


def dense_pareto_problem(team: Team, models: list[VehicleModel]) -> tuple[Matrix, Matrix, Matrix, Matrix]:
    """The cooperative game in its dense 10N form (test reference).

    Returns (A (10N, 10N), B (10N, 4N), Qbar (10N, 10N), R (4N, 4N)); inputs are
    stacked drone-major (drone i's 4 inputs at columns 4i..4i+3).
    """
    n = team.n
    A = np.zeros((N_STATES * n, N_STATES * n))
    B = np.zeros((N_STATES * n, N_INPUTS * n))
    for i, m in enumerate(models):
        Ai, bi = m.matrices()
        A[i * 10 : (i + 1) * 10, i * 10 : (i + 1) * 10] = Ai
        B[i * 10 : (i + 1) * 10, i * 4 : (i + 1) * 4] = bi
    Qbar = sum((team.alpha[i] * team.player_state_weight(i, N_STATES) for i in range(n)), np.zeros_like(A))
    R = np.diag(np.concatenate([team.alpha[i] * team.R[i] for i in range(n)]))
    return A, B, Qbar, R


def _solve_blocks(
    pr: BlockProblem, basis: Basis, design: Design, h: float, ref_axis: FloatArray | FormationReference
) -> AffineLaw:
    solver = sampled_law if design == "sampled" else continuous_law
    return solver(pr, h, basis.reference_blocks(ref_axis), basis)[0]


def _modal_problem(
    team: Team, models: list[VehicleModel], axis: Axis, bases: dict | None
) -> tuple[BlockProblem, ModalBasis] | None:
    """The modes of one axis (a, b, lambda_j I, 1) and their basis, or None when the drones'
    axis models differ."""
    a, b = axis_drone_matrices(models, axis)
    k = a.shape[1]
    if not (np.allclose(a, a[0], rtol=0, atol=0) and np.allclose(b, b[0], rtol=0, atol=0)):
        return None
    r = team.alpha * team.R[:, AXIS_INPUT[axis]]
    bases = {} if bases is None else bases
    key = r.tobytes()
    if key not in bases:
        bases[key] = modal_basis(team.team_laplacian(), r, k)
    found, lam = bases[key]
    basis = found if found.k == k else ModalBasis(found.T, found.T_inv, k)
    n = team.n
    Qm = lam[:, None, None] * np.eye(k)[None]
    return BlockProblem(np.repeat(a[:1], n, 0), np.repeat(b[:1], n, 0), Qm, np.ones((n, 1, 1)), Qm.copy()), basis


def pareto_axis_law(
    team: Team,
    models: list[VehicleModel],
    axis: Axis,
    design: Design,
    h: float,
    ref_axis: FloatArray | FormationReference,
    bases: dict | None = None,
) -> AffineLaw:
    """The cooperative game of one axis, decoupled into modes when every drone has the same model.

    Modes (:func:`gcs.modal.modal_basis`): mode j is the k-state problem (a, b, lambda_j I, 1);
    with different models on this axis the game is solved as one dense block. ``bases``
    caches the decomposition across axes with the same weights.
    """
    modal = _modal_problem(team, models, axis, bases)
    if modal is not None:
        return _solve_blocks(modal[0], modal[1], design, h, ref_axis)
    dense = pareto_axis_problem(team, models, axis)
    pr = BlockProblem(*(M[None] for M in (dense.A, dense.B, dense.Q, dense.R, dense.QT)))
    return _solve_blocks(pr, DenseBasis(dense.A.shape[0], team.n), design, h, ref_axis)


def mirror_of(pa: BlockProblem, pb: BlockProblem) -> tuple[FloatArray, float] | None:
    """A state sign pattern s (k,) and an input sign sigma such that problem ``pb`` is,
    exactly, problem ``pa`` in the coordinates x_b = S x_a, u_b = sigma u_a (S = diag(s),
    s_0 = +1): A_b = S A_a S, B_b = sigma S B_a, Q_b = S Q_a S, Q_T likewise, R_b = R_a. None
    if there is none (or the blocks have several inputs).

    The x and y axes of a drone are such a pair (pitch and roll act on x and y with opposite
    signs): their tracking problems are one problem, so they can share one Riccati pass.
    """
    k = pa.A.shape[-1]
    if pb.A.shape != pa.A.shape or pb.B.shape != pa.B.shape or pa.B.shape[-1] != 1:
        return None
    if not np.array_equal(pb.R, pa.R):
        return None
    for tail in itertools.product((1.0, -1.0), repeat=k - 1):
        s = np.array((1.0,) + tail)
        SS = s[:, None] * s[None, :]
        if np.array_equal(pb.A, pa.A * SS) and np.array_equal(pb.Q, pa.Q * SS) and np.array_equal(pb.QT, pa.QT * SS):
            for sigma in (1.0, -1.0):
                if np.array_equal(pb.B, sigma * s[:, None] * pa.B):
                    return s, sigma
    return None


@dataclass(frozen=True, eq=False)
class MirroredModes:
    """Two axes' modal problems that mirror each other (:func:`mirror_of`)."""

    axes: tuple[Axis, Axis]
    problem: BlockProblem
    """The first axis' modes (the one solved)."""
    bases: tuple[ModalBasis, ModalBasis]
    s: FloatArray
    """The state signs, (k,)."""
    sigma: float
    """The input sign."""


def mirrored_modes(
    team: Team, models: list[VehicleModel], axes: tuple[Axis, Axis], bases: dict | None = None
) -> MirroredModes | None:
    """The two axes' modes if they mirror each other, else None (different models, no modal
    split, other weights)."""
    got = [_modal_problem(team, models, a, bases) for a in axes]
    if got[0] is None or got[1] is None:
        return None
    (pa, basis_a), (pb, basis_b) = got[0], got[1]
    mirror = mirror_of(pa, pb)
    return None if mirror is None else MirroredModes(axes, pa, (basis_a, basis_b), *mirror)


def mirrored_pareto_laws(
    pair: MirroredModes,
    h: float,
    refs: tuple[FloatArray | FormationReference, FloatArray | FormationReference],
) -> dict[Axis, AffineLaw]:
    """The sampled cooperative game of two mirrored axes (:func:`mirrored_modes`) with one
    Riccati pass: the second axis is solved as the first for its reference in the first's
    coordinates (S r), and its law mapped back, G_b = sigma G_a S and g_b = sigma g_a (sign
    changes: exact, the law of its own solve bit for bit)."""
    s, sigma = pair.s, pair.sigma
    basis_a, basis_b = pair.bases
    ra = basis_a.reference_blocks(refs[0])
    rb = basis_b.reference_blocks(refs[1])
    rb_in_a = BlockReference(np.ascontiguousarray(rb.series * s), rb.scale, rb.offset * s, rb.which)
    (law_a, law_b), _ = sampled_laws(pair.problem, h, [ra, rb_in_a], basis_a)
    g_b = law_b.g  # this law's own copy of its members' feed-forward: negated in place
    g_b *= sigma
    law_b = AffineLaw(basis_b, law_b.G_steady * (sigma * s), law_b.G_tail * (sigma * s), g_b, law_b.settle)
    return {pair.axes[0]: law_a, pair.axes[1]: law_b}


def lqr_axis_law(
    team: Team,
    models: list[VehicleModel],
    axis: Axis,
    design: Design,
    h: float,
    ref_axis: FloatArray | FormationReference,
) -> AffineLaw:
    """General optimal control of one axis: each drone its own problem (a_i, b_i, q I, R_i)."""
    a, b = axis_drone_matrices(models, axis)
    n, k = a.shape[0], a.shape[1]
    Qd = team.q * np.broadcast_to(np.eye(k), (n, k, k)).copy()
    pr = BlockProblem(a, b, Qd, team.R[:, AXIS_INPUT[axis]][:, None, None].copy(), Qd.copy())
    return _solve_blocks(pr, per_drone_basis(n, k), design, h, ref_axis)


def nash_axis_law(
    team: Team, models: list[VehicleModel], axis: Axis, h: float, ref_axis: FloatArray, *, feedback: bool = True
) -> tuple[AffineLaw, FloatArray, FloatArray]:
    """Nash equilibrium of one axis on the grid (continuous-time design).

    Feedback Nash (docs/method.md §4), with S_j = B_j R_j^-1 B_j^T::

        -P_i' = A^T P_i + P_i A + Q_i - P_i S_i P_i - sum_{j!=i} (P_i S_j P_j + P_j S_j P_i)
        -p_i' = (A - sum_j S_j P_j)^T p_i - P_i sum_{j!=i} S_j p_j - Q_i r

    Open-loop Nash (``feedback=False``), from the costates lambda_i = P_i x + p_i::

        -P_i' = A^T P_i + P_i A + Q_i - P_i sum_j S_j P_j
        -p_i' = A^T p_i - P_i sum_j S_j p_j - Q_i r

    with P_i(T) = Q_i, p_i(T) = -Q_i r(T), and u_i = -R_i^-1 B_i^T (P_i x + p_i).
    Returns (law, P (K+1, N, m, m), p (K+1, N, m)).
    """
    from scipy.integrate import solve_ivp  # here: scipy.integrate costs 0.3-0.6 s to import

    A, B = axis_team_matrices(models, axis)
    k_ax = len(AXIS_STATES[axis])
    n, m = team.n, A.shape[0]
    r_w = team.R[:, AXIS_INPUT[axis]]
    Qs = np.stack([np.kron(team.player_laplacian(i), np.eye(k_ax)) for i in range(n)])
    S = np.einsum("ai,bi->iab", B, B) / r_w[:, None, None]  # (N, m, m)
    K_steps = ref_axis.shape[0] - 1
    T = K_steps * h

    def r_at(t: float) -> FloatArray:
        x = min(max(t / h, 0.0), K_steps)
        k0 = min(int(x), K_steps - 1)
        w = x - k0
        return (1 - w) * ref_axis[k0] + w * ref_axis[k0 + 1]

    def rhs_P(tau: float, y: FloatArray) -> FloatArray:
        P = y.reshape(n, m, m)
        SP = S @ P  # S_j P_j, (N, m, m)
        sum_SP = SP.sum(axis=0)
        if feedback:
            others = P @ (sum_SP - SP)  # P_i sum_{j!=i} S_j P_j
            dP = A.T @ P + P @ A + Qs - P @ SP - others - np.swapaxes(others, 1, 2)
        else:
            dP = A.T @ P + P @ A + Qs - P @ sum_SP
        return dP.reshape(-1)

    taus = (K_steps - np.arange(K_steps, -1, -1)) * h  # tau at grid k = K..0
    # The Riccati part does not see the reference: smooth, so the solver takes long steps.
    sol_P = solve_ivp(
        rhs_P, (0.0, T), Qs.reshape(-1), method="LSODA", t_eval=taus, rtol=1e-9, atol=1e-11, dense_output=True
    )
    if not sol_P.success:
        raise RuntimeError(f"Nash Riccati integration failed on axis {axis}: {sol_P.message}")
    P_of = sol_P.sol
    assert P_of is not None  # dense_output=True

    def rhs_p(tau: float, y: FloatArray) -> FloatArray:
        P = P_of(tau).reshape(n, m, m)
        p = y.reshape(n, m)
        r = r_at(T - tau)
        Sp = np.einsum("jab,jb->ja", S, p)  # S_j p_j
        sum_Sp = Sp.sum(axis=0)
        Qr = Qs @ r
        if feedback:
            Acl = A - (S @ P).sum(axis=0)
            dp = p @ Acl - np.einsum("iab,ib->ia", P, sum_Sp[None, :] - Sp) - Qr
        else:
            dp = p @ A - np.einsum("iab,b->ia", P, sum_Sp) - Qr
        return dp.reshape(-1)

    # The affine part follows the piecewise-linear reference: short steps, but on N m states only.
    sol_p = solve_ivp(
        rhs_p, (0.0, T), (-(Qs @ ref_axis[-1])).reshape(-1), method="LSODA", t_eval=taus, rtol=1e-9, atol=1e-11
    )
    if not sol_p.success:
        raise RuntimeError(f"Nash affine integration failed on axis {axis}: {sol_p.message}")
    P_all = sol_P.y.T[::-1].reshape(K_steps + 1, n, m, m)  # grid order k = 0..K
    p_all = sol_p.y.T[::-1].reshape(K_steps + 1, n, m)
    # u_i = -(1/r_i) b_i^T (P_i x + p_i), b_i = column i of B
    Kg = np.einsum("ai,kiam->kim", B, P_all[:-1]) / r_w[None, :, None]
    kf = np.einsum("ai,kia->ki", B, p_all[:-1]) / r_w[None, :]
    return AffineLaw.dense(Kg, kf), P_all, p_all


def solve_game(
    team: Team,
    models: list[VehicleModel],
    ref: FloatArray | FormationReference,
    h: float,
    game: Game = "pareto",
    design: Design = "sampled",
    workers: int = 2,
) -> TeamLaw:
    """Solve a game over the grid of the reference ``ref`` (K+1, N, 10), step ``h`` s;
    a :class:`~gcs.reference.FormationReference` (central path plus offsets) is the same
    reference in compact form, and keeps the modal solve O(K k) per mode.

    ``design`` chooses the continuous-time optimum ("emulation") or the exact
    sampled-data optimum; the Nash games exist here in continuous time only. The four
    axes are independent and run on ``workers`` threads (the compiled kernels release the GIL).
    """
    shape = ref.shape if isinstance(ref, FormationReference) else np.shape(ref)
    if len(shape) != 3 or shape[1:] != (team.n, N_STATES):
        raise ValueError(f"ref must be (K+1, {team.n}, {N_STATES}), got {shape}")
    if game not in ("pareto", "lqr", "nash", "open-nash"):
        raise ValueError(f"unknown game {game!r}; allowed: pareto, nash, open-nash, lqr")
    bases: dict = {}
    if game == "pareto":  # one eigen-decomposition per weight vector, before the axes run in threads
        for axis in AXES:
            r = team.alpha * team.R[:, AXIS_INPUT[axis]]
            if r.tobytes() not in bases:
                bases[r.tobytes()] = modal_basis(team.team_laplacian(), r, len(AXIS_STATES[axis]))

    def one(axis: Axis) -> AffineLaw:
        ra = axis_reference(ref, axis)
        if game == "pareto":
            return pareto_axis_law(team, models, axis, design, h, ra, bases)
        if game == "lqr":
            return lqr_axis_law(team, models, axis, design, h, ra)
        return nash_axis_law(team, models, axis, h, _dense_axis(ra), feedback=(game == "nash"))[0]

    # x and y mirror each other when the drones share their models: one Riccati pass for both,
    # on one thread, z and heading on the other
    pair = mirrored_modes(team, models, ("x", "y"), bases) if game == "pareto" and design == "sampled" else None
    groups: list[tuple[Axis, ...]] = [("x", "y"), ("z",), ("heading",)] if pair else [(a,) for a in AXES]

    def jobs(group: tuple[Axis, ...]) -> dict[Axis, AffineLaw]:
        if pair is not None and group == pair.axes:
            return mirrored_pareto_laws(pair, h, (axis_reference(ref, group[0]), axis_reference(ref, group[1])))
        return {axis: one(axis) for axis in group}

    with _BLAS.limit(limits=1, user_api="blas"):  # tiny matrices: BLAS threads only cost here
        if workers > 1 and game in ("pareto", "lqr"):  # the kernels release the GIL
            done = list(_axis_pool(workers).map(jobs, groups))
        else:
            done = [jobs(g) for g in groups]
    laws = {axis: law for d in done for axis, law in d.items()}
    return TeamLaw(team.n, h, {axis: laws[axis] for axis in AXES})
