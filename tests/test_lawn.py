"""Unit tests of the lawn simulator's pure core (shared.lawn): lawn, robot, view, cutting, metrics, map."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from shared.lawn import (
    CellState,
    Lawn,
    LawnSettings,
    PhotoError,
    PlantSettings,
    Pose,
    Robot,
    RobotSettings,
    ViewSettings,
    blade_footprint,
    blade_sweep,
    compute_metrics,
    cut_along,
    find_photos,
    path_length,
    render_view,
    save_map,
    view_corners,
    view_truth,
)

FLOWERS = {"daisy": 1.0, "dandelion": 1.0, "buttercup": 1.0}
SMALL = dict(width_m=3.0, height_m=2.0, resolution=200)


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], float)


def colourful(img: np.ndarray) -> float:
    """Share of pixels that are not grass-green: flowers (yellow, white, purple)."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    return float((((h < 30) | (h > 95)) & (s > 80) | ((s < 70) & (v > 160))).mean())


def best_view_pose(lawn: Lawn, view: ViewSettings, want_plant: bool) -> Pose:
    """A heading-0 pose whose view is over the most plant (or over none at all)."""
    plant = (lawn.kind > 0).astype(np.float32)
    k = (math.ceil(view.depth_m / lawn.cell_m) + 2, math.ceil(view.width_m / lawn.cell_m) + 2)  # (along x, along y)
    score = cv2.boxFilter(plant, -1, k, normalize=True, borderType=cv2.BORDER_CONSTANT)
    margin = 8
    inner = score[margin:-margin, margin:-margin]
    r, c = np.unravel_index(np.argmax(inner) if want_plant else np.argmin(inner), inner.shape)
    cx, cy = (c + margin + 0.5) * lawn.cell_m, (r + margin + 0.5) * lawn.cell_m
    return Pose(cx - view.ahead_m, cy, 0.0)


@pytest.fixture(scope="module")
def default_lawn() -> Lawn:
    return Lawn.generate(LawnSettings(resolution=200))


@pytest.fixture(scope="module")
def flower_lawn() -> Lawn:
    return Lawn.generate(LawnSettings(**SMALL, seed=4, plants=PlantSettings(mix=FLOWERS, cover=0.2)))


def hand_lawn(size_m: float = 1.0, px_per_m: int = 100, cell_m: float = 0.05) -> Lawn:
    """Uniform grass with a red plant square at 0.4–0.6 m; mown texture uniform light green."""
    n = round(size_m * px_per_m)
    texture = np.full((n, n, 3), (40, 120, 50), np.uint8)
    kind = np.zeros((n, n), np.uint8)
    a, b = round(0.4 * px_per_m), round(0.6 * px_per_m)
    texture[a:b, a:b] = (0, 0, 200)
    kind[a:b, a:b] = 1
    mown = np.full_like(texture, (90, 170, 120))
    return Lawn(texture, kind, px_per_m=px_per_m, cell_m=cell_m, kind_names={1: "daisy"}, mown_texture=mown)


# ------------------------------------------------------------------ settings


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        (dict(resolution=30), "whole number of pixels"),
        (dict(width_m=6.01), "whole number of cells"),
        (dict(plants=dict(mix={"rose": 1.0})), "allowed"),
        (dict(plants=dict(count=(5, 2))), "min <= max"),
        (dict(colour="green"), "Extra inputs"),
        (dict(photos_dir="/no/such/folder"), "photos_dir"),
    ],
    ids=["cell-not-whole-px", "width-not-whole-cells", "unknown-kind", "count-range", "extra-field", "missing-photos-dir"],
)
def test_bad_settings_name_the_problem(kwargs, needle):
    with pytest.raises(ValidationError, match=needle):
        LawnSettings(**kwargs)


def test_lawn_rejects_mismatched_arrays():
    with pytest.raises(ValueError, match="texture must be"):
        Lawn(np.zeros((10, 20, 3), np.uint8), np.zeros((20, 20), np.uint8), px_per_m=100, cell_m=0.05, kind_names={})


# ------------------------------------------------------------------ the lawn


def test_generation_is_deterministic_by_seed():
    s = LawnSettings(width_m=2.0, height_m=1.0, resolution=100, seed=7)
    a, b, c = Lawn.generate(s), Lawn.generate(s), Lawn.generate(s.model_copy(update={"seed": 8}))
    np.testing.assert_array_equal(a.texture, b.texture)
    np.testing.assert_array_equal(a.kind, b.kind)
    assert not np.array_equal(a.texture, c.texture)
    assert not np.array_equal(a.kind, c.kind)


def test_ground_truth_matches_what_was_drawn():
    s = LawnSettings(**SMALL, seed=2)
    with_plants = Lawn.generate(s)
    grass_only = Lawn.generate(s.model_copy(update={"plants": PlantSettings(cover=0.0)}))
    assert not grass_only.kind.any()
    c = with_plants.cell_px
    diff = np.abs(with_plants.texture.astype(np.int16) - grass_only.texture).mean(axis=2)
    cell_diff = diff.reshape(with_plants.rows, c, with_plants.cols, c).mean(axis=(1, 3))
    plant_px = (with_plants.kind_px > 0).reshape(with_plants.rows, c, with_plants.cols, c).mean(axis=(1, 3))
    plant, bare = with_plants.kind > 0, plant_px == 0
    # Plants were drawn exactly where ground truth says plant, and nothing else changed.
    assert np.mean(cell_diff[plant] > 5) > 0.98  # dark weeds (dock, ground ivy) differ least from grass
    assert np.mean(cell_diff[bare] < 2) > 0.98
    assert plant_px[plant].min() >= 0.5


def test_default_lawn_has_a_realistic_plant_mix(default_lawn):
    assert 0.08 <= default_lawn.plant_share() <= 0.25
    assert (default_lawn.rows, default_lawn.cols) == (80, 120)
    assert default_lawn.texture.shape == (800, 1200, 3)
    kinds = set(np.unique(default_lawn.kind)) - {0}
    assert len(kinds) >= 6
    assert all(default_lawn.kind_names[k] for k in kinds)


def test_patch_count_overrides_cover():
    lawn = Lawn.generate(LawnSettings(width_m=2.0, height_m=2.0, resolution=100, plants=PlantSettings(count=(0, 0))))
    assert not lawn.kind.any()


# ------------------------------------------------------------------ the robot


def test_robot_is_deterministic_by_seed():
    def trace(seed: int) -> list[Pose]:
        robot = Robot(RobotSettings(seed=seed), 6.0, 4.0)
        return [robot.step(0.5) for _ in range(300)]

    assert trace(1) == trace(1)
    assert trace(1) != trace(2)


def test_robot_stays_inside_and_covers_most_of_the_lawn():
    settings = RobotSettings(seed=3)
    n = 120  # 6 m × 4 m at 5 cm cells, 1 px per cell: coverage only
    lawn = Lawn(np.zeros((80, n, 3), np.uint8), np.zeros((80, n), np.uint8), px_per_m=20, cell_m=0.05, kind_names={})
    robot = Robot(settings, 6.0, 4.0)
    m = settings.margin
    xs, ys = [], []
    while robot.odometer_m < 350:
        robot.step(0.5)
        for p in robot.last_waypoints:
            xs.append(p.x)
            ys.append(p.y)
        cut_along(lawn, robot.last_waypoints, settings.blade_width_m, blade_on=False)
    xs, ys = np.array(xs), np.array(ys)
    assert xs.min() >= m - 1e-9 and xs.max() <= 6.0 - m + 1e-9
    assert ys.min() >= m - 1e-9 and ys.max() <= 4.0 - m + 1e-9
    assert robot.turns > 30
    assert lawn.visited.mean() > 0.8
    # The blades reach every edge of the lawn.
    assert lawn.visited[:, 0].any() and lawn.visited[:, -1].any() and lawn.visited[0].any() and lawn.visited[-1].any()


def test_robot_turns_back_into_the_lawn_at_the_boundary():
    settings = RobotSettings(start=(0.5, 2.0, math.pi), turn_spread_deg=60, seed=5)
    robot = Robot(settings, 6.0, 4.0)
    while robot.turns == 0 or robot.turning:
        robot.step(0.05)
    assert robot.pose.x == pytest.approx(settings.margin, abs=0.05)
    assert abs(robot.pose.heading) <= math.radians(60) + 1e-9  # inward normal of the left edge is +x


def test_robot_rejects_a_start_outside_the_lawn():
    with pytest.raises(ValueError, match="outside"):
        Robot(RobotSettings(start=(7.0, 1.0, 0.0)), 6.0, 4.0)


# ------------------------------------------------------------------ cutting


def test_cutting_mows_grass_loses_plants_and_changes_the_texture():
    lawn = hand_lawn()
    before = lawn.texture.copy()
    report = cut_along(lawn, [Pose(0.2, 0.5, 0.0), Pose(0.8, 0.5, 0.0)], 0.2, blade_on=True)
    band = slice(8, 12)  # cell centres 0.425–0.575 m lie within 0.1 m of y = 0.5
    assert (lawn.state[band, 8:12] == CellState.LOST).all()
    assert (lawn.state[band, 3:8] == CellState.MOWN).all() and (lawn.state[band, 12:17] == CellState.MOWN).all()
    assert (lawn.state[:7] == CellState.INTACT).all() and (lawn.state[13:] == CellState.INTACT).all()
    assert report.lost == 16 and report.mown == int((lawn.state == CellState.MOWN).sum())
    # Under the blades the texture now looks mown (plants gone), elsewhere it is untouched.
    np.testing.assert_array_equal(lawn.texture[45:55, 25:75], np.full((10, 50, 3), (90, 170, 120), np.uint8))
    np.testing.assert_array_equal(lawn.texture[:35], before[:35])
    # Cutting again changes nothing more.
    again = cut_along(lawn, [Pose(0.2, 0.5, 0.0), Pose(0.8, 0.5, 0.0)], 0.2, blade_on=True)
    assert (again.mown, again.lost) == (0, 0)


def test_driving_with_blades_off_only_visits():
    lawn = hand_lawn()
    before = lawn.texture.copy()
    report = lawn.drive_over(blade_footprint(Pose(0.5, 0.5, 0.0), 0.3), blade_on=False)
    assert report.cells > 0 and (report.mown, report.lost) == (0, 0)
    assert lawn.visited.sum() == report.cells
    assert (lawn.state == CellState.INTACT).all()
    np.testing.assert_array_equal(lawn.texture, before)


def test_blade_sweep_is_gap_free_over_a_long_step():
    lawn = hand_lawn(size_m=2.0)
    cut_along(lawn, [Pose(0.15, 1.0, 0.0), Pose(1.85, 1.0, 0.0)], 0.2, blade_on=True)
    assert (lawn.state[19:21, 2:38] != CellState.INTACT).all()
    polys = blade_sweep([Pose(0, 0, 0), Pose(1, 0, 0), Pose(1, 1, 0)], 0.2)
    assert len(polys) == 2


# ------------------------------------------------------------------ the camera view


def test_view_is_oriented_like_a_forward_camera():
    n, ppm = 200, 100  # 2 m × 2 m, four coloured quadrants
    tex = np.zeros((n, n, 3), np.uint8)
    tex[:100, :100], tex[:100, 100:] = (255, 0, 0), (0, 255, 0)  # y < 1: x < 1 blue, x > 1 green
    tex[100:, :100], tex[100:, 100:] = (0, 0, 255), (255, 255, 255)  # y > 1: x < 1 red, x > 1 white
    lawn = Lawn(tex, np.zeros((n, n), np.uint8), px_per_m=ppm, cell_m=0.05, kind_names={})
    view = ViewSettings()
    img = render_view(lawn, Pose(1.0 - view.ahead_m, 1.0, 0.0), view)  # facing +x, view centred at (1, 1)
    assert img.shape == (256, 455, 3) and img.dtype == np.uint8
    q = lambda a, b: img[a, b].reshape(-1, 3).mean(axis=0)  # noqa: E731
    far, near, left, right = slice(0, 100), slice(156, 256), slice(0, 200), slice(255, 455)
    np.testing.assert_allclose(q(far, left), (0, 255, 0), atol=2)  # far = +x, left = −y
    np.testing.assert_allclose(q(far, right), (255, 255, 255), atol=2)
    np.testing.assert_allclose(q(near, left), (255, 0, 0), atol=2)
    np.testing.assert_allclose(q(near, right), (0, 0, 255), atol=2)
    assert render_view(lawn, Pose(1.0, 1.0, 0.0), out_w=224, out_h=128).shape == (128, 224, 3)


def test_view_turns_with_the_heading(default_lawn):
    view = ViewSettings()
    centre = np.array([3.0, 2.0])
    imgs = []
    for heading in (0.4, 0.4 + math.pi):
        f = np.array([math.cos(heading), math.sin(heading)])
        x, y = centre - view.ahead_m * f
        imgs.append(render_view(default_lawn, Pose(x, y, heading), view).astype(np.int16))
    assert np.abs(np.rot90(imgs[0], 2) - imgs[1]).mean() < 4


def test_view_over_plants_is_colourful_and_true(flower_lawn):
    view = ViewSettings()
    plant_pose = best_view_pose(flower_lawn, view, want_plant=True)
    grass_pose = best_view_pose(flower_lawn, view, want_plant=False)
    plant_img, grass_img = render_view(flower_lawn, plant_pose, view), render_view(flower_lawn, grass_pose, view)
    assert colourful(plant_img) > 0.08
    assert colourful(grass_img) < 0.02
    assert plant_img[..., 2].mean() > grass_img[..., 2].mean() + 15  # flowers are redder than grass (BGR)
    assert view_truth(flower_lawn, plant_pose, view) > 0.6
    assert view_truth(flower_lawn, grass_pose, view) == 0.0


def test_camera_sees_a_cut_on_the_next_pass():
    lawn = Lawn.generate(LawnSettings(**SMALL, seed=4, plants=PlantSettings(mix=FLOWERS, cover=0.2)))
    view = ViewSettings()
    pose = best_view_pose(lawn, view, want_plant=True)
    before = render_view(lawn, pose, view)
    grown = view.model_copy(update={"width_m": view.width_m + 0.1, "depth_m": view.depth_m + 0.1})
    lawn.cut(view_corners(pose, grown))  # every cell the view touches, not only those with their centre in it
    after = render_view(lawn, pose, view)
    assert view_truth(lawn, pose, view) < 0.05
    assert view_truth(lawn, pose, view, intact_only=False) > 0.6
    assert colourful(after) < 0.02 < colourful(before)
    assert after[..., 1].mean() > before[..., 1].mean() - 60  # still a green lawn


def test_view_truth_beyond_the_lawn_is_zero():
    lawn = hand_lawn()
    assert view_truth(lawn, Pose(5.0, 5.0, 0.0)) == 0.0


# ------------------------------------------------------------------ metrics


def corner_lawn() -> Lawn:
    """1 m × 1 m, 4 × 4 cells of 0.25 m; plants in the four corners (kinds 1, 1, 2, 2)."""
    kind = np.zeros((4, 4), np.uint8)
    kind[0, 0] = kind[0, 3] = 1
    kind[3, 0] = kind[3, 3] = 2
    return Lawn(np.zeros((4, 4, 3), np.uint8), kind, px_per_m=4, cell_m=0.25, kind_names={1: "daisy", 2: "clover"})


def test_metrics_on_a_hand_made_case():
    lawn = corner_lawn()
    lawn.cut(rect(0.0, 0.0, 0.5, 1.0))  # left half: plants (0,0) and (3,0) lost, 6 grass cells mown
    lawn.drive_over(rect(0.5, 0.0, 1.0, 0.5), blade_on=False)  # top-right quarter, blades off
    m = compute_metrics(lawn, [(0, 0, 0), (3, 0, 0), (3, 4, 0)])
    assert m.plant_preserved == pytest.approx(0.5)
    assert m.grass_mown == pytest.approx(0.5)
    assert m.coverage == pytest.approx(12 / 16)
    assert m.path_length_m == pytest.approx(7.0)
    assert m.plant_preserved_visited == pytest.approx(1 / 3)
    assert m.grass_mown_visited == pytest.approx(6 / 9)
    assert (m.plant_cells, m.grass_cells, m.plant_lost_cells, m.grass_mown_cells) == (4, 12, 2, 6)
    assert m.plant_area_m2 == pytest.approx(0.25)
    assert m.preserved_by_kind == {"clover": 0.5, "daisy": 0.5}
    assert json.loads(json.dumps(m.to_dict()))["plant_preserved"] == 0.5


def test_metrics_of_an_untouched_lawn_without_plants():
    lawn = Lawn(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint8), px_per_m=4, cell_m=0.25, kind_names={})
    m = compute_metrics(lawn)
    assert m.plant_preserved is None and m.grass_mown == 0.0 and m.coverage == 0.0 and m.path_length_m == 0.0
    assert path_length([]) == 0.0


# ------------------------------------------------------------------ the map


def test_map_png_is_a_valid_image(tmp_path):
    lawn = Lawn.generate(LawnSettings(**SMALL, seed=1))
    settings = RobotSettings(seed=1)
    robot = Robot(settings, lawn.width_m, lawn.height_m)
    poses, flags = [robot.pose], [False]
    for i in range(400):
        robot.step(0.5)
        on = i % 40 < 30
        cut_along(lawn, robot.last_waypoints, settings.blade_width_m, on)
        poses.append(robot.pose)
        flags.append(on)
    out = save_map(lawn, poses, flags, tmp_path / "out" / "map.png", title="test run")
    img = cv2.imread(str(out))
    assert img is not None
    assert img.shape[0] >= 500 and img.shape[1] >= 1000
    assert len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 200  # a picture, not a blank canvas
    with pytest.raises(ValueError, match="one flag per pose"):
        save_map(lawn, poses, flags[:-1], tmp_path / "bad.png")


# ------------------------------------------------------------------ photos


def write_photos(root) -> None:
    rng = np.random.default_rng(0)
    (root / "grass").mkdir()
    (root / "plants" / "poppy").mkdir(parents=True)
    for i in range(2):
        g = np.clip(rng.normal((40, 130, 50), 18, (96, 128, 3)), 0, 255).astype(np.uint8)
        cv2.imwrite(str(root / "grass" / f"lawn{i}.jpg"), g)
    cv2.imwrite(str(root / "my_Grass.png"), np.full((64, 64, 3), (45, 125, 55), np.uint8))
    daisy = np.full((80, 80, 3), (240, 240, 240), np.uint8)
    cv2.circle(daisy, (40, 40), 12, (20, 200, 250), -1)
    cv2.imwrite(str(root / "daisy_01.png"), daisy)
    cv2.imwrite(str(root / "plants" / "poppy" / "a.png"), np.full((60, 90, 3), (30, 30, 220), np.uint8))
    rgba = np.zeros((64, 64, 4), np.uint8)
    cv2.circle(rgba, (32, 32), 24, (230, 60, 60, 255), -1)  # blue disc on a transparent square
    cv2.imwrite(str(root / "bluebell-3.png"), rgba)


def test_photos_are_sorted_into_grass_and_plants(tmp_path):
    write_photos(tmp_path)
    photos = find_photos(tmp_path)
    assert sorted(p.name for p in photos.grass) == ["lawn0.jpg", "lawn1.jpg", "my_Grass.png"]
    assert sorted(k for _, k in photos.plants) == ["bluebell", "daisy", "poppy"]


def test_lawn_from_photos(tmp_path):
    write_photos(tmp_path)
    s = LawnSettings(width_m=2.0, height_m=2.0, resolution=100, photos_dir=tmp_path, plants=PlantSettings(cover=0.2))
    lawn = Lawn.generate(s)
    assert lawn.kind_names == {1: "bluebell", 2: "daisy", 3: "poppy"}
    assert 0.1 <= lawn.plant_share() <= 0.35
    c = lawn.cell_px
    cell_bgr = lawn.texture.reshape(lawn.rows, c, lawn.cols, c, 3).mean(axis=(1, 3))
    grass = cell_bgr[lawn.kind == 0]
    assert (grass[:, 1] > grass[:, 0] + 30).mean() > 0.9 and (grass[:, 1] > grass[:, 2] + 30).mean() > 0.9
    poppy, bluebell = cell_bgr[lawn.kind == 3], cell_bgr[lawn.kind == 1]
    assert len(poppy) and (poppy[:, 2] > poppy[:, 1] + 50).mean() > 0.9
    assert len(bluebell) and (bluebell[:, 0] > bluebell[:, 1] + 50).mean() > 0.9
    np.testing.assert_array_equal(Lawn.generate(s).texture, lawn.texture)


def test_photos_dir_without_images_or_with_a_broken_one(tmp_path):
    (tmp_path / "notes.txt").write_text("no images here")
    with pytest.raises(PhotoError, match="no images"):
        Lawn.generate(LawnSettings(width_m=1.0, height_m=1.0, resolution=100, photos_dir=tmp_path))
    (tmp_path / "grass.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(PhotoError, match="grass.jpg"):
        Lawn.generate(LawnSettings(width_m=1.0, height_m=1.0, resolution=100, photos_dir=tmp_path))


def test_a_point_maps_to_its_truth_cell_and_a_point_beyond_the_lawn_to_none():
    from shared.lawn import Lawn, LawnSettings

    lawn = Lawn.generate(LawnSettings(width_m=1.0, height_m=0.5, seed=0))
    rows, cols, inside = lawn.cell_at(np.array([[0.07, 0.12], [-0.01, 0.2], [0.3, 0.5], [0.999, 0.499]]))
    assert inside.tolist() == [True, False, False, True]
    assert (rows[0], cols[0]) == (int(0.12 / lawn.cell_m), int(0.07 / lawn.cell_m))
    assert (0 <= rows).all() and (rows < lawn.rows).all() and (0 <= cols).all() and (cols < lawn.cols).all()  # all index
