"""A week of a season, judged on the lawn: how diverse its plants are, and whether it still looks mown.

Call :func:`season_metrics` after a session and before :func:`shared.lawn.dynamics.advance`:
the session's cuts (``lawn.state``) count as done — those cells are mown this week and their
plants out of flower — while which cut plants survive is only decided by ``advance``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from shared.lawn.lawn import CellState, Lawn
from shared.lawn.life import LawnLife
from shared.lawn.settings import DynamicsSettings

__all__ = ["SeasonMetrics", "season_metrics", "shannon_index"]

JUNGLE_DAYS = 42  # six weeks uncut: a lawn nobody would call mown


@dataclass(frozen=True)
class SeasonMetrics:
    """One week of a lawn; shares are of all cells (area), in [0, 1]."""

    richness: int  # plant kinds alive
    shannon: float  # Shannon index (natural log) of plant cover by kind; 0 with one kind or none
    plant_cover: float  # share of the lawn that is plant
    flowering_cover: float  # share of the lawn that is a plant in flower
    mown_share: float  # share cut this week (this session)
    jungle_share: float  # share uncut for >= six weeks (spared plants included)
    bare_share: float  # share that is a gap (bare soil)
    flowers_kept: float | None = None  # of the plants in flower the robot passed over this session, share not cut
    tall_grass_share: float = 0.0  # share that is grass uncut for >= six weeks: what makes a lawn look abandoned
    #: of that, the share within ``near_m`` (the disc's radius) of a plant in flower: what a disc that spares the flower
    #: cannot cut; the rest lies where no flower keeps the disc away (ground spared for nothing, or never driven over)
    tall_grass_near_flower_share: float = 0.0
    #: and the share within ``near_m`` of a thing that is no plant (hedgehog, toy, hose, apple), not beside a flower:
    #: what a disc that keeps off the thing cannot cut either
    tall_grass_near_object_share: float = 0.0
    cover_by_kind: dict[str, float] = field(default_factory=dict)  # kind name → share of the lawn
    #: kind name → (cells in flower passed over, of them not cut): which flowers a strategy loses, not only how many
    flowers_by_kind: dict[str, tuple[int, int]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict."""
        return asdict(self)


def shannon_index(counts: np.ndarray) -> float:
    """H = −Σ pᵢ ln pᵢ over the non-zero ``counts`` (e.g. cells per kind); 0.0 for none."""
    c = np.asarray(counts, np.float64)
    c = c[c > 0]
    if c.size == 0:
        return 0.0
    p = c / c.sum()
    return float(-(p * np.log(p)).sum()) + 0.0  # + 0.0: no −0.0 for a single kind


def season_metrics(lawn: Lawn, settings: DynamicsSettings | None = None, jungle_days: int = JUNGLE_DAYS,
                   near_m: float = 0.1) -> SeasonMetrics:
    """The week's metrics of ``lawn`` as it stands (see the module docstring for when to call it).

    Args:
        lawn: the lawn; without ``life`` yet (no ``advance`` so far) it is taken as fresh.
        settings: only for a fresh lawn's days uncut; default settings when None.
        jungle_days: days uncut from which a cell counts as jungle.
        near_m: how near a flower tall grass counts as beside it (the disc's radius: 0.1 m).
    """
    life = lawn.life if lawn.life is not None else LawnLife.fresh(lawn.kind, settings or DynamicsSettings())
    cut = lawn.state != CellState.INTACT
    plant = lawn.kind > 0
    days = np.where(cut, 0, life.days_uncut)
    ids, counts = np.unique(lawn.kind[plant], return_counts=True)
    passed = plant & life.flowering & lawn.visited
    tall = (days >= jungle_days) & ~plant & ~life.bare
    by_flower = _near(plant & life.flowering & ~cut, near_m / lawn.cell_m)
    things = lawn.objects.cell_id > 0 if lawn.objects is not None else np.zeros_like(plant)
    n = lawn.kind.size
    name = lambda k: lawn.kind_names.get(int(k), f"kind{int(k)}")  # noqa: E731
    by_kind = {name(k): int(c) / n for k, c in zip(ids, counts)}
    in_flower = np.bincount(lawn.kind[passed])  # cells in flower passed over, by kind; then those of them not cut
    kept = np.bincount(lawn.kind[passed & ~cut], minlength=len(in_flower))
    flowers = {name(k): (int(in_flower[k]), int(kept[k])) for k in np.flatnonzero(in_flower)}
    return SeasonMetrics(
        richness=int(ids.size),
        shannon=shannon_index(counts),
        plant_cover=float(plant.mean()),
        flowering_cover=float((plant & life.flowering & ~cut).mean()),
        mown_share=float(cut.mean()),
        jungle_share=float((days >= jungle_days).mean()),
        bare_share=float((life.bare & ~plant).mean()),
        flowers_kept=float((passed & ~cut).sum() / passed.sum()) if passed.any() else None,
        tall_grass_share=float(tall.mean()),
        tall_grass_near_flower_share=float((tall & by_flower).mean()),
        tall_grass_near_object_share=float((tall & ~by_flower & _near(things, near_m / lawn.cell_m)).mean()),
        cover_by_kind=dict(sorted(by_kind.items())),
        flowers_by_kind=dict(sorted(flowers.items())),
    )


def _near(mask: np.ndarray, cells: float) -> np.ndarray:
    """Cells whose centre lies within ``cells`` cell sides of a cell of ``mask`` (the mask itself included)."""
    if not mask.any():
        return np.zeros_like(mask)
    free = np.where(mask, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= cells
