"""The two recurrences every planner solves, batched over independent blocks, compiled.

Arrays carry a leading block axis ``b`` (independent problems solved together: the
modes of a decoupled team, or one dense problem with ``b = 1``). The loops over ticks
run in numba-compiled kernels (tiny k x k matrices: numpy's per-call overhead would
dominate), each tick the exact textbook step, so the results equal the reference
recursions to round-off.

1. The Riccati recurrence in linear-fractional (Moebius) form, run backward from the
   terminal value s_0 (j counts steps back from the end of the horizon)::

       X_j = Psi11 + Psi12 s_j,   s_{j+1} = (Psi21 + Psi22 s_j) X_j^-1

   where Psi (2k x 2k) maps (x, lambda) one step back (the inverse of the Hamiltonian's
   one-step transition for the continuous design, the discrete Hamiltonian matrix for
   the sampled one). X_j^-1 is the forward closed-loop step into that tick.
   :func:`riccati_sequence` steps each block until it has settled on the algebraic
   (steady-state) solution -- the change left, bounded by the geometric tail of the
   observed steps, is below :data:`SETTLED_TOL` -- and holds it beyond: the steady
   state plus the terminal transient, the only part that varies.

2. The affine recurrence y_t = E_t y_{t+1} + c_t (t = n-1..0, y_n given) with E held
   before a varying tail (:func:`affine_backward`), and the forward recurrence
   y_{t+1} = Phi y_t + c_t with Phi held (:func:`affine_forward`): linear filters,
   O(n k^2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .errors import PlanError, ShapeError
from .types import FloatArray

SETTLED_TOL = 1e-14
"""Bound on the relative change a held steady state may still miss (geometric tail)."""


@dataclass(frozen=True)
class RiccatiSequence:
    """s_j, j = 0..n_tail, the closed-loop steps they give, and the limits held for j > n_tail."""

    tail: FloatArray
    """s_j for j = 0..n_tail steps back from the terminal, (n_tail + 1, b, k, k)."""
    limit: FloatArray
    """The algebraic (steady-state) solution, (b, k, k)."""
    closed_loop: FloatArray
    """Phi_j = (Psi11 + Psi12 s_j)^-1, the forward closed-loop step into the tick j steps
    back, for j = 0..n_tail, (n_tail + 1, b, k, k)."""
    closed_loop_limit: FloatArray
    """Phi_j for j > n_tail, (b, k, k)."""

    @property
    def n_tail(self) -> int:
        """Steps back from the terminal after which every block holds its limit."""
        return self.tail.shape[0] - 1

    def at(self, j: np.ndarray) -> FloatArray:
        """s at the steps-back indices ``j`` (any shape), (..., b, k, k)."""
        j = np.asarray(j)
        out = self.tail[np.minimum(j, self.n_tail)]
        return np.where((j > self.n_tail)[(...,) + (None,) * 3], self.limit, out)


@njit(cache=True)
def _inv(M, out):  # pragma: no cover - compiled
    """Gauss-Jordan inverse with partial pivoting of a small square matrix, in place
    (M is overwritten); False if singular."""
    k = M.shape[0]
    for i in range(k):
        for j in range(k):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(k):
        piv = c
        best = abs(M[c, c])
        for r in range(c + 1, k):
            if abs(M[r, c]) > best:
                best = abs(M[r, c])
                piv = r
        if best == 0.0:
            return False
        if piv != c:
            for j in range(k):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
                out[c, j], out[piv, j] = out[piv, j], out[c, j]
        d = 1.0 / M[c, c]
        for j in range(k):
            M[c, j] *= d
            out[c, j] *= d
        for r in range(k):
            if r != c:
                f = M[r, c]
                if f != 0.0:
                    for j in range(k):
                        M[r, j] -= f * M[c, j]
                        out[r, j] -= f * out[c, j]
    return True


@njit(cache=True)
def _mobius_step(P11, P12, P21, P22, s, X, Y, Xi, nxt):  # pragma: no cover - compiled
    """Xi = (P11 + P12 s)^-1, nxt = sym((P21 + P22 s) Xi); X, Y are work space.
    False if the step is singular."""
    k = s.shape[0]
    for i in range(k):
        for j in range(k):
            a = P11[i, j]
            y = P21[i, j]
            for m in range(k):
                a += P12[i, m] * s[m, j]
                y += P22[i, m] * s[m, j]
            X[i, j] = a
            Y[i, j] = y
    if not _inv(X, Xi):
        return False
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for m in range(k):
                acc += Y[i, m] * Xi[m, j]
            nxt[i, j] = acc
    for i in range(k):
        for j in range(i + 1, k):
            v = 0.5 * (nxt[i, j] + nxt[j, i])
            nxt[i, j] = v
            nxt[j, i] = v
    return True


@njit(cache=True)
def _riccati_kernel(Psi, s0, n_max, tol, tail, cl, n_tail):  # pragma: no cover - compiled
    b = Psi.shape[0]
    k = s0.shape[1]
    X = np.empty((k, k))
    Y = np.empty((k, k))
    nxt = np.empty((k, k))
    for bi in range(b):
        P11 = Psi[bi, :k, :k].copy()
        P12 = Psi[bi, :k, k:].copy()
        P21 = Psi[bi, k:, :k].copy()
        P22 = Psi[bi, k:, k:].copy()
        tail[0, bi] = s0[bi]
        last_d = -1.0
        hits = 0
        j_end = n_max
        for j in range(n_max):
            if not _mobius_step(P11, P12, P21, P22, tail[j, bi], X, Y, cl[j, bi], tail[j + 1, bi]):
                return False
            d = 0.0
            big = 1e-300
            for r in range(k):
                for c in range(k):
                    d = max(d, abs(tail[j + 1, bi, r, c] - tail[j, bi, r, c]))
                    big = max(big, abs(tail[j + 1, bi, r, c]))
            d /= big
            ok = d < 1e-15
            if not ok and last_d > 0.0:
                rho = d / last_d
                ok = rho < 1.0 and d * rho / (1.0 - rho) < tol
            last_d = d
            hits = hits + 1 if ok else 0
            if hits >= 3:
                j_end = j + 1
                break
        n_tail[bi] = j_end
        if not _mobius_step(P11, P12, P21, P22, tail[j_end, bi], X, Y, cl[j_end, bi], nxt):
            return False
    return True


def riccati_sequence(Psi: FloatArray, s0: FloatArray, n_max: int) -> RiccatiSequence:
    """Every s_j of the Moebius recurrence (module docstring) for j <= n_max.

    ``Psi`` (b, 2k, 2k), ``s0`` (b, k, k). Each block is stepped until it settles
    (the relative step is below 1e-15, or the geometric tail bound d rho / (1 - rho),
    rho the ratio of successive steps, is below :data:`SETTLED_TOL`, three steps in a
    row) and holds its value after; the returned tail ends where the last block settles.
    Raises :class:`PlanError` if a step is singular.
    """
    Psi = np.ascontiguousarray(Psi, dtype=float)
    s0 = np.ascontiguousarray(s0, dtype=float)
    b, n2, n2b = Psi.shape
    k = n2 // 2
    if n2 != n2b or n2 != 2 * k or s0.shape != (b, k, k):
        raise ShapeError(f"Psi must be (b, 2k, 2k) and s0 (b, k, k), got {Psi.shape} and {s0.shape}")
    n_max = max(int(n_max), 1)
    tail = np.empty((n_max + 1, b, k, k))
    cl = np.empty((n_max + 1, b, k, k))
    n_tail = np.empty(b, dtype=np.int64)
    if not _riccati_kernel(Psi, s0, n_max, SETTLED_TOL, tail, cl, n_tail):
        raise PlanError("the Riccati recurrence hit a singular step: no stabilizing solution")
    n = int(n_tail.max())
    idx = np.arange(b)
    for bi in np.flatnonzero(n_tail < n):  # hold each block's settled value to the common end
        tail[n_tail[bi] + 1:n + 1, bi] = tail[n_tail[bi], bi]
        cl[n_tail[bi] + 1:n + 1, bi] = cl[n_tail[bi], bi]
    limit = tail[n_tail, idx].copy()
    return RiccatiSequence(tail=tail[:n + 1].copy(), limit=limit, closed_loop=cl[:n + 1].copy(),
                           closed_loop_limit=cl[n_tail, idx].copy())


@njit(cache=True)
def _affine_backward_kernel(E_held, E_tail, c, y_end, out):  # pragma: no cover - compiled
    n, b, k = c.shape
    n_held = n - E_tail.shape[0]
    y = np.empty(k)
    for bi in range(b):
        for i in range(k):
            y[i] = y_end[bi, i]
        for t in range(n - 1, -1, -1):
            for i in range(k):
                acc = c[t, bi, i]
                if t < n_held:
                    for m in range(k):
                        acc += E_held[bi, i, m] * y[m]
                else:
                    for m in range(k):
                        acc += E_tail[t - n_held, bi, i, m] * y[m]
                out[t, bi, i] = acc
            for i in range(k):
                y[i] = out[t, bi, i]


def affine_backward(c: FloatArray, y_end: FloatArray, E_held: FloatArray,
                    E_tail: FloatArray | None = None) -> FloatArray:
    """y_t = E_t y_{t+1} + c_t for t = n-1..0 with y_n = ``y_end`` (b, k); returns y_0..y_{n-1}.

    ``c`` is (n, b, k); E_t = ``E_held`` (b, k, k) for t < n - n_tail and
    ``E_tail[t - (n - n_tail)]`` after, ``E_tail`` (n_tail, b, k, k) (none: held throughout).
    """
    c = np.ascontiguousarray(c, dtype=float)
    n, b, k = c.shape
    if E_tail is None:
        E_tail = np.empty((0, b, k, k))
    if E_held.shape != (b, k, k) or E_tail.shape[1:] != (b, k, k) or E_tail.shape[0] > n:
        raise ShapeError(f"E must be ({b}, {k}, {k}) held and (<= {n}, {b}, {k}, {k}) tail, "
                         f"got {E_held.shape} and {E_tail.shape}")
    out = np.empty((n, b, k))
    _affine_backward_kernel(np.ascontiguousarray(E_held, dtype=float), np.ascontiguousarray(E_tail, dtype=float),
                            c, np.ascontiguousarray(y_end, dtype=float), out)
    return out


@njit(cache=True)
def _affine_forward_kernel(Phi, c, out):  # pragma: no cover - compiled
    n, b, k = c.shape
    for t in range(n):
        for bi in range(b):
            for i in range(k):
                acc = c[t, bi, i]
                for m in range(k):
                    acc += Phi[bi, i, m] * out[t, bi, m]
                out[t + 1, bi, i] = acc


def affine_forward(Phi: FloatArray, c: FloatArray, y0: FloatArray) -> FloatArray:
    """y_{t+1} = Phi y_t + c_t for t = 0..n-1 from ``y0`` (b, k), Phi (b, k, k) held;
    returns y_0..y_n, (n+1, b, k)."""
    c = np.ascontiguousarray(c, dtype=float)
    n, b, k = c.shape
    if Phi.shape != (b, k, k):
        raise ShapeError(f"Phi must be ({b}, {k}, {k}), got {Phi.shape}")
    out = np.empty((n + 1, b, k))
    out[0] = y0
    _affine_forward_kernel(np.ascontiguousarray(Phi, dtype=float), c, out)
    return out
