"""The patch memory's arithmetic: its exact kNN by one matrix product, its PCA projection, PatchCore's coreset.

Pure numpy, no state: :mod:`shared.density.patches` holds the memory that uses them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["fit_pca", "kcenter_greedy", "knn_matmul"]

_SEED = 0x5107


def fit_pca(x: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """PCA of ``x`` (n, c): its (c,) float32 mean and (c, d) float32 top-``d`` components.

    Each component's sign is fixed (its largest entry positive) so the same patches give the same
    basis on any machine.
    """
    x = np.asarray(x, np.float64)
    centre = x.mean(0)
    z = x - centre
    _, vectors = np.linalg.eigh(z.T @ z)  # ascending eigenvalues
    basis = vectors[:, ::-1][:, :d]
    basis *= np.sign(basis[np.abs(basis).argmax(0), np.arange(basis.shape[1])])
    return centre.astype(np.float32), np.ascontiguousarray(basis, np.float32)


def knn_matmul(q: np.ndarray, mem: np.ndarray, mem_sq: np.ndarray, k: int, indices: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Exact kNN by one matrix product: ‖q‖² − 2 q·m + ‖m‖², the ``k`` smallest by a partial sort.

    Args:
        q: (n, c) float32 queries.
        mem: (m, c) float32 memory.
        mem_sq: (m,) float32 ‖m‖².
        indices: also return the neighbours' indices (a slower partial sort).

    Returns:
        (n, k) squared distances, ascending, and (n, k) int64 indices (None unless ``indices``).
    """
    d2 = (q * np.float32(-2.0)) @ mem.T  # (n, m); −2 on the small side: a power of two scales every product exactly
    d2 += mem_sq
    q_sq = np.einsum("ij,ij->i", q, q)[:, None]
    if not indices:
        return _smallest(d2, k) + q_sq, None
    idx = np.argpartition(d2, k - 1, axis=1)[:, :k] if k < d2.shape[1] else np.broadcast_to(np.arange(d2.shape[1]), d2.shape)
    part = np.take_along_axis(d2, idx, 1)
    order = np.argsort(part, axis=1, kind="stable")
    return np.take_along_axis(part, order, 1) + q_sq, np.take_along_axis(idx, order, 1).astype(np.int64)


_FEW = 12  # up to this k the argmin passes beat the partial sort


def _smallest(d: np.ndarray, k: int) -> np.ndarray:
    """(n, k) the ``k`` smallest of each row of ``d`` (n, m), ascending; ``d`` is overwritten.

    For a few neighbours, ``k`` passes of argmin (each marking its pick ∞) cost a fifth of a partial
    sort of the whole row (0.26 against 1.15 ms for 196 × 3999, k = 3) and give the same values.
    """
    if k >= d.shape[1]:
        return np.sort(d, axis=1)
    if k > _FEW:
        return np.sort(np.partition(d, k - 1, axis=1)[:, :k], axis=1)
    rows = np.arange(len(d))
    out = np.empty((len(d), k), d.dtype)
    for j in range(k):
        at = d.argmin(axis=1)
        out[:, j] = d[rows, at]
        d[rows, at] = np.inf
    return out


def kcenter_greedy(x: np.ndarray, m: int, seed: int = _SEED, dim: int = 64) -> np.ndarray:
    """PatchCore's coreset: ``m`` indices of ``x`` (n, c) that cover it, farthest point first.

    Distances are taken in a random ``dim``-dimensional projection (as anomalib's sparse random
    projection does) so a 40 000-patch patrol takes seconds, not minutes.

    Returns:
        (m,) int64 indices, the first drawn at random.
    """
    rng = np.random.default_rng(seed)
    n = len(x)
    if m >= n:
        return np.arange(n)
    z = np.ascontiguousarray(x, np.float32) @ (rng.standard_normal((x.shape[1], dim)).astype(np.float32) / np.sqrt(dim))
    picked = [int(rng.integers(n))]
    nearest = ((z - z[picked[0]]) ** 2).sum(1)
    for _ in range(m - 1):
        picked.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, ((z - z[picked[-1]]) ** 2).sum(1))
    return np.asarray(picked, np.int64)
