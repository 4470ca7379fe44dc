"""Cells of a rarity map on the ground (shared.ground): the sim's view exactly, a homography from four points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.ground import HomographyModel, ViewModel, cell_centres, cell_grid, cell_radii, spots_of_cells, to_lawn
from shared.lawn import Lawn, LawnSettings, Pose, ViewSettings, render_view


def test_the_view_models_cells_are_where_the_sim_renders_them():
    """A mark painted at a cell's ground point shows up in that cell of the rendered view."""
    lawn = Lawn.generate(LawnSettings(width_m=3, height_m=2, seed=0))
    view = ViewSettings()
    pose = Pose(1.2, 0.9, math.radians(30))
    model = ViewModel(ahead_m=view.ahead_m, width_m=view.width_m, depth_m=view.depth_m)
    centres = cell_centres(model, (14, 14))
    for row, col in [(0, 0), (3, 11), (13, 6)]:
        x, y = to_lawn(centres[row, col], pose)
        px, py = int(x * lawn.px_per_m), int(y * lawn.px_per_m)
        lawn.texture[py - 1 : py + 2, px - 1 : px + 2] = (255, 0, 255)
        image = render_view(lawn, pose, view)
        h, w = image.shape[:2]
        magenta = (image[..., 0] > 200) & (image[..., 1] < 60) & (image[..., 2] > 200)
        vs, us = np.nonzero(magenta)
        assert len(us), f"the mark of cell {(row, col)} is not in the view"
        assert int(vs.mean() / h * 14) == row and int(us.mean() / w * 14) == col
        lawn.texture[py - 1 : py + 2, px - 1 : px + 2] = lawn.grass_texture[py - 1 : py + 2, px - 1 : px + 2]


def test_a_homography_through_four_measured_points_maps_them_and_the_view_it_stands_for():
    view = ViewModel()
    corners_uv = [(0, 0), (1, 0), (1, 1), (0, 1)]
    ground = [tuple(float(c) for c in (view.homography() @ [u, v, 1])[:2]) for u, v in corners_uv]
    model = HomographyModel(image_points=corners_uv, ground_points=ground)
    np.testing.assert_allclose(cell_centres(model, (14, 14)), cell_centres(view, (14, 14)), atol=1e-6)
    np.testing.assert_allclose(cell_radii(model, (14, 14)), cell_radii(view, (14, 14)), atol=1e-6)


def test_a_tilted_camera_sees_far_cells_larger():
    """A real camera looking ahead: the far row of cells covers more ground than the near one."""
    model = HomographyModel(image_points=[(0, 0), (1, 0), (1, 1), (0, 1)],
                            ground_points=[(0.8, -0.4), (0.8, 0.4), (0.25, 0.15), (0.25, -0.15)])
    radii = cell_radii(model, (14, 14))
    assert radii[0].mean() > 2 * radii[-1].mean()


def test_four_points_on_a_line_are_refused():
    with pytest.raises(ValueError, match="lie on a line"):
        HomographyModel(image_points=[(0, 0), (0.5, 0.5), (1, 1), (0.2, 0.2)],
                        ground_points=[(1, 0), (1, 1), (0, 1), (0, 0)]).homography()


@pytest.mark.parametrize("axes, right", [("y-down", (0.0, 1.0)), ("y-up", (0.0, -1.0))])
def test_right_of_the_heading_depends_on_the_lawn_frames_handedness(axes, right):
    """Heading 0 points along +x; its right is +y in the sim's y-down frame and −y in an ENU one."""
    got = to_lawn(np.array([[0.0, 1.0]]), (2.0, 3.0, 0.0), axes)[0]
    np.testing.assert_allclose(got, (2.0 + right[0], 3.0 + right[1]))


def test_spared_cells_become_spots_through_one_cached_grid():
    """The one cells → spots conversion: each spared cell's centre and radius, in row-major order, then on the lawn."""
    model, spared = ViewModel(), np.zeros((14, 14), bool)
    spared[2, 5] = spared[9, 1] = True
    ahead, lawn = spots_of_cells(model, spared, (1.0, 2.0, math.pi / 2), dtype=np.float32)
    centres, radii = cell_centres(model, (14, 14)), cell_radii(model, (14, 14))
    np.testing.assert_allclose(ahead, [[*centres[2, 5], radii[2, 5]], [*centres[9, 1], radii[9, 1]]], rtol=1e-6)
    np.testing.assert_allclose(lawn[:, :2], to_lawn(ahead[:, :2].astype(np.float64), (1.0, 2.0, math.pi / 2)), atol=1e-6)
    assert ahead.dtype == lawn.dtype == np.float32 and spots_of_cells(model, spared)[1] is None
    assert cell_grid(ViewModel(), (14, 14))[0] is cell_grid(model, (14, 14))[0]  # solved once per camera and grid
    assert not cell_grid(model, (14, 14))[0].flags.writeable
