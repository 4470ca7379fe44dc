"""The density formula, the τ rules and the mow/spare rule (paper §III-B, ARCHITECTURE §4)."""

from __future__ import annotations

import numpy as np

from shared.actions import Action

from .errors import BankTooSmall
from .search import CHUNK_ELEMENTS
from .settings import (
    CappedDeviationRule, FixedRule, GrassDeviationRule, PatrolMeanRule, SpareShareRule, TauRule, ViewDeviationRule,
)

__all__ = ["Action", "action_for", "density_from_distances", "grass_spread", "learnable", "tau_from_rule", "view_statistic"]



def density_from_distances(distances: np.ndarray, eps: float) -> np.ndarray:
    """kNN density ρ = k / (Σ_{j∈N_k} d_j + ε) (paper §III-B).

    Args:
        distances: (..., k) distances to the k nearest neighbours.
        eps: ε > 0, keeps ρ finite when all neighbours coincide with the query.

    Returns:
        float64 array of shape (...): one ρ per row.
    """
    d = np.asarray(distances, dtype=np.float64)
    return d.shape[-1] / (d.sum(axis=-1) + eps)


def global_deviation(x: np.ndarray) -> float:
    """σ_D = (1/N) Σ ‖f_i − f̄‖₂ (paper §IV-B) of (N, d) embeddings, N > 0, Euclidean, in float64.

    Chunked, so a large bank never needs an (N, d) float64 copy.
    """
    centroid = x.mean(axis=0, dtype=np.float64)
    total = 0.0
    step = max(1, CHUNK_ELEMENTS // x.shape[1])
    for start in range(0, len(x), step):
        chunk = x[start : start + step].astype(np.float64) - centroid
        total += float(np.sqrt(np.einsum("ij,ij->i", chunk, chunk)).sum())
    return total / len(x)


def view_statistic(densities: np.ndarray, min_cells: int = 1) -> np.ndarray:
    """Each view's ``min_cells``-th smallest log ρ: the view is spared exactly when this is ≤ log τ.

    Args:
        densities: (V, ...) ρ, one row per view (cells flattened: (V, gh, gw) or (V, cells)), or
            (V,) one ρ per view (a frame bank; ``min_cells`` then does not apply).
        min_cells: the rank, 1 ≤ min_cells; clipped to the cells a view has.

    Returns:
        (V,) float64 log ρ.
    """
    rho = np.asarray(densities, dtype=np.float64)
    log_rho = np.log(np.maximum(rho, np.finfo(np.float64).tiny))
    if log_rho.ndim == 1:
        return log_rho
    flat = log_rho.reshape(len(log_rho), -1)
    rank = min(max(int(min_cells), 1), flat.shape[1]) - 1
    return np.partition(flat, rank, axis=1)[:, rank]


def grass_spread(log_rho: np.ndarray) -> tuple[float, float]:
    """The grass's median log ρ and σ⁺ = 1.4826 · the median deviation above it (flowers only ever lie below)."""
    log_rho = np.asarray(log_rho, np.float64).ravel()
    median = float(np.median(log_rho))
    return median, 1.4826 * float(np.median(log_rho[log_rho >= median] - median))


def _robust_below(log_rho: np.ndarray, z: float) -> float:
    """exp(median − z · σ⁺) (:func:`grass_spread`)."""
    median, sigma = grass_spread(log_rho)
    return float(np.exp(median - z * sigma))


def learnable(density: np.ndarray, tau: float, centre: float, sigma: float, below: float, guard: float) -> np.ndarray:
    """Cells the memory may learn (``PatchUpdateSettings.gate = "grass"``): bool of ``density``'s shape.

    log ρ ≥ ``centre`` − ``below`` · σ and log ρ > log τ + ``guard`` · σ: like the grass in the grass's
    own unit, and never a cell spared (ρ ≤ τ) whatever the unit.
    """
    log_rho = np.log(np.maximum(np.asarray(density, np.float64), np.finfo(np.float64).tiny))
    return (log_rho >= centre - below * sigma) & (log_rho > np.log(tau) + guard * sigma)


def tau_from_rule(rule: TauRule, patrol_densities: np.ndarray | None, min_cells: int = 1) -> float:
    """τ from the patrol densities according to ``rule``.

    * ``patrol-mean``: mean of the patrol densities (authors' code).
    * ``fixed``: ``rule.value``; the densities are not needed (may be None).
    * ``spare-share``: the smallest patrol density ρ* with #{ρ_i ≤ ρ*} ≥ share · N, i.e. the
      inverted-CDF quantile. Since ρ ≤ τ is spared, exactly ⌈share · N⌉ patrol points would be
      spared (more where densities tie).
    * ``grass-deviation``: exp(median − z · σ) of log ρ, σ = 1.4826 · the median deviation of
      the densities above the median: a robust z-score whose spread is read on the grass's side
      only, since flowers lie below; while flowers cover well under half (tested to a third) the
      median and σ are the grass's, so the share spared follows the flowers (it may be none).
    * ``capped-deviation``: the lower of the ``grass-deviation`` τ at z and the ``spare-share``
      τ at share: spared only when both unlike the grass and among the rarest share.
    * ``view-deviation``: the same over the views' statistic (:func:`view_statistic`: each
      view's ``min_cells``-th smallest log ρ), so z is in the lawn's view-to-view deviations.

    Args:
        rule: One of the τ rules.
        patrol_densities: (N,) densities of the patrol points, each excluding itself; for
            ``view-deviation`` (V, gh, gw) or (V, cells), a map per calibration view (or (V,),
            one ρ per view). Other rules take any shape and read it flattened.
        min_cells: for ``view-deviation`` on maps: the rank of the cell that judges a view.

    Returns:
        τ (units of ρ: 1 / distance).

    Raises:
        BankTooSmall: a rule that needs densities got none.
    """
    if isinstance(rule, FixedRule):
        return float(rule.value)
    if patrol_densities is None or len(patrol_densities) == 0:
        msg = f"τ rule {rule.rule!r} needs the densities of at least one patrol point"
        raise BankTooSmall(msg)
    if isinstance(rule, ViewDeviationRule):
        return _robust_below(view_statistic(patrol_densities, min_cells), rule.z)
    rho = np.asarray(patrol_densities, dtype=np.float64).ravel()
    if isinstance(rule, PatrolMeanRule):
        return float(rho.mean())
    if isinstance(rule, SpareShareRule):
        return float(np.quantile(rho, rule.share, method="inverted_cdf"))
    if isinstance(rule, GrassDeviationRule):
        return _robust_below(np.log(np.maximum(rho, np.finfo(np.float64).tiny)), rule.z)
    if isinstance(rule, CappedDeviationRule):
        floor = _robust_below(np.log(np.maximum(rho, np.finfo(np.float64).tiny)), rule.z)
        return min(floor, float(np.quantile(rho, rule.share, method="inverted_cdf")))
    msg = f"unknown τ rule {rule!r}"
    raise TypeError(msg)


def action_for(density: float, tau: float) -> Action:
    """``mow`` when ρ > τ (over-represented), else ``spare`` (paper §III-B).

    A tie spares: blades off is the safe state (ARCHITECTURE §6).
    """
    return "mow" if density > tau else "spare"
