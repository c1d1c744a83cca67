"""Fast, exact open-loop prediction of the team under the plan's law.

Per axis, in the block coordinates of the law's basis (:mod:`gcs.modal`), the
prediction steps z_{k+1} = ad z_k + bd w_k with w_k = -(G_k z_k + g_k), maps the block
inputs to the drones' inputs (u = T w for a modal basis), clips them with the
protection and, where a drone's input was clipped and the predictor knows the
protection, steps with the clipped inputs (w = T^-1 u). This is the textbook tick-by-tick
prediction (``gcs.strategy.predict`` without a predictor is the reference it is tested
against), compiled with numba: no per-tick Python, and nothing precomputed per plan but
the block plant, so memory is O(n N) for the prediction itself.

Large modal teams (N >= :data:`BATCHED_MIN_N`): the map u = T w costs O(N^2) per tick,
so it is done for many ticks at once (one matrix product) on a run of ticks stepped in
mode coordinates without clipping; at the first tick of the run where an input leaves
its bounds the run stops, that tick is clipped and stepped as above, and a new run
starts after it (a first run of 8 ticks, then the rest; see :meth:`Predictor._predict_runs`). Same prediction, the sums
of u = T w in another order (rounding). The states are mapped back to the drones only
when asked for (:class:`gcs.strategy.Prediction` keeps the block states).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from .law import TeamLaw
from .modal import DenseBasis, ModalBasis
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis
from .numba_cache import ensure_locator
from .numpy_kernels import resolve
from .plant import DiscretePlant
from .protection import InputBounds
from .types import FloatArray

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too

_DENSE, _MODAL, _PER_DRONE = 0, 1, 2
_POOL_PREFIX = "gcs-axis"  # the thread names of gcs.games._axis_pool

BATCHED_MIN_N = 64
"""Modal teams from this size on predict in runs with one mode-to-drone product per run
(see the module docstring); smaller teams step tick by tick (less Python per tick)."""


@njit(cache=True)
def _predict_kernel(
    ad, bd, G_steady, G_tail, k_steady, g, T, T_inv, mode, lo, hi, k0, knows, zs, us
):  # pragma: no cover - compiled
    n = us.shape[0]
    b, kb, pb = bd.shape
    N = lo.shape[0]
    K = g.shape[0]
    w = np.empty((b, pb))
    u = np.empty(N)
    for j in range(n):
        k = min(k0 + j, K - 1)
        tail = k >= k_steady
        for bi in range(b):
            for p in range(pb):
                acc = g[k, bi, p]
                for c in range(kb):
                    gain = G_tail[k - k_steady, bi, p, c] if tail else G_steady[bi, p, c]
                    acc += gain * zs[j, bi, c]
                w[bi, p] = -acc
        for i in range(N):
            if mode == 0:
                u[i] = w[0, i]
            elif mode == 2:
                u[i] = w[i, 0]
            else:
                acc = 0.0
                for m in range(b):
                    acc += T[i, m] * w[m, 0]
                u[i] = acc
        clipped = False
        for i in range(N):
            v = min(max(u[i], lo[i]), hi[i])
            if v != u[i]:
                clipped = True
            us[j, i] = v
        if knows and clipped:
            for i in range(N):
                if mode == 0:
                    w[0, i] = us[j, i]
                elif mode == 2:
                    w[i, 0] = us[j, i]
            if mode == 1:
                for m in range(b):
                    acc = 0.0
                    for i in range(N):
                        acc += T_inv[m, i] * us[j, i]
                    w[m, 0] = acc
        for bi in range(b):
            for r in range(kb):
                acc = 0.0
                for c in range(kb):
                    acc += ad[bi, r, c] * zs[j, bi, c]
                for p in range(pb):
                    acc += bd[bi, r, p] * w[bi, p]
                zs[j + 1, bi, r] = acc


@njit(cache=True, nogil=True)
def _modal_run(ad, bd, G_steady, G_tail, k_steady, g, k0, j0, j1, w_first, zs, ws):  # pragma: no cover - compiled
    """Step the modes (b, kb) without clipping over ticks j0..j1-1: ws[j] = -(G z_j + g)
    (b,) and zs[j+1]; with ``w_first`` (b,) of nonzero length, tick j0 uses it instead (the
    clipped inputs already mapped to the modes)."""
    b, kb, _ = bd.shape
    K = g.shape[0]
    for j in range(j0, j1):
        k = min(k0 + j, K - 1)
        tail = k >= k_steady
        if j == j0 and w_first.shape[0] > 0:
            for bi in range(b):
                ws[j, bi] = w_first[bi]
        else:
            for bi in range(b):
                acc = g[k, bi, 0]
                for c in range(kb):
                    gain = G_tail[k - k_steady, bi, 0, c] if tail else G_steady[bi, 0, c]
                    acc += gain * zs[j, bi, c]
                ws[j, bi] = -acc
        for bi in range(b):
            for r in range(kb):
                acc = 0.0
                for c in range(kb):
                    acc += ad[bi, r, c] * zs[j, bi, c]
                acc += bd[bi, r, 0] * ws[j, bi]
                zs[j + 1, bi, r] = acc


def _matmul_split(A: FloatArray, B: FloatArray) -> FloatArray:
    """A @ B, the rows of B^T (columns of the result) in two halves on the planner's two
    threads when B has many columns (numpy releases the GIL in the product; BLAS itself may
    be held to one thread, as while planning)."""
    cols = B.shape[1]
    if cols < 256 or threading.current_thread().name.startswith(_POOL_PREFIX):
        return A @ B  # (inside the pool itself: no waiting on its other thread)
    from .games import _axis_pool

    out = np.empty((A.shape[0], cols))
    half = cols // 2

    def part(sl: slice) -> None:
        np.matmul(A, B[:, sl], out=out[:, sl])

    list(_axis_pool(2).map(part, (slice(0, half), slice(half, cols))))
    return out


@dataclass(frozen=True, eq=False)
class _Axis:
    ad: FloatArray  # (b, kb, kb) block plant
    bd: FloatArray  # (b, kb, pb)
    T: FloatArray  # (N, N) mode shapes, or a dummy
    T_inv: FloatArray
    mode: int
    lo: FloatArray  # (N,) input bounds of this axis
    hi: FloatArray


class Predictor:
    """The plan's compiled predictor (see the module docstring)."""

    def __init__(
        self, law: TeamLaw, plant: DiscretePlant, bounds: InputBounds, batched_min_n: int = BATCHED_MIN_N
    ) -> None:
        self.law, self.plant, self.bounds = law, plant, bounds
        self.n = law.n
        self.batched = law.n >= batched_min_n
        """Modal axes predict in runs (module docstring); False: tick by tick (the reference)."""
        self._c_order: dict[int, FloatArray] = {}  # one C-ordered copy per mode matrix the axes share
        self.axes: dict[Axis, _Axis] = {a: self._build(a) for a in AXES}
        del self._c_order

    def _build(self, axis: Axis) -> _Axis:
        basis = self.law.laws[axis].basis
        ad, bd = basis.block_plant(self.plant.ad[axis], self.plant.bd[axis])
        dummy = np.zeros((1, 1))
        if isinstance(basis, ModalBasis):
            mode = _PER_DRONE if basis.identity else _MODAL
            T, T_inv = (dummy, dummy) if basis.identity else (basis.T, basis.T_inv)
        elif isinstance(basis, DenseBasis):
            mode, T, T_inv = _DENSE, dummy, dummy
        else:
            raise TypeError(f"no predictor for a {type(basis).__name__}")
        i = AXIS_INPUT[axis]
        return _Axis(
            np.ascontiguousarray(ad),
            np.ascontiguousarray(bd),
            self._contiguous(T),
            self._contiguous(T_inv),
            mode,
            self.bounds.lower[:, i].copy(),
            self.bounds.upper[:, i].copy(),
        )

    def _contiguous(self, M: FloatArray) -> FloatArray:
        """M in C order, copied once for every axis that shares it (N = 1000: 8 MB each)."""
        if id(M) not in self._c_order:
            self._c_order[id(M)] = np.ascontiguousarray(M)
        return self._c_order[id(M)]

    def predict_axis(self, axis: Axis, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """States (n+1, N k) and protected inputs (n, N) of one axis from tick k0."""
        zs, us = self.predict_blocks(axis, k0, x0, n, knows)
        return self.law.laws[axis].basis.from_blocks(zs), us

    def predict_blocks(self, axis: Axis, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """Block states (n+1, b, kb) and protected inputs (n, N) of one axis from tick k0."""
        ax = self.axes[axis]
        L = self.law.laws[axis]
        if ax.mode == _MODAL and self.batched:
            return self._predict_runs([axis], int(k0), [np.asarray(x0, dtype=float)], n, bool(knows))[axis]
        zs = np.empty((n + 1,) + L.basis.shape[:2])
        zs[0] = L.basis.to_blocks(np.asarray(x0, dtype=float))
        us = np.empty((n, self.n))
        resolve(_predict_kernel)(  # its numpy twin while the warm-up compiles it
            ax.ad,
            ax.bd,
            L.G_steady,
            L.G_tail,
            L.k_steady,
            L.g,
            ax.T,
            ax.T_inv,
            ax.mode,
            ax.lo,
            ax.hi,
            int(k0),
            bool(knows),
            zs,
            us,
        )
        return zs, us

    def _predict_runs(
        self, axes: list[Axis], k0: int, x0s: list[FloatArray], n: int, knows: bool
    ) -> dict[Axis, tuple[FloatArray, FloatArray]]:
        """The modal prediction in runs (module docstring) of axes that share one T: block
        states (n+1, b, kb) and protected inputs (n, N) per axis.

        The axes advance together, so that each product with T (or T^-1) serves all of them:
        one pass over the N x N matrix per round instead of one per axis, the product split
        over the planner's two threads (by rows of T)."""
        T, T_inv = self.axes[axes[0]].T, self.axes[axes[0]].T_inv
        N = self.n
        laws = [self.law.laws[a] for a in axes]
        kbs = [L.basis.shape[1] for L in laws]
        Z0 = _matmul_split(T_inv, np.concatenate([x.reshape(N, kb) for x, kb in zip(x0s, kbs, strict=True)], 1))
        zs = [np.empty((n + 1, N, kb)) for kb in kbs]
        col = 0
        for z, kb in zip(zs, kbs, strict=True):
            z[0] = Z0[:, col : col + kb]
            col += kb
        us = [np.empty((n, N)) for _ in axes]
        ws = [np.empty((n, N)) for _ in axes]
        none = np.empty(0)
        # A first run of 8 ticks (where a measured start clips, if anywhere), then the rest at
        # once (one large product is cheaper than several small ones); once a clip has cut a
        # long run, runs of 8, 16, 32, ... (a wasted run costs at most what came before it).
        state = [[0, 8, True] for _ in axes]  # per axis: next tick j, run length, rest at once
        while True:
            live = [i for i, st in enumerate(state) if st[0] < n]
            if not live:
                break
            spans = []
            for i in live:
                j, run, _ = state[i]
                ax, L = self.axes[axes[i]], laws[i]
                j1 = n if not knows else min(n, j + run)
                resolve(_modal_run)(ax.ad, ax.bd, L.G_steady, L.G_tail, L.k_steady, L.g, k0, j, j1, none, zs[i], ws[i])
                spans.append((i, j, j1))
            U = _matmul_split(np.concatenate([ws[i][j:j1] for i, j, j1 in spans]), T.T)  # the drones' inputs
            row = 0
            clipped = []
            for i, j, j1 in spans:
                ax, Ui = self.axes[axes[i]], U[row : row + j1 - j]
                row += j1 - j
                np.clip(Ui, ax.lo, ax.hi, out=us[i][j:j1])
                if not knows:
                    state[i][0] = n
                    continue
                out = np.flatnonzero(np.any(us[i][j:j1] != Ui, axis=1))
                if out.size == 0:
                    state[i][0], state[i][1] = j1, (n if state[i][2] else 2 * state[i][1])
                    continue
                clipped.append((i, j + int(out[0]), j1 - j))
            if clipped:  # the first clipped tick of each: stepped with the clipped inputs, in modes
                Wc = _matmul_split(T_inv, np.stack([us[i][jc] for i, jc, _ in clipped], 1))
                for c, (i, jc, span) in enumerate(clipped):
                    ax, L = self.axes[axes[i]], laws[i]
                    resolve(_modal_run)(
                        ax.ad,
                        ax.bd,
                        L.G_steady,
                        L.G_tail,
                        L.k_steady,
                        L.g,
                        k0,
                        jc,
                        jc + 1,
                        np.ascontiguousarray(Wc[:, c]),
                        zs[i],
                        ws[i],
                    )
                    state[i][2] &= span <= 8
                    state[i][0], state[i][1] = jc + 1, 8  # one product reads T once: 8 rows cost about what 1 does
        return {a: (zs[i], us[i]) for i, a in enumerate(axes)}

    def predict(self, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[Callable[[], FloatArray], FloatArray]:
        """Protected inputs (n, N, 4) from x0 (N, 10) at tick k0, and a function that gives
        the team states (n+1, N, 10) (mapped from the modes when called: O(n N^2) for a
        modal team, which the commands do not need)."""
        us = np.empty((n, self.n, 4))
        blocks: dict[Axis, FloatArray] = {}
        shared: dict[int, list[Axis]] = {}  # batched modal axes by their T: advanced together
        for axis in AXES:
            x0a = x0[:, list(AXIS_STATES[axis])].reshape(-1)
            if self.batched and self.axes[axis].mode == _MODAL:
                shared.setdefault(id(self.axes[axis].T), []).append(axis)
                continue
            blocks[axis], us[:, :, AXIS_INPUT[axis]] = self.predict_blocks(axis, k0, x0a, n, knows)
        for axes in shared.values():
            x0s = [x0[:, list(AXIS_STATES[a])].reshape(-1) for a in axes]
            for axis, (zs, ua) in self._predict_runs(axes, int(k0), x0s, n, bool(knows)).items():
                blocks[axis], us[:, :, AXIS_INPUT[axis]] = zs, ua

        def states() -> FloatArray:
            xs = np.empty((n + 1, self.n, 10))
            for axis, zs in blocks.items():
                idx = list(AXIS_STATES[axis])
                xs[:, :, idx] = self.law.laws[axis].basis.from_blocks(zs).reshape(n + 1, self.n, len(idx))
            return xs

        return states, us
