"""The simulated camera (issue 31 item 3): perspective from its mount, its published model, light, blur and noise."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from shared.ground import CameraFile, HomographyModel, ViewModel, cell_centres, project
from shared.lawn import Lawn, LawnSettings, OpticsSettings, PlantSettings, Pose, SimCamera, SimSourceSettings, ViewSettings
from shared.lawn.camera_view import camera_model, ground_of_pixels, render_view, view_corners, view_footprint, view_truth
from shared.lawn.optics import pixel_to_ground

REAL = ViewSettings(optics=OpticsSettings(preset="real"))
PERSPECTIVE = ViewSettings(optics=OpticsSettings(projection="perspective"))


@pytest.fixture(scope="module")
def lawn() -> Lawn:
    return Lawn.generate(LawnSettings(width_m=2.0, height_m=1.5, seed=3, resolution=200, plants=PlantSettings(count=(4, 4))))


def _flat(value: int = 120, n: int = 300, ppm: int = 100, texture: np.ndarray | None = None) -> Lawn:
    tex = np.full((n, n, 3), value, np.uint8) if texture is None else texture
    return Lawn(tex, np.zeros(tex.shape[:2], np.uint8), px_per_m=ppm, cell_m=0.05, kind_names={})


def test_easy_is_the_top_down_rectangle_bit_for_bit(lawn):
    """The easy preset renders exactly the warpAffine of the view rectangle the simulator always rendered."""
    pose, view = Pose(0.9, 0.7, 0.4), ViewSettings()
    o, f = np.array(pose[:2]), np.array([math.cos(pose.heading), math.sin(pose.heading)])
    r = np.array([-f[1], f[0]])
    ppm, w, h = lawn.px_per_m, view.out_w, view.out_h
    du, dv = r * (view.width_m / w) * ppm, -f * (view.depth_m / h) * ppm
    top_left = (o + (view.ahead_m + view.depth_m / 2) * f - (view.width_m / 2) * r) * ppm - 0.5
    offset = top_left + 0.5 * du + 0.5 * dv
    m = np.array([[du[0], dv[0], offset[0]], [du[1], dv[1], offset[1]]])
    before = cv2.warpAffine(lawn.texture, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT_101)
    assert np.array_equal(render_view(lawn, pose, view), before)
    camera = SimCamera(view)
    assert np.array_equal(camera.shoot(lawn, pose, 12.0, 0.3), before)
    assert camera_model(view) == ViewModel(frame_size=(455, 256))
    assert view_footprint(view) == pytest.approx((0.21, 0.39))


def test_a_ground_point_lands_on_the_pixel_the_model_gives():
    pose, ppm = Pose(1.0, 1.2, 0.6), 1000
    model = camera_model(PERSPECTIVE)
    assert isinstance(model, HomographyModel)
    image_of_ground = np.linalg.inv(model.homography())
    f = np.array([math.cos(pose.heading), math.sin(pose.heading)])
    r = np.array([-f[1], f[0]])
    for u, v in ((0.5, 0.5), (0.2, 0.85), (0.8, 0.15)):
        aim = project(model.homography(), np.array([u, v]))[0]  # (forward, right) near that image point
        col, row = np.floor((np.array(pose[:2]) + aim[0] * f + aim[1] * r) * ppm).astype(int)
        tex = np.zeros((2000, 2000, 3), np.uint8)
        tex[row, col] = 255  # one texture pixel, 1 mm: its centre is the ground point
        xy = (np.array([col, row]) + 0.5) / ppm - np.array(pose[:2])
        ground = np.array([xy @ f, xy @ r])
        want = project(image_of_ground, ground)[0] * (455, 256)
        img = render_view(_flat(texture=tex, ppm=ppm), pose, PERSPECTIVE)[..., 1].astype(float)
        ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]] + 0.5
        seen = np.array([(xs * img).sum(), (ys * img).sum()]) / img.sum()
        np.testing.assert_allclose(seen, want, atol=0.5)  # within half a pixel


def test_the_published_homography_round_trips_and_places_cells_as_rendered():
    model = camera_model(REAL)
    again = CameraFile.model_validate_json(CameraFile(camera=model).model_dump_json()).camera
    assert again == model and again.frame_size == (455, 256)
    np.testing.assert_allclose(again.homography() / again.homography()[2, 2], model.homography() / model.homography()[2, 2], atol=1e-9)
    # the density's cell centres are the ground the renderer puts under those pixels
    np.testing.assert_allclose(cell_centres(again, (14, 14)), ground_of_pixels(REAL, 14, 14), atol=1e-6)
    near, far = view_footprint(REAL)
    assert 0.25 < near < 0.35 and 0.5 < far < 0.6  # just past a Landroid's bumper, ~0.3 m deep
    corners = view_corners(Pose(0.0, 0.0, 0.0), REAL)
    assert np.linalg.norm(corners[1] - corners[0]) > 1.5 * np.linalg.norm(corners[2] - corners[3])  # far edge wider


def test_a_camera_that_sees_the_sky_is_refused():
    with pytest.raises(ValueError, match="below the horizon"):
        pixel_to_ground(OpticsSettings(projection="perspective", tilt_deg=15.0), 455, 256)
    with pytest.raises(ValueError, match="needs sun"):
        OpticsSettings(shadow=True)


def test_presets_set_switches_and_a_given_switch_wins():
    real = OpticsSettings(preset="real")
    assert real.projection == "perspective" and all((real.sun, real.cloud, real.shadow, real.drift, real.noise, real.motion_blur))
    assert OpticsSettings(preset="real", noise=False).noise is False
    easy = OpticsSettings()
    assert easy.projection == "top-down" and not any((easy.sun, easy.cloud, easy.shadow, easy.drift, easy.noise, easy.motion_blur))
    assert OpticsSettings.model_validate(real.model_dump(mode="json")) == real  # a settings file holds what was run
    from services.camera.settings import CameraSettings
    from shared.config import load_settings

    # a preset named over the defaults (biomow camera --set source.optics.preset=real) brings its switches
    camera = load_settings(CameraSettings, overrides={"source": {"optics": {"preset": "real"}}})
    assert camera.source.optics.projection == "perspective" and camera.source.optics.noise


def test_frames_are_seeded_and_reproducible(lawn):
    def run(seed: int) -> list[np.ndarray]:
        cam = SimCamera(REAL.model_copy(update={"optics": OpticsSettings(preset="real", seed=seed)}))
        return [cam.shoot(lawn, Pose(1.0, 0.7, 0.3 * i), 0.5 * i, 0.3) for i in range(4)]

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_a_passing_cloud_dims_the_sun_and_the_exposure_follows():
    view = ViewSettings(optics=OpticsSettings(sun=True, cloud=True, cloud_cover=0.5))
    lawn = _flat()
    cam = SimCamera(view)
    times = np.arange(0, 600, 5.0)
    clouds = [cam.cloud(t) for t in times]
    assert min(clouds) == 0.0 and max(clouds) == 1.0  # clear and clouded spells in ten minutes
    fine = [cam.cloud(t) for t in np.arange(0, 600, 0.5)]
    assert np.max(np.abs(np.diff(fine))) < 0.3  # a cloud's edge takes a few seconds (frames 0.5 s apart)
    frames, levels = [], []
    for t in times:
        frames.append(cam.shoot(lawn, Pose(1.5, 1.5, 0.0), t).mean())
        levels.append(cam.last.level)
    assert np.corrcoef(clouds, levels)[0, 1] < -0.9  # the light falls under a cloud
    assert np.std(frames) < 0.2 * np.std(levels) * np.mean(frames)  # and the auto-exposure (0.5 s) makes up for it
    # a sudden change (turning into the mower's own shadow) shows until the exposure catches up
    def turn(lag_s: float) -> float:
        optics = OpticsSettings(sun=True, shadow=True, sun_elevation_deg=(40, 40), auto_exposure_s=lag_s)
        cam = SimCamera(ViewSettings(optics=optics))
        cam.shoot(lawn, Pose(1.5, 1.5, cam.sun_azimuth), 0.0)  # facing the sun: the shadow falls behind
        return float(cam.shoot(lawn, Pose(1.5, 1.5, cam.sun_azimuth + math.pi), 0.5).mean())  # facing away, 0.5 s later

    assert turn(5.0) < turn(0.0) - 10


def test_the_mowers_shadow_falls_ahead_with_the_sun_behind():
    lawn = _flat()
    view = ViewSettings(optics=OpticsSettings(preset="real", cloud=False, drift=False, noise=False, sun_elevation_deg=(45, 45)))
    cam = SimCamera(view)
    behind = cam.sun_azimuth  # heading into the sun's azimuth puts the sun ahead; the opposite puts it behind
    into_sun = cam.shoot(lawn, Pose(1.5, 1.5, behind), 0.0)
    assert cam.last.shadow_share < 0.1
    away = cam.shoot(lawn, Pose(1.5, 1.5, behind + math.pi), 0.0)
    assert cam.last.shadow_share > 0.5
    near_rows = slice(200, 256)
    # the auto-exposure lifts the shadowed frame, but the shadow's near part stays darker than its lit far part
    assert away[near_rows].mean() < away[:40].mean() - 10
    assert abs(float(into_sun[near_rows].mean()) - float(into_sun[:40].mean())) < 10


def test_drift_wanders_frame_by_frame():
    lawn = _flat()
    cam = SimCamera(ViewSettings(optics=OpticsSettings(drift=True)))
    means = np.array([cam.shoot(lawn, Pose(1.5, 1.5, 0.0), 0.5 * i).reshape(-1, 3).mean(0) for i in range(40)])
    assert means.std(axis=0).min() > 0.5  # exposure and colour move
    assert np.abs(np.diff(means, axis=0)).max() < 10  # but smoothly


def test_sensor_noise_is_small_after_binning_and_grows_with_gain():
    lawn = _flat(60)
    clean = render_view(lawn, Pose(1.5, 1.5, 0.0), ViewSettings()).astype(float)
    binned = SimCamera(ViewSettings(optics=OpticsSettings(noise=True))).shoot(lawn, Pose(1.5, 1.5, 0.0), 0.0)
    raw = SimCamera(ViewSettings(optics=OpticsSettings(noise=True, binning=1.0))).shoot(lawn, Pose(1.5, 1.5, 0.0), 0.0)
    s_binned, s_raw = np.std(binned - clean), np.std(raw - clean)
    assert 0 < s_binned < 1.0 < s_raw  # the 1920 → 455 resize averages most of it away


def test_motion_blur_is_along_the_travel():
    rng = np.random.default_rng(0)
    lawn = _flat(texture=cv2.resize(rng.integers(0, 255, (300, 300, 3), dtype=np.uint8), (1200, 1200), interpolation=cv2.INTER_NEAREST),
                 ppm=400)
    view = ViewSettings(optics=OpticsSettings(projection="perspective", motion_blur=True, exposure_s=0.05, max_exposure_s=0.05))
    pose = Pose(1.0, 1.5, 0.0)
    still = SimCamera(view).shoot(lawn, pose, 0.0, 0.0).astype(float)
    cam = SimCamera(view)
    moving = cam.shoot(lawn, pose, 0.0, 0.3).astype(float)
    assert cam.last.blur_px > 10  # 15 mm of travel

    def energy(img: np.ndarray, axis: int) -> float:
        return float(np.abs(np.diff(img, axis=axis)).mean())

    along, across = energy(moving, 0) / energy(still, 0), energy(moving, 1) / energy(still, 1)
    assert along < 0.7 and along < across - 0.1, (along, across)  # down the image (the travel) more than across


def test_the_sim_source_publishes_the_view_it_renders():
    from services.camera.sources.sim import LawnDrive

    sim = SimSourceSettings().sim
    sim = sim.model_copy(update={"lawn": LawnSettings(width_m=2.0, height_m=2.0, resolution=100), "view": REAL})
    drive = LawnDrive(sim, 0.15)
    assert drive.camera_model() == camera_model(REAL)
    assert drive.view_depth_m == pytest.approx(view_footprint(REAL)[1] - view_footprint(REAL)[0])
    first = drive.look()
    drive.advance()
    assert drive.t_s == pytest.approx(0.5) and not np.array_equal(first, drive.look())
    assert view_truth(drive.lawn, drive.robot.pose, REAL) >= 0.0


def test_the_hold_covers_the_far_edge():
    base = SimSourceSettings()
    real = base.model_copy(update={"sim": base.sim.model_copy(update={"view": REAL})})
    assert real.spare_hold_frames() == pytest.approx((view_footprint(REAL)[1] + 0.1) / 0.15)
    assert base.spare_hold_frames() == pytest.approx((0.39 + 0.1) / 0.15)


def test_a_season_through_the_real_camera_repeats_for_its_seed(tmp_path):
    from services.tools.season.__main__ import cli

    config = tmp_path / "tiny.toml"
    config.write_text("frames = 40\nthumb_px = 64\njobs = 1\n[lawn]\nwidth_m = 1.5\nheight_m = 1.0\nresolution = 200\n"
                      "[strategies.biomow.core.patrol]\nswitch_after_n = 15\n[view.optics]\npreset = \"real\"\n")
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        assert cli(["--weeks", "1", "--out", str(out), "--config", str(config), "--seed", "3", "--strategies", "biomow",
                    "--no-progress"]) == 0
        runs.append((out / "season.csv").read_text())
    assert runs[0] == runs[1] and "biomow" in runs[0]
    settings = json.loads((tmp_path / "a" / "season.json").read_text())["settings"]
    assert settings["view"]["optics"]["projection"] == "perspective"


def test_the_synthetic_source_takes_the_real_camera_too():
    from services.camera.sources.sim import SyntheticSettings

    sim = SyntheticSettings(optics={"preset": "real", "seed": 2}).sim()
    assert sim.view.optics.projection == "perspective" and sim.view.optics.seed == 2
    assert camera_model(sim.view).frame_size == (455, 256) and camera_model(sim.view).type == "homography"
    with pytest.raises(ValueError, match="below the horizon"):  # a frame too tall for the mount: refused with the fix
        SyntheticSettings(width=256, height=455, optics={"preset": "real"})
