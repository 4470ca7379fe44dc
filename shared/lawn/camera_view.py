"""The camera's view: the ground rectangle ahead of the blades, rendered from the lawn texture.

The paper's camera looks at the vegetation in front of the blades from ~20 cm height (§III-A);
its frames are rescaled to 455 × 256 (§IV-A). Here the view is a top-down rectangle
(``ViewSettings``) turned with the robot's heading and resampled with one ``cv2.warpAffine``:
the top of the image is the far edge, the right of the image the robot's right.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from shared.lawn.lawn import CellState, Lawn
from shared.lawn.robot import Pose
from shared.lawn.settings import ViewSettings

__all__ = ["render_view", "view_corners", "view_truth"]

_DEFAULT = ViewSettings()
_INTERP = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}
_PAVING = (128, 131, 136)  # BGR grey


def _frame(pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin, forward, right) unit vectors of the robot, metres."""
    f = np.array([math.cos(pose[2]), math.sin(pose[2])])
    r = np.array([-f[1], f[0]])  # y points down, so +90° is the right-hand side
    return np.array([pose[0], pose[1]]), f, r


def view_corners(pose: Pose, view: ViewSettings = _DEFAULT) -> np.ndarray:
    """The viewed ground rectangle: far-left, far-right, near-right, near-left (4×2 metres)."""
    o, f, r = _frame(pose)
    far, near, half = view.ahead_m + view.depth_m / 2, view.ahead_m - view.depth_m / 2, view.width_m / 2
    return np.stack([o + far * f - half * r, o + far * f + half * r, o + near * f + half * r, o + near * f - half * r])


def render_view(
    lawn: Lawn, pose: Pose, view: ViewSettings = _DEFAULT, *, out_w: int | None = None, out_h: int | None = None
) -> np.ndarray:
    """What the camera sees at ``pose``: the lawn as it looks now, ahead of the blades.

    Args:
        lawn: the lawn; its current texture is read (cuts show).
        pose: the robot's pose.
        view: the viewed rectangle and output size; ``out_w``/``out_h`` override its size.
    Returns:
        out_h×out_w×3 uint8 BGR.
    """
    w, h = out_w or view.out_w, out_h or view.out_h
    o, f, r = _frame(pose)
    ppm = lawn.px_per_m
    # Output pixel (u, v) → texture pixel: lateral s = (u + ½)/w·W − W/2, forward d = far − (v + ½)/h·D.
    du = r * (view.width_m / w) * ppm
    dv = -f * (view.depth_m / h) * ppm
    top_left = (o + (view.ahead_m + view.depth_m / 2) * f - (view.width_m / 2) * r) * ppm - 0.5
    offset = top_left + 0.5 * du + 0.5 * dv
    m = np.array([[du[0], dv[0], offset[0]], [du[1], dv[1], offset[1]]])
    if view.outside == "reflect":
        border, value = cv2.BORDER_REFLECT_101, 0
    else:
        border, value = cv2.BORDER_CONSTANT, _PAVING
    return cv2.warpAffine(
        lawn.texture, m, (w, h), flags=_INTERP[view.interpolation] | cv2.WARP_INVERSE_MAP, borderMode=border, borderValue=value
    )


def view_truth(
    lawn: Lawn, pose: Pose, view: ViewSettings = _DEFAULT, *, samples: tuple[int, int] = (32, 18), intact_only: bool = True
) -> float:
    """Share of the viewed ground that is plant, by the ground-truth cells (for evaluation).

    The rectangle is sampled on a ``samples`` (across, along) grid; points beyond the lawn are
    left out. With ``intact_only`` a lost plant no longer counts: the camera sees stubble there.

    Returns:
        In [0, 1]; 0.0 when the whole view lies beyond the lawn.
    """
    o, f, r = _frame(pose)
    nu, nv = samples
    s = ((np.arange(nu) + 0.5) / nu - 0.5) * view.width_m
    d = view.ahead_m + ((np.arange(nv) + 0.5) / nv - 0.5) * view.depth_m
    ss, dd = np.meshgrid(s, d)
    x = o[0] + dd * f[0] + ss * r[0]
    y = o[1] + dd * f[1] + ss * r[1]
    col = np.floor(x / lawn.cell_m).astype(np.int64)
    row = np.floor(y / lawn.cell_m).astype(np.int64)
    inside = (col >= 0) & (col < lawn.cols) & (row >= 0) & (row < lawn.rows)
    if not inside.any():
        return 0.0
    row, col = row[inside], col[inside]
    plant = lawn.kind[row, col] > 0
    if intact_only:
        plant &= lawn.state[row, col] != CellState.LOST
    return float(plant.mean())
