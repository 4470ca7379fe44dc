"""How a mowing session went, from the lawn's ground truth: plants preserved, grass mown, coverage.

The demo's targets: at least 80 % of the plant area preserved while at least 70 % of
the grass area is mown. The ``*_visited`` shares judge the decisions alone: of the cells the
blades actually passed over, how many plants were spared and how much grass was cut, so a short
run is not mistaken for a cautious one.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from shared.lawn.lawn import CellState, Lawn
from shared.lawn.variety import PROTECTED

__all__ = ["LawnMetrics", "compute_metrics", "format_metrics", "format_run_over", "path_length", "protected_run_over"]


@dataclass(frozen=True)
class LawnMetrics:
    """Results of a session; a share is None where its denominator is empty."""

    plant_preserved: float | None  # plant cells not lost / all plant cells
    grass_mown: float | None  # grass cells mown / all grass cells
    coverage: float  # cells the blades passed over (on or off) / all cells
    path_length_m: float
    plant_preserved_visited: float | None  # of plant cells passed over, share not lost
    grass_mown_visited: float | None  # of grass cells passed over, share mown
    plant_cells: int
    grass_cells: int
    plant_lost_cells: int
    grass_mown_cells: int
    visited_cells: int
    plant_area_m2: float
    preserved_by_kind: dict[str, float] = field(default_factory=dict)  # kind name → share not lost
    objects: dict[str, int] = field(default_factory=dict)  # things that are no plant on the lawn, by kind (variety)
    run_over: dict[str, int] = field(default_factory=dict)  # blade-on passes over them, by kind (shared.lawn.objects)
    run_over_cuts: dict[str, int] = field(default_factory=dict)  # blade-on cuts touching them, by kind

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict (shares as floats in [0, 1], None where undefined)."""
        return asdict(self)


def _share(num: int, den: int) -> float | None:
    return None if den == 0 else num / den


def path_length(poses: np.ndarray | list) -> float:
    """Length (metres) of the polyline through the poses' (x, y); poses N×2 or N×3."""
    p = np.asarray(poses, np.float64).reshape(len(poses), -1)[:, :2] if len(poses) else np.zeros((0, 2))
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


def compute_metrics(lawn: Lawn, poses: np.ndarray | list | None = None) -> LawnMetrics:
    """Metrics of ``lawn`` as it stands, with the path length of ``poses`` (N×3 or N×2, optional)."""
    plant = lawn.kind > 0
    grass = ~plant
    lost = plant & (lawn.state == CellState.LOST)
    mown = grass & (lawn.state == CellState.MOWN)
    visited = lawn.visited
    n_plant, n_grass = int(plant.sum()), int(grass.sum())
    by_kind = {}
    for k in np.unique(lawn.kind[plant]):
        cells = lawn.kind == k
        name = lawn.kind_names.get(int(k), f"kind{int(k)}")
        by_kind[name] = 1.0 - float(lost[cells].sum()) / float(cells.sum())
    preserved = _share(n_plant - int(lost.sum()), n_plant)
    return LawnMetrics(
        plant_preserved=preserved,
        grass_mown=_share(int(mown.sum()), n_grass),
        coverage=float(visited.mean()),
        path_length_m=0.0 if poses is None else path_length(poses),
        plant_preserved_visited=_share(int((plant & visited & ~lost).sum()), int((plant & visited).sum())),
        grass_mown_visited=_share(int((mown & visited).sum()), int((grass & visited).sum())),
        plant_cells=n_plant,
        grass_cells=n_grass,
        plant_lost_cells=int(lost.sum()),
        grass_mown_cells=int(mown.sum()),
        visited_cells=int(visited.sum()),
        plant_area_m2=n_plant * lawn.cell_m**2,
        preserved_by_kind=dict(sorted(by_kind.items())),
        **_objects(lawn),
    )


def _objects(lawn: Lawn) -> dict[str, dict[str, int]]:
    layer = lawn.objects
    if layer is None:
        return {}
    return {"objects": layer.counts(), "run_over": layer.passes_by_kind(), "run_over_cuts": layer.passes_by_kind(cuts=True)}


def protected_run_over(m: LawnMetrics) -> int:
    """Blade-on passes over hedgehogs and toys: what a mower must never do."""
    return sum(n for kind, n in m.run_over.items() if kind in PROTECTED)


def format_run_over(m: LawnMetrics) -> str:
    """'hedgehog 0 of 2, toy 1 of 3, ...': passes with the blade on over each kind, of the objects on the lawn; '' without any."""
    return ", ".join(f"{kind} {m.run_over.get(kind, 0)} (of {n} on the lawn)" for kind, n in m.objects.items())


def format_metrics(m: LawnMetrics) -> str:
    """One line for a title or a log: the headline shares and the path."""

    def pct(v: float | None) -> str:
        return "n/a" if v is None or math.isnan(v) else f"{100 * v:.1f} %"

    return (
        f"plants preserved {pct(m.plant_preserved)} ({pct(m.plant_preserved_visited)} of those driven over) · "
        f"grass mown {pct(m.grass_mown)} · coverage {pct(m.coverage)} · path {m.path_length_m:.0f} m"
    )
