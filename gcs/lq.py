"""Finite-horizon linear-quadratic tracking on a uniform time grid, exact between
grid points. Pure numpy/scipy; every game of :mod:`gcs.games` reduces to these.

Problem (continuous time, horizon T = K h)::

    minimize  (x(T) - r(T))^T Q_T (x(T) - r(T))
              + int_0^T (x - r)^T Q (x - r) + u^T R u  dt,      x' = A x + B u.

The reference r(t) is taken as piecewise linear between the grid samples r_k
(first-order hold). For a path sampled at the command period h = 0.02 s at
0.2 m/s around a 0.15 m fillet this differs from the true path by at most
a h^2 / 8 = 1.3e-5 m (a = v^2 / r_min); on straight segments it is exact.

Two designs:

* continuous ("emulation") -- the continuous-time optimum: the Riccati solution s(t)
  and the affine term p(t) at the grid points, exact over each step through the
  matrix exponential of the Hamiltonian, with u = -R^-1 B^T (s x + p).
* sampled -- the optimum over inputs held constant between grid points (zero-order
  hold, what a station commanding at a fixed rate can do): plant and cost, reference
  included, are discretized exactly (Van Loan), then the Riccati difference equation
  gives u_k = -(K_k x_k + k_k).

How: :func:`continuous_law` and :func:`sampled_law` solve a batch of independent
problems (the blocks of a :class:`gcs.modal.Basis`) at once: the one-step maps come
from matrix exponentials (batched; one set for blocks sharing a plant), and the
backward recurrences run per block in compiled kernels (:mod:`gcs.recurrences`) that
hold the steady state once it has settled and step only the terminal transient and
the affine (tracking) term. :func:`continuous_tracking` and :func:`sampled_tracking` are the dense
single-problem entry points; their ``method="recursion"`` steps the textbook
recurrences tick by tick and is the reference the fast path is tested against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from .errors import PlanError, ShapeError
from .law import AffineLaw
from .modal import Basis, DenseBasis
from .numpy_kernels import resolve
from .recurrences import SETTLED_TOL, continuous_kernel, sampled_kernel, sampled_kernel_for
from .reference import BlockReference
from .types import FloatArray, Matrix


def _check(A: Matrix, B: Matrix, Q: Matrix, R: Matrix, QT: Matrix) -> tuple[int, int]:
    m = A.shape[-1]
    if A.shape[-2:] != (m, m):
        raise ShapeError(f"A must be square, got {A.shape}")
    if B.ndim != A.ndim or B.shape[-2] != m:
        raise ShapeError(f"B must have {m} rows, got {B.shape}")
    p = B.shape[-1]
    if Q.shape[-2:] != (m, m) or QT.shape[-2:] != (m, m):
        raise ShapeError(f"Q and Q_T must be ({m}, {m}), got {Q.shape} and {QT.shape}")
    if R.shape[-2:] != (p, p):
        raise ShapeError(f"R must be ({p}, {p}), got {R.shape}")
    return m, p


def _t(M: FloatArray) -> FloatArray:
    """Transpose of the last two axes."""
    return np.swapaxes(M, -1, -2)


def zoh(A: Matrix, B: Matrix, h: float) -> tuple[Matrix, Matrix]:
    """Exact zero-order-hold discretization: x_{k+1} = Ad x_k + Bd u_k over a step h (s).

    Batched over leading axes of A (..., m, m) and B (..., m, p).
    """
    m, p = A.shape[-1], B.shape[-1]
    M = np.zeros(A.shape[:-2] + (m + p, m + p))
    M[..., :m, :m] = A
    M[..., :m, m:] = B
    E = expm(M * h)
    return E[..., :m, :m], E[..., :m, m:]


def _van_loan(F: Matrix, C: Matrix, h: float) -> tuple[Matrix, Matrix]:
    """Return (expm(F h), int_0^h expm(F^T t) C expm(F t) dt) (Van Loan, 1978), batched."""
    n = F.shape[-1]
    M = np.zeros(F.shape[:-2] + (2 * n, 2 * n))
    M[..., :n, :n] = -_t(F)
    M[..., :n, n:] = C
    M[..., n:, n:] = F
    E = expm(M * h)
    Phi = E[..., n:, n:]
    Z = _t(Phi) @ E[..., :n, n:]
    return Phi, 0.5 * (Z + _t(Z))


@dataclass(frozen=True)
class SampledCost:
    """Exact ZOH discretization of the tracking cost over one step h.

    With xi_k = (x_k, u_k, r_k, dr_k), dr_k = (r_{k+1} - r_k) / h, the step's cost
    int_0^h (x - r)^T Q (x - r) + u^T R u dt equals xi_k^T Z xi_k exactly.
    Arrays may carry leading batch axes.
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
        return {
            "xx": Z[..., ix, ix],
            "xu": Z[..., ix, iu],
            "uu": Z[..., iu, iu],
            "xw": Z[..., ix, iw],
            "uw": Z[..., iu, iw],
        }


def sampled_cost(A: Matrix, B: Matrix, Q: Matrix, R: Matrix, h: float) -> SampledCost:
    """Discretize plant and cost exactly for a step h (s), reference first-order held."""
    m, p = A.shape[-1], B.shape[-1]
    n = 3 * m + p
    lead = A.shape[:-2]
    F = np.zeros(lead + (n, n))
    F[..., :m, :m] = A
    F[..., :m, m : m + p] = B
    F[..., m + p : 2 * m + p, 2 * m + p :] = np.eye(m)  # r' = dr
    C = np.zeros(lead + (n, n))
    ix, iu, ir = slice(0, m), slice(m, m + p), slice(m + p, 2 * m + p)
    C[..., ix, ix] = Q
    C[..., ix, ir] = -Q
    C[..., ir, ix] = -Q
    C[..., ir, ir] = Q
    C[..., iu, iu] = R
    Phi, Z = _van_loan(F, C, h)
    return SampledCost(Ad=Phi[..., :m, :m], Bd=Phi[..., :m, m : m + p], Z=Z, m=m, p=p)


def _sym_units(n: int) -> tuple[list[tuple[int, int]], FloatArray]:
    """Index pairs a <= c and the symmetric unit matrices E_ac (1 at (a, c) and (c, a))."""
    pairs = [(a, c) for a in range(n) for c in range(a, n)]
    E = np.zeros((len(pairs), n, n))
    for i, (a, c) in enumerate(pairs):
        E[i, a, c] = E[i, c, a] = 1.0
    return pairs, E


def sampled_cost_shared(A: Matrix, B: Matrix, Q: FloatArray, R: FloatArray, h: float) -> SampledCost:
    """:func:`sampled_cost` of b blocks sharing one plant (A, B) but with their own Q (b, m, m)
    and R (b, p, p): the step cost's Z is linear in (Q, R), so it is combined from the
    Van Loan integrals of the symmetric unit weights (m(m+1)/2 + p(p+1)/2 exponentials
    instead of b)."""
    m, p = A.shape[-1], B.shape[-1]
    qp, Eq = _sym_units(m)
    rp, Er = _sym_units(p)
    units = np.concatenate([Eq, np.zeros((len(rp), m, m))]), np.concatenate([np.zeros((len(qp), p, p)), Er])
    n_u = len(qp) + len(rp)
    sc = sampled_cost(np.broadcast_to(A, (n_u, m, m)), np.broadcast_to(B, (n_u, m, p)), units[0], units[1], h)
    coef = np.concatenate([np.stack([Q[:, a, c] for a, c in qp], 1), np.stack([R[:, d, e] for d, e in rp], 1)], 1)
    Z = np.tensordot(coef, sc.Z, axes=(1, 0))
    return SampledCost(
        Ad=np.broadcast_to(sc.Ad[0], (Q.shape[0], m, m)).copy(),
        Bd=np.broadcast_to(sc.Bd[0], (Q.shape[0], m, p)).copy(),
        Z=Z,
        m=m,
        p=p,
    )


def _ref_pairs(ref: FloatArray, h: float) -> FloatArray:
    """w_k = (r_k, (r_{k+1} - r_k)/h) for k = 0..K-1, shape (K, ..., 2m)."""
    return np.concatenate([ref[:-1], (ref[1:] - ref[:-1]) / h], axis=-1)


def hamiltonian(A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix:
    """H = [[A, -S], [-Q, -A^T]], S = B R^-1 B^T, for z = (x, lambda); batched."""
    S = B @ np.linalg.solve(R, _t(B))
    return np.concatenate([np.concatenate([A, -S], -1), np.concatenate([-Q, -_t(A)], -1)], -2)


# --- batched block solvers ---------------------------------------------------------------


@dataclass(frozen=True)
class BlockProblem:
    """A batch of b independent tracking problems (one per block of a basis)."""

    A: FloatArray
    """(b, k, k)"""
    B: FloatArray
    """(b, k, p)"""
    Q: FloatArray
    """(b, k, k)"""
    R: FloatArray
    """(b, p, p)"""
    QT: FloatArray
    """(b, k, k)"""

    def __post_init__(self) -> None:
        _check(self.A, self.B, self.Q, self.R, self.QT)
        if self.A.ndim != 3:
            raise ShapeError(f"block matrices must be (b, ., .), got A {self.A.shape}")


def _check_ref(ref: BlockReference | FloatArray, b: int, k: int) -> BlockReference:
    ref = BlockReference.of(ref)
    if ref.shape[1:] != (b, k) or ref.shape[0] < 2:
        raise ShapeError(f"block reference must be (K+1, {b}, {k}) with K >= 1, got {ref.shape}")
    return ref


def _c(a: npt.ArrayLike) -> FloatArray:
    return np.ascontiguousarray(a, dtype=float)


def _kernel_ref(ref: BlockReference) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray]:
    """The block reference as the kernels' four arguments."""
    return _c(ref.series), _c(ref.scale), _c(ref.offset), np.ascontiguousarray(ref.which, dtype=np.int64)


def _tick_major(a: FloatArray) -> FloatArray:
    """(b, K, ...) -> (K, b, ...), C order."""
    return np.ascontiguousarray(np.swapaxes(a, 0, 1))


def _laws(
    basis: Basis,
    K_out: FloatArray,
    K_held: FloatArray,
    g_out: FloatArray,
    settle: np.ndarray,
    group_of: np.ndarray | None = None,
    members: np.ndarray | None = None,
    filled: bool = False,
) -> list[AffineLaw]:
    """The laws from the kernels' tick-major outputs.

    K_out (K, q, p, k), K_held (q, p, k) and settle (q,) are per Riccati group, block j
    in group ``group_of[j]`` (None: group j); g_out (K, m, p) per member, block j of law r
    in member ``members[r, j]`` (None: one law, member j). Gains are held before the first
    tick at which any block still varies (k_steady), each group's own held gain filled in
    after it (``filled``: the kernel wrote them already).
    """
    b = basis.shape[0]
    ident = group_of is None
    settle_b = settle if ident else settle[group_of]
    k_steady = int(settle_b.min())
    for q in [] if filled else np.flatnonzero(settle > k_steady):
        K_out[k_steady : settle[q], q] = K_held[q]
    tail = K_out[k_steady:] if ident else K_out[k_steady:, group_of]
    if ident and k_steady > 0:
        tail = tail.copy()  # do not keep the held ticks' rows alive
    held = K_held.copy() if ident else K_held[group_of]
    members = np.arange(b)[None] if members is None else members
    return [
        AffineLaw(
            basis,
            held,
            tail,
            g_out if (len(members) == 1 and np.array_equal(row, np.arange(g_out.shape[1]))) else g_out[:, row],
        )
        for row in members
    ]


def _groups(pr: BlockProblem) -> np.ndarray | None:
    """Riccati groups of the blocks: blocks with bit-equal (A, B, Q, R, QT) share one
    Riccati pass. group_of (b,) numbered by first occurrence, or None if all differ."""
    b = pr.A.shape[0]
    rows = np.concatenate(
        [np.ascontiguousarray(M, dtype=float).reshape(b, -1) for M in (pr.A, pr.B, pr.Q, pr.R, pr.QT)], 1
    )
    _, first, inverse = np.unique(rows.view(np.int64), axis=0, return_index=True, return_inverse=True)
    if len(first) == b:
        return None
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[inverse.reshape(-1)]


def continuous_law(
    pr: BlockProblem, h: float, ref: BlockReference | FloatArray, basis: Basis, store: bool = False
) -> tuple[AffineLaw, FloatArray, FloatArray]:
    """Continuous-time optimum of a batch of problems, sampled at the grid of ``ref``
    (a block reference or a (K+1, b, k) array).

    The costate lambda = s x + p obeys z' = H z + (0, Q r(t)) with z = (x, lambda).
    Over one step z_{k+1} = Phi z_k + g_k exactly (r first-order held), so::

        M = Phi22 - s_{k+1} Phi12
        s_k = M^-1 (s_{k+1} Phi11 - Phi21)
        p_k = M^-1 (s_{k+1} g_x + p_{k+1} - g_lambda)

    from s_K = Q_T, p_K = -Q_T r_K. This is the solution of -s' = s A + A^T s + Q - s S s
    and -p' = (A - S s)^T p - Q r -- note the (A - S s)^T p term, which the paper's
    printed (9c) lacks. Gains K_k = R^-1 B^T s_k, feed-forward k_k = R^-1 B^T p_k.

    Returns (law, s, p): with ``store`` s (K+1, b, k, k) and p (K+1, b, k), else only
    s_0 (1, b, k, k) and an unset p.
    """
    b, k, p_in = pr.B.shape
    ref = _check_ref(ref, b, k)
    K = ref.shape[0] - 1
    n = 2 * k
    Maug = np.zeros((b, n + 2 * k, n + 2 * k))
    Maug[:, :n, :n] = hamiltonian(pr.A, pr.B, pr.Q, pr.R)
    Maug[:, k:n, n : n + k] = pr.Q
    Maug[:, n : n + k, n + k :] = np.eye(k)
    E = expm(Maug * h)
    Phi, Gr, Gd = E[:, :n, :n], E[:, :n, n : n + k], E[:, :n, n + k :]
    RinvBT = np.linalg.solve(pr.R, _t(pr.B))  # (b, p, k)
    K_out = np.empty((K, b, p_in, k))
    g_out = np.empty((K, b, p_in))
    K_held = np.empty((b, p_in, k))
    s_out = np.empty((b, K + 1 if store else 1, k, k))
    p_out = np.empty((b, K + 1 if store else 1, k))
    settle = np.empty(b, dtype=np.int64)
    ok = continuous_kernel(
        _c(Phi[:, :k, :k]),
        _c(Phi[:, :k, k:]),
        _c(Phi[:, k:, :k]),
        _c(Phi[:, k:, k:]),
        _c(Gr),
        _c(Gd),
        *_kernel_ref(ref),
        h,
        _c(RinvBT),
        _c(pr.QT),
        _c(-np.einsum("bij,bj->bi", pr.QT, ref.at(K))),
        SETTLED_TOL,
        K_out,
        K_held,
        g_out,
        s_out,
        p_out,
        settle,
    )
    if not ok:
        raise PlanError("the continuous Riccati step is singular: no solution on this horizon")
    return _laws(basis, K_out, K_held, g_out, settle)[0], _tick_major(s_out), _tick_major(p_out)


def sampled_law(
    pr: BlockProblem, h: float, ref: BlockReference | FloatArray, basis: Basis
) -> tuple[AffineLaw, FloatArray]:
    """Optimal ZOH inputs of a batch of problems over the grid of ``ref`` (a block
    reference or a (K+1, b, k) array).

    Riccati difference equation with the exact sampled cost (see :class:`SampledCost`)::

        G = Zuu + Bd^T P' Bd,   F = Bd^T P' Ad + Zxu^T,   f = Bd^T v' + Zuw w_k
        K_k = G^-1 F,           k_k = G^-1 f
        P = Zxx + Ad^T P' Ad - F^T K_k,   v = (Ad - Bd K_k)^T v' + Zxw w_k - K_k^T Zuw w_k

    with P_K = Q_T, v_K = -Q_T r_K; the cost-to-go is x^T P_k x + 2 v_k^T x + const.
    Returns (law, P_0 (b, k, k)).
    """
    laws, P0 = sampled_laws(pr, h, [ref], basis)
    return laws[0], P0


def sampled_laws(
    pr: BlockProblem,
    h: float,
    refs: list[BlockReference | FloatArray],
    basis: Basis,
    dedup: bool = True,
    unrolled: bool = True,
) -> tuple[list[AffineLaw], FloatArray]:
    """:func:`sampled_law` of the same problems for several references at once.

    The Riccati recurrence does not see the reference, so it runs once per distinct
    block problem (``dedup``: blocks with bit-equal matrices share it too) and the affine
    term once per reference and block; each law equals the one :func:`sampled_law`
    gives for its reference, bit for bit. ``unrolled=False`` runs the generic kernel
    instead of the one compiled for the block size (the same results; a test reference).
    Returns (laws, P_0 (b, k, k)).
    """
    b, k, p_in = pr.B.shape
    blocks = [_check_ref(r, b, k) for r in refs]
    K = blocks[0].shape[0] - 1
    if any(r.shape[0] != K + 1 for r in blocks):
        raise ShapeError(f"references must share one grid, got {[r.shape[0] for r in blocks]}")
    group_of = _groups(pr) if dedup else None
    rep = np.arange(b) if group_of is None else np.unique(group_of, return_index=True)[1]
    nq = len(rep)
    gq = np.arange(b) if group_of is None else group_of
    shared = b > 1 and np.all(pr.A == pr.A[0]) and np.all(pr.B == pr.B[0])
    A, B, Q, R = pr.A[rep], pr.B[rep], pr.Q[rep], pr.R[rep]
    sc = sampled_cost_shared(A[0], B[0], Q, R, h) if shared else sampled_cost(A, B, Q, R, h)
    z = sc.blocks()
    # members (reference r, block j), ordered by Riccati group
    nr = len(blocks)
    order = np.lexsort((np.repeat(np.arange(nr), b), np.tile(gq, nr)))  # by group, then reference, then block
    members = np.empty((nr, b), dtype=np.int64)
    members.reshape(-1)[order] = np.arange(nr * b)
    first = np.searchsorted(np.tile(gq, nr)[order], np.arange(nq + 1)).astype(np.int64)
    n_series = np.cumsum([0] + [r.series.shape[0] for r in blocks])
    series = np.concatenate([r.series for r in blocks]) if nr > 1 else blocks[0].series
    scale = np.concatenate([r.scale for r in blocks])[order]
    offset = np.concatenate([r.offset for r in blocks])[order]
    which = np.concatenate([r.which + n_series[i] for i, r in enumerate(blocks)])[order]
    v_end = np.concatenate([-np.einsum("bij,bj->bi", pr.QT, r.at(K)) for r in blocks])[order]
    K_out = np.empty((K, nq, p_in, k))
    K_held = np.empty((nq, p_in, k))
    g_out = np.empty((K, nr * b, p_in))
    P0 = np.empty((nq, k, k))
    settle = np.empty(nq, dtype=np.int64)
    kernel = resolve(sampled_kernel_for(k, p_in) if unrolled else sampled_kernel)  # a twin while compiling
    ok = kernel(
        _c(sc.Ad),
        _c(sc.Bd),
        _c(z["xx"]),
        _c(z["xu"]),
        _c(z["uu"]),
        _c(z["xw"]),
        _c(z["uw"]),
        _c(pr.QT[rep]),
        first,
        _c(series),
        _c(scale),
        _c(offset),
        np.ascontiguousarray(which, dtype=np.int64),
        h,
        _c(v_end),
        SETTLED_TOL,
        K_out,
        K_held,
        g_out,
        P0,
        settle,
    )
    if not ok:
        raise PlanError("the sampled Riccati step is singular: no solution on this horizon")
    return (
        _laws(basis, K_out, K_held, g_out, settle, group_of, members, filled=True),
        P0 if group_of is None else P0[group_of],
    )


# --- dense single-problem entry points --------------------------------------------------


def _dense(A, B, Q, R, QT, ref) -> tuple[BlockProblem, FloatArray, DenseBasis]:
    m, p = _check(A, B, Q, R, QT)
    ref = np.asarray(ref, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != m or ref.shape[0] < 2:
        raise ShapeError(f"ref must be (K+1, {m}) with K >= 1, got {ref.shape}")
    pr = BlockProblem(*(np.asarray(M, dtype=float)[None] for M in (A, B, Q, R, QT)))
    return pr, ref[:, None, :], DenseBasis(m, p)


def sampled_tracking(
    A: Matrix,
    B: Matrix,
    Q: Matrix,
    R: Matrix,
    QT: Matrix,
    h: float,
    ref: FloatArray,
    method: str = "fast",
) -> tuple[AffineLaw, FloatArray]:
    """Optimal ZOH inputs for one tracking problem over the grid of ``ref`` (K+1, m).

    See :func:`sampled_law` for the equations. Returns the law and P_0 (for comparison
    with the discrete algebraic Riccati equation). ``method="fast"`` is the closed form;
    ``method="recursion"`` steps the Riccati difference equation tick by tick (reference).
    """
    pr, ref_b, basis = _dense(A, B, Q, R, QT, ref)
    if method == "fast":
        law, P0 = sampled_law(pr, h, ref_b, basis)
        return law, P0[0]
    if method != "recursion":
        raise ValueError(f"method must be 'fast' or 'recursion', got {method!r}")
    m = A.shape[0]
    sc = sampled_cost(A, B, Q, R, h)
    b = sc.blocks()
    Ad, Bd = sc.Ad, sc.Bd
    W = _ref_pairs(ref, h)
    a_all = W @ b["xw"].T
    b_all = W @ b["uw"].T
    K_steps = ref.shape[0] - 1
    Ks = np.empty((K_steps, B.shape[1], m))
    ks = np.empty((K_steps, B.shape[1]))
    P = QT.copy()
    v = -QT @ ref[-1]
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
    return AffineLaw.dense(Ks, ks), P


def continuous_tracking(
    A: Matrix,
    B: Matrix,
    Q: Matrix,
    R: Matrix,
    QT: Matrix,
    h: float,
    ref: FloatArray,
    method: str = "fast",
    store_s: bool = True,
) -> tuple[AffineLaw, FloatArray | None, FloatArray]:
    """Continuous-time optimum of one tracking problem sampled at the grid of ``ref`` (K+1, m).

    See :func:`continuous_law` for the equations. Returns (law, s of shape (K+1, m, m),
    p of shape (K+1, m)); s is None with ``store_s=False``. ``method="fast"`` is the
    closed form; ``method="recursion"`` steps the exact one-step recurrence tick by tick
    (reference).
    """
    pr, ref_b, basis = _dense(A, B, Q, R, QT, ref)
    K_steps = ref.shape[0] - 1
    if method == "fast":
        law, s_blocks, p_blocks = continuous_law(pr, h, ref_b, basis, store=True)
        return law, (s_blocks[:, 0] if store_s else None), p_blocks[:, 0]
    if method != "recursion":
        raise ValueError(f"method must be 'fast' or 'recursion', got {method!r}")
    m = A.shape[0]
    H = hamiltonian(A, B, Q, R)
    n = 2 * m
    Maug = np.zeros((n + 2 * m, n + 2 * m))
    Maug[:n, :n] = H
    Maug[m:n, n : n + m] = Q
    Maug[n : n + m, n + m :] = np.eye(m)
    E = expm(Maug * h)
    Phi = E[:n, :n]
    Gr, Gd = E[:n, n : n + m], E[:n, n + m :]
    P11, P12, P21, P22 = Phi[:m, :m], Phi[:m, m:], Phi[m:, :m], Phi[m:, m:]
    W = _ref_pairs(ref, h)
    g_all = W[:, :m] @ Gr.T + W[:, m:] @ Gd.T  # (K, 2m)
    RinvBT = np.linalg.solve(R, B.T)
    K = np.empty((K_steps, B.shape[1], m))
    s_all = np.empty((K_steps + 1, m, m)) if store_s else None
    p_all = np.empty((K_steps + 1, m))
    s = QT.copy()
    p = -QT @ ref[-1]
    if s_all is not None:
        s_all[-1] = s
    p_all[-1] = p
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
    kff = p_all[:-1] @ RinvBT.T
    return AffineLaw.dense(K, kff), s_all, p_all
