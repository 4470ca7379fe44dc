"""A driving camera registers by the way, not every tick (services/camera/stride.py, issue 34 CPU per metre).

The rule alone, then the camera service on the synthetic lawn driving in real time: at 0.3 m/s its
visual poses come a tick in two, all trusted and no further apart than ``max_s``; at 0.6 m/s every tick.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from services.actuator.settings import ActuatorSettings
from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.camera.sources import SyntheticSettings
from services.camera.stride import Stride, StrideSettings
from shared.codec import encode
from shared.config import load_settings
from shared.keys import Keys
from shared.messages import BladeState, Frame, Heartbeat, Pose
from shared.pose import PoseGate
from tests.harness import Collector, ServiceThread

DEPTH_M = 0.18  # the shipped view's registered ground
TICK_S = 0.1


def _drive(stride: Stride, speed_mps: float, seconds: float, turn_deg_s: float = 0.0, quality: float = 1.0,
           late_s: float = 0.0) -> list[float]:
    """Tick at 10 Hz for ``seconds`` at a steady speed, each tick up to ``late_s`` late (seeded): the times it looked."""
    looked: list[float] = []
    rng = np.random.default_rng(0)
    for i in range(round(seconds / TICK_S)):
        t = i * TICK_S + rng.uniform(0.0, late_s)
        if stride.skip(t, DEPTH_M):
            continue
        dt = t - looked[-1] if looked else 0.0
        stride.step((speed_mps * dt, 0.0, math.radians(turn_deg_s) * dt) if looked else None, quality, t)
        looked.append(t)
    return looked


def test_at_0_3_m_s_it_looks_a_tick_in_two_at_0_6_every_tick():
    looked = np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.3, 3.0))
    assert np.allclose(looked[2:], 0.2)  # 6 cm a step: within 40 % of the 18 cm view
    assert np.allclose(np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.6, 3.0)), 0.1)  # 6 cm a tick already


def test_ticks_that_come_late_on_a_busy_board_still_leave_one_in_two_unread():
    looked = np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.3, 6.0, late_s=0.04))
    assert np.median(looked) > 0.15 and looked.max() < 0.25 + 1e-9  # within the actuator's pose age (0.3 s)


def test_a_slow_mower_is_looked_at_no_less_often_than_max_s():
    gaps = np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.1, 3.0))
    assert gaps.max() <= StrideSettings().max_s + 1e-9 and np.allclose(gaps[2:], 0.2)


def test_a_turn_a_step_it_cannot_trust_and_the_first_frame_are_looked_at_every_tick():
    assert np.allclose(np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.1, 2.0, turn_deg_s=40.0)), 0.1)  # 8° by the next
    assert np.allclose(np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.3, 2.0, quality=0.0)), 0.1)
    stride = Stride(StrideSettings(), TICK_S)
    assert not stride.skip(0.0, DEPTH_M)  # nothing registered yet
    stride.step(None, 0.0, 0.0)
    assert not stride.skip(0.1, DEPTH_M)  # the first frame: no step to go by
    stride.step((0.03, 0.0, 0.0), 1.0, 0.1)
    assert stride.skip(0.2, DEPTH_M)
    stride.wake()  # a frame the odometry could not take
    assert not stride.skip(0.2, DEPTH_M)


def test_off_or_without_the_grounds_depth_it_looks_every_tick():
    assert np.allclose(np.diff(_drive(Stride(StrideSettings(on=False), TICK_S), 0.3, 2.0)), 0.1)
    stride = Stride(StrideSettings(), TICK_S)
    stride.step(None, 0.0, 0.0)
    stride.step((0.03, 0.0, 0.0), 1.0, 0.1)
    assert not stride.skip(0.2, None) and stride.skip(0.2, DEPTH_M)


def test_the_shipped_strides_poses_stay_within_the_actuators_pose_age():
    """configs/: a pose at least each max_s, and a tick late it is still within spots.pose_max_age_s."""
    camera = load_settings(CameraSettings, "configs/camera.toml", environ={})
    actuator = load_settings(ActuatorSettings, "configs/actuator.toml", environ={})
    assert camera.visual.stride.on
    assert camera.visual.stride.max_s + 1 / camera.fps <= actuator.spots.pose_max_age_s + 1e-9


@pytest.mark.parametrize("speed_mps, median_gap_s", [(0.3, 0.2), (0.6, 0.1)])
def test_the_driving_camera_registers_a_tick_in_two_at_0_3_m_s_every_tick_at_0_6(bus, client, speed_mps, median_gap_s):
    """Mowing under the ground rule (an actuator's blade/state: on, by ground), so frames come by travel, a view each 9 cm
    rounded up to a look (12 cm at 0.3 m/s, as at 0.6 m/s with every tick)."""
    pub = client.declare_publisher(Keys().blade_state)
    stop = threading.Event()

    def actuator() -> None:
        while not stop.wait(0.05):
            pub.put(encode(BladeState(robot_id="mower", on=True, reason="decision", ground=True, time_ns=time.time_ns())))

    threading.Thread(target=actuator, daemon=True).start()
    poses = Collector(client, Keys().pose, Pose)
    frames = Collector(client, Keys().frame, Frame)
    beats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    source = SyntheticSettings(speed_mps=speed_mps)
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, source=source, heartbeat_hz=10)).start()
    try:
        got = poses.wait_for(30, timeout=60)[:30]
        beat = beats.wait_where(lambda h: h.counters.get("processed", 0) >= 5, timeout=10)
    finally:
        stop.set()
        camera.shutdown()
    gate = PoseGate()
    trusted = [gate.judge_pose(p, p.mono_ns).use for p in got]
    gaps = np.diff([p.mono_ns for p in got]) * 1e-9
    assert {p.source for p in got} == {"visual"} and sum(trusted) >= 27, trusted
    assert abs(np.median(gaps) - median_gap_s) < 0.03 and gaps.max() < 0.3, np.round(gaps, 3)
    pose_times = {p.mono_ns for p in got}
    sent = [f for f in frames.messages if got[0].mono_ns <= f.capture_mono_ns <= got[-1].mono_ns]
    assert sent and all(f.capture_mono_ns in pose_times for f in sent)  # each frame with a pose of its own capture
    assert (beat.counters.get("stride_ticks", 0) > 0) == (speed_mps < 0.33)


def test_a_tick_in_two_keeps_the_visual_pose_as_true_as_every_tick():
    """bench/odometry_stride.py's drive, short: the simulated lawn at 0.3 m/s, every tick and by the stride."""
    from bench.odometry_stride import drive

    every, strided = (drive(seed=1, optics="easy", seconds=8.0, stride_on=on, speed_mps=0.3) for on in (False, True))
    assert strided["looks"] <= 0.6 * every["looks"] and strided["untrusted"] == every["untrusted"] == 0
    assert strided["worst_m"] <= max(0.01, 1.5 * every["worst_m"]) and strided["worst_deg"] <= max(0.5, 1.5 * every["worst_deg"])
