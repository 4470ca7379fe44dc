"""``biomow calibrate``: the printed [camera] block is the camera model, and the check picture draws it.

Real files throughout: a photo rendered from the lawn simulator and written to disk (top-down,
or warped as a tilted camera sees the ground), the density service's own settings loader.
"""

from __future__ import annotations

import math
import re
import tomllib

import cv2
import numpy as np
import pytest

from services.cli import main as biomow
from services.density.settings import DensityServiceSettings
from services.tools.calibrate.__main__ import cli
from shared.config import load_settings
from shared.ground import HomographyModel, ViewModel, cell_centres
from shared.lawn import Lawn, LawnSettings, Pose, ViewSettings, render_view
from tests.harness import REPO

GRID = (14, 14)
VIEW_CORNERS = ["0,0", "1,0", "1,1", "0,1"]
# far-left, far-right, near-right, near-left of the sim's default view (ahead 0.3, 0.32 x 0.18 m)
VIEW_GROUND = ["0.39,-0.16", "0.39,0.16", "0.21,0.16", "0.21,-0.16"]
TILTED_IMAGE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
TILTED_GROUND = [(0.8, -0.45), (0.8, 0.45), (0.25, 0.15), (0.25, -0.15)]


def _arg(points) -> list[str]:
    return [f"{a},{b}" for a, b in points]


@pytest.fixture(scope="module")
def tilted_photo(tmp_path_factory):
    """A 1280 x 720 photo of the sim's lawn as a camera tilted forward sees it (the ground under TILTED_GROUND)."""
    lawn = Lawn.generate(LawnSettings(width_m=2.0, height_m=2.0, seed=3))
    top = render_view(lawn, Pose(1.0, 1.4, -math.pi / 2), ViewSettings(ahead_m=0.5, width_m=1.0, depth_m=0.8, out_w=1000, out_h=800))
    w, h = 1280, 720
    unit_of_px = np.array([[1 / w, 0, 0.5 / w], [0, 1 / h, 0.5 / h], [0, 0, 1]])
    top_of_ground = np.array([[0, 1000, 499.5], [-1000, 0, 899.5], [0, 0, 1]])  # forward 0.1…0.9, right −0.5…0.5 at 1 mm/px
    camera = HomographyModel(image_points=TILTED_IMAGE, ground_points=TILTED_GROUND).homography()
    photo = cv2.warpPerspective(top, top_of_ground @ camera @ unit_of_px, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    path = tmp_path_factory.mktemp("photo") / "frame.png"
    assert cv2.imwrite(str(path), photo)
    return path


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = cli(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_the_printed_block_loads_into_the_density_settings_and_is_the_same_homography(tmp_path, tilted_photo, capsys):
    code, out, err = _run(capsys, "--photo", str(tilted_photo), "--out", str(tmp_path / "calib.png"),
                          "--image-points", *_arg(TILTED_IMAGE), "--ground-points", *_arg(TILTED_GROUND))
    assert code == 0, err
    pasted = tmp_path / "density.toml"
    pasted.write_text((REPO / "configs" / "density.toml").read_text() + "\n" + out)  # the whole output, appended
    settings = load_settings(DensityServiceSettings, pasted)
    assert isinstance(settings.camera, HomographyModel)
    want = HomographyModel(image_points=TILTED_IMAGE, ground_points=TILTED_GROUND).homography()
    np.testing.assert_allclose(settings.camera.homography(), want, rtol=1e-9, atol=1e-12)
    # ... and the file, given back with --config, gives the same block
    code, again, err = _run(capsys, "--photo", str(tilted_photo), "--out", str(tmp_path / "again.png"), "--config", str(pasted))
    assert code == 0, err
    assert tomllib.loads(again)["camera"] == tomllib.loads(out)["camera"]


def test_the_view_models_corners_give_its_cell_centres_within_a_millimetre(tmp_path, capsys):
    code, out, err = _run(capsys, "--demo", "--out", str(tmp_path / "calib.png"),
                          "--image-points", *VIEW_CORNERS, "--ground-points", *VIEW_GROUND)
    assert code == 0, err
    model = HomographyModel(**{k: v for k, v in tomllib.loads(out)["camera"].items() if k != "type"})
    got, want = cell_centres(model, GRID), cell_centres(ViewModel(), GRID)
    assert np.abs(got - want).max() < 1e-3


def test_the_demo_calibrates_the_sims_own_view(tmp_path, capsys):
    code, out, err = _run(capsys, "--out", str(tmp_path / "demo"))
    assert code == 0, err
    assert (tmp_path / "demo.png").is_file() and f"wrote {tmp_path / 'demo.png'}" in out
    model = HomographyModel(**{k: v for k, v in tomllib.loads(out)["camera"].items() if k != "type"})
    assert np.abs(cell_centres(model, GRID) - cell_centres(ViewModel(), GRID)).max() < 1e-3
    assert "0.210 to 0.390 m ahead" in out and "2.3 x 1.3 cm" in out


def test_the_footprint_and_cell_sizes_of_a_tilted_camera(tmp_path, tilted_photo, capsys):
    code, out, _ = _run(capsys, "--photo", str(tilted_photo), "--out", str(tmp_path / "calib.png"),
                        "--image-points", *_arg(TILTED_IMAGE), "--ground-points", *_arg(TILTED_GROUND))
    assert code == 0
    assert "0.250 to 0.800 m ahead" in out and "0.300 m wide at the near edge, 0.900 m at the far edge" in out
    far, near = [float(x) for x in re.findall(r"\(row \d+\) ([\d.]+) x", out)]
    assert far > 2 * near  # a camera looking ahead sees far cells larger


def test_the_picture_draws_the_ground_grid_over_the_photo(tmp_path, tilted_photo, capsys):
    out = tmp_path / "calib.png"
    code, _, err = _run(capsys, "--photo", str(tilted_photo), "--out", str(out),
                        "--image-points", *_arg(TILTED_IMAGE), "--ground-points", *_arg(TILTED_GROUND))
    assert code == 0, err
    photo = cv2.imread(str(tilted_photo))
    picture = cv2.imread(str(out))
    h, w = photo.shape[:2]
    drawn = picture[:h, :w].astype(int)  # a photo 900 px wide or more is the picture's top-left corner, unscaled
    assert np.abs(drawn - photo).max(axis=-1).mean() < 60  # still the photo, with lines on it
    # the ground line 0.1 m right of the blade centre, slanted in the image (no cell border runs along it),
    # mapped into the image independently of the tool
    to_image = np.linalg.inv(HomographyModel(image_points=TILTED_IMAGE, ground_points=TILTED_GROUND).homography())
    ground = np.column_stack([np.linspace(0.3, 0.75, 40), np.full(40, 0.1)])
    p = np.column_stack([ground, np.ones(40)]) @ to_image.T
    uv = p[:, :2] / p[:, 2:]
    x, y = np.round(uv[:, 0] * w).astype(int), np.round(uv[:, 1] * h).astype(int)
    changed = np.abs(drawn[y, x] - photo[y, x].astype(int)).max(axis=-1) > 40
    assert changed.mean() > 0.9, f"only {changed.mean():.0%} of the line 0.1 m right is drawn"


def test_biomow_calibrate_is_a_command(tmp_path, capsys):
    assert biomow(["calibrate", "--out", str(tmp_path / "c.png")]) == 0
    assert "[camera]" in capsys.readouterr().out


@pytest.mark.parametrize("image, ground, words", [
    (["0,0", "0.5,0.5", "1,1", "0.2,0.2"], VIEW_GROUND, "image points 1, 2 and 3 lie on a line"),
    (VIEW_CORNERS, ["0.2,0", "0.3,0", "0.4,0", "0.3,0.1"], "ground points 1, 2 and 3 lie on a line"),
    (VIEW_CORNERS[:3], VIEW_GROUND, "give exactly four points"),
    (VIEW_CORNERS, VIEW_GROUND[:3], "--ground-points: give exactly four points"),
    (["0,0", "nan,0", "1,1", "0,1"], VIEW_GROUND, "point 2 'nan,0' is not finite"),
    (VIEW_CORNERS, ["0.39,-0.16", "0.39,0.16", "0,0.16", "0.21,-0.16"], "ground point 3 (0, 0.16) is not in front of the blade"),
    (["0,0", "1,0", "0,1", "1,1"], VIEW_GROUND, "do not go round a convex four-sided shape"),
    (VIEW_CORNERS, ["0.39,0.16", "0.39,-0.16", "0.21,-0.16", "0.21,0.16"], "mirror image"),
    (["0.2,0.5", "0.8,0.5", "1,1", "0,1"], ["5,-0.45", "5,0.45", "0.25,0.15", "0.25,-0.15"], "horizon inside the photo"),
    (["0,0", "1.2,0", "1,1", "0,1"], VIEW_GROUND, "image point 2 (1.2, 0) is off the photo"),
    (VIEW_CORNERS, ["0.39", "0.39,0.16", "0.21,0.16", "0.21,-0.16"], "point 1 '0.39': give two numbers"),
], ids=["collinear-image", "collinear-ground", "three-image", "three-ground", "nan", "behind-blade", "bow-tie",
        "mirrored", "horizon", "off-photo", "not-a-pair"])
def test_bad_points_exit_2_naming_the_problem(tmp_path, capsys, image, ground, words):
    out = tmp_path / "calib.png"
    code, stdout, err = _run(capsys, "--out", str(out), "--image-points", *image, "--ground-points", *ground)
    assert code == 2 and stdout == ""
    assert err.startswith("biomow calibrate: ") and words in err, err
    assert not out.exists()


@pytest.mark.parametrize("block, words", [
    ('[camera]\ntype = "homography"\nimage_points = [[0, 0], [1, 0], [1, 1]]\nground_points = [[0.4, -0.1], [0.4, 0.1], [0.2, 0.1]]\n',
     "give exactly four"),
    ('[camera]\ntype = "homography"\nimage_points = [[0, 0], [0.5, 0.5], [1, 1], [0.2, 0.2]]\n'
     'ground_points = [[0.39, -0.16], [0.39, 0.16], [0.21, 0.16], [0.21, -0.16]]\n', "lie on a line"),
    ("[camera]\ntype = \"fisheye\"\n", "camera"),
], ids=["three-points", "collinear", "unknown-type"])
def test_a_bad_camera_block_in_config_exits_2(tmp_path, capsys, block, words):
    config = tmp_path / "density.toml"
    config.write_text(block)
    code, _, err = _run(capsys, "--demo", "--out", str(tmp_path / "c.png"), "--config", str(config))
    assert code == 2 and words in err, err


def test_pixels_are_taken_relative_to_the_photo(tmp_path, tilted_photo, capsys):
    code, out, err = _run(capsys, "--photo", str(tilted_photo), "--out", str(tmp_path / "c.png"), "--pixels",
                          "--image-points", "0,0", "1280,0", "1280,720", "0,720", "--ground-points", *_arg(TILTED_GROUND))
    assert code == 0, err
    assert tomllib.loads(out)["camera"]["image_points"] == [list(p) for p in TILTED_IMAGE]


def test_a_photo_that_is_not_an_image_exits_2(tmp_path, capsys):
    bad = tmp_path / "frame.jpg"
    bad.write_text("not a picture")
    code, _, err = _run(capsys, "--photo", str(bad), "--out", str(tmp_path / "c.png"),
                        "--image-points", *VIEW_CORNERS, "--ground-points", *VIEW_GROUND)
    assert code == 2 and "cannot read it as an image" in err


def _overlapping(boxes) -> list:
    return [(a, b) for i, a in enumerate(boxes) for b in boxes[i + 1:]
            if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]]


def test_a_label_is_moved_off_one_already_drawn_or_left_out():
    from services.tools.calibrate.picture import place

    taken: list = []
    first = place((60, 12), (2, 14), (100, 200, 3), taken)
    second = place((50, 12), (4, 16), (100, 200, 3), taken)
    assert first is not None and second is not None and not _overlapping(taken)
    crowded = [place((60, 12), (2, 50), (60, 200, 3), taken) for _ in range(10)]
    assert None in crowded and not _overlapping(taken)  # no room left: left out, never drawn over another


@pytest.mark.parametrize("ground", [TILTED_GROUND, [(0.9, -0.5), (0.9, 0.5), (0.2, 0.12), (0.2, -0.12)]], ids=["tilted", "wide"])
def test_the_grids_labels_do_not_overlap(ground):
    """The photo's top-left corner held both a forward line's label ("0.90 m") and a right line's ("-0.50")."""
    from services.tools.calibrate.geometry import calibration
    from services.tools.calibrate.picture import _on_ground, _on_photo

    cal = calibration(np.asarray(TILTED_IMAGE, float), np.asarray(ground, float))
    for draw in (lambda img, taken: _on_photo(img, cal, 0.1, 0.9, 2, taken),
                 lambda img, taken: _on_ground(img, cal, 0.1, 0.9, 2, 1500, taken)):
        taken: list = []
        draw(np.zeros((720, 1280, 3), np.uint8), taken)
        assert len(taken) >= 4 and not _overlapping(taken)
