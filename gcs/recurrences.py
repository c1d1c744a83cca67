"""The LQ tracking recurrences of :mod:`gcs.lq`, compiled, batched over independent blocks.

Arrays carry a leading block axis ``b`` (independent problems solved together: the
modes of a decoupled team, or one dense problem with ``b = 1``). Each kernel runs one
backward pass per block over the K ticks, doing at each tick exactly the textbook step
(the same arithmetic as ``method="recursion"`` in :mod:`gcs.lq`), compiled with numba:
the matrices are tiny (k = 2 or 3 states, one input per mode), where numpy's per-call
overhead would dominate. The reference is read on the fly from a
:class:`gcs.reference.BlockReference` passed as its four arrays (a formation's modes
share one series).

Steady state: the Riccati recurrence converges backward to the algebraic solution
geometrically. Once a block's relative change is below 1e-15, or the geometric tail
bound d rho / (1 - rho) (rho the ratio of successive changes) is below
:data:`SETTLED_TOL`, three ticks in a row, its Riccati value, gains and closed loop are
held for all earlier ticks; only the affine (tracking) term is still stepped, O(k^2)
per tick. ``settle[b]`` returns the tick below which block b is held. The kernels release
the GIL, so independent axes can be solved in threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .numba_cache import ensure_locator

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too

SETTLED_TOL = 1e-14
"""Bound on the relative change a held steady state may still miss (geometric tail)."""


@njit(cache=True)
def _inv(A, out, M, k):  # pragma: no cover - compiled
    """Gauss-Jordan inverse with partial pivoting of a small square matrix (A is copied to
    the work array M of A's shape: no allocation per call); k = A's size."""
    for i in range(k):
        for j in range(k):
            M[i, j] = A[i, j]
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


@njit(cache=True, inline="always")
def _copy2(src, dst, n, m):  # pragma: no cover - compiled
    """dst[:n, :m] = src[:n, :m] element by element (a slice assignment would compile
    numba's shape-mismatch error path, string formatting included: seconds of a cold start)."""
    for i in range(n):
        for j in range(m):
            dst[i, j] = src[i, j]


@njit(cache=True, inline="always")
def _mm(A, B, out, n, m, p):  # pragma: no cover - compiled
    """out = A B for A (n, m), B (m, p) (sizes as arguments: constants unroll)."""
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for t in range(m):
                acc += A[i, t] * B[t, j]
            out[i, j] = acc


@njit(cache=True, inline="always")
def _mtm(A, B, out, n, m, p):  # pragma: no cover - compiled
    """out = A^T B for A (m, n), B (m, p)."""
    for i in range(n):
        for j in range(p):
            acc = 0.0
            for t in range(m):
                acc += A[t, i] * B[t, j]
            out[i, j] = acc


@njit(cache=True, inline="always")
def _mv(A, x, out, n, m):  # pragma: no cover - compiled
    """out = A x for A (n, m)."""
    for i in range(n):
        acc = 0.0
        for t in range(m):
            acc += A[i, t] * x[t]
        out[i] = acc


@njit(cache=True, inline="always")
def _mtv(A, x, out, n, m):  # pragma: no cover - compiled
    """out = A^T x for A (m, n)."""
    for i in range(n):
        acc = 0.0
        for t in range(m):
            acc += A[t, i] * x[t]
        out[i] = acc


@njit(cache=True, inline="always")
def _ref_pair(series, scale, offset, which, t, bi, inv_h, w, k):  # pragma: no cover - compiled
    """w = (r_t, (r_{t+1} - r_t) / h) of block bi, the first-order-held reference over
    step t, with r = scale[bi] * series[which[bi]] + offset[bi] (a
    :class:`gcs.reference.BlockReference`); k states."""
    q = which[bi]
    a = scale[bi]
    for i in range(k):
        w[i] = a * series[q, t, i] + offset[bi, i]
        w[k + i] = a * (series[q, t + 1, i] - series[q, t, i]) * inv_h


@njit(cache=True, inline="always")
def _settle_step(new, old, last_d, hits, tol, k):  # pragma: no cover - compiled
    """(relative change, hits) of the settling test described in the module docstring."""
    d = 0.0
    big = 1e-300
    for i in range(k):
        for j in range(k):
            d = max(d, abs(new[i, j] - old[i, j]))
            big = max(big, abs(new[i, j]))
    d /= big
    ok = d < 1e-15
    if not ok and last_d > 0.0:
        rho = d / last_d
        ok = rho < 1.0 and d * rho / (1.0 - rho) < tol
    return d, (hits + 1 if ok else 0)


@njit(cache=True, inline="always")
def _transient_rows(K_out, r0, r1, p, k):  # pragma: no cover - compiled
    """Reverse the rows r0..r1-1 of K_out (p, k each) in place: a block's transient gains,
    written backward in time by its pass, in tick order."""
    lo, hi = r0, r1 - 1
    while lo < hi:
        for i in range(p):
            for j in range(k):
                K_out[lo, i, j], K_out[hi, i, j] = K_out[hi, i, j], K_out[lo, i, j]
        lo += 1
        hi -= 1


@njit(cache=True, inline="always")
def _sampled_gains(P, A, B, Zuu, Zxu, PB, G, Gi, Gw, F, Kk, Acl, tmp, k, p):  # pragma: no cover - compiled
    """From P' = P: G = Zuu + B^T P B (Gi its inverse), F = B^T P A + Zxu^T, K = G^-1 F and
    the closed loop Acl = A - B K; False if G is singular."""
    _mm(P, B, PB, k, k, p)
    _mtm(B, PB, G, p, k, p)
    for i in range(p):
        for j in range(p):
            G[i, j] += Zuu[i, j]
    if not _inv(G, Gi, Gw, p):
        return False
    _mtm(PB, A, F, p, k, k)
    for i in range(p):
        for j in range(k):
            F[i, j] += Zxu[j, i]
    _mm(Gi, F, Kk, p, p, k)
    _mm(B, Kk, tmp, k, p, k)
    for i in range(k):
        for j in range(k):
            Acl[i, j] = A[i, j] - tmp[i, j]
    return True


def _sampled_kernel_of(k_fixed, p_fixed):
    """The kernel with the block sizes k (states) and p (inputs) fixed at compile time
    (loops unrolled); ``k = p = 0``: read from the arrays. Each size has cache files of its
    own (its qualified name), so that processes compiling different sizes at once
    (:mod:`gcs.warmup`) never write the same numba cache index."""

    def kernel(
        Ad,
        Bd,
        Zxx,
        Zxu,
        Zuu,
        Zxw,
        Zuw,
        QT,
        first,
        series,
        scale,
        offset,
        which,
        h,
        v_end,
        tol,
        K_out,
        K_held,
        g_out,
        P0_out,
        settle,
    ):  # pragma: no cover - compiled
        """Riccati difference equation with the exact sampled cost, per Riccati group, backward::

            G = Zuu + Bd^T P' Bd,  F = Bd^T P' Ad + Zxu^T,  K = G^-1 F,  P = Zxx + Ad^T P' Ad - F^T K
            g = G^-1 (Bd^T v' + b_k),  v = (Ad - Bd K)^T v' + a_k - K^T b_k

        with a_k = Zxw w_k, b_k = Zuw w_k, w_k = (r_k, (r_{k+1} - r_k) / h), and P_K = Q_T, v_K = ``v_end``.

        Group q (the plant and weights Ad, Bd, Z.., QT indexed by q) runs its Riccati value
        once and the affine term of each of its members ``first[q] .. first[q+1]-1``: member m
        reads the reference r = scale[m] * series[which[m]] + offset[m] (see :func:`_ref_pair`)
        and ends at v_end[m] (blocks with equal problems, or axes with equal models, share one
        Riccati pass; every member's arithmetic is the one of a pass of its own). Writes
        K_out (rows >= sum_q (K - settle[q]), p, k): group q's gains of the ticks t >= settle[q]
        (earlier ticks hold K_held (q, p, k)), group after group, each in tick order (see
        :func:`_transient_rows`); g_out (K, m, p), P0_out (q, k, k) and settle (q,).
        Returns False if G is singular.
        """
        n_t = series.shape[1] - 1
        nq = Bd.shape[0]
        k, p = (Bd.shape[1], Bd.shape[2]) if k_fixed == 0 else (k_fixed, p_fixed)
        w = np.empty(2 * k)
        ak = np.empty(k)
        bk = np.empty(p)
        P = np.empty((k, k))
        Pn = np.empty((k, k))
        PB = np.empty((k, p))
        G = np.empty((p, p))
        Gi = np.empty((p, p))
        Gw = np.empty((p, p))
        F = np.empty((p, k))
        Kk = np.empty((p, k))
        Acl = np.empty((k, k))
        AP = np.empty((k, k))
        tmp = np.empty((k, k))
        vs = np.empty((v_end.shape[0], k))
        vn = np.empty(k)
        f = np.empty(p)
        gk = np.empty(p)
        inv_h = 1.0 / h
        row = 0
        for q in range(nq):
            A = Ad[q]
            B = Bd[q]
            _copy2(QT[q], P, k, k)
            for m in range(first[q], first[q + 1]):
                for i in range(k):
                    vs[m, i] = v_end[m, i]
            frozen = False
            last_d = -1.0
            hits = 0
            settle[q] = 0
            regain = False  # after settling: the held gains, once, from the settled P
            for t in range(n_t - 1, -1, -1):
                if not frozen or regain:
                    if not _sampled_gains(P, A, B, Zuu[q], Zxu[q], PB, G, Gi, Gw, F, Kk, Acl, tmp, k, p):
                        return False
                    regain = False
                if not frozen:
                    # P_new = Zxx + Ad^T P Ad - F^T K
                    _mm(P, A, AP, k, k, k)
                    _mtm(A, AP, Pn, k, k, k)
                    _mtm(F, Kk, tmp, k, p, k)
                    for i in range(k):
                        for j in range(k):
                            Pn[i, j] += Zxx[q, i, j] - tmp[i, j]
                    _symmetrize(Pn, k)
                if not frozen:  # the transient only, backward from the row of tick K-1
                    for i in range(p):
                        for j in range(k):
                            K_out[row, i, j] = Kk[i, j]
                    row += 1
                # affine step of every member with the gains from P_{t+1}
                for m in range(first[q], first[q + 1]):
                    v = vs[m]
                    _ref_pair(series, scale, offset, which, t, m, inv_h, w, k)
                    _mv(Zxw[q], w, ak, k, 2 * k)
                    _mv(Zuw[q], w, bk, p, 2 * k)
                    _mtv(B, v, f, p, k)
                    for i in range(p):
                        f[i] += bk[i]
                    _mv(Gi, f, gk, p, p)
                    _mtv(Acl, v, vn, k, k)
                    for i in range(k):
                        acc = ak[i]
                        for j in range(p):
                            acc -= Kk[j, i] * bk[j]
                        vn[i] += acc
                    for i in range(p):
                        g_out[t, m, i] = gk[i]
                    for i in range(k):
                        v[i] = vn[i]
                if not frozen:
                    last_d, hits = _settle_step(Pn, P, last_d, hits, tol, k)
                    _copy2(Pn, P, k, k)
                    if hits >= 3 and t > 0:  # every earlier tick: the gains of the settled P
                        frozen = True
                        regain = True
                        settle[q] = t
            _transient_rows(K_out, row - (n_t - settle[q]), row, p, k)
            _copy2(P, P0_out[q], k, k)
            _copy2(Kk, K_held[q], p, k)
        return True

    kernel.__qualname__ = f"sampled_kernel_{k_fixed}x{p_fixed}"
    return njit(cache=True, nogil=True)(kernel)


sampled_kernel = _sampled_kernel_of(0, 0)
"""The kernel for any block size (read from the arrays)."""
SAMPLED_KERNELS = {(3, 1): _sampled_kernel_of(3, 1), (2, 1): _sampled_kernel_of(2, 1)}
"""Kernels unrolled for the modes of the horizontal (k = 3) and the vertical and heading
(k = 2) axes, one input each: the same arithmetic in the same order as
:data:`sampled_kernel` (bit-equal results), 3-4x faster."""


def sampled_kernel_for(k: int, p: int):
    """The sampled kernel for blocks of k states and p inputs (compiled on first call)."""
    return SAMPLED_KERNELS.get((k, p), sampled_kernel)


@njit(cache=True, inline="always")
def _symmetrize(X, k):  # pragma: no cover - compiled
    """X = (X + X^T) / 2 in place (the Riccati value is symmetric; rounding is not)."""
    for i in range(k):
        for j in range(i + 1, k):
            a = 0.5 * (X[i, j] + X[j, i])
            X[i, j] = a
            X[j, i] = a


@njit(cache=True, inline="always")
def _step_inverse(s, P12, P22, tmp, M, Mi, Mw, k):  # pragma: no cover - compiled
    """Mi = (Phi22 - s Phi12)^-1 (Mw: work array); False if singular."""
    _mm(s, P12, tmp, k, k, k)
    for i in range(k):
        for j in range(k):
            M[i, j] = P22[i, j] - tmp[i, j]
    return _inv(M, Mi, Mw, k)


@njit(cache=True, inline="always")
def _store_affine(RinvBT, pn, pv, gk, g_out, p_out, bi, t, keep_p, p, k):  # pragma: no cover - compiled
    """g_out[bi, t] = R^-1 B^T p_t; p_t becomes p' of the next (earlier) tick."""
    _mv(RinvBT, pn, gk, p, k)
    for i in range(p):
        g_out[t, bi, i] = gk[i]
    for i in range(k):
        pv[i] = pn[i]
        if keep_p:
            p_out[bi, t, i] = pn[i]


@njit(cache=True, nogil=True)
def continuous_kernel(
    P11,
    P12,
    P21,
    P22,
    Gr,
    Gd,
    series,
    scale,
    offset,
    which,
    h,
    RinvBT,
    QT,
    p_end,
    tol,
    K_out,
    K_held,
    g_out,
    s_out,
    p_out,
    settle,
):  # pragma: no cover - compiled
    """The exact one-step map of the Hamiltonian, per block, backward::

        M = Phi22 - s' Phi12,  s = M^-1 (s' Phi11 - Phi21),  p = M^-1 (s' g_x + p' - g_lambda)

    with (g_x, g_lambda) = Gr r_k + Gd dr_k from the block reference (see :func:`_ref_pair`),
    from s_K = Q_T,
    p_K = ``p_end``; gains R^-1 B^T s_k and feed-forward R^-1 B^T p_k.
    Writes K_out (rows >= sum_b (K - settle[b]), p, k): block b's gains of the ticks
    t >= settle[b] (earlier ticks hold K_held (b, p, k)), block after block, each in tick
    order (see :func:`_transient_rows`), g_out (K, b, p), settle (b,), and, when they have K+1 ticks, p_out
    (b, K+1, k) and s_out (b, K+1, k, k) (else only s_out[:, 0] = s_0).
    Returns False if M is singular.
    """
    n_t = series.shape[1] - 1
    nb, p, k = RinvBT.shape
    full = s_out.shape[1] == n_t + 1
    keep_p = p_out.shape[1] == n_t + 1
    w = np.empty(2 * k)
    gv = np.empty(2 * k)
    Cx = np.empty((k, 2 * k))
    C = np.empty((k, 2 * k))
    s = np.empty((k, k))
    sn = np.empty((k, k))
    M = np.empty((k, k))
    Mi = np.empty((k, k))
    Mw = np.empty((k, k))
    tmp = np.empty((k, k))
    rhs = np.empty(k)
    pv = np.empty(k)
    pn = np.empty(k)
    Kk = np.empty((p, k))
    gk = np.empty(p)
    row = 0
    for bi in range(nb):
        _copy2(QT[bi], s, k, k)
        for i in range(k):
            pv[i] = p_end[bi, i]
            if keep_p:
                p_out[bi, n_t, i] = pv[i]
        if full:
            _copy2(s, s_out[bi, n_t], k, k)
        frozen = False
        last_d = -1.0
        hits = 0
        settle[bi] = 0
        t = n_t - 1
        while t >= 0 and not frozen:  # the terminal transient: the full Riccati step
            if not _step_inverse(s, P12[bi], P22[bi], tmp, M, Mi, Mw, k):
                return False
            _mm(s, P11[bi], tmp, k, k, k)
            for i in range(k):
                for j in range(k):
                    tmp[i, j] -= P21[bi, i, j]
            _mm(Mi, tmp, sn, k, k, k)
            _symmetrize(sn, k)
            _ref_pair(series, scale, offset, which, t, bi, 1.0 / h, w, k)
            for i in range(2 * k):
                acc = 0.0
                for j in range(k):
                    acc += Gr[bi, i, j] * w[j] + Gd[bi, i, j] * w[k + j]
                gv[i] = acc
            _mv(s, gv[:k], rhs, k, k)
            for i in range(k):
                rhs[i] += pv[i] - gv[k + i]
            _mv(Mi, rhs, pn, k, k)
            last_d, hits = _settle_step(sn, s, last_d, hits, tol, k)
            _copy2(sn, s, k, k)
            _mm(RinvBT[bi], s, Kk, p, k, k)
            if hits >= 3 and t > 0:
                frozen = True
                settle[bi] = t
                if not _step_inverse(s, P12[bi], P22[bi], tmp, M, Mi, Mw, k):
                    return False
                # the affine forcing as one held matrix on w_k = (r_k, dr_k)
                for i in range(k):
                    for j in range(2 * k):
                        acc = 0.0
                        for m in range(k):
                            gx = Gr[bi, m, j] if j < k else Gd[bi, m, j - k]
                            acc += s[i, m] * gx
                        gl = Gr[bi, k + i, j] if j < k else Gd[bi, k + i, j - k]
                        Cx[i, j] = acc - gl
                _mm(Mi, Cx, C, k, k, 2 * k)
            for i in range(p):
                for j in range(k):
                    K_out[row, i, j] = Kk[i, j]
            row += 1
            _store_affine(RinvBT[bi], pn, pv, gk, g_out, p_out, bi, t, keep_p, p, k)
            if full:
                _copy2(s, s_out[bi, t], k, k)
            t -= 1
        _transient_rows(K_out, row - (n_t - settle[bi]), row, p, k)
        while t >= 0:  # held: p = M^-1 p' + C w with C = M^-1 (s [Gr|Gd]_x - [Gr|Gd]_lambda)
            _ref_pair(series, scale, offset, which, t, bi, 1.0 / h, w, k)
            for i in range(k):
                acc = 0.0
                for j in range(k):
                    acc += Mi[i, j] * pv[j]
                for j in range(2 * k):
                    acc += C[i, j] * w[j]
                pn[i] = acc
            _store_affine(RinvBT[bi], pn, pv, gk, g_out, p_out, bi, t, keep_p, p, k)
            if full:
                _copy2(s, s_out[bi, t], k, k)
            t -= 1
        if not full:
            _copy2(s, s_out[bi, 0], k, k)
        _copy2(Kk, K_held[bi], p, k)
    return True
