"""Brute-force numpy reference of the density core, in float64, for tests (and as documentation).

Written for clarity, not speed: every distance is computed directly from its definition.
"""

from __future__ import annotations

import numpy as np

from .settings import Metric

__all__ = ["densities", "distances", "knn", "patrol_densities", "sigma_d"]


def distances(queries: np.ndarray, points: np.ndarray, metric: Metric) -> np.ndarray:
    """All distances from queries (m, d) to points (n, d).

    ``l2``: ‖q − p‖₂. ``cosine``: 1 − q·p / (‖q‖ ‖p‖), the cosine distance scikit-learn reports.

    Returns:
        float64 (m, n).
    """
    q = np.asarray(queries, np.float64)
    p = np.asarray(points, np.float64)
    if metric == "l2":
        diff = q[:, None, :] - p[None, :, :]
        return np.sqrt((diff**2).sum(axis=-1))
    cos = (q @ p.T) / (np.linalg.norm(q, axis=1)[:, None] * np.linalg.norm(p, axis=1)[None, :])
    return np.maximum(1.0 - cos, 0.0)


def knn(queries: np.ndarray, points: np.ndarray, k: int, metric: Metric) -> np.ndarray:
    """Sorted distances (m, k) from each query to its k nearest points."""
    return np.sort(distances(queries, points, metric), axis=1)[:, :k]


def densities(
    queries: np.ndarray, points: np.ndarray, k: int, eps: float, metric: Metric
) -> np.ndarray:
    """ρ(q) = k / (Σ_{j∈N_k(q)} d(q, p_j) + ε) (paper §III-B) for new queries (m, d) → (m,)."""
    return k / (knn(queries, points, k, metric).sum(axis=1) + eps)


def patrol_densities(points: np.ndarray, k: int, eps: float, metric: Metric) -> np.ndarray:
    """ρ of each point (n, d) among the others: its own entry (one, by index) left out → (n,)."""
    dist = distances(points, points, metric)
    np.fill_diagonal(dist, np.inf)
    return k / (np.sort(dist, axis=1)[:, :k].sum(axis=1) + eps)


def sigma_d(points: np.ndarray) -> float:
    """σ_D = (1/N) Σ ‖f_i − f̄‖₂ (paper §IV-B)."""
    p = np.asarray(points, np.float64)
    return float(np.linalg.norm(p - p.mean(axis=0), axis=1).mean())
