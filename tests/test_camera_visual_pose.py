"""The camera publishes its own visual pose (issue 32): on the simulated lawn, source visual, quality, a sane track.

The camera runs the sim source (lock-step at the robot's speed, no actuator: it does not wait for
one) with the sim's own pose off, so the only pose on ``localisation/pose`` is the visual odometry's on the raw frames.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.actuator.settings import ActuatorSettings
from services.actuator.spots import SpotSettings
from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.camera.visual import publishing
from shared.config import load_settings
from shared.ground import ViewModel
from shared.keys import Keys
from shared.lawn import LawnSettings, PlantSettings, RobotSettings, SimSettings, SimSourceSettings
from shared.messages import Frame, Pose
from shared.pose import PoseGate
from tests.harness import Collector, ServiceThread

STEP_M = 0.04


def _sim_camera(bus, frames: int, pose: str = "off", publish: str = "visual") -> CameraSettings:
    sim = SimSettings(lawn=LawnSettings(width_m=4.0, height_m=3.0, seed=1, plants=PlantSettings(count=(6, 6))),
                      robot=RobotSettings(seed=1, start=(0.5, 1.5, 0.0)))
    source = SimSourceSettings(sim=sim, step_m=STEP_M, lockstep_timeout_s=0.0, pose=pose)
    # frames at the robot's 0.3 m/s: the odometry refuses a step faster than a mower drives
    return CameraSettings(bus=bus, fps=0.3 / STEP_M, capture="clock", source=source, max_frames=frames, publish_pose=publish)


def test_the_camera_publishes_a_visual_pose_that_follows_the_drive(bus, client):
    poses = Collector(client, Keys().pose, Pose)
    frames = Collector(client, Keys().frame, Frame)
    ServiceThread(camera_main, _sim_camera(bus, 40)).start().join(timeout=120)
    got = poses.wait_for(40, timeout=10)
    frames.wait_for(40, timeout=10)
    assert {p.source for p in got} == {"visual"} and [p.seq for p in got] == list(range(40))
    assert all(p.quality is not None and 0 <= p.quality <= 1 and p.covariance is not None for p in got)
    assert np.median([p.quality for p in got[1:]]) > 0.5  # short grass tracks
    last = got[-1]
    # 39 steps of 4 cm straight ahead (the robot starts 3.4 m from the far wall): within 2 % of the way
    assert last.x == pytest.approx(39 * STEP_M, rel=0.02) and abs(last.y) < 0.02 and abs(last.heading) < math.radians(2)
    assert last.covariance[0] > got[1].covariance[0]  # unsure more the further it drove
    assert [f.capture_mono_ns for f in frames.messages[:40]] == [p.mono_ns for p in got]  # each pose at its frame's capture
    gate = PoseGate()  # what the spot guard and the density judge it by
    assert all(gate.judge_pose(p, p.mono_ns).use for p in got)  # sure enough to place a spot, all along


def test_auto_is_visual_for_a_drive_a_camera_sees_and_a_model_to_register_it_with():
    model = ViewModel()
    assert publishing("auto", "synthetic", model) == "visual" == publishing("auto", "device", model) == publishing("auto", "video", model)
    assert publishing("auto", "sim", model) == "source" and publishing("auto", "device", None) == "off"
    assert publishing("auto", "folder", model) == "off"  # photos, not a drive
    assert publishing("off", "synthetic", model) == "off" and publishing("source", "synthetic", model) == "source"


def test_wheel_odometry_from_the_source_is_fused_not_published(bus, client):
    poses = Collector(client, Keys().pose, Pose)
    ServiceThread(camera_main, _sim_camera(bus, 20, pose="odometry")).start().join(timeout=120)
    got = poses.wait_for(20, timeout=10)
    assert {p.source for p in got} == {"visual"}  # one source on the key
    assert got[-1].x == pytest.approx(19 * STEP_M, rel=0.03)


def test_biomow_ups_synthetic_camera_publishes_visual_poses_the_spot_guard_trusts(bus, client):
    """The default camera (real-time drive at 0.3 m/s, frames by travel): a pose each tick or two (stride.max_s), not only with the frames sent.

    Registering only the frames by travel (up to 11 cm apart: 9 cm rounded up to a tick) failed one step in two; and
    a pose only with each frame came 0.4 s apart, older than the actuator's pose_max_age_s (0.3 s) most of the time,
    so the ground rule (issue 34) was never in force (bench/pipeline.py --path ground: by ground 0 % of the window).
    """
    poses = Collector(client, Keys().pose, Pose)
    camera = ServiceThread(camera_main, CameraSettings(bus=bus)).start()
    try:
        got = poses.wait_for(40, timeout=60)[:40]
    finally:
        camera.shutdown()
    gate = PoseGate()
    trusted = [gate.judge_pose(p, p.mono_ns).use for p in got]
    assert {p.source for p in got} == {"visual"} and sum(trusted) >= 36, trusted
    gaps = np.diff([p.mono_ns for p in got]) * 1e-9  # a tick or two apart (0.1-0.2 s), the capture's clock
    max_age = SpotSettings().pose_max_age_s  # the spot guard's: an older pose places no disc and ends the ground rule
    assert np.median(gaps) <= CameraSettings().visual.stride.max_s + 0.01 and np.mean(gaps <= max_age) >= 0.9, np.round(gaps, 3)


def test_the_shipped_camera_publishes_its_visual_pose_within_the_actuators_pose_age():
    """configs/: a pose each camera tick while turning or faster than 0.33 m/s, so one lost on the bus still leaves the next
    within spots.pose_max_age_s (at a tick in two, services/camera/stride.py, the blade stops for the gap)."""
    camera = load_settings(CameraSettings, "configs/camera.toml", environ={})
    actuator = load_settings(ActuatorSettings, "configs/actuator.toml", environ={})
    assert publishing(camera.publish_pose, camera.source.type, ViewModel()) == "visual"
    assert 2 / camera.fps <= actuator.spots.pose_max_age_s


def drive_folder(folder, bus) -> CameraSettings:
    """A real camera without a drive of its own: a folder holding a drive's 60 frames, 3 cm apart, and the camera's
    model file beside them; the settings of a camera that plays them at 10 fps with its visual pose."""
    import cv2

    from services.camera.sources import FolderSettings
    from services.camera.sources.sim import LawnDrive
    from shared.lawn import ViewSettings

    drive = LawnDrive(SimSettings(lawn=LawnSettings(width_m=4.0, height_m=3.0, seed=2, plants=PlantSettings(count=(6, 6))),
                                  robot=RobotSettings(seed=2, start=(0.5, 1.5, 0.0))), 0.03)
    for i in range(60):
        if i:
            drive.advance()
        cv2.imwrite(str(folder / f"{i:03d}.png"), drive.look())
    v = ViewSettings()
    (folder / "model.toml").write_text(f'[camera]\ntype = "view"\nahead_m = {v.ahead_m}\nwidth_m = {v.width_m}\n'
                                       f'depth_m = {v.depth_m}\nframe_size = [{v.out_w}, {v.out_h}]\n')
    return CameraSettings(bus=bus, fps=10, source=FolderSettings(path=folder), model_file=folder / "model.toml",
                          publish_pose="visual", heartbeat_hz=10)


def test_a_real_cameras_frames_by_travel_follow_its_own_visual_pose(bus, client, tmp_path):
    """A camera without a drive of its own (here a folder holding a drive's frames, 3 cm apart at 10 fps): every frame
    registered, frames published by travel — the pacer takes the camera's own pose in process."""
    settings = drive_folder(tmp_path, bus)
    frames = Collector(client, Keys().frame, Frame)
    poses = Collector(client, Keys().pose, Pose)
    ServiceThread(camera_main, settings).start().join(timeout=60)  # the folder ends: the camera stops
    got = poses.wait_for(60, timeout=10)
    assert {p.source for p in got} == {"visual"} and got[-1].x == pytest.approx(59 * 0.03, rel=0.03)
    sent = len(frames.messages)
    assert 59 * 0.03 / 0.12 <= sent < 45  # by travel (a frame each 9 cm, and the 4 Hz floor: no actuator heard), not all 60
