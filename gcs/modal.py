"""Coordinates in which one axis of the team splits into independent blocks.

One axis of the team has the state x (N k, drone-major: drone i's k states at
i k .. i k + k - 1) and the inputs u (N, one per drone). A :class:`Basis` maps them to
``b`` independent blocks of ``kb`` states and ``pb`` inputs each:

* :class:`DenseBasis` -- one block holding everything (b = 1, kb = N k, pb = N);
* :class:`ModalBasis` -- x = (T ⊗ I_k) z and u = T w: block j is mode j, with the k
  states z_j and one input w_j (b = N, kb = k, pb = 1). T = I is the per-drone split.

:func:`modal_basis` finds the T that decouples the cooperative game when every drone
has the same axis model (a, b): with per-drone input weights r_i = alpha_i R_i and the
team Laplacian Lbar (symmetric, positive definite when every component has the leader),
take D = diag(sqrt(r_i)) and the eigen-decomposition D^-1 Lbar D^-1 = U Lambda U^T;
then T = D^-1 U gives

    T^T Lbar T = Lambda,     T^T diag(r) T = I,     (T^-1 ⊗ I)(I ⊗ a)(T ⊗ I) = I ⊗ a,

so the state weight Lbar ⊗ I_k becomes diag(lambda_j) ⊗ I_k, the input weight becomes
I, and mode j is the k-state problem (a, b, lambda_j I_k, 1). It is an exact congruence
(no approximation), and works for any positive weights, equal or not.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .errors import ShapeError
from .model import block_diagonal
from .reference import BlockReference, FormationReference
from .types import FloatArray, Matrix


class Basis(ABC):
    """Maps one axis' team states and inputs to independent blocks and back."""

    @property
    @abstractmethod
    def shape(self) -> tuple[int, int, int]:
        """(b, kb, pb): number of blocks, states and inputs per block."""

    @abstractmethod
    def to_blocks(self, x: FloatArray) -> FloatArray:
        """States (..., N k) -> block states (..., b, kb)."""

    @abstractmethod
    def from_blocks(self, z: FloatArray) -> FloatArray:
        """Block states (..., b, kb) -> states (..., N k)."""

    def reference_blocks(self, ref: FloatArray | FormationReference) -> BlockReference:
        """A reference trajectory in block coordinates: (K+1, N k) drone-major states, or a
        formation (common (K+1, k), offsets (N, k)) that bases may keep compact."""
        x = ref.dense().reshape(ref.shape[0], -1) if isinstance(ref, FormationReference) else np.asarray(ref)
        return BlockReference.of(self.to_blocks(x))

    @abstractmethod
    def inputs_from_blocks(self, w: FloatArray) -> FloatArray:
        """Block inputs (..., b, pb) -> inputs (..., N)."""

    @abstractmethod
    def dense_gain(self, G: FloatArray) -> FloatArray:
        """Block gains (..., b, pb, kb) -> the team gain (..., N, N k) acting on x."""

    @abstractmethod
    def block_plant(self, ad: FloatArray, bd: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Per-drone (N, k, k), (N, k, 1) -> per-block (b, kb, kb), (b, kb, pb)."""


@dataclass(frozen=True)
class DenseBasis(Basis):
    """Everything as one block (any problem of m states and p inputs)."""

    m: int
    """States."""
    p: int
    """Inputs."""

    @property
    def shape(self) -> tuple[int, int, int]:
        return 1, self.m, self.p

    def to_blocks(self, x: FloatArray) -> FloatArray:
        return np.asarray(x)[..., None, :]

    def from_blocks(self, z: FloatArray) -> FloatArray:
        return z[..., 0, :]

    def inputs_from_blocks(self, w: FloatArray) -> FloatArray:
        return w[..., 0, :]

    def dense_gain(self, G: FloatArray) -> FloatArray:
        return G[..., 0, :, :]

    def block_plant(self, ad: FloatArray, bd: FloatArray) -> tuple[FloatArray, FloatArray]:
        A, B = block_diagonal(ad, bd)
        return A[None], B[None]


@dataclass(frozen=True, eq=False)
class ModalBasis(Basis):
    """x = (T ⊗ I_k) z, u = T w: N single-input blocks (modes) of k states."""

    T: Matrix
    """Mode shapes, (N, N): column j is mode j over the drones."""
    T_inv: Matrix
    """Inverse of T."""
    k: int
    identity: bool = False
    """T = I (the per-drone split): the maps are reshapes only."""

    @property
    def n(self) -> int:
        return self.T.shape[0]

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.n, self.k, 1

    def to_blocks(self, x: FloatArray) -> FloatArray:
        X = np.asarray(x).reshape(x.shape[:-1] + (self.n, self.k))
        return X if self.identity else np.matmul(self.T_inv, X)

    def reference_blocks(self, ref: FloatArray | FormationReference) -> BlockReference:
        """A formation stays compact, O(K k + N k) instead of O(K N k):
        T^-1 (1 c(t)^T + O) = (T^-1 1) c(t)^T + T^-1 O, one shared series."""
        if not isinstance(ref, FormationReference):
            X = np.asarray(ref).reshape(ref.shape[0], self.n, self.k)
            return BlockReference.of(X if self.identity else np.matmul(self.T_inv, X))
        if ref.offsets.shape != (self.n, self.k):
            raise ShapeError(f"formation offsets must be ({self.n}, {self.k}), got {ref.offsets.shape}")
        ones = np.ones(self.n) if self.identity else self.T_inv.sum(axis=1)
        offset = ref.offsets if self.identity else self.T_inv @ ref.offsets
        return BlockReference(np.ascontiguousarray(ref.common[None]), ones, offset, np.zeros(self.n, dtype=np.int64))

    def from_blocks(self, z: FloatArray) -> FloatArray:
        X = z if self.identity else np.matmul(self.T, z)
        return X.reshape(z.shape[:-2] + (self.n * self.k,))

    def inputs_from_blocks(self, w: FloatArray) -> FloatArray:
        return w[..., 0] if self.identity else w[..., 0] @ self.T.T

    def dense_gain(self, G: FloatArray) -> FloatArray:
        # K[i, l k + c] = sum_j T[i, j] G[j, 0, c] T_inv[j, l]
        K = np.einsum("ij,...jc,jl->...ilc", self.T, G[..., 0, :], self.T_inv)
        return K.reshape(G.shape[:-3] + (self.n, self.n * self.k))

    def block_plant(self, ad: FloatArray, bd: FloatArray) -> tuple[FloatArray, FloatArray]:
        if self.identity:
            return np.asarray(ad), np.asarray(bd)
        if not (np.allclose(ad, ad[0], rtol=0, atol=1e-14) and np.allclose(bd, bd[0], rtol=0, atol=1e-14)):
            raise ShapeError("a modal basis needs every drone to have the same axis model")
        return np.repeat(ad[:1], self.n, 0), np.repeat(bd[:1], self.n, 0)


def per_drone_basis(n: int, k: int) -> ModalBasis:
    """The trivial split T = I: drone i is block i."""
    eye = np.eye(n)
    return ModalBasis(eye, eye, k, identity=True)


def symmetric_eigh(M: Matrix) -> tuple[FloatArray, Matrix]:
    """Eigenvalues (ascending) and orthonormal eigenvectors of the symmetric M (N, N).

    An irreducible tridiagonal M (a chain numbered along the chain: every eigenvalue
    simple) goes to LAPACK's tridiagonal solver, skipping the O(N^3) reduction that
    ``numpy.linalg.eigh`` starts with (N = 1000: 0.07 s instead of 0.21 s); any other M to
    ``numpy.linalg.eigh``. Both are backward stable: the decompositions agree to rounding.
    """
    n = M.shape[0]
    if n > 2:
        off = np.diagonal(M, 1)
        if np.all(off != 0.0) and not np.any(np.triu(M, 2)):
            from scipy.linalg import eigh_tridiagonal

            w, v = eigh_tridiagonal(np.diagonal(M).copy(), off.copy())  # float64 in, float64 out
            return np.asarray(w, dtype=float), np.asarray(v, dtype=float)
    return np.linalg.eigh(M)


def modal_basis(L: Matrix, r: FloatArray, k: int) -> tuple[ModalBasis, FloatArray]:
    """The congruence of the module docstring for Laplacian ``L`` (N, N) and weights ``r`` (N,).

    Returns the basis and the mode weights lambda (N,), ascending.
    """
    L = np.asarray(L, dtype=float)
    r = np.asarray(r, dtype=float)
    n = L.shape[0]
    if L.shape != (n, n) or r.shape != (n,):
        raise ShapeError(f"L must be (N, N) and r (N,), got {L.shape} and {r.shape}")
    if np.any(r <= 0):
        raise ValueError("input weights must be positive")
    d = np.sqrt(r)
    M = L / d[:, None] / d[None, :]
    lam, U = symmetric_eigh(0.5 * (M + M.T))
    T = U / d[:, None]
    T_inv = U.T * d[None, :]
    return ModalBasis(T, T_inv, k), lam
