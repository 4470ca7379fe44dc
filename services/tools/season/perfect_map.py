"""The best the spots can do: a perfect rarity map through the real planner and ground rule (issue 33's yardstick).

Each frame's view cells that touch a plant in flower still standing, or a thing that is no plant,
are the map's spared cells; they become spots with the true pose, through the same spot planner,
margins and ground rule as the season's ``biomow``. No camera render, no embedding, no patrol,
no τ. So biomow's gap to the oracle splits in two: the oracle's gap to this strategy is the
grid's, the spots' radii's, the planner's margins' and the ground rule's — what no map can close
— and biomow's gap to this one is its map's.
"""

from __future__ import annotations

import math
import time

import numpy as np

from shared.ground import cell_grid, spots_of_cells, to_lawn, view_on_lawn
from shared.ground_cover import GroundCover
from shared.lawn import Lawn, Pose, Robot, camera_model
from shared.lawn.cutting import cut_along, stretches
from shared.spots import SpotPlanner

from services.tools.season.session import Progress, SessionReport
from services.tools.season.settings import PerfectMapStrategy, SeasonSettings
from services.tools.season.spots import in_flower

__all__ = ["drive_perfect_map", "truth_cells"]

#: where a cell's footprint is sampled, in units of its radius about its centre (3 × 3 points)
SAMPLES = np.array([-0.7, 0.0, 0.7])


def truth_cells(lawn: Lawn, centres: np.ndarray, radii: np.ndarray, pose: Pose, objects: bool) -> np.ndarray:
    """(gh, gw) bool: the view's cells at ``pose`` whose footprint touches a plant in flower still standing, or a thing
    (with ``objects``); ``centres``, ``radii``: :func:`shared.ground.cell_grid`'s for the view's camera and grid."""
    ox, oy = np.meshgrid(SAMPLES, SAMPLES)
    ahead = centres[..., None, :] + np.stack([ox.ravel(), oy.ravel()], axis=-1) * radii[..., None, None]
    points = to_lawn(ahead.reshape(-1, 2), (pose.x, pose.y, pose.heading))
    keep = in_flower(lawn, points)
    if objects and lawn.objects is not None:
        rows, cols, inside = lawn.cell_at(points)
        keep |= inside & (lawn.objects.cell_id[rows, cols] > 0)
    return keep.reshape(*radii.shape, -1).any(axis=-1)


def drive_perfect_map(lawn: Lawn, robot: Robot, season: SeasonSettings, strategy: PerfectMapStrategy,
                      progress: Progress | None = None) -> SessionReport:
    """A session: frame by frame the stretches since the last frame are cut as the planner allows (and the ground rule,
    on ground the views covered), then the frame's perfect map places its spots and its view — as ``biomow``'s order."""
    t0 = time.perf_counter()
    model = camera_model(season.view)
    centres, radii = cell_grid(model, strategy.grid)
    planner = SpotPlanner(strategy.planner)
    p = strategy.planner
    cover = None if strategy.ground is None else GroundCover(strategy.ground, p.blade_radius_m + p.slack_m, p.lead_m, 0.0)
    width = season.robot.blade_width_m
    on_len = total = 0.0
    for seq in range(season.frames):
        if seq:
            robot.step(season.dt_s)
            parts = stretches(robot.last_waypoints, strategy.switch_m)
            for i, (a, b) in enumerate(parts):
                t = (seq - 1 + i / len(parts)) * season.dt_s
                on = planner.clear_at(a.x, a.y, t, a.heading)
                on = on and (cover is None or cover.reach(a.x, a.y, a.heading, t) is not None)
                cut_along(lawn, [a, b], width, on)
                if on:
                    planner.cut((a.x, a.y), (b.x, b.y))
                length = math.hypot(b.x - a.x, b.y - a.y)
                on_len, total = on_len + on * length, total + length
        pose, t = robot.pose, seq * season.dt_s
        spared = truth_cells(lawn, centres, radii, pose, strategy.objects)
        if spared.any():
            planner.add_lawn(spots_of_cells(model, spared, (pose.x, pose.y, pose.heading))[1], t)
        if cover is not None:
            cover.add(view_on_lawn(model, (pose.x, pose.y, pose.heading)), t)
        if progress is not None and seq % 100 == 0:
            progress(seq)
    return SessionReport(frames=season.frames, blade_on_share=on_len / total if total else 0.0, wall_s=time.perf_counter() - t0)
