"""What the density service tells the blade about a view's rarity map: the spared cells as spots on the ground.

The camera model (``camera``, shared.ground) places each spared cell relative to the blade at
capture; the pose joined to the frame places it in the lawn frame too. The actuator's planner
lifts the blade over those spots only (docs/spots.md).
"""

from __future__ import annotations

import numpy as np

from shared.density.patches import RarityVerdict
from shared.ground import HomographyModel, LawnAxes, ViewModel, spots_of_cells, view_on_lawn
from shared.messages import Embedding, RarityMap
from shared.pose import TimedPose


def spots_of(rarity: RarityVerdict, camera: ViewModel | HomographyModel, axes: LawnAxes,
             pose: TimedPose | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The spared cells as float32 spots (n, 3: forward, right, radius) relative to the blade, and in the lawn frame with ``pose``."""
    at = None if pose is None else (pose.x, pose.y, pose.heading)
    return spots_of_cells(camera, rarity.spared, at, axes, dtype=np.float32)


def view_of(camera: ViewModel | HomographyModel, axes: LawnAxes, pose: TimedPose | None) -> np.ndarray | None:
    """The ground the whole view shows in the lawn frame (4, 2 float32), with a joined pose; the actuator's ground rule keeps it."""
    return None if pose is None else view_on_lawn(camera, (pose.x, pose.y, pose.heading), axes)


def rarity_message(embedding: Embedding, rarity: RarityVerdict, spots: np.ndarray, lawn_spots: np.ndarray | None) -> RarityMap:
    """The ``density/rarity`` message of one judged view: its map and the spots the Decision carries too."""
    return RarityMap(
        frame=embedding.frame, density=rarity.density.astype(np.float32), spared=rarity.spared.astype(bool), tau=rarity.tau,
        action=rarity.action, spots=spots, lawn_spots=lawn_spots,
    )
