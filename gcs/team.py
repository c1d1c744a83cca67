"""The team of docs/method.md §3: graph, incidence matrix, per-drone weights and the team game's
weight matrices.

Drones are numbered 0..N-1 inside the code (1..N in mission files and reports).
The state weights have Kronecker structure: drone i's Q_i = L_i ⊗ I_n with the
N x N matrix

    L_i = D W_i D^T  (+ q e_l e_l^T if i is the leader l),

D the N x E oriented incidence matrix and W_i = diag(w_{i,e}). The cooperative
(Pareto) weight is Qbar = sum_i alpha_i Q_i = Lbar ⊗ I_n.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import PlanError
from .types import Matrix, Vector


@dataclass(frozen=True)
class Team:
    """Parameters of the team game. Arrays are read-only after construction."""

    alpha: Vector
    """Pareto weights alpha_i, shape (N,), each in [0, 1], summing to 1."""
    R: Matrix
    """Control weights, shape (N, 4): the diagonal of R_i per input (theta_d, phi_d, dF_d, r_d)."""
    edges: tuple[tuple[int, int], ...]
    """Undirected edges (a, b), 0-based drone indices."""
    weights: Matrix
    """w_{i,e}: shape (N, E); drone i's weight on edge e."""
    leader: int = 0
    """0-based index of the leader."""
    q: float = 5.0
    """Leader's absolute-tracking weight (on every state of its own block)."""
    leader_tracks_formation: bool = True
    """If False the leader's own Q_i keeps only the tracking term (it gives up the formation)."""
    offsets: Matrix = field(default_factory=lambda: np.zeros((0, 3)))
    """Formation offsets from the central path, ENU metres, shape (N, 3)."""

    def __post_init__(self) -> None:
        n = len(self.alpha)
        if self.R.shape != (n, 4):
            raise PlanError(f"R must have shape ({n}, 4), got {self.R.shape}")
        if self.weights.shape != (n, len(self.edges)):
            raise PlanError(f"weights must have shape ({n}, {len(self.edges)}), got {self.weights.shape}")
        if not 0 <= self.leader < n:
            raise PlanError(f"leader must be in 1..{n}, got {self.leader + 1}")
        if np.any(self.R <= 0):
            raise PlanError("every R entry must be > 0 (R_i positive definite)")
        for a, b in self.edges:
            if not (0 <= a < n and 0 <= b < n) or a == b:
                raise PlanError(f"edge ({a + 1}, {b + 1}) must join two different drones in 1..{n}")

    @property
    def n(self) -> int:
        """Number of drones N."""
        return len(self.alpha)

    def incidence(self) -> Matrix:
        """Oriented incidence matrix D, shape (N, E): column e = (a, b) has +1 at a, -1 at b."""
        D = np.zeros((self.n, len(self.edges)))
        for e, (a, b) in enumerate(self.edges):
            D[a, e] = 1.0
            D[b, e] = -1.0
        return D

    def player_laplacian(self, i: int) -> Matrix:
        """L_i (N x N) with Q_i = L_i ⊗ I_n: drone i's edge weights plus the leader term."""
        D = self.incidence()
        if i == self.leader and not self.leader_tracks_formation:
            L = np.zeros((self.n, self.n))
        else:
            L = D @ np.diag(self.weights[i]) @ D.T
        if i == self.leader:
            L[i, i] += self.q
        return L

    def team_laplacian(self) -> Matrix:
        """Lbar = sum_i alpha_i L_i (N x N), so Qbar = Lbar ⊗ I_n.

        Assembled from the edges in O(N^2 + E): edge e carries c_e = sum_i alpha_i w_{i,e}
        (the leader's weights left out when it does not track the formation), plus
        alpha_leader q on the leader's diagonal.
        """
        alpha = self.alpha.copy()
        if not self.leader_tracks_formation:
            alpha[self.leader] = 0.0
        c = alpha @ self.weights  # (E,)
        L = np.zeros((self.n, self.n))
        if self.edges:
            a, b = np.array(self.edges).T
            np.add.at(L, (a, a), c)
            np.add.at(L, (b, b), c)
            np.add.at(L, (a, b), -c)
            np.add.at(L, (b, a), -c)
        L[self.leader, self.leader] += self.alpha[self.leader] * self.q
        return L

    def player_state_weight(self, i: int, n_states: int) -> Matrix:
        """Q_i = L_i ⊗ I_n for a per-drone state of size n_states (dense form)."""
        return np.asarray(np.kron(self.player_laplacian(i), np.eye(n_states)), dtype=float)

    def components_without_leader(self) -> list[list[int]]:
        """Connected components of the graph that do not contain the leader (0-based).

        A non-empty result means those drones have no absolute reference: the game is
        not stabilizable on those relative states' common mode.
        """
        parent = list(range(self.n))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for e, (a, b) in enumerate(self.edges):
            if np.any(self.weights[:, e] > 0):
                parent[find(a)] = find(b)
        groups: dict[int, list[int]] = {}
        for i in range(self.n):
            groups.setdefault(find(i), []).append(i)
        return [g for g in groups.values() if self.leader not in g]
