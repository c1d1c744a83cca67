"""References on the time grid, in the smallest exact form the solvers can use.

A formation flies a common path with fixed offsets, so its reference over K+1 ticks is
not (K+1) N numbers per state but (K+1) + N of them:

* :class:`FormationReference` -- r_i(t_k) = c(t_k) + o_i for drone i: the central
  path's states c (K+1, s) and the drones' constant offsets o (N, s), in the state
  order of :mod:`gcs.model` (ENU m, m/s, rad, rad/s);
* :class:`BlockReference` -- the same in the coordinates of a
  :class:`gcs.modal.Basis`: r_j(t_k) = a_j q_{w_j}(t_k) + d_j for block j. A mode of
  the decoupled team sees a_j = (T^-1 1)_j times the central path plus
  d_j = (T^-1 O)_j, so the kernels read one shared series instead of N copies.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .errors import ShapeError
from .types import FloatArray


@dataclass(frozen=True, eq=False)
class FormationReference:
    """Drone i's reference r_i(t_k) = ``common[k] + offsets[i]`` over K+1 ticks."""

    common: FloatArray
    """(K+1, s): the states of the central path at the grid times."""
    offsets: FloatArray
    """(N, s): each drone's constant offset from the central path's states."""

    def __post_init__(self) -> None:
        c, o = self.common, self.offsets
        if c.ndim != 2 or o.ndim != 2 or c.shape[1] != o.shape[1] or c.shape[0] < 1:
            raise ShapeError(
                f"formation reference needs common (K+1, s) and offsets (N, s), got {c.shape} and {o.shape}"
            )

    @property
    def shape(self) -> tuple[int, int, int]:
        """(K+1, N, s), the shape of :meth:`dense`."""
        return self.common.shape[0], self.offsets.shape[0], self.common.shape[1]

    def dense(self) -> FloatArray:
        """(K+1, N, s): every drone's reference at every tick."""
        return self.common[:, None, :] + self.offsets[None, :, :]

    def states(self, idx: npt.ArrayLike) -> FormationReference:
        """The reference of the states ``idx`` only (one axis)."""
        i = np.asarray(idx)
        return FormationReference(np.ascontiguousarray(self.common[:, i]), np.ascontiguousarray(self.offsets[:, i]))


@dataclass(frozen=True, eq=False)
class BlockReference:
    """Block j's reference r_j(t_k) = ``scale[j] * series[which[j], k] + offset[j]``."""

    series: FloatArray
    """(n_series, K+1, kb), C-contiguous: the distinct time series."""
    scale: FloatArray
    """(b,)"""
    offset: FloatArray
    """(b, kb)"""
    which: npt.NDArray[np.int64]
    """(b,): the series block j follows."""

    def __post_init__(self) -> None:
        s, b = self.series, self.scale.shape[0]
        if (
            s.ndim != 3
            or s.shape[1] < 2
            or self.scale.ndim != 1
            or self.offset.shape != (b, s.shape[2])
            or self.which.shape != (b,)
        ):
            raise ShapeError(
                f"block reference: series (n, K+1 >= 2, kb), scale (b,), offset (b, kb), which (b,); "
                f"got {s.shape}, {self.scale.shape}, {self.offset.shape}, {self.which.shape}"
            )
        if b and not (0 <= int(self.which.min()) and int(self.which.max()) < s.shape[0]):
            raise ShapeError(f"block reference: which must index the {s.shape[0]} series")

    @classmethod
    def of(cls, ref: BlockReference | npt.ArrayLike) -> BlockReference:
        """A block reference, or one built from a plain (K+1, b, kb) array (one series per block)."""
        if isinstance(ref, BlockReference):
            return ref
        r = np.asarray(ref, dtype=float)
        if r.ndim != 3:
            raise ShapeError(f"block reference must be (K+1, b, kb), got {r.shape}")
        b, kb = r.shape[1:]
        return cls(
            np.ascontiguousarray(np.swapaxes(r, 0, 1)), np.ones(b), np.zeros((b, kb)), np.arange(b, dtype=np.int64)
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        """(K+1, b, kb), the shape of :meth:`dense`."""
        return self.series.shape[1], self.scale.shape[0], self.series.shape[2]

    def at(self, k: int) -> FloatArray:
        """(b, kb): every block's reference at tick ``k``."""
        return self.scale[:, None] * self.series[self.which, k] + self.offset

    def dense(self) -> FloatArray:
        """(K+1, b, kb)."""
        return np.swapaxes(self.scale[:, None, None] * self.series[self.which] + self.offset[:, None, :], 0, 1)
