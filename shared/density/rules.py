"""The density formula, the τ rules and the mow/spare rule (paper §III-B, ARCHITECTURE §4)."""

from __future__ import annotations

import numpy as np

from shared.actions import Action

from .errors import BankTooSmall
from .search import CHUNK_ELEMENTS
from .settings import FixedRule, GrassDeviationRule, PatrolMeanRule, SpareShareRule, TauRule

__all__ = ["Action", "action_for", "density_from_distances", "tau_from_rule"]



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


def tau_from_rule(rule: TauRule, patrol_densities: np.ndarray | None) -> float:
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

    Args:
        rule: One of the τ rules.
        patrol_densities: (N,) densities of the patrol points, each excluding itself.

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
    rho = np.asarray(patrol_densities, dtype=np.float64)
    if isinstance(rule, PatrolMeanRule):
        return float(rho.mean())
    if isinstance(rule, SpareShareRule):
        return float(np.quantile(rho, rule.share, method="inverted_cdf"))
    if isinstance(rule, GrassDeviationRule):
        log_rho = np.log(np.maximum(rho, np.finfo(np.float64).tiny))
        median = float(np.median(log_rho))
        above = log_rho[log_rho >= median] - median  # the grass's side: flowers only ever lie below
        spread = 1.4826 * float(np.median(above))
        return float(np.exp(median - rule.z * spread))
    msg = f"unknown τ rule {rule!r}"
    raise TypeError(msg)


def action_for(density: float, tau: float) -> Action:
    """``mow`` when ρ > τ (over-represented), else ``spare`` (paper §III-B).

    A tie spares: blades off is the safe state (ARCHITECTURE §6).
    """
    return "mow" if density > tau else "spare"
