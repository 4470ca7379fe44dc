"""Visual odometry (shared.visual_odometry): known motions of the simulated robot recovered from its views; untrusted views say so."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from shared.ground import HomographyModel, ViewModel
from shared.lawn import Lawn, LawnSettings, PlantSettings, Pose, ViewSettings, camera_model, render_view
from shared.lawn.optics import OpticsSettings
from shared.visual_odometry import VisualOdometry, VisualOdometrySettings, VisualStep, advance

VIEW = ViewSettings()
MODEL = ViewModel(ahead_m=VIEW.ahead_m, width_m=VIEW.width_m, depth_m=VIEW.depth_m, frame_size=(VIEW.out_w, VIEW.out_h))
START = Pose(1.2, 1.0, 0.4)
DT_NS = 100_000_000  # 10 fps


@pytest.fixture(scope="module")
def lawn() -> Lawn:
    return Lawn.generate(LawnSettings(width_m=3.0, height_m=2.0, seed=3, plants=PlantSettings(count=(6, 6))))


def moved(pose: Pose, forward: float, right: float, turn: float) -> Pose:
    """``pose`` after ``forward``, ``right`` metres in its own frame (y-down lawn) and then ``turn`` radians."""
    h = pose.heading
    return Pose(pose.x + forward * math.cos(h) - right * math.sin(h), pose.y + forward * math.sin(h) + right * math.cos(h), h + turn)


def two_views(lawn: Lawn, a: Pose, b: Pose, method: str | None = None, model: ViewModel | HomographyModel = MODEL,
              view: ViewSettings = VIEW) -> tuple[VisualStep | None, VisualStep | None]:
    """The steps of two views 0.1 s apart: None (the first), then a's to b's; ``method`` None: the default."""
    vo = VisualOdometry(model, VisualOdometrySettings() if method is None else VisualOdometrySettings(method=method))
    first = vo.step(render_view(lawn, a, view), 1)
    return first, vo.step(render_view(lawn, b, view), 1 + DT_NS)


MOTIONS = [(0.03, 0.0, 0.0), (0.045, 0.0, 0.0), (0.0, 0.0, 0.2), (0.0, 0.0, -0.15), (0.02, 0.0, 0.08), (0.01, 0.003, 0.0)]


# metres and degrees each method keeps to on these views (phase alone reads a turn from its halves' shifts: coarser)
TOLERANCE = {"phase-lk": (1e-3, 0.2), "phase-ecc": (1e-3, 0.2), "orb": (1.5e-3, 0.5), "phase": (3e-3, 0.8)}


@pytest.mark.parametrize("method", list(TOLERANCE))
@pytest.mark.parametrize("motion", MOTIONS, ids=lambda m: f"f{m[0]}_r{m[1]}_t{m[2]}")
def test_known_motion_is_recovered(lawn: Lawn, method: str, motion: tuple[float, float, float]) -> None:
    forward, right, turn = motion
    metres, degrees = TOLERANCE[method]
    first, step = two_views(lawn, START, moved(START, forward, right, turn), method)
    assert first is None
    assert step is not None and step.quality > 0.5, step
    assert step.forward_m == pytest.approx(forward, abs=metres)
    assert step.right_m == pytest.approx(right, abs=metres)
    assert step.turn_rad == pytest.approx(turn, abs=math.radians(degrees))
    assert step.mono_ns == 1 + DT_NS


@pytest.mark.parametrize("motion", [(0.03, 0.0, 0.0), (0.0, 0.0, 0.2), (0.02, 0.0, -0.08)], ids=["straight", "turn", "curve"])
def test_known_motion_is_recovered_through_a_perspective_camera(lawn: Lawn, motion: tuple[float, float, float]) -> None:
    # the simulator's camera in perspective (0.22 m up, tilted 50°): the homography the odometry is given is camera_model's
    view = ViewSettings(optics=OpticsSettings(projection="perspective"))
    model = camera_model(view)
    assert isinstance(model, HomographyModel)
    _, step = two_views(lawn, START, moved(START, *motion), model=model, view=view)
    assert step is not None and step.quality > 0.5, step
    assert step.forward_m == pytest.approx(motion[0], abs=5e-4)
    assert step.right_m == pytest.approx(motion[1], abs=5e-4)
    assert step.turn_rad == pytest.approx(motion[2], abs=math.radians(0.1))


def test_a_step_beyond_the_view_is_not_trusted(lawn: Lawn) -> None:
    # 0.2 m in 0.5 s (frames dropped): the 0.18 m deep view shares no ground with the last, whatever peak it finds
    vo = VisualOdometry(MODEL)
    vo.step(render_view(lawn, START, VIEW), 1)
    step = vo.step(render_view(lawn, moved(START, 0.2, 0.0, 0.0), VIEW), 1 + 5 * DT_NS)
    assert step is not None and step.quality == 0 and step.reason


def test_pose_integrated_from_steps_follows_the_truth(lawn: Lawn) -> None:
    vo = VisualOdometry(MODEL)
    truth, estimate = START, START
    for k in range(20):
        step = vo.step(render_view(lawn, truth, VIEW), 1 + k * DT_NS)
        if step is not None:
            assert step.quality > 0.5
            estimate = advance(estimate, step)
        truth = moved(truth, 0.03, 0.0, 0.05 if 8 <= k < 12 else 0.0)
    last = vo.step(render_view(lawn, truth, VIEW), 1 + 20 * DT_NS)
    estimate = advance(estimate, last)
    assert math.hypot(estimate[0] - truth.x, estimate[1] - truth.y) < 0.01
    assert estimate[2] == pytest.approx(truth.heading, abs=math.radians(1))


def test_y_up_lawn_turns_the_other_way(lawn: Lawn) -> None:
    b = moved(START, 0.0, 0.0, 0.1)
    vo = VisualOdometry(MODEL, VisualOdometrySettings(axes="y-up"))
    vo.step(render_view(lawn, START, VIEW), 1)
    step = vo.step(render_view(lawn, b, VIEW), 1 + DT_NS)
    assert step is not None and step.turn_rad == pytest.approx(-0.1, abs=0.01)


def test_reset_makes_the_next_frame_a_first(lawn: Lawn) -> None:
    vo = VisualOdometry(MODEL)
    image = render_view(lawn, START, VIEW)
    assert vo.step(image, 1) is None
    assert vo.step(image, 2) is not None
    vo.reset()
    assert vo.step(image, 3) is None


def _blank(image: np.ndarray) -> np.ndarray:
    return np.full_like(image, 40)


def _blurred(image: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(image, (0, 0), 12)


@pytest.mark.parametrize("spoil", [_blank, _blurred], ids=["blank", "blurred"])
def test_quality_falls_on_a_spoilt_view(lawn: Lawn, spoil) -> None:
    vo = VisualOdometry(MODEL)
    vo.step(render_view(lawn, START, VIEW), 1)
    step = vo.step(spoil(render_view(lawn, moved(START, 0.03, 0, 0), VIEW)), 1 + DT_NS)
    assert step is not None and step.quality == 0 and step.reason
    assert (step.forward_m, step.right_m, step.turn_rad) == (0.0, 0.0, 0.0)


def test_a_jump_the_mower_cannot_drive_is_not_trusted(lawn: Lawn) -> None:
    # a bump: the view jumps 4 cm sideways between two frames 0.1 s apart
    first, step = two_views(lawn, START, moved(START, 0.02, 0.04, 0.0))
    assert step is not None and step.quality == 0 and step.reason == "sideways"


@pytest.mark.parametrize(("image", "match"), [
    (np.zeros((256, 455), np.uint8), "uint8 BGR"),
    (np.zeros((256, 455, 3), np.float32), "uint8 BGR"),
    (np.zeros((256, 455, 4), np.uint8), "uint8 BGR"),
    (np.zeros((128, 200, 3), np.uint8), "455x256"),
    ([[1, 2, 3]], "uint8 BGR"),
], ids=["grey", "float", "bgra", "wrong-size", "list"])
def test_bad_frame_is_refused_clearly(image, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        VisualOdometry(MODEL).step(image, 1)


def test_time_must_move_on(lawn: Lawn) -> None:
    vo = VisualOdometry(MODEL)
    image = render_view(lawn, START, VIEW)
    vo.step(image, 10)
    with pytest.raises(ValueError, match="not after"):
        vo.step(image, 10)


def test_size_change_without_a_model_size_is_refused(lawn: Lawn) -> None:
    vo = VisualOdometry(MODEL.model_copy(update={"frame_size": None}))
    vo.step(render_view(lawn, START, VIEW), 1)
    with pytest.raises(ValueError, match="changed size"):
        vo.step(render_view(lawn, START, VIEW, out_w=300, out_h=170), 2)


def test_settings_refuse_unknown_fields_and_disordered_evidence() -> None:
    with pytest.raises(ValueError, match="extra"):
        VisualOdometrySettings(mthod="phase")
    with pytest.raises(ValueError, match="evidence_full"):
        VisualOdometrySettings(evidence_floor=0.9)


def test_a_camera_that_sees_no_ground_near_enough_is_refused_at_once() -> None:
    far = ViewModel(ahead_m=3.0, width_m=0.32, depth_m=0.18, frame_size=(455, 256))
    with pytest.raises(ValueError, match="no ground within"):
        VisualOdometry(far, VisualOdometrySettings(max_ahead_m=1.0))


def test_a_fast_mower_with_tick_jitter_keeps_its_steps(lawn: Lawn) -> None:
    # 0.6 m/s, a mower's top speed, ticks drawn 20 % late or early: the frames' stamps say 0.08-0.12 s while the ground moved
    # 6 cm each (the capture's moment drifts against the stamp) — no step may be refused as too fast (at 0.6 m/s a third were)
    vo = VisualOdometry(MODEL)
    rng = np.random.default_rng(0)
    pose, t = START, 1
    vo.step(render_view(lawn, pose, VIEW), t)
    steps = []
    for _ in range(12):
        pose = moved(pose, 0.06, 0.0, 0.0)
        t += round(DT_NS * rng.uniform(0.8, 1.2))
        steps.append(vo.step(render_view(lawn, pose, VIEW), t))
    assert all(s is not None and s.quality > 0.5 and s.reason == "" for s in steps), [s and s.reason for s in steps]
    assert sum(s.forward_m for s in steps) == pytest.approx(0.72, abs=0.01)


def test_a_mower_setting_off_from_the_cameras_rest_is_registered(lawn: Lawn) -> None:
    # services/camera/rest.py's claim: resting, the camera looks every 0.4 s; a mower setting off at 1 m/s² has driven
    # ½ · 1 · 0.4² = 8 cm by the next look, which must still register (10 cm already does not on this lawn: a weak match)
    vo = VisualOdometry(MODEL)
    vo.step(render_view(lawn, START, VIEW), 1)
    step = vo.step(render_view(lawn, moved(START, 0.08, 0.0, 0.0), VIEW), 1 + 4 * DT_NS)
    assert step is not None and step.quality > 0.5 and step.reason == "", step
    assert step.forward_m == pytest.approx(0.08, abs=1e-3)
