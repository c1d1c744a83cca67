"""Fast, exact open-loop prediction of the team under the plan's law.

Per axis, in the block coordinates of the law's basis (:mod:`gcs.modal`), the predicted
team evolves as z_{k+1} = Phi_k z_k + c_k with Phi_k = ad - bd G_k and c_k = -bd g_k, as
long as the protection does not clip. Two regions of the command grid:

* steady (k < k_steady, where the gain is held): Phi_k = Phi is constant, so from any
  start tick k0 the states are one batched product
  z_k = Phi^(k - k0) (z_k0 - y_k0) + y_k, with y a particular solution of the
  recurrence computed once per plan (one banded solve) and the powers of Phi
  precomputed for a chunk of ticks;
* terminal transient (k >= k_steady): cut into blocks of ``block`` ticks; for every
  tick the transition from its block's start and the affine response are precomputed,
  so a block's states are one batched product as well.

Where an input would leave its bounds (and the predictor knows the protection) the
prediction steps tick by tick with the clipping until the law's input is inside the
bounds again, then resumes the batched products from that state. An unaware predictor
never clips its own states. The result equals tick-by-tick stepping to round-off.
Memory is O(K b kb + (n_tail + chunk) b kb^2) per axis: no dense (N k)^2 matrix per tick
for a modal basis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .law import AffineLaw, TeamLaw
from .modal import DenseBasis
from .model import AXES, AXIS_INPUT, AXIS_STATES, Axis
from .plant import DiscretePlant
from .protection import InputBounds
from .recurrences import affine_forward
from .types import FloatArray

BLOCK = 32
"""Ticks per block in the terminal transient."""

CHUNK = 256
"""Ticks per batched product in the steady region (powers of Phi kept: CHUNK + 1)."""

MAX_AXIS_STATES = 120
"""A dense (undecoupled) axis larger than this is not precomputed: memory grows as K m^2."""


@dataclass(frozen=True, eq=False)
class _Axis:
    law: AffineLaw
    ad: FloatArray  # (b, kb, kb) block plant
    bd: FloatArray  # (b, kb, pb)
    c: FloatArray  # (K, b, kb) affine input -bd g_k
    Phi: FloatArray  # (b, kb, kb) steady closed loop
    powers: FloatArray  # (CHUNK + 1, b, kb, kb): Phi^j
    y: FloatArray  # (k_steady + 1, b, kb): a particular solution over the steady region
    T: FloatArray  # (n_tail, b, kb, kb): transition from the tick's block start (transient)
    w: FloatArray  # (n_tail, b, kb)
    T_end: FloatArray  # (n_blocks, b, kb, kb): to the next block start
    w_end: FloatArray  # (n_blocks, b, kb)
    lo: FloatArray  # (N,) input bounds of this axis
    hi: FloatArray


class BlockPredictor:
    """Precomputed transitions of one plan (see the module docstring)."""

    def __init__(self, law: TeamLaw, plant: DiscretePlant, bounds: InputBounds,
                 block: int = BLOCK, chunk: int = CHUNK) -> None:
        self.law, self.plant, self.bounds, self.B, self.chunk = law, plant, bounds, block, chunk
        self.n = law.n
        self.K = law.n_ticks
        self.axes: dict[Axis, _Axis] = {a: self._build(a) for a in AXES}

    @staticmethod
    def suitable(law: TeamLaw) -> bool:
        """Whether the precomputation fits: every dense (undecoupled) axis is small enough."""
        return all(not isinstance(law.laws[a].basis, DenseBasis) or law.laws[a].basis.shape[1] <= MAX_AXIS_STATES
                   for a in AXES)

    def _build(self, axis: Axis) -> _Axis:
        L = self.law.laws[axis]
        ad, bd = L.basis.block_plant(self.plant.ad[axis], self.plant.bd[axis])
        b, kb, _ = L.basis.shape
        c = -np.einsum("bkp,tbp->tbk", bd, L.g)
        Phi = ad - bd @ L.G_steady
        powers = np.empty((self.chunk + 1, b, kb, kb))
        powers[0] = np.eye(kb)
        for j in range(self.chunk):
            powers[j + 1] = Phi @ powers[j]
        ks = L.k_steady
        y = affine_forward(Phi, c[:ks], np.zeros((b, kb)))
        # terminal transient: blocks aligned at k_steady
        n_tail = self.K - ks
        nb = -(-n_tail // self.B)
        pad = nb * self.B - n_tail
        Ph = ad[None] - bd[None] @ L.G_tail
        ct = c[ks:]
        if pad:
            Ph = np.concatenate([Ph, np.broadcast_to(np.eye(kb), (pad, b, kb, kb))])
            ct = np.concatenate([ct, np.zeros((pad, b, kb))])
        Ph = Ph.reshape(nb, self.B, b, kb, kb)
        ct = ct.reshape(nb, self.B, b, kb)
        T = np.empty((nb, self.B + 1, b, kb, kb))
        w = np.empty((nb, self.B + 1, b, kb))
        T[:, 0] = np.eye(kb)
        w[:, 0] = 0.0
        for j in range(self.B):
            T[:, j + 1] = Ph[:, j] @ T[:, j]
            w[:, j + 1] = np.einsum("nbij,nbj->nbi", Ph[:, j], w[:, j]) + ct[:, j]
        i = AXIS_INPUT[axis]
        return _Axis(
            law=L, ad=ad, bd=bd, c=c, Phi=Phi, powers=powers, y=y,
            T=T[:, :self.B].reshape(nb * self.B, b, kb, kb)[:n_tail],
            w=w[:, :self.B].reshape(nb * self.B, b, kb)[:n_tail],
            T_end=T[:, self.B], w_end=w[:, self.B],
            lo=self.bounds.lower[:, i], hi=self.bounds.upper[:, i],
        )

    def _step(self, ax: _Axis, k: int, z: FloatArray, knows: bool) -> tuple[FloatArray, FloatArray, bool]:
        """One tick with the clipping: (next block state, protected input (N,), whether it clipped)."""
        L = ax.law
        raw = L.basis.inputs_from_blocks(-(np.einsum("bpk,bk->bp", L.block_gain(k), z) + L.g[min(k, self.K - 1)]))
        u = np.clip(raw, ax.lo, ax.hi)
        clipped = bool(np.any(u != raw))
        w = L.basis.inputs_to_blocks(u if knows else raw)
        return np.einsum("bij,bj->bi", ax.ad, z) + np.einsum("bip,bp->bi", ax.bd, w), u, clipped

    def _batch(self, ax: _Axis, k: int, z: FloatArray, n: int) -> tuple[FloatArray, FloatArray] | None:
        """Unclipped block states at ticks k..k+n (n+1, b, kb) and inputs (n, N), or None if
        no batched product applies at k."""
        L = ax.law
        if k < L.k_steady:
            n = min(n, self.chunk, L.k_steady - k)
            Z = np.empty((n + 1,) + z.shape)
            Z[0] = z
            Z[1:] = ax.y[k + 1:k + n + 1] + np.einsum("jbik,bk->jbi", ax.powers[1:n + 1], z - ax.y[k])
            G = np.broadcast_to(L.G_steady, (n,) + L.G_steady.shape)
        else:
            r = k - L.k_steady
            if r % self.B:
                return None
            n = min(n, self.B, self.K - k)
            Z = np.empty((n + 1,) + z.shape)
            Z[:n] = np.einsum("jbik,bk->jbi", ax.T[r:r + n], z) + ax.w[r:r + n]
            if n == self.B:
                Z[n] = np.einsum("bik,bk->bi", ax.T_end[r // self.B], z) + ax.w_end[r // self.B]
            elif k + n < self.K:
                Z[n] = np.einsum("bik,bk->bi", ax.T[r + n], z) + ax.w[r + n]
            else:  # the horizon ends inside this block: step its last tick
                wl = -(np.einsum("bpk,bk->bp", L.G_tail[r + n - 1], Z[n - 1]) + L.g[k + n - 1])
                Z[n] = np.einsum("bij,bj->bi", ax.ad, Z[n - 1]) + np.einsum("bip,bp->bi", ax.bd, wl)
            G = L.G_tail[r:r + n]
        W = -(np.einsum("jbpk,jbk->jbp", G, Z[:n]) + L.g[k:k + n])
        return Z, L.basis.inputs_from_blocks(W)

    def predict_axis(self, axis: Axis, k0: int, x0: FloatArray, n: int, knows: bool) -> tuple[FloatArray, FloatArray]:
        """States (n+1, N k) and protected inputs (n, N) of one axis from tick k0."""
        ax = self.axes[axis]
        basis = ax.law.basis
        z = basis.to_blocks(x0)
        zs = np.empty((n + 1,) + z.shape)
        us = np.empty((n, self.n))
        zs[0] = z
        k, j = k0, 0
        stepping = False  # inside a clipping episode
        while j < n:
            got = None if (stepping or k >= self.K) else self._batch(ax, k, zs[j], n - j)
            if got is None:
                zs[j + 1], us[j], clipped = self._step(ax, k, zs[j], knows)
                stepping = knows and clipped
                k, j = k + 1, j + 1
                continue
            Z, U = got
            m = len(U)
            if knows:
                bad = np.flatnonzero(np.any((U < ax.lo) | (U > ax.hi), axis=1))
                if bad.size:
                    m = int(bad[0])
                    stepping = True
            zs[j + 1:j + m + 1] = Z[1:m + 1]
            us[j:j + m] = np.clip(U[:m], ax.lo, ax.hi)
            k, j = k + m, j + m
        return basis.from_blocks(zs), us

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
