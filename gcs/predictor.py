"""Fast, exact open-loop prediction of the team under the plan's law.

Between ticks the predicted team evolves as x_{k+1} = Phi_k x_k + c_k per axis,
with Phi_k = Ad - Bd K_k and c_k = -Bd k_k, as long as the protection does not clip.
The command grid is cut into blocks of B ticks; for every tick the transition from
its block's start, T_k, and the affine response w_k are precomputed once per plan,
so a block's states are one batched product x_k = T_k x_s + w_k instead of B
Python steps. A block in which some input would leave its bounds is re-stepped
tick by tick with the clipping (only when the predictor knows the protection; an
unaware predictor never clips its own states). The result equals tick-by-tick
stepping to round-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .games import TeamLaw
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis
from .plant import DiscretePlant
from .protection import InputBounds
from .types import FloatArray

BLOCK = 32
"""Ticks per block."""

MAX_AXIS_STATES = 120
"""Axes larger than this (N > 40 drones) are not precomputed: memory grows as K m^2."""


@dataclass(frozen=True)
class _AxisBlocks:
    T: FloatArray  # (K, m, m): transition from the block start to tick k
    w: FloatArray  # (K, m): affine response from the block start to tick k
    T_end: FloatArray  # (nb, m, m): to the next block's start
    w_end: FloatArray  # (nb, m)


class BlockPredictor:
    """Precomputed block transitions of one plan (see the module docstring)."""

    def __init__(self, law: TeamLaw, plant: DiscretePlant, bounds: InputBounds, block: int = BLOCK) -> None:
        self.law, self.plant, self.bounds, self.B = law, plant, bounds, block
        self.n = law.n
        self.K = law.n_ticks
        self.axes: dict[Axis, _AxisBlocks] = {a: self._build(a) for a in AXES}

    @staticmethod
    def suitable(law: TeamLaw) -> bool:
        """Whether the team is small enough for the precomputation."""
        return all(law.laws[a].K.shape[2] <= MAX_AXIS_STATES for a in AXES)

    def _build(self, axis: Axis) -> _AxisBlocks:
        Ad, Bd = self.plant.Ad[axis], self.plant.Bd[axis]
        L = self.law.laws[axis]
        K, m = self.K, Ad.shape[0]
        B = self.B
        nb = -(-K // B)
        pad = nb * B - K
        Phi = Ad[None] - np.einsum("mp,kpn->kmn", Bd, L.K)
        c = -(L.k @ Bd.T)
        if pad:
            Phi = np.concatenate([Phi, np.repeat(np.eye(m)[None], pad, 0)])
            c = np.concatenate([c, np.zeros((pad, m))])
        Phi = Phi.reshape(nb, B, m, m)
        c = c.reshape(nb, B, m)
        T = np.empty((nb, B + 1, m, m))
        w = np.empty((nb, B + 1, m))
        T[:, 0] = np.eye(m)
        w[:, 0] = 0.0
        for j in range(B):
            T[:, j + 1] = Phi[:, j] @ T[:, j]
            w[:, j + 1] = np.einsum("bmn,bn->bm", Phi[:, j], w[:, j]) + c[:, j]
        return _AxisBlocks(
            T=T[:, :B].reshape(nb * B, m, m)[:K], w=w[:, :B].reshape(nb * B, m)[:K],
            T_end=T[:, B], w_end=w[:, B],
        )

    def _step_axis(self, axis: Axis, k: int, x: FloatArray, knows: bool) -> tuple[FloatArray, FloatArray]:
        L = self.law.laws[axis]
        i = AXIS_INPUT[axis]
        raw = -(L.K[k] @ x + L.k[k])
        u = self.bounds.clip_axis(raw, i)
        nxt = self.plant.Ad[axis] @ x + self.plant.Bd[axis] @ (u if knows else raw)
        return nxt, u

    def predict_axis(self, axis: Axis, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """States (n+1, m) and protected inputs (n, N) of one axis from tick k0."""
        ab = self.axes[axis]
        L = self.law.laws[axis]
        i = AXIS_INPUT[axis]
        lo, hi = self.bounds.lower[:, i], self.bounds.upper[:, i]
        m = x0.shape[0]
        xs = np.empty((n + 1, m))
        us = np.empty((n, self.n))
        xs[0] = x0
        k, j = k0, 0
        end = k0 + n
        while k < end:
            if k >= self.K:  # past the horizon: the last tick's law, stepped
                xs[j + 1], us[j] = self._step_axis(axis, self.K - 1, xs[j], knows)
                k, j = k + 1, j + 1
                continue
            s = (k // self.B) * self.B
            if k != s:  # finish a partial block tick by tick
                stop = min(s + self.B, end, self.K)
                while k < stop:
                    xs[j + 1], us[j] = self._step_axis(axis, k, xs[j], knows)
                    k, j = k + 1, j + 1
                continue
            b = k // self.B
            nblk = min(self.B, self.K - k, end - k)
            X = ab.T[k:k + nblk] @ xs[j] + ab.w[k:k + nblk]
            U = -(np.einsum("kpm,km->kp", L.K[k:k + nblk], X) + L.k[k:k + nblk])
            if knows and (np.any(U < lo) or np.any(U > hi)):
                for _ in range(nblk):
                    xs[j + 1], us[j] = self._step_axis(axis, k, xs[j], knows)
                    k, j = k + 1, j + 1
                continue
            xs[j:j + nblk] = X
            us[j:j + nblk] = np.clip(U, lo, hi)
            nxt = k + nblk
            if nblk == self.B:
                xs[j + nblk] = ab.T_end[b] @ xs[j] + ab.w_end[b]
            elif nxt < self.K:  # still inside this block
                xs[j + nblk] = ab.T[nxt] @ xs[j] + ab.w[nxt]
            else:  # the horizon ends inside this block; U[-1] is within bounds or unclipped by design
                xs[j + nblk] = self.plant.Ad[axis] @ X[-1] + self.plant.Bd[axis] @ U[-1]
            k, j = nxt, j + nblk
        return xs, us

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
