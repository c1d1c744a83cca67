"""Finite-horizon linear-quadratic tracking on a uniform time grid, exact between
grid points. Pure numpy/scipy; every game of :mod:`gcs.solvers` reduces to these.

Problem (continuous time, horizon T = K h)::

    minimize  (x(T) - r(T))^T Q_T (x(T) - r(T))
              + int_0^T (x - r)^T Q (x - r) + u^T R u  dt,      x' = A x + B u.

The reference r(t) is taken as piecewise linear between the grid samples r_k
(first-order hold). For a path sampled at the command period h = 0.02 s at
0.2 m/s around a 0.15 m fillet this differs from the true path by at most
a h^2 / 8 = 1.3e-5 m (a = v^2 / r_min); on straight segments it is exact.

Two designs:

* :func:`continuous_tracking` -- the continuous-time optimum (the paper's
  "emulation" design): the Riccati solution s(t) and the affine term p(t) at the
  grid points, propagated *exactly* over each step through the matrix exponential
  of the Hamiltonian (no ODE stepping error), with u = -R^-1 B^T (s x + p).
* :func:`sampled_tracking` -- the optimum over inputs held constant between grid
  points (zero-order hold, what a station commanding at a fixed rate can do): the
  plant and the cost, reference included, are discretized exactly (Van Loan), then
  the Riccati difference equation gives u_k = -(K_k x_k + k_k).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, lapack

from .errors import ShapeError
from .types import FloatArray, Matrix


@dataclass(frozen=True)
class AffineLaw:
    """A time-varying affine state feedback u_k = -(K[k] x_k + k[k]) on a grid."""

    K: FloatArray
    """Gains, shape (T, p, m)."""
    k: FloatArray
    """Feed-forward, shape (T, p)."""

    @property
    def n_ticks(self) -> int:
        """Number of grid steps T covered by the law."""
        return self.K.shape[0]


def _check(A: Matrix, B: Matrix, Q: Matrix, R: Matrix, QT: Matrix) -> tuple[int, int]:
    m = A.shape[0]
    if A.shape != (m, m):
        raise ShapeError(f"A must be square, got {A.shape}")
    if B.ndim != 2 or B.shape[0] != m:
        raise ShapeError(f"B must have {m} rows, got {B.shape}")
    p = B.shape[1]
    if Q.shape != (m, m) or QT.shape != (m, m):
        raise ShapeError(f"Q and Q_T must be ({m}, {m}), got {Q.shape} and {QT.shape}")
    if R.shape != (p, p):
        raise ShapeError(f"R must be ({p}, {p}), got {R.shape}")
    return m, p


def zoh(A: Matrix, B: Matrix, h: float) -> tuple[Matrix, Matrix]:
    """Exact zero-order-hold discretization: x_{k+1} = Ad x_k + Bd u_k over a step h (s)."""
    m, p = A.shape[0], B.shape[1]
    M = np.zeros((m + p, m + p))
    M[:m, :m] = A
    M[:m, m:] = B
    E = expm(M * h)
    return E[:m, :m], E[:m, m:]


def _van_loan(F: Matrix, C: Matrix, h: float) -> tuple[Matrix, Matrix]:
    """Return (expm(F h), int_0^h expm(F^T t) C expm(F t) dt) (Van Loan, 1978)."""
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F.T
    M[:n, n:] = C
    M[n:, n:] = F
    E = expm(M * h)
    Phi = E[n:, n:]
    Z = Phi.T @ E[:n, n:]
    return Phi, 0.5 * (Z + Z.T)


@dataclass(frozen=True)
class SampledCost:
    """Exact ZOH discretization of the tracking cost over one step h.

    With xi_k = (x_k, u_k, r_k, dr_k), dr_k = (r_{k+1} - r_k) / h, the step's cost
    int_0^h (x - r)^T Q (x - r) + u^T R u dt equals xi_k^T Z xi_k exactly.
    """

    Ad: Matrix
    Bd: Matrix
    Z: Matrix
    m: int
    p: int

    def blocks(self) -> dict[str, Matrix]:
        """Blocks of Z by (x, u, w) with w = (r, dr)."""
        m, p = self.m, self.p
        ix, iu, iw = slice(0, m), slice(m, m + p), slice(m + p, m + p + 2 * m)
        Z = self.Z
        return {"xx": Z[ix, ix], "xu": Z[ix, iu], "uu": Z[iu, iu], "xw": Z[ix, iw], "uw": Z[iu, iw]}


def sampled_cost(A: Matrix, B: Matrix, Q: Matrix, R: Matrix, h: float) -> SampledCost:
    """Discretize plant and cost exactly for a step h (s), reference first-order held."""
    m, p = A.shape[0], B.shape[1]
    n = 3 * m + p
    F = np.zeros((n, n))
    F[:m, :m] = A
    F[:m, m:m + p] = B
    F[m + p:2 * m + p, 2 * m + p:] = np.eye(m)  # r' = dr
    C = np.zeros((n, n))
    ix, iu, ir = slice(0, m), slice(m, m + p), slice(m + p, 2 * m + p)
    C[ix, ix] = Q
    C[ix, ir] = -Q
    C[ir, ix] = -Q
    C[ir, ir] = Q
    C[iu, iu] = R
    Phi, Z = _van_loan(F, C, h)
    return SampledCost(Ad=Phi[:m, :m], Bd=Phi[:m, m:m + p], Z=Z, m=m, p=p)


def _ref_pairs(ref: FloatArray, h: float) -> FloatArray:
    """w_k = (r_k, (r_{k+1} - r_k)/h) for k = 0..K-1, shape (K, 2m)."""
    return np.concatenate([ref[:-1], (ref[1:] - ref[:-1]) / h], axis=1)


def sampled_tracking(
    A: Matrix, B: Matrix, Q: Matrix, R: Matrix, QT: Matrix, h: float, ref: FloatArray,
    method: str = "fast",
) -> tuple[AffineLaw, FloatArray]:
    """Optimal ZOH inputs for the tracking problem over the grid of ``ref`` (K+1, m).

    Riccati difference equation with the exact sampled cost (see :class:`SampledCost`)::

        G = Zuu + Bd^T P' Bd,   F = Bd^T P' Ad + Zxu^T,   f = Bd^T v' + Zuw w_k
        K_k = G^-1 F,           k_k = G^-1 f
        P = Zxx + Ad^T P' Ad - F^T K_k,   v = Zxw w_k + Ad^T v' - K_k^T f

    with P_K = Q_T, v_K = -Q_T r_K; the cost-to-go is x^T P_k x + 2 v_k^T x + const.
    Returns the law and P_0 (for comparison with the discrete algebraic Riccati equation).

    ``method="fast"`` (default) runs the recursion over the terminal transient only and
    holds the converged P before it, the affine term there by :func:`affine_backward`;
    ``method="recursion"`` steps every tick (the reference).
    """
    m, p = _check(A, B, Q, R, QT)
    ref = np.asarray(ref, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != m or ref.shape[0] < 2:
        raise ShapeError(f"ref must be (K+1, {m}) with K >= 1, got {ref.shape}")
    sc = sampled_cost(A, B, Q, R, h)
    b = sc.blocks()
    Ad, Bd = sc.Ad, sc.Bd
    W = _ref_pairs(ref, h)
    a_all = W @ b["xw"].T  # (K, m)
    b_all = W @ b["uw"].T  # (K, p)
    K_steps = ref.shape[0] - 1
    Ks = np.empty((K_steps, p, m))
    ks = np.empty((K_steps, p))
    P = QT.copy()
    v = -QT @ ref[-1]
    conv = _Converged() if method == "fast" else None
    if method not in ("fast", "recursion"):
        raise ValueError(f"method must be 'fast' or 'recursion', got {method!r}")
    k_stop = 0
    for k in range(K_steps - 1, -1, -1):
        PB = P @ Bd
        G = b["uu"] + Bd.T @ PB
        F = PB.T @ Ad + b["xu"].T
        f = Bd.T @ v + b_all[k]
        sol = np.linalg.solve(G, np.concatenate([F, f[:, None]], axis=1))
        Kk, kk = sol[:, :m], sol[:, m]
        P = b["xx"] + Ad.T @ P @ Ad - F.T @ Kk
        P = 0.5 * (P + P.T)
        v = a_all[k] + Ad.T @ v - Kk.T @ f
        Ks[k] = Kk
        ks[k] = kk
        if conv is not None and k > 0 and conv(P):
            k_stop = k
            break
    if k_stop > 0:  # steady state P_{k+1} = P for every k < k_stop
        PB = P @ Bd
        G = b["uu"] + Bd.T @ PB
        F = PB.T @ Ad + b["xu"].T
        Kss = np.linalg.solve(G, F)
        Ks[:k_stop] = Kss
        V = affine_backward((Ad - Bd @ Kss).T, a_all[:k_stop] - b_all[:k_stop] @ Kss, v)
        v_next = np.concatenate([V[1:], v[None]])
        ks[:k_stop] = np.linalg.solve(G, (v_next @ Bd + b_all[:k_stop]).T).T
    return AffineLaw(Ks, ks), P


# --- fast paths -------------------------------------------------------------------
#
# For constant (A, B, Q, R) the Riccati recursion converges backward from the terminal
# to its fixed point (the algebraic Riccati solution) geometrically. The fast paths
# run the exact recursion only over that terminal transient, stop once the remaining
# change is below round-off (bounded by the geometric tail, see _Converged), hold
# the converged value over the rest of the horizon, and obtain the affine term there
# by one banded back-substitution of the constant-coefficient recursion
# y_k = Ac y_{k+1} + c_k (LAPACK dtbtrs: the same recursion, O(K m^2), no Python loop).

CONVERGED_TOL = 1e-14
"""Bound on the relative change the held steady state may still miss (geometric tail)."""


class _Converged:
    """Detects that a geometrically converging sequence of matrices has settled.

    Settled when the relative step d_k is below 1e-15, or when the tail bound
    d_k rho / (1 - rho) (rho the observed ratio of successive steps) is below
    CONVERGED_TOL, three ticks in a row.
    """

    def __init__(self) -> None:
        self.prev = None
        self.last_d = None
        self.hits = 0

    def __call__(self, cur: FloatArray) -> bool:
        if self.prev is None:
            self.prev = cur
            return False
        scale = max(float(np.max(np.abs(cur))), 1e-300)
        d = float(np.max(np.abs(cur - self.prev))) / scale
        self.prev = cur
        ok = d < 1e-15
        if not ok and self.last_d is not None and self.last_d > 0.0:
            rho = d / self.last_d
            ok = rho < 1.0 and d * rho / (1.0 - rho) < CONVERGED_TOL
        self.last_d = d
        self.hits = self.hits + 1 if ok else 0
        return self.hits >= 3


def affine_backward(Ac: Matrix, c: FloatArray, y_end: FloatArray) -> FloatArray:
    """y_k = Ac y_{k+1} + c_k for k = n-1..0 with y_n = y_end; returns y_0..y_{n-1} (n, m).

    Solved as one unit upper block-bidiagonal (banded, bandwidth 2m-1) triangular
    system with LAPACK dtbtrs: exactly the recursion's back-substitution.
    """
    n, m = c.shape
    if n == 0:
        return np.empty((0, m))
    kd = 2 * m - 1
    ab = np.zeros((kd + 1, n * m))
    ab[kd] = 1.0
    if n > 1:
        a_i, c_i = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
        rows = (m - 1 + a_i - c_i).ravel()
        cols = c_i.ravel()
        view = ab[:, m:].reshape(kd + 1, n - 1, m)  # column (k+1) m + c
        view[rows, :, cols] = -Ac.ravel()[:, None]
    rhs = np.array(c, dtype=float)
    rhs[-1] += Ac @ y_end
    x, info = lapack.dtbtrs(ab, rhs.reshape(-1, 1), uplo="U", trans="N", diag="U", overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"dtbtrs failed (info={info})")
    return x.reshape(n, m)


@dataclass(frozen=True)
class SteadySplit:
    """Where the fast path held the steady state: ticks k < k_steady use the steady law."""

    k_steady: int
    """First tick of the exact terminal transient."""
    s_steady: FloatArray
    """The held Riccati value (continuous: s; sampled: P)."""


def hamiltonian(A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix:
    """H = [[A, -S], [-Q, -A^T]], S = B R^-1 B^T, for z = (x, lambda)."""
    S = B @ np.linalg.solve(R, B.T)
    return np.block([[A, -S], [-Q, -A.T]])


def continuous_tracking(
    A: Matrix, B: Matrix, Q: Matrix, R: Matrix, QT: Matrix, h: float, ref: FloatArray,
    method: str = "fast", store_s: bool = True,
) -> tuple[AffineLaw, FloatArray | None, FloatArray]:
    """Continuous-time optimum sampled at the grid of ``ref`` (K+1, m).

    The costate lambda = s x + p obeys z' = H z + (0, Q r(t)) with z = (x, lambda).
    Over one step, z_{k+1} = Phi z_k + g_k exactly (r first-order held), so
    lambda_k = s_k x_k + p_k with::

        M = Phi22 - s_{k+1} Phi12
        s_k = M^-1 (s_{k+1} Phi11 - Phi21)
        p_k = M^-1 (s_{k+1} g_x + p_{k+1} - g_lambda)

    from s_K = Q_T, p_K = -Q_T r_K. This is the solution of
    -s' = s A + A^T s + Q - s S s and -p' = (A - S s)^T p - Q r -- note the
    (A - S s)^T p term, which the paper's printed (9c) lacks.

    Returns (law with K_k = R^-1 B^T s_k, k_k = R^-1 B^T p_k, s of shape (K+1, m, m),
    p of shape (K+1, m)); s is None with ``store_s=False``.

    ``method="fast"`` (default) runs the recursion over the terminal transient only and
    holds the converged s before it (change left below 1e-14 relative), the affine
    term there by :func:`affine_backward`; ``method="recursion"`` steps every tick.
    """
    m, p_in = _check(A, B, Q, R, QT)
    ref = np.asarray(ref, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != m or ref.shape[0] < 2:
        raise ShapeError(f"ref must be (K+1, {m}) with K >= 1, got {ref.shape}")
    H = hamiltonian(A, B, Q, R)
    n = 2 * m
    # Augmented system (z, r, dr): z' = H z + G r, r' = dr, dr' = 0.
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n] = H
    Maug[m:n, n:n + m] = Q
    Maug[n:n + m, n + m:] = np.eye(m)
    E = expm(Maug * h)
    Phi = E[:n, :n]
    Gr, Gd = E[:n, n:n + m], E[:n, n + m:]
    P11, P12, P21, P22 = Phi[:m, :m], Phi[:m, m:], Phi[m:, :m], Phi[m:, m:]
    K_steps = ref.shape[0] - 1
    W = _ref_pairs(ref, h)
    g_all = W[:, :m] @ Gr.T + W[:, m:] @ Gd.T  # (K, 2m)
    if method not in ("fast", "recursion"):
        raise ValueError(f"method must be 'fast' or 'recursion', got {method!r}")
    RinvBT = np.linalg.solve(R, B.T)
    K = np.empty((K_steps, p_in, m))
    s_all = np.empty((K_steps + 1, m, m)) if store_s else None
    p_all = np.empty((K_steps + 1, m))
    s = QT.copy()
    p = -QT @ ref[-1]
    if s_all is not None:
        s_all[-1] = s
    p_all[-1] = p
    conv = _Converged() if method == "fast" else None
    k_stop = 0
    for k in range(K_steps - 1, -1, -1):
        g = g_all[k]
        M = P22 - s @ P12
        rhs = np.concatenate([s @ P11 - P21, (s @ g[:m] + p - g[m:])[:, None]], axis=1)
        sol = np.linalg.solve(M, rhs)
        s = 0.5 * (sol[:, :m] + sol[:, :m].T)
        p = sol[:, m]
        K[k] = RinvBT @ s
        if s_all is not None:
            s_all[k] = s
        p_all[k] = p
        if conv is not None and k > 0 and conv(s):
            k_stop = k
            break
    if k_stop > 0:  # steady state s_{k+1} = s for every k < k_stop
        Minv = np.linalg.inv(P22 - s @ P12)
        c = (g_all[:k_stop, :m] @ s - g_all[:k_stop, m:]) @ Minv.T
        p_all[:k_stop] = affine_backward(Minv, c, p)
        K[:k_stop] = RinvBT @ s
        if s_all is not None:
            s_all[:k_stop] = s
    kff = p_all[:-1] @ RinvBT.T
    return AffineLaw(K, kff), s_all, p_all
