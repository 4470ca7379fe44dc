"""bench/spots_curve.py's perfect map: the truth's cells through the real planner, the bound any τ rule is measured against."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

from spots_curve import replay_truth  # noqa: E402

from services.tools.demo.plan import DEMO_PLANNER  # noqa: E402
from services.tools.season.perfect_map import truth_cells as season_truth_cells  # noqa: E402
from shared.ground import cell_grid  # noqa: E402
from shared.lawn import LawnSettings, PlantSettings, ViewSettings, camera_model  # noqa: E402
from shared.lawn.lawn import CellState, Lawn  # noqa: E402
from shared.lawn.robot import Pose  # noqa: E402
from shared.spots import PlannerSettings  # noqa: E402

GRID = (14, 14)
MODEL = camera_model(ViewSettings())


def truth_cells(lawn: Lawn, model, grid: tuple[int, int], pose: Pose) -> np.ndarray:
    """The bench's perfect map: the season's, plants only."""
    return season_truth_cells(lawn, *cell_grid(model, grid), pose, objects=False)


def _lawn() -> Lawn:
    return Lawn.generate(LawnSettings(width_m=3.0, height_m=2.0, seed=4, plants=PlantSettings(count=(4, 4), radius_m=(0.05, 0.06))))


def _looking_at(lawn: Lawn, plant: bool) -> Pose:
    """A pose whose view (0.18 m deep, ahead of the blade) holds a plant, or holds none within a 0.3 m square."""
    rows, cols = np.nonzero(lawn.kind > 0) if plant else np.nonzero(lawn.kind == 0)
    for r, c in zip(rows, cols):
        x, y = (c + 0.5) * lawn.cell_m, (r + 0.5) * lawn.cell_m
        pose = Pose(x - ViewSettings().ahead_m - 0.09, y, 0.0)  # the view's centre on (x, y)
        r0, c0 = int(y / lawn.cell_m), int(pose.x / lawn.cell_m)
        near = lawn.kind[max(r0 - 6, 0): r0 + 7, max(c0, 0): c0 + 14]
        if pose.x > 0.3 and (plant or not (near > 0).any()):
            return pose
    raise AssertionError("no such place on the lawn")


def test_the_perfect_map_spares_the_cells_on_an_intact_plant_and_nothing_on_bare_grass():
    lawn = _lawn()
    on_plant = truth_cells(lawn, MODEL, GRID, _looking_at(lawn, plant=True))
    assert on_plant.shape == GRID and 0 < on_plant.sum() < on_plant.size
    assert not truth_cells(lawn, MODEL, GRID, _looking_at(lawn, plant=False)).any()
    lawn.state[lawn.kind > 0] = CellState.LOST  # cut already: nothing there to spare
    assert not truth_cells(lawn, MODEL, GRID, _looking_at(lawn, plant=True)).any()


def test_driving_over_plants_with_the_perfect_map_keeps_every_plant_and_mows_grass():
    lawn = _lawn()
    start = _looking_at(lawn, plant=True)
    # a straight drive of 1.2 m at the demo's 3 cm a pose, a view each 9 cm (every third pose), no patrol
    poses = [Pose(start.x - 0.3 + 0.03 * i, start.y, 0.0) for i in range(40)]
    events: list[tuple] = []
    for i, pose in enumerate(poses):
        events.append(("pose", i, pose))
        if i % 3 == 0:
            events.append(("embedding", 0, SimpleNamespace(frame=SimpleNamespace(seq=i))))
    plants, grass = replay_truth(lawn, events, 0, MODEL, 0.2, PlannerSettings(**DEMO_PLANNER), GRID)
    assert plants == 1.0  # the plant ahead of the disc was seen and spared
    swept = (lawn.state == CellState.MOWN).sum() * lawn.cell_m ** 2
    assert swept > 0.2 * 1.0  # and most of the 0.2 m wide way was mown
    assert math.isclose(grass, float((lawn.state == CellState.MOWN)[lawn.kind == 0].mean()))
