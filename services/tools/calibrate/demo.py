"""``biomow calibrate --demo``: the simulator's camera view with four orange marks on the ground, for trying it offline.

The marks stand where a person would put bottle caps and measure them with a tape: at whole
millimetres, inside the view, far pair first. Their image points come from the sim's own view
rectangle, so the calibration the demo prints is the view model itself, to the micrometre.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from shared.ground import ViewModel, project, to_lawn

__all__ = ["demo_view"]

_MARKS_UV = np.array([[0.125, 1 / 6], [0.875, 1 / 6], [0.875, 5 / 6], [0.125, 5 / 6]])  # far-left, far-right, near-right, near-left
_MARK_M = 0.011   # a bottle cap's radius
_ORANGE = (0, 120, 255)


def demo_view(view: ViewModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sim's camera image over ``view``'s rectangle with four marks painted on the lawn.

    Returns:
        (H × W × 3 uint8 BGR photo, 256 px high with square pixels; (4, 2) the marks' u, v;
        (4, 2) their forward, right metres, whole millimetres).
    """
    from shared.lawn import Lawn, LawnSettings, PlantSettings, Pose, ViewSettings, render_view

    lawn = Lawn.generate(LawnSettings(width_m=1.2, height_m=1.2, seed=3, plants=PlantSettings(count=(6, 6))))
    pose = Pose(0.6, 0.9, -math.pi / 2)
    ground = np.round(project(view.homography(), _MARKS_UV)[0], 3)
    image = project(np.linalg.inv(view.homography()), ground)[0]
    ppm = lawn.px_per_m
    for x, y in to_lawn(ground, pose):
        centre, radius = (round(x * ppm), round(y * ppm)), max(2, round(_MARK_M * ppm))
        cv2.circle(lawn.texture, centre, radius, _ORANGE, -1, cv2.LINE_AA)
        cv2.circle(lawn.texture, centre, radius, (20, 40, 90), 1, cv2.LINE_AA)
    out_h = 256
    settings = ViewSettings(ahead_m=view.ahead_m, width_m=view.width_m, depth_m=view.depth_m, out_h=out_h,
                            out_w=max(8, min(4096, round(out_h * view.width_m / view.depth_m))))
    return render_view(lawn, pose, settings), image, ground
