"""The flight's per-tick record: what was measured and commanded at every mission tick
(written to flight.npz by :mod:`gcs.station.summary`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import metrics
from ..strategy import Plan


@dataclass
class FlightRecord:
    """Per command tick: the measured team state, the commands, which vehicles were lost."""

    t: np.ndarray
    """Tick times from the hand-over, s, (K+1,)."""
    x: np.ndarray
    """Measured states (K+1, N, 10), mission frame (ENU, m, m/s, rad); NaN before the tick was flown."""
    u: np.ndarray
    """Commands (K, N, 4)."""
    lost: np.ndarray
    """(K, N) bool."""
    ref: np.ndarray
    """Desired states (K+1, N, 10)."""
    last: int = -1
    """Last tick stored."""

    @classmethod
    def empty(cls, plan: Plan, n: int) -> FlightRecord:
        """A record of ``plan``'s ticks for ``n`` vehicles, nothing flown yet."""
        K = plan.n_ticks
        return cls(
            plan.t, np.full((K + 1, n, 10), np.nan), np.full((K, n, 4), np.nan), np.zeros((K, n), bool), plan.ref
        )

    def store(self, k: int, x: np.ndarray, u: np.ndarray, lost: list[bool]) -> None:
        """Keep tick k."""
        self.x[k] = x
        self.u[k] = u
        self.lost[k] = lost
        self.last = max(self.last, k)

    def flown(self) -> np.ndarray:
        """Indices of the ticks that were flown."""
        return np.nonzero(np.all(np.isfinite(self.x[:, :, 0]), axis=1))[0]

    def tatd_so_far(self, k: int, t_start: float = 5.0) -> float | None:
        """Team 3-D TATD over the flown ticks up to k, m, or None before ``t_start`` (s)."""
        idx = self.flown()
        idx = idx[idx <= k]
        if idx.size == 0 or self.t[idx[-1]] < t_start:
            return None
        return metrics.tatd(self.x[idx], self.ref[idx], self.t[idx], t_start)
