"""The affine feedback laws the games produce, stored in decoupled coordinates.

One axis' law is u_k = -(K_k x_k + k_k) on the command grid. It is stored per block of a
:class:`gcs.modal.Basis` -- w_k = -(G_k z_k + g_k) with z = basis.to_blocks(x) and
u = basis.inputs_from_blocks(w) -- and with each block's gain held at its steady-state
value before that block's own terminal transient (the ticks k < settle[j]): only the
transient gains are stored, block after block, so memory is O(K N + sum_j n_tail_j k) for
a modal basis instead of O(K N^2 k) for dense gains per tick (N = 1000 modes of a 41 s
mission at 50 Hz: the transients are about a third of the ticks).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt

from .errors import ShapeError
from .modal import Basis, DenseBasis
from .model import AXES, AXIS_INPUT, N_INPUTS, Axis, axis_slice
from .types import FloatArray


@dataclass(frozen=True, eq=False)
class AffineLaw:
    """One axis' law u_k = -(K_k x_k + k_k), k = 0..n_ticks-1, in block coordinates.

    Block j's gain at tick k is ``G_steady[j]`` for k < ``settle[j]`` and
    ``G_tail[start[j] + k - settle[j]]`` from there to the end of the grid."""

    basis: Basis
    """How the axis splits into blocks."""
    G_steady: FloatArray
    """Block gains held before each block's transient, (b, pb, kb)."""
    G_tail: FloatArray
    """The blocks' transient gains, block after block, each in tick order: block j's ticks
    settle[j]..n_ticks-1 at rows start[j].., (sum_j (n_ticks - settle[j]), pb, kb)."""
    g: FloatArray
    """Block feed-forward per tick, (n_ticks, b, pb)."""
    settle: npt.NDArray[np.int64]
    """First tick of each block's terminal transient, (b,)."""
    start: npt.NDArray[np.int64] = field(init=False, repr=False)
    """Row of each block's first transient gain in :attr:`G_tail`, (b,)."""

    def __post_init__(self) -> None:
        for name in ("G_steady", "G_tail", "g"):  # C order for the compiled predictor
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=float))
        object.__setattr__(self, "settle", np.ascontiguousarray(self.settle, dtype=np.int64))
        b, kb, pb = self.basis.shape
        if self.g.ndim != 3 or self.g.shape[1:] != (b, pb):
            raise ShapeError(f"feed-forward must be (n_ticks, {b}, {pb}), got {self.g.shape}")
        n_ticks = self.g.shape[0]
        if self.settle.shape != (b,) or np.any(self.settle < 0) or np.any(self.settle > n_ticks):
            raise ShapeError(f"settle must be ({b},) ticks in 0..{n_ticks}, got {self.settle}")
        lengths = n_ticks - self.settle
        if self.G_steady.shape != (b, pb, kb) or self.G_tail.shape != (int(lengths.sum()), pb, kb):
            raise ShapeError(
                f"gains must be {(b, pb, kb)} held and {(int(lengths.sum()), pb, kb)} transient, "
                f"got {self.G_steady.shape}, {self.G_tail.shape}"
            )
        start = np.zeros(b, dtype=np.int64)
        np.cumsum(lengths[:-1], out=start[1:])
        object.__setattr__(self, "start", start)

    @classmethod
    def dense(cls, K: FloatArray, k: FloatArray) -> AffineLaw:
        """A law from dense gains K (T, p, m) and feed-forward k (T, p), one block."""
        _, p, m = K.shape
        basis = DenseBasis(m, p)
        return cls(basis, K[0][None].copy(), K, k[:, None], np.zeros(1, dtype=np.int64))

    @property
    def n_ticks(self) -> int:
        """Number of grid steps covered."""
        return self.g.shape[0]

    @property
    def k_steady(self) -> int:
        """First tick at which some block is in its terminal transient; every earlier tick
        uses G_steady."""
        return int(self.settle.min())

    def block_gain(self, k: int) -> FloatArray:
        """Block gains (b, pb, kb) at tick k (clamped to the grid)."""
        return self.block_gains(min(max(k, 0), self.n_ticks - 1), 1)[0]

    def block_gains(self, k0: int, n: int) -> FloatArray:
        """Block gains of ticks k0..k0+n-1 inside the grid, (n, b, pb, kb)."""
        return self.block_gains_at(np.arange(k0, k0 + n))

    def block_gains_at(self, ks: npt.NDArray[np.int64]) -> FloatArray:
        """Block gains of the ticks ``ks`` (n,), each inside the grid, (n, b, pb, kb)."""
        kc = np.asarray(ks, dtype=np.int64)[:, None]
        out = np.broadcast_to(self.G_steady, (kc.shape[0],) + self.G_steady.shape).copy()
        tail = kc >= self.settle[None, :]
        out[tail] = self.G_tail[(self.start[None, :] + kc - self.settle[None, :])[tail]]
        return out

    def apply(self, k: int, x: FloatArray) -> FloatArray:
        """Unclipped inputs (N,) at tick k for the axis state x (N k,)."""
        kk = min(max(k, 0), self.n_ticks - 1)
        z = self.basis.to_blocks(x)
        w = -(np.einsum("bpk,bk->bp", self.block_gain(kk), z) + self.g[kk])
        return self.basis.inputs_from_blocks(w)

    @cached_property
    def K(self) -> FloatArray:
        """Dense gains of every tick, (n_ticks, N, N k): an inspection and test view, O(K N^2 k) memory."""
        return self.basis.dense_gain(self.block_gains(0, self.n_ticks))

    @cached_property
    def k(self) -> FloatArray:
        """Dense feed-forward of every tick, (n_ticks, N)."""
        return self.basis.inputs_from_blocks(self.g)


@dataclass(frozen=True)
class TeamLaw:
    """The team's affine feedback law on the command grid, one :class:`AffineLaw` per axis.

    u_k = -(K_k x_k + k_k) per axis, where x_k is that axis' states of all drones
    stacked drone-major. Ticks past the horizon reuse the last tick's law.
    """

    n: int
    """Number of drones."""
    h: float
    """Command period in s."""
    laws: dict[Axis, AffineLaw]
    """Per-axis laws."""

    @property
    def n_ticks(self) -> int:
        """Number of command ticks the law covers."""
        return next(iter(self.laws.values())).n_ticks

    def inputs(self, k: int, x: FloatArray) -> FloatArray:
        """Unclipped inputs (N, 4) at tick k for the team state x (N, 10)."""
        flat = x.reshape(-1)
        u = np.empty((self.n, N_INPUTS))
        for axis in AXES:
            u[:, AXIS_INPUT[axis]] = self.laws[axis].apply(k, flat[axis_slice(axis, self.n)])
        return u
