"""The camera's view: the ground ahead of the blades, rendered from the lawn texture.

The paper's camera looks at the vegetation in front of the blades from ~20 cm height (§III-A);
its frames are rescaled to 455 × 256 (§IV-A). Two projections (``ViewSettings.optics``):

* ``top-down`` (the ``easy`` preset): a ground rectangle (``ViewSettings``) turned with the
  robot's heading and resampled with one ``cv2.warpAffine``;
* ``perspective`` (``real``): the ground plane seen from the camera's mount
  (:mod:`shared.lawn.optics`), resampled with one ``cv2.warpPerspective``; its camera model is
  the :class:`~shared.ground.HomographyModel` ``biomow calibrate`` would measure on it.

Either way the top of the image is the far edge and the right of the image the robot's right.
Light, blur and noise are :mod:`shared.lawn.exposure`'s, on top of this.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from shared.ground import HomographyModel, ViewModel, project
from shared.lawn.lawn import CellState, Lawn
from shared.lawn.optics import pixel_to_ground, view_footprint
from shared.lawn.robot import Pose
from shared.lawn.settings import ViewSettings

__all__ = ["camera_model", "ground_of_pixels", "render_view", "view_corners", "view_footprint", "view_truth"]

_DEFAULT = ViewSettings()
_INTERP = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC}
_PAVING = (128, 131, 136)  # BGR grey


def _frame(pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin, forward, right) unit vectors of the robot, metres."""
    f = np.array([math.cos(pose[2]), math.sin(pose[2])])
    r = np.array([-f[1], f[0]])  # y points down, so +90° is the right-hand side
    return np.array([pose[0], pose[1]]), f, r


def _top_down(view: ViewSettings) -> bool:
    return view.optics.projection == "top-down"


def camera_model(view: ViewSettings = _DEFAULT) -> ViewModel | HomographyModel:
    """The camera model of frames rendered with ``view``, exactly, for its frame size (ARCHITECTURE §4c).

    Top-down: the view rectangle. Perspective: the four image corners and the ground points under
    them, far pair first, as ``biomow calibrate`` takes them from a photo of four marks.
    """
    size = (view.out_w, view.out_h)
    if _top_down(view):
        return ViewModel(ahead_m=view.ahead_m, width_m=view.width_m, depth_m=view.depth_m, frame_size=size)
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    ground = project(pixel_to_ground(view.optics, *size), corners * size)[0]
    return HomographyModel(image_points=tuple(map(tuple, corners.tolist())), ground_points=tuple(map(tuple, ground.tolist())),
                           frame_size=size)


def ground_of_pixels(view: ViewSettings, width: int, height: int) -> np.ndarray:
    """(height, width, 2) the ground (forward, right metres from the blade centre) under the centres of a
    ``width`` × ``height`` grid laid over the view's frame (its own pixels when that is ``out_w`` × ``out_h``)."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    if _top_down(view):
        far = view.ahead_m + view.depth_m / 2
        return np.stack([far - y / height * view.depth_m, (x / width - 0.5) * view.width_m], -1)
    w, h = view.out_w, view.out_h
    return project(pixel_to_ground(view.optics, w, h), np.stack([x * (w / width), y * (h / height)], -1))[0]


def view_corners(pose: Pose, view: ViewSettings = _DEFAULT) -> np.ndarray:
    """The viewed ground (a rectangle top-down, a trapezoid in perspective): far-left, far-right, near-right, near-left (4×2 m)."""
    o, f, r = _frame(pose)
    if _top_down(view):
        far, near, half = view.ahead_m + view.depth_m / 2, view.ahead_m - view.depth_m / 2, view.width_m / 2
        return np.stack([o + far * f - half * r, o + far * f + half * r, o + near * f + half * r, o + near * f - half * r])
    w, h = view.out_w, view.out_h
    ground = project(pixel_to_ground(view.optics, w, h), np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]))[0]
    return o + ground[:, :1] * f + ground[:, 1:] * r


def _warp(lawn: Lawn, pose: Pose, view: ViewSettings, w: int, h: int) -> np.ndarray:
    """3×3 map from output pixel indices (u, v) to texture pixel indices, for cv2's inverse maps."""
    o, f, r = _frame(pose)
    ppm = lawn.px_per_m
    if _top_down(view):
        # Output pixel (u, v) → texture pixel: lateral s = (u + ½)/w·W − W/2, forward d = far − (v + ½)/h·D.
        du = r * (view.width_m / w) * ppm
        dv = -f * (view.depth_m / h) * ppm
        top_left = (o + (view.ahead_m + view.depth_m / 2) * f - (view.width_m / 2) * r) * ppm - 0.5
        offset = top_left + 0.5 * du + 0.5 * dv
        return np.array([[du[0], dv[0], offset[0]], [du[1], dv[1], offset[1]], [0.0, 0.0, 1.0]])
    # pixel index → pixel centre → ground (forward, right) → lawn metres → texture index
    centre = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    to_lawn = np.array([[f[0], r[0], o[0]], [f[1], r[1], o[1]], [0.0, 0.0, 1.0]])
    to_texture = np.array([[ppm, 0.0, -0.5], [0.0, ppm, -0.5], [0.0, 0.0, 1.0]])
    return to_texture @ to_lawn @ pixel_to_ground(view.optics, w, h) @ centre


def render_view(
    lawn: Lawn, pose: Pose, view: ViewSettings = _DEFAULT, *, out_w: int | None = None, out_h: int | None = None
) -> np.ndarray:
    """What the camera sees at ``pose``: the lawn as it looks now, ahead of the blades (geometry only: no light, no sensor).

    Args:
        lawn: the lawn; its current texture is read (cuts show).
        pose: the robot's pose.
        view: the view and output size; ``out_w``/``out_h`` override its size.
    Returns:
        out_h×out_w×3 uint8 BGR.
    """
    w, h = out_w or view.out_w, out_h or view.out_h
    if view.outside == "reflect":
        border, value = cv2.BORDER_REFLECT_101, 0
    else:
        border, value = cv2.BORDER_CONSTANT, _PAVING
    flags = _INTERP[view.interpolation] | cv2.WARP_INVERSE_MAP
    if _top_down(view):
        return cv2.warpAffine(lawn.texture, _warp(lawn, pose, view, w, h)[:2], (w, h), flags=flags, borderMode=border, borderValue=value)
    k = view.optics.supersample
    big = cv2.warpPerspective(lawn.texture, _warp(lawn, pose, view, w * k, h * k), (w * k, h * k), flags=flags, borderMode=border,
                              borderValue=value)
    return big if k == 1 else cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def view_truth(
    lawn: Lawn, pose: Pose, view: ViewSettings = _DEFAULT, *, samples: tuple[int, int] = (32, 18), intact_only: bool = True
) -> float:
    """Share of the viewed ground that is plant, by the ground-truth cells (for evaluation).

    The view is sampled on a ``samples`` (across, along) grid — of the rectangle top-down, of the
    image in perspective (so near ground, which fills more of the frame, counts more, as it does
    for the camera); points beyond the lawn are left out. With ``intact_only`` a lost plant no
    longer counts: the camera sees stubble there.

    Returns:
        In [0, 1]; 0.0 when the whole view lies beyond the lawn.
    """
    o, f, r = _frame(pose)
    ground = ground_of_pixels(view, *samples)
    dd, ss = ground[..., 0], ground[..., 1]
    x = o[0] + dd * f[0] + ss * r[0]
    y = o[1] + dd * f[1] + ss * r[1]
    row, col, inside = lawn.cell_at(np.stack([x, y], axis=-1))
    if not inside.any():
        return 0.0
    row, col = row[inside], col[inside]
    plant = lawn.kind[row, col] > 0
    if intact_only:
        plant &= lawn.state[row, col] != CellState.LOST
    return float(plant.mean())
