"""What a calibration says about the ground: the homography both ways, the view's footprint, each cell's size.

Pure numpy on the :class:`shared.ground.HomographyModel` the printed TOML block stands for, so the
picture and the numbers describe exactly what the density service will use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.ground import HomographyModel, ViewModel, project

__all__ = ["GRID", "Calibration", "Footprint", "calibration", "camera_points"]

#: The rarity map's grid: the embedder's patch grid at 224 input (``shared.backbones.Backbone.patch_grid``).
GRID = (14, 14)
#: The image's corners in the order the points are asked for: far-left, far-right, near-right, near-left.
CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@dataclass(frozen=True)
class Footprint:
    """The ground the whole photo covers, metres from the blade centre."""

    near_m: float         # the nearest forward distance of the near (bottom) edge
    far_m: float          # the farthest forward distance of the far (top) edge
    centre_m: float       # forward distance of the image centre
    near_width_m: float   # across the near edge
    far_width_m: float    # across the far edge
    corners: np.ndarray   # (4, 2) forward, right of far-left, far-right, near-right, near-left


@dataclass(frozen=True)
class Calibration:
    """A checked camera model and what it implies.

    Attributes:
        model: the homography block the TOML prints (its rounded numbers, exactly).
        to_ground: 3×3, (u, v, 1) → (forward, right, 1).
        to_image: 3×3, its inverse; drawing a ground line over the photo goes through it.
        footprint: where the photo lies on the ground.
        cell_size: (gh, gw, 2) each rarity cell's size across and along the heading, metres.
        cell_centres: (gh, gw, 2) forward, right of each cell's centre (``shared.ground.cell_centres``).
    """

    model: HomographyModel
    to_ground: np.ndarray
    to_image: np.ndarray
    footprint: Footprint
    cell_size: np.ndarray
    cell_centres: np.ndarray

    def ground_to_image(self, ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(…, 2) forward, right → ((…, 2) u, v; (…,) bool: on the photo, on the camera's side of the horizon)."""
        uv, w = project(self.to_image, ground)
        side = np.sign(project(self.to_image, self.footprint.corners)[1][0])
        inside = (w * side > 0) & np.all((uv >= -1e-9) & (uv <= 1 + 1e-9), axis=-1)
        return uv, inside


def camera_points(camera: ViewModel | HomographyModel) -> tuple[np.ndarray, np.ndarray]:
    """A camera block's four (u, v) image points and (forward, right) ground points; a view: its rectangle's corners."""
    if isinstance(camera, HomographyModel):
        return np.asarray(camera.image_points, np.float64), np.asarray(camera.ground_points, np.float64)
    ground, _ = project(camera.homography(), CORNERS)
    return CORNERS.copy(), ground


def calibration(image: np.ndarray, ground: np.ndarray, grid: tuple[int, int] = GRID,
                frame_size: tuple[int, int] | None = None) -> Calibration:
    """The model through four checked pairs ((4, 2) u, v and (4, 2) forward, right), rounded as printed, for ``frame_size`` frames."""
    from shared.ground import cell_centres

    model = HomographyModel(image_points=[(round(float(u), 6), round(float(v), 6)) for u, v in image],
                            ground_points=[(round(float(f), 4), round(float(r), 4)) for f, r in ground], frame_size=frame_size)
    h = model.homography()
    corners, _ = project(h, CORNERS)
    (fl, fr, nr, nl) = corners
    footprint = Footprint(
        near_m=float(min(nr[0], nl[0])), far_m=float(max(fl[0], fr[0])), centre_m=float(project(h, np.array([0.5, 0.5]))[0][0]),
        near_width_m=float(np.linalg.norm(nr - nl)), far_width_m=float(np.linalg.norm(fr - fl)), corners=corners,
    )
    gh, gw = grid
    v, u = np.meshgrid(np.arange(gh + 1) / gh, np.arange(gw + 1) / gw, indexing="ij")
    c, _ = project(h, np.stack([u, v], -1))
    across = (np.linalg.norm(c[:-1, 1:] - c[:-1, :-1], axis=-1) + np.linalg.norm(c[1:, 1:] - c[1:, :-1], axis=-1)) / 2
    along = (np.linalg.norm(c[1:, :-1] - c[:-1, :-1], axis=-1) + np.linalg.norm(c[1:, 1:] - c[:-1, 1:], axis=-1)) / 2
    return Calibration(model=model, to_ground=h, to_image=np.linalg.inv(h), footprint=footprint,
                       cell_size=np.stack([across, along], -1), cell_centres=cell_centres(model, grid))
