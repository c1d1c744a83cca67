"""Performance figures of a run (docs/method.md §6). Pure numpy.

All inputs are on the command grid: states x (K+1, N, 10), desired states
xd (K+1, N, 10), applied inputs u (K, N, 4), times t (K+1,) in s.
"""

from __future__ import annotations

import numpy as np

from .model import POSITION_STATES
from .team import Team
from .types import BoolArray, FloatArray


def tatd(x: FloatArray, xd: FloatArray, t: FloatArray, t_start: float, axes: str = "xyz") -> float:
    """Time-average tracking deviation, eq. (11), in m.

    sqrt( 1/(N_D N_T) sum_i sum_t |p_it - p^d_it|^2 ) over samples with
    t >= t[0] + t_start; ``axes`` is ``"x"`` for the paper's one-axis studies or
    ``"xyz"`` for the 3-D value.
    """
    cols = [POSITION_STATES["xyz".index(a)] for a in axes]
    mask = t >= t[0] + t_start - 1e-9
    if not np.any(mask):
        raise ValueError(f"no samples at or after t_start = {t_start} s")
    e = x[mask][:, :, cols] - xd[mask][:, :, cols]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))


def position_errors(x: FloatArray, xd: FloatArray) -> FloatArray:
    """Per-drone 3-D position error norms, (K+1, N), in m."""
    p = list(POSITION_STATES)
    return np.linalg.norm(x[:, :, p] - xd[:, :, p], axis=-1)


def formation_errors(x: FloatArray, xd: FloatArray, team: Team) -> FloatArray:
    """Relative position error on each graph edge, (K+1, E), in m.

    For edge (a, b): |(p_a - p_b) - (p^d_a - p^d_b)|.
    """
    p = list(POSITION_STATES)
    e = x[:, :, p] - xd[:, :, p]
    a = np.array([ab[0] for ab in team.edges], dtype=int)
    b = np.array([ab[1] for ab in team.edges], dtype=int)
    return np.linalg.norm(e[:, a] - e[:, b], axis=-1)


def formation_deviation(x: FloatArray, xd: FloatArray, t: FloatArray, t_start: float, team: Team) -> float:
    """RMS over edges and samples (t >= t_start) of the edge errors, in m."""
    mask = t >= t[0] + t_start - 1e-9
    fe = formation_errors(x[mask], xd[mask], team)
    return float(np.sqrt(np.mean(fe**2))) if fe.size else 0.0


def control_effort(u: FloatArray, h: float) -> FloatArray:
    """Per drone and input: int u^2 dt with u held over each period h, (N, 4)."""
    return np.sum(u**2, axis=0) * h


def player_costs(x: FloatArray, xd: FloatArray, u: FloatArray, h: float, team: Team) -> FloatArray:
    """Each drone's J_i (eq. 5), (N,): terminal + int e^T Q_i e + u_i^T R_i u_i.

    The state integral uses the trapezoidal rule on the grid; the input integral is
    exact for inputs held over each period. Q_i = L_i ⊗ I_10, Q_iT = Q_i.
    """
    e = x - xd  # (K+1, N, 10)
    out = np.empty(team.n)
    w = np.full(len(e), h)
    w[0] = w[-1] = h / 2
    for i in range(team.n):
        L = team.player_laplacian(i)
        quad = np.einsum("kac,ab,kbc->k", e, L, e)  # sum over state components
        running = float(np.dot(w, quad))
        terminal = float(quad[-1])
        effort = float(np.sum(u[:, i, :] ** 2 * team.R[i]) * h)
        out[i] = terminal + running + effort
    return out


def saturation_share(saturated: BoolArray) -> FloatArray:
    """Share of ticks each drone had at least one input clipped, (N,); input (K, N, 4) bool."""
    return np.mean(np.any(saturated, axis=-1), axis=0)
