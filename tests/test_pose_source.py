"""One pose source per key, named by every consumer as shipped: the camera's visual pose, or with the bridge the mower's.

A consumer that takes the first source it hears follows whichever publisher speaks first after a
restart; with the OpenMower bridge on the board that may be a pose from an anonymous MQTT broker.
So configs/ name ``visual`` (the camera's own, the only publisher of a robot without a localiser),
``biomow up --bridge`` names ``localisation`` for the density, the actuator's spots and the
camera's pacing (and turns the visual pose off), and a camera that publishes its visual pose paces
by that source only.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.actuator.settings import ActuatorSettings
from services.actuator.spots import SpotGuard
from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.density.settings import DensityServiceSettings
from services.tools.up.__main__ import environment
from shared.codec import encode
from shared.config import load_settings
from shared.keys import Keys
from shared.messages import Frame, Heartbeat, Pose
from tests.harness import REPO, Collector, ServiceThread

CONFIGS = REPO / "configs"
NS = 1_000_000_000


def _deployed(env: dict[str, str]) -> tuple[DensityServiceSettings, ActuatorSettings, CameraSettings]:
    """What the density, actuator and camera of configs/ resolve to with ``biomow up``'s environment."""
    return (load_settings(DensityServiceSettings, CONFIGS / "density.toml", env_prefix="BIOMOW_DENSITY", environ=env),
            load_settings(ActuatorSettings, CONFIGS / "actuator.toml", env_prefix="BIOMOW_ACTUATOR", environ=env),
            load_settings(CameraSettings, CONFIGS / "camera.toml", env_prefix="BIOMOW_CAMERA", environ=env))


def test_the_shipped_consumers_name_the_cameras_visual_pose_and_the_bridge_names_the_mowers(tmp_path):
    density, actuator, camera = _deployed(environment(tmp_path, CONFIGS, "tcp/127.0.0.1:7447", "mower"))
    assert density.pose.source == actuator.spots.pose.source == "visual"
    assert camera.publish_pose == "auto" and camera.pose.source is None  # it paces by its own pose: visual (below)
    density, actuator, camera = _deployed(environment(tmp_path, CONFIGS, "tcp/127.0.0.1:7447", "mower", bridge=True))
    assert density.pose.source == actuator.spots.pose.source == camera.pose.source == "localisation"
    assert camera.publish_pose == "off"
    shipped = load_settings(ActuatorSettings, CONFIGS / "actuator.toml", environ={})
    assert actuator.spots.planner == shipped.spots.planner  # the override names the source, the rest of [spots] stays


def test_the_bridge_names_no_source_for_an_actuator_without_spots(tmp_path):
    """Setting spots.pose.source in the environment would create a [spots] block and turn spots on: not done."""
    folder = tmp_path / "configs"
    folder.mkdir()
    text = (CONFIGS / "actuator.toml").read_text()
    (folder / "actuator.toml").write_text(text[:text.index("[spots]")] + text[text.index("[watchdog]"):])
    env = environment(tmp_path, folder, "tcp/127.0.0.1:7447", "mower", bridge=True)
    assert not any(key.startswith("BIOMOW_ACTUATOR__SPOTS") for key in env)
    assert load_settings(ActuatorSettings, folder / "actuator.toml", env_prefix="BIOMOW_ACTUATOR", environ=env).spots is None


def _pose(seq: int, t_ns: int, x: float, source: str) -> Pose:
    return Pose(robot_id="mower", seq=seq, time_ns=t_ns, mono_ns=t_ns, x=x, y=1.0, heading=0.0, source=source)


def test_the_shipped_spot_guard_refuses_a_second_source_heard_first():
    """A restarted actuator hears the bridge's pose first: as shipped it is refused and the camera's trusted, and a
    later one leaves the trusted pose as it was; with the source unnamed the stranger's would have been taken and
    every visual pose refused."""
    shipped = load_settings(ActuatorSettings, CONFIGS / "actuator.toml", environ={}).spots
    unnamed = shipped.model_copy(update={"pose": shipped.pose.model_copy(update={"source": None})})
    for settings, taken in ((shipped, "visual"), (unnamed, "localisation")):
        guard = SpotGuard(settings)
        t = 10 * NS
        first = guard.take_pose(_pose(0, t, 50.0, "localisation"), t, blade_on=False)
        second = guard.take_pose(_pose(1, t + NS // 10, 1.0, "visual"), t + NS // 10, blade_on=False)
        assert guard.gate.source == taken
        if taken == "visual":
            assert first.refused == "pose_source" and second.use and guard.pose.source == "visual"
            third = guard.take_pose(_pose(2, t + NS // 5, 3.0, "localisation"), t + NS // 5, blade_on=False)
            assert third.refused == "pose_source" and guard.pose.seq == 1  # ignored: the disc's own pose stands, not stale
            assert guard.pose_seq == 1  # and it is not answered: a blade state carries the camera's seq, not the stranger's
        else:
            assert first.use and second.refused == "pose_source"


@pytest.mark.process
def test_a_camera_with_its_visual_pose_paces_by_it_and_never_hears_a_second_publisher(bus, client, tmp_path):
    """Frames of a drive 3 cm apart in a folder; a second publisher puts 'localisation' poses that jump about: the
    camera, pacing by its own pose in process, never hears them and still takes its frames by its own travel."""
    from tests.test_camera_visual_pose import drive_folder

    settings = drive_folder(tmp_path, bus)
    frames = Collector(client, Keys().frame, Frame)
    heartbeats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    stranger = client.declare_publisher(Keys().pose)
    camera = ServiceThread(camera_main, settings).start()
    rng = np.random.default_rng(0)
    seq = 0
    while camera._thread.is_alive() and seq < 400:  # the folder ends: the camera stops
        now = time.monotonic_ns()
        stranger.put(encode(_pose(seq, now, float(rng.uniform(0, 4)), "localisation")))
        seq += 1
        time.sleep(0.02)
    camera.join(timeout=60)
    assert heartbeats.messages and seq >= 20
    assert not any(h.counters.get("rejected_pose_source") for h in heartbeats.messages)  # heard none of them
    assert 59 * 0.03 / 0.12 <= len(frames.messages) < 45  # by its own travel (9 cm and the floor), not a frame every tick


@pytest.mark.parametrize("step_m, frames", [(0.1, (50, 61)), (0.0, (10, 36))])
def test_a_camera_told_to_pace_by_another_source_says_so_and_paces_by_that(bus, client, tmp_path, caplog, step_m, frames):
    """pose.source naming another source than the camera's own visual pose (a hand-edited file): the camera warns, and
    paces by the other's poses on the bus (the speed checks off: the source is the point). A localiser driving 10 cm
    every 20 ms: a frame every tick; one standing still: the floor's (4 Hz: one in 2.5 ticks), not a frame every tick
    as a camera with no usable pose takes, nor its own travel's one in three."""
    from tests.test_camera_visual_pose import drive_folder

    shipped = drive_folder(tmp_path, bus)
    checks = shipped.pose.model_copy(update={"source": "localisation", "max_speed_mps": None, "max_turn_deg_s": None})
    settings = shipped.model_copy(update={"pose": checks})
    taken = Collector(client, Keys().frame, Frame)
    localiser = client.declare_publisher(Keys().pose)
    with caplog.at_level("WARNING"):
        camera = ServiceThread(camera_main, settings).start()
        seq, x = 0, 1.0
        while camera._thread.is_alive() and seq < 400:
            localiser.put(encode(_pose(seq, time.monotonic_ns(), x, "localisation")))
            seq, x = seq + 1, x + step_m
            time.sleep(0.02)
        camera.join(timeout=60)
    assert "pose.source = 'localisation', but this camera publishes the 'visual' pose" in caplog.text
    assert frames[0] <= len(taken.messages) < frames[1]  # of the folder's 60
