"""Numpy twins of the planner's compiled kernels, for a process whose kernels are not compiled yet.

A fresh install has an empty numba cache: compiling the sampled Riccati kernels and the
predictor costs about 8-10 s of CPU (:mod:`gcs.warmup`). While a background process compiles
them into the cache, a command that started the warm-up plans with these twins instead:
the same arguments, the same outputs, the same arithmetic **in the same order**, batched over
the kernels' blocks with numpy instead of looped over them in compiled code. Every
operation of a kernel on one block's scalars is an elementwise numpy operation on the
vector of all blocks' scalars (IEEE double arithmetic either way, no fused multiply-add
in the compiled code, sums accumulated from 0.0 in the kernel's order), so a twin's
results are bit-equal to its kernel's (``tests/test_numpy_kernels.py`` checks it on the
missions and on random problems). The sampled twin covers blocks with one input (every
modal axis); other sizes, and the continuous kernel, have no twin (the compiled kernel
runs, compiled on first call).

Which one runs is decided by :func:`resolve`: the compiled kernel, unless the warm-up of
this process registered the twin (:func:`use_twin`) and the kernel is not
compiled in this process yet. Processes that never start the warm-up always run the
compiled kernels.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from .types import FloatArray

_twins: dict[int, tuple[Any, Callable[..., Any], bool]] = {}
"""id(dispatcher) -> (dispatcher, twin, always): the kernels this process runs as twins."""
_lock = threading.Lock()


def use_twin(dispatcher: Any, twin: Callable[..., Any], always: bool = False) -> None:
    """From now on :func:`resolve` gives ``twin`` for ``dispatcher``: while it has no compiled
    overload in this process, or, with ``always``, even then (tests and benchmarks)."""
    with _lock:
        _twins[id(dispatcher)] = (dispatcher, twin, always)


def clear_twins() -> None:
    """Forget every registered twin (every kernel runs compiled again)."""
    with _lock:
        _twins.clear()


def resolve(dispatcher: Any) -> Callable[..., Any]:
    """The callable to run for a compiled kernel: its twin if one is registered for it and
    it is not compiled in this process yet (or the twin is to be used always), else the
    kernel itself."""
    entry = _twins.get(id(dispatcher))
    if entry is None or entry[0] is not dispatcher or (dispatcher.overloads and not entry[2]):
        return dispatcher
    return entry[1]


# --- small products, accumulated from 0.0 in the kernels' order ------------------------


def _acc(terms: list[FloatArray]) -> FloatArray:
    """((0.0 + t0) + t1) + ... : a kernel's ``acc = 0.0; acc += t`` loop."""
    out = 0.0 + terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _mm(A: FloatArray, B: FloatArray) -> FloatArray:
    """A B for stacks A (..., n, m), B (..., m, p), as ``recurrences._mm``."""
    return _acc([A[..., :, t, None] * B[..., None, t, :] for t in range(A.shape[-1])])


def _mtm(A: FloatArray, B: FloatArray) -> FloatArray:
    """A^T B for stacks A (..., m, n), B (..., m, p), as ``recurrences._mtm``."""
    return _acc([A[..., t, :, None] * B[..., None, t, :] for t in range(A.shape[-2])])


def _mv(A: FloatArray, x: FloatArray) -> FloatArray:
    """A x for stacks A (..., n, m), x (..., m), as ``recurrences._mv``."""
    return _acc([A[..., :, t] * x[..., t, None] for t in range(A.shape[-1])])


def _mtv(A: FloatArray, x: FloatArray) -> FloatArray:
    """A^T x for stacks A (..., m, n), x (..., m), as ``recurrences._mtv``."""
    return _acc([A[..., t, :] * x[..., t, None] for t in range(A.shape[-2])])


def _last(M: FloatArray) -> FloatArray:
    """A stack (q, r, c) as (r, c, q), C order: each entry's vector over the blocks contiguous."""
    return np.ascontiguousarray(np.moveaxis(M, 0, -1))


def sampled_kernel(
    Ad: FloatArray,
    Bd: FloatArray,
    Zxx: FloatArray,
    Zxu: FloatArray,
    Zuu: FloatArray,
    Zxw: FloatArray,
    Zuw: FloatArray,
    QT: FloatArray,
    first: np.ndarray,
    series: FloatArray,
    scale: FloatArray,
    offset: FloatArray,
    which: np.ndarray,
    h: float,
    v_end: FloatArray,
    tol: float,
    K_out: FloatArray,
    K_held: FloatArray,
    g_out: FloatArray,
    P0_out: FloatArray,
    settle: np.ndarray,
) -> bool:
    """Twin of ``recurrences.sampled_kernel`` (same arguments and outputs, bit-equal), for
    blocks with one input: the matrices carry the Riccati groups (or, for the affine term,
    the members) on their last axis, and every entry of a product is accumulated over the
    kernel's index in the kernel's order; all groups are stepped together until the last
    has settled, then only the affine term. Blocks with more inputs run the compiled kernel."""
    from .recurrences import sampled_kernel_for

    nq, k, p = Bd.shape
    if p != 1:
        return bool(sampled_kernel_for(k, p)(*_args(locals())))
    R = range(k)
    n_t = series.shape[1] - 1
    gm = np.repeat(np.arange(nq), np.diff(first))  # each member's Riccati group
    mem = np.arange(first[0], first[nq])
    ident = len(mem) == nq and bool(np.all(gm == mem))

    def per_member(x: FloatArray) -> FloatArray:
        return x if ident else x[..., gm]

    inv_h = 1.0 / h
    # every member's a_k = Zxw w_k and b_k = Zuw w_k at every tick (they do not depend on v)
    a = scale[mem][None, :, None]
    s0 = np.swapaxes(series[which[mem], :-1], 0, 1)  # (K, m, k)
    s1 = np.swapaxes(series[which[mem], 1:], 0, 1)
    w = np.concatenate([a * s0 + offset[mem][None], a * (s1 - s0) * inv_h], axis=2)  # (K, m, 2k)
    ak = np.ascontiguousarray(np.moveaxis(_mv(Zxw[gm][None], w), 2, 1))  # (K, k, m)
    bk = np.ascontiguousarray(_mv(Zuw[gm][None], w)[:, :, 0])  # (K, m)
    A, B = _last(Ad), _last(Bd[:, :, 0])  # (k, k, q), (k, q)
    Zx, Zu, Zr = _last(Zxx), _last(Zxu[:, :, 0]), Zuu[:, 0, 0].copy()
    Bm = per_member(B)
    P = _last(QT)
    v = np.ascontiguousarray(v_end[mem].T)  # (k, m)
    frozen = np.zeros(nq, dtype=bool)
    last_d = np.full(nq, -1.0)
    hits = np.zeros(nq, dtype=np.int64)
    settle[:] = 0

    def gains() -> tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None:
        PB = _acc([P[:, t] * B[t] for t in R])  # (k, q)
        G = _acc([B[t] * PB[t] for t in R]) + Zr
        if not np.all(G != 0.0):  # _inv of a 1 x 1 matrix: a zero pivot
            return None
        Gi = 1.0 * (1.0 / G)  # _inv: out = 1.0, then out *= 1 / M[0, 0]
        F = _acc([PB[t] * A[t] for t in R]) + Zu
        Kk = 0.0 + Gi * F  # (k, q)
        Acl = A - (0.0 + B[:, None] * Kk[None])
        return Gi, F, Kk, Acl

    t = n_t - 1
    got = gains()
    while t >= 0 and not frozen.all():  # the terminal transient: every group's Riccati step
        got = gains()  # a settled group: its held gains again, bit for bit (its P is held)
        if got is None:
            return False
        Gi, F, Kk, Acl = got
        AP = _acc([P[:, c, None] * A[None, c] for c in R])
        Pn = _acc([A[c, :, None] * AP[None, c] for c in R]) + (Zx - (0.0 + F[:, None] * Kk[None]))
        Pn = 0.5 * (Pn + Pn.transpose(1, 0, 2))  # _symmetrize (a + b == b + a, 0.5 (x + x) == x)
        K_out[t, :, 0, :] = Kk.T
        # the affine step of every member, with the gains from P_{t+1}
        Gm, Km, Am = per_member(Gi), per_member(Kk), per_member(Acl)
        g_out[t, mem, 0] = 0.0 + Gm * (_acc([Bm[c] * v[c] for c in R]) + bk[t])
        v = _acc([Am[c] * v[c] for c in R]) + (ak[t] - Km * bk[t])
        # the settling test of the groups still stepping their value
        d = np.maximum(np.abs(Pn - P).max(axis=(0, 1)), 0.0) / np.maximum(np.abs(Pn).max(axis=(0, 1)), 1e-300)
        rho = d / np.where(last_d > 0.0, last_d, 1.0)  # used only where last_d > 0
        ok = (d < 1e-15) | ((last_d > 0.0) & (rho < 1.0) & (d * rho / np.where(rho < 1.0, 1.0 - rho, 1.0) < tol))
        live = ~frozen
        hits = np.where(live, np.where(ok, hits + 1, 0), hits)
        last_d = np.where(live, d, last_d)
        P = np.where(live, Pn, P)
        now = live & (hits >= 3) & (t > 0)
        settle[now] = t
        frozen |= now
        t -= 1
    if t >= 0:  # every group settled: the held gains, and only the affine term
        got = gains()
        if got is None:
            return False
        Gi, F, Kk, Acl = got
        K_out[: t + 1, :, 0, :] = Kk.T
        Gm, Km, Am = per_member(Gi), per_member(Kk), per_member(Acl)
        c = ak[: t + 1] - Km[None] * bk[: t + 1, None, :]  # (t+1, k, m): acc = a_k; acc -= K^T b_k
        vs = np.empty((t + 2, k, len(mem)))  # v' of the ticks t, ..., 0 (vs[j] = v_{j+1})
        vs[t + 1] = v
        for j in range(t, -1, -1):
            vj = vs[j + 1]
            vs[j] = _acc([Am[r] * vj[r] for r in R]) + c[j]
        vn = vs[1:]
        g_out[: t + 1, mem, 0] = 0.0 + Gm * (_acc([Bm[r] * vn[:, r] for r in R]) + bk[: t + 1])
    elif got is None:
        return False
    P0_out[:] = np.moveaxis(P, -1, 0)
    K_held[:, 0, :] = got[2].T
    return True


def _args(ns: dict[str, Any]) -> list[Any]:
    """The sampled kernel's arguments from its twin's locals, in order."""
    names = "Ad Bd Zxx Zxu Zuu Zxw Zuw QT first series scale offset which h v_end tol K_out K_held g_out P0_out settle"
    return [ns[n] for n in names.split()]


def predict_kernel(
    ad: FloatArray,
    bd: FloatArray,
    G_steady: FloatArray,
    G_tail: FloatArray,
    k_steady: int,
    g: FloatArray,
    T: FloatArray,
    T_inv: FloatArray,
    mode: int,
    lo: FloatArray,
    hi: FloatArray,
    k0: int,
    knows: bool,
    zs: FloatArray,
    us: FloatArray,
) -> None:
    """Twin of ``predictor._predict_kernel`` (same arguments and outputs, bit-equal): the
    blocks' and drones' scalars of a tick stepped together."""
    n = us.shape[0]
    b, kb, pb = bd.shape
    K = g.shape[0]
    for j in range(n):
        k = min(k0 + j, K - 1)
        gain = G_tail[k - k_steady] if k >= k_steady else G_steady  # (b, pb, kb)
        z = zs[j]
        acc = g[k].copy()
        for c in range(kb):
            acc = acc + gain[:, :, c] * z[:, None, c]
        w = -acc  # (b, pb)
        if mode == 0:
            u = w[0].copy()
        elif mode == 2:
            u = w[:, 0].copy()
        else:
            u = _acc([T[:, m] * w[m, 0] for m in range(b)])
        v = np.minimum(np.maximum(u, lo), hi)
        us[j] = v
        if knows and bool(np.any(v != u)):
            if mode == 0:
                w[0] = us[j]
            elif mode == 2:
                w[:, 0] = us[j]
            else:
                w[:, 0] = _acc([T_inv[:, i] * us[j, i] for i in range(us.shape[1])])
        zs[j + 1] = _acc(
            [ad[:, :, c] * z[:, None, c] for c in range(kb)] + [bd[:, :, q] * w[:, None, q] for q in range(pb)]
        )


def modal_run(
    ad: FloatArray,
    bd: FloatArray,
    G_steady: FloatArray,
    G_tail: FloatArray,
    k_steady: int,
    g: FloatArray,
    k0: int,
    j0: int,
    j1: int,
    w_first: FloatArray,
    zs: FloatArray,
    ws: FloatArray,
) -> None:
    """Twin of ``predictor._modal_run`` (same arguments and outputs, bit-equal)."""
    kb = bd.shape[1]
    K = g.shape[0]
    for j in range(j0, j1):
        k = min(k0 + j, K - 1)
        z = zs[j]
        if j == j0 and w_first.shape[0] > 0:
            ws[j] = w_first
        else:
            gain = G_tail[k - k_steady] if k >= k_steady else G_steady
            acc = g[k, :, 0].copy()
            for c in range(kb):
                acc = acc + gain[:, 0, c] * z[:, c]
            ws[j] = -acc
        zs[j + 1] = _acc([ad[:, :, c] * z[:, None, c] for c in range(kb)]) + bd[:, :, 0] * ws[j][:, None]
