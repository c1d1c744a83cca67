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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from .law import TeamLaw
from .modal import DenseBasis, ModalBasis
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis
from .numba_cache import ensure_locator
from .plant import DiscretePlant
from .protection import InputBounds
from .types import FloatArray

ensure_locator(__file__)  # before any @njit(cache=True), a read-only install's too

_DENSE, _MODAL, _PER_DRONE = 0, 1, 2

BATCHED_MIN_N = 64
"""Modal teams from this size on predict in runs with one mode-to-drone product per run
(see the module docstring); smaller teams step tick by tick (less Python per tick)."""


@njit(cache=True)
def _predict_kernel(ad, bd, G_steady, G_tail, k_steady, g, T, T_inv, mode, lo, hi, k0, knows,
                    zs, us):  # pragma: no cover - compiled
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

    def __init__(self, law: TeamLaw, plant: DiscretePlant, bounds: InputBounds,
                 batched_min_n: int = BATCHED_MIN_N) -> None:
        self.law, self.plant, self.bounds = law, plant, bounds
        self.n = law.n
        self.batched = law.n >= batched_min_n
        """Modal axes predict in runs (module docstring); False: tick by tick (the reference)."""
        self.axes: dict[Axis, _Axis] = {a: self._build(a) for a in AXES}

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
        return _Axis(np.ascontiguousarray(ad), np.ascontiguousarray(bd), np.ascontiguousarray(T),
                     np.ascontiguousarray(T_inv), mode, self.bounds.lower[:, i].copy(), self.bounds.upper[:, i].copy())

    def predict_axis(self, axis: Axis, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """States (n+1, N k) and protected inputs (n, N) of one axis from tick k0."""
        zs, us = self.predict_blocks(axis, k0, x0, n, knows)
        return self.law.laws[axis].basis.from_blocks(zs), us

    def predict_blocks(self, axis: Axis, k0: int, x0: FloatArray, n: int,
                       knows: bool) -> tuple[FloatArray, FloatArray]:
        """Block states (n+1, b, kb) and protected inputs (n, N) of one axis from tick k0."""
        ax = self.axes[axis]
        L = self.law.laws[axis]
        zs = np.empty((n + 1,) + L.basis.shape[:2])
        zs[0] = L.basis.to_blocks(np.asarray(x0, dtype=float))
        us = np.empty((n, self.n))
        if ax.mode == _MODAL and self.batched:
            self._predict_runs(ax, L, int(k0), n, bool(knows), zs, us)
        else:
            _predict_kernel(ax.ad, ax.bd, L.G_steady, L.G_tail, L.k_steady, L.g, ax.T, ax.T_inv, ax.mode,
                            ax.lo, ax.hi, int(k0), bool(knows), zs, us)
        return zs, us

    @staticmethod
    def _predict_runs(ax: _Axis, L, k0: int, n: int, knows: bool, zs: FloatArray, us: FloatArray) -> None:
        """The modal prediction in runs (module docstring): fills zs (n+1, b, kb) and us (n, N)."""
        ws = np.empty((n, zs.shape[1]))
        none = np.empty(0)
        # A first run of 8 ticks (where a measured start clips, if anywhere), then the rest at
        # once (one large product is cheaper than several small ones); once a clip has cut a
        # long run, runs of 8, 16, 32, ... (a wasted run costs at most what came before it).
        j, run, rest_at_once = 0, 8, True
        while j < n:
            j1 = n if not knows else min(n, j + run)
            _modal_run(ax.ad, ax.bd, L.G_steady, L.G_tail, L.k_steady, L.g, k0, j, j1, none, zs, ws)
            U = ws[j:j1] @ ax.T.T  # (j1 - j, N): the drones' inputs of the run
            np.clip(U, ax.lo, ax.hi, out=us[j:j1])
            if not knows:
                break
            out = np.flatnonzero(np.any(us[j:j1] != U, axis=1))
            if out.size == 0:
                j, run = j1, (n if rest_at_once else 2 * run)
                continue
            jc = j + int(out[0])  # the first clipped tick: step it with the clipped inputs, in modes
            _modal_run(ax.ad, ax.bd, L.G_steady, L.G_tail, L.k_steady, L.g, k0, jc, jc + 1,
                       ax.T_inv @ us[jc], zs, ws)
            rest_at_once &= j1 - j <= 8
            j, run = jc + 1, 8  # one product reads T once: 8 rows cost about what 1 does

    def predict(self, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[Callable[[], FloatArray], FloatArray]:
        """Protected inputs (n, N, 4) from x0 (N, 10) at tick k0, and a function that gives
        the team states (n+1, N, 10) (mapped from the modes when called: O(n N^2) for a
        modal team, which the commands do not need)."""
        us = np.empty((n, self.n, 4))

        def one(axis: Axis) -> FloatArray:
            zs, us[:, :, AXIS_INPUT[axis]] = self.predict_blocks(axis, k0, x0[:, list(AXIS_STATES[axis])].reshape(-1),
                                                                  n, knows)
            return zs

        if self.batched:  # O(n N^2) per axis: the axes on the planner's two threads
            from .games import _axis_pool

            blocks = dict(zip(AXES, _axis_pool(2).map(one, AXES), strict=True))
        else:
            blocks = {axis: one(axis) for axis in AXES}

        def states() -> FloatArray:
            xs = np.empty((n + 1, self.n, 10))
            for axis, zs in blocks.items():
                idx = list(AXIS_STATES[axis])
                xs[:, :, idx] = self.law.laws[axis].basis.from_blocks(zs).reshape(n + 1, self.n, len(idx))
            return xs

        return states, us
