"""Fast, exact open-loop prediction of the team under the plan's law.

Per axis, in the block coordinates of the law's basis (:mod:`gcs.modal`), the
prediction steps z_{k+1} = ad z_k + bd w_k with w_k = -(G_k z_k + g_k), maps the block
inputs to the drones' inputs (u = T w for a modal basis), clips them with the
protection and, where a drone's input was clipped and the predictor knows the
protection, steps with the clipped inputs (w = T^-1 u). This is the textbook tick-by-tick
prediction (``gcs.strategy.predict`` without a predictor is the reference it is tested
against), compiled with numba: no per-tick Python, and nothing precomputed per plan but
the block plant, so memory is O(n N) for the prediction itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .law import TeamLaw
from .modal import DenseBasis, ModalBasis
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis
from .plant import DiscretePlant
from .protection import InputBounds
from .types import FloatArray

_DENSE, _MODAL, _PER_DRONE = 0, 1, 2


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

    def __init__(self, law: TeamLaw, plant: DiscretePlant, bounds: InputBounds) -> None:
        self.law, self.plant, self.bounds = law, plant, bounds
        self.n = law.n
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
        ax = self.axes[axis]
        L = self.law.laws[axis]
        zs = np.empty((n + 1,) + L.basis.shape[:2])
        zs[0] = L.basis.to_blocks(np.asarray(x0, dtype=float))
        us = np.empty((n, self.n))
        _predict_kernel(ax.ad, ax.bd, L.G_steady, L.G_tail, L.k_steady, L.g, ax.T, ax.T_inv, ax.mode,
                        ax.lo, ax.hi, int(k0), bool(knows), zs, us)
        return L.basis.from_blocks(zs), us

    def predict(self, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """Team states (n+1, N, 10) and protected inputs (n, N, 4) from x0 (N, 10) at tick k0."""
        xs = np.empty((n + 1, self.n, 10))
        us = np.empty((n, self.n, 4))
        for axis in AXES:
            idx = list(AXIS_STATES[axis])
            xa, ua = self.predict_axis(axis, k0, x0[:, idx].reshape(-1), n, knows)
            xs[:, :, idx] = xa.reshape(n + 1, self.n, len(idx))
            us[:, :, AXIS_INPUT[axis]] = ua
        return xs, us
