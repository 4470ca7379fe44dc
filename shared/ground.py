"""From the camera's image to the ground: where each cell of a rarity map lies, relative to the blade.

A camera model maps normalised image coordinates — ``u`` across (0 left … 1 right), ``v`` down
(0 top, the far edge of the view … 1 bottom, the near edge) — to the ground in the robot's frame:
``forward`` metres ahead of the blade centre and ``right`` metres to its right. Two models, chosen
by ``type``:

* ``view``: the rectangle the simulator renders (``ahead_m``, ``width_m``, ``depth_m``), exactly;
* ``homography``: four image points and the four ground points under them (measured with a tape
  on the real robot, or with ``biomow calibrate``), the plane-to-plane map through them.

The robot frame becomes the lawn frame with the pose; which way "right" points depends on the
lawn frame's handedness: the simulator's y axis points down (image-like), so the right of heading
h is (−sin h, cos h); an east-north-up frame (y up, e.g. a ROS ``map``) has it at (sin h, −cos h).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.config import load_settings

__all__ = ["CameraFile", "CameraModel", "HomographyModel", "LawnAxes", "ViewModel", "cell_centres", "cell_grid", "cell_radii", "project",
           "read_camera_file", "spots_of_cells", "to_lawn", "view_on_lawn"]

LawnAxes = Literal["y-down", "y-up"]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Camera(_Frozen):
    """What every camera model has: the frame size it was made for."""

    frame_size: tuple[int, int] | None = Field(
        default=None, description="width x height in pixels of the frames the model was made for (None: any); a camera "
        "publishing frames of another size is refused with it",
    )

    @field_validator("frame_size")
    @classmethod
    def _positive(cls, size: tuple[int, int] | None) -> tuple[int, int] | None:
        if size is not None and not all(0 < n <= 16384 for n in size):
            raise ValueError("frame_size is [width, height] in pixels, each 1…16384")
        return size

    def size_problem(self, width: int, height: int) -> str | None:
        """Why this model cannot place the cells of ``width`` × ``height`` frames; None: it can."""
        if self.frame_size is None or tuple(self.frame_size) == (width, height):
            return None
        w, h = self.frame_size
        return f"the camera model is for {w}x{h} frames, the camera sends {width}x{height}"


class ViewModel(_Camera):
    """The simulator's view: a ground rectangle ``width_m`` × ``depth_m`` centred ``ahead_m`` in front of the blade."""

    type: Literal["view"] = "view"
    ahead_m: float = Field(0.3, ge=0, le=5)
    width_m: float = Field(0.32, gt=0.01, le=10)
    depth_m: float = Field(0.18, gt=0.01, le=10)

    def homography(self) -> np.ndarray:
        """3×3 map from (u, v, 1) to (forward, right, 1)."""
        far = self.ahead_m + self.depth_m / 2
        return np.array([[0.0, -self.depth_m, far], [self.width_m, 0.0, -self.width_m / 2], [0.0, 0.0, 1.0]])


class HomographyModel(_Camera):
    """A real camera: four image points (u, v in 0…1) and the ground points (forward, right metres) under them.

    Take them from a photo of four marks on the ground, measured from the blade centre, far pair
    first; ``biomow calibrate`` draws the grid this gives over the photo to check it.
    """

    type: Literal["homography"] = "homography"
    image_points: tuple[tuple[float, float], ...] = Field(description="4 × (u, v), 0…1 across and down the image")
    ground_points: tuple[tuple[float, float], ...] = Field(description="4 × (forward, right), metres from the blade centre")

    @field_validator("image_points", "ground_points")
    @classmethod
    def _four(cls, points: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
        if len(points) != 4 or any(len(p) != 2 or not all(math.isfinite(c) for c in p) for p in points):
            raise ValueError("give exactly four (a, b) pairs of finite numbers")
        return points

    @model_validator(mode="after")
    def _spans_a_plane(self) -> HomographyModel:
        # checked where the model is made (a settings file, a camera/model message), not first when a cell is placed
        if _area(self.image_points) < 1e-4 or _area(self.ground_points) < 1e-6:
            raise ValueError("the four image points, or the four ground points, lie on a line: no plane maps through them")
        return self

    def homography(self) -> np.ndarray:
        import cv2  # only where a homography is solved: the messages import this module

        src = np.asarray(self.image_points, np.float32)
        dst = np.asarray(self.ground_points, np.float32)
        return cv2.getPerspectiveTransform(src, dst).astype(np.float64)


def _area(points: tuple[tuple[float, float], ...]) -> float:
    """|area| of the quadrilateral through ``points`` in order (the shoelace formula, as cv2.contourArea)."""
    p = np.asarray(points, np.float64)
    x, y = p[:, 0], p[:, 1]
    return abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))) / 2


CameraModel = Annotated[ViewModel | HomographyModel, Field(discriminator="type")]


def project(h: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(…, 2) points through the 3×3 homography ``h`` → ((…, 2) mapped points, (…,) the homogeneous w).

    w's sign says which side of the horizon a point lies (``biomow calibrate``'s checks).
    """
    p = np.concatenate([points, np.ones((*points.shape[:-1], 1))], axis=-1) @ h.T
    return p[..., :2] / p[..., 2:3], p[..., 2]


def _apply(h: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(…, 2) image points through the 3×3 homography ``h`` → (…, 2) ground points."""
    return project(h, uv)[0]


def cell_centres(model: ViewModel | HomographyModel, grid: tuple[int, int]) -> np.ndarray:
    """(gh, gw, 2) ground points (forward, right metres from the blade centre) of each cell's centre."""
    gh, gw = grid
    v, u = np.meshgrid((np.arange(gh) + 0.5) / gh, (np.arange(gw) + 0.5) / gw, indexing="ij")
    return _apply(model.homography(), np.stack([u, v], -1))


def cell_radii(model: ViewModel | HomographyModel, grid: tuple[int, int]) -> np.ndarray:
    """(gh, gw) the radius of a circle about each cell's centre holding its four ground corners, metres."""
    gh, gw = grid
    v, u = np.meshgrid(np.arange(gh + 1) / gh, np.arange(gw + 1) / gw, indexing="ij")
    corners = _apply(model.homography(), np.stack([u, v], -1))
    centres = cell_centres(model, grid)
    four = [corners[:-1, :-1], corners[:-1, 1:], corners[1:, :-1], corners[1:, 1:]]
    return np.max([np.linalg.norm(c - centres, axis=-1) for c in four], axis=0)


@functools.lru_cache(maxsize=16)
def cell_grid(model: ViewModel | HomographyModel, grid: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(gh, gw, 2) cell centres and (gh, gw) radii (:func:`cell_centres`, :func:`cell_radii`), once per model and grid.

    Every view of a run has the same camera and grid, so the homography is solved once, not per
    frame. The arrays are shared: read-only.
    """
    centres, radii = cell_centres(model, grid), cell_radii(model, grid)
    centres.flags.writeable = radii.flags.writeable = False
    return centres, radii


def spots_of_cells(model: ViewModel | HomographyModel, spared: np.ndarray, pose: tuple[float, float, float] | None = None,
                   axes: LawnAxes = "y-down", dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray | None]:
    """A rarity map's spared cells as spots: the one cells → spots conversion (density, season, benches).

    Args:
        spared: (gh, gw) bool, the cells spared (row 0 the far edge of the view).
        pose: (x, y, heading) of the blade centre at capture; None: no lawn spots.
        dtype: of the spots (the bus carries float32); lawn spots are placed from them as rounded.
    Returns:
        (n, 3) forward, right, radius metres relative to the blade, in the spared cells' row-major
        order, and (n, 3) x, y, radius in the lawn frame at ``pose`` (None without one).
    """
    centres, radii = cell_grid(model, spared.shape)
    ahead = np.column_stack([centres[spared], radii[spared]]).astype(dtype, copy=False).reshape(-1, 3)
    if pose is None:
        return ahead, None
    xy = to_lawn(ahead[:, :2].astype(np.float64), pose, axes)
    return ahead, np.column_stack([xy, ahead[:, 2]]).astype(dtype, copy=False).reshape(-1, 3)


def view_on_lawn(model: ViewModel | HomographyModel, pose: tuple[float, float, float], axes: LawnAxes = "y-down") -> np.ndarray:
    """(4, 2) float32 lawn-frame corners of the ground the whole view shows, at ``pose`` (far left, far right, near right, near left).

    The actuator's ground rule (issue 34) lets the disc run only on ground such views covered.
    """
    corners = _apply(model.homography(), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))
    return to_lawn(corners, pose, axes).astype(np.float32)


def to_lawn(points: np.ndarray, pose: tuple[float, float, float], axes: LawnAxes = "y-down") -> np.ndarray:
    """(…, 2) robot-frame points (forward, right) at ``pose`` (x, y, heading) → (…, 2) lawn-frame x, y."""
    x, y, h = pose
    fwd = np.array([math.cos(h), math.sin(h)])
    right = np.array([-fwd[1], fwd[0]]) if axes == "y-down" else np.array([fwd[1], -fwd[0]])
    return np.array([x, y]) + points[..., :1] * fwd + points[..., 1:2] * right


class CameraFile(BaseModel):
    """A camera model file, as ``biomow calibrate --save`` writes it: one ``[camera]`` table (a camera reads it: ``model_file``)."""

    model_config = ConfigDict(extra="forbid")
    camera: CameraModel


def read_camera_file(path: str | Path) -> ViewModel | HomographyModel:
    """The model in a camera model file (TOML or JSON).

    Raises:
        shared.config.ConfigError: the file is missing, unreadable, or its ``[camera]`` table is not a valid model.
    """
    return load_settings(CameraFile, path).camera
