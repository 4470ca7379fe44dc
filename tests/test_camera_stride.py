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


def _looked_steps(x_at, ticks: int) -> tuple[np.ndarray, list[float]]:
    """A drive along ``x_at(t)`` (metres) ticked at 10 Hz through the stride: the steps it registered and when it looked."""
    stride, looks, way = Stride(StrideSettings(), TICK_S), [], []
    for i in range(ticks):
        t = i * TICK_S
        if stride.skip(t, DEPTH_M):
            continue
        stride.step((x_at(t) - way[-1], 0.0, 0.0) if way else None, 1.0, t)
        looks.append(t)
        way.append(x_at(t))
    return np.diff(way), looks


def test_at_0_3_m_s_it_looks_a_tick_in_two_at_0_6_every_tick():
    looked = np.diff(_drive(Stride(StrideSettings(), TICK_S), 0.3, 3.0))
    assert np.allclose(looked[3:], 0.2)  # 6 cm a step (+ 2 cm, had it sped up): within half the 18 cm view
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
    assert not stride.skip(0.2, DEPTH_M)  # one step: no telling yet whether it speeds up
    stride.step((0.03, 0.0, 0.0), 1.0, 0.2)
    assert stride.skip(0.3, DEPTH_M)
    stride.wake()  # a frame the odometry could not take
    assert not stride.skip(0.3, DEPTH_M)


def test_off_or_without_the_grounds_depth_it_looks_every_tick():
    assert np.allclose(np.diff(_drive(Stride(StrideSettings(on=False), TICK_S), 0.3, 2.0)), 0.1)
    stride = Stride(StrideSettings(), TICK_S)
    stride.step(None, 0.0, 0.0)
    stride.step((0.03, 0.0, 0.0), 1.0, 0.1)
    stride.step((0.03, 0.0, 0.0), 1.0, 0.2)
    assert not stride.skip(0.3, None) and stride.skip(0.3, DEPTH_M)


@pytest.mark.parametrize("accel_mps2, top_mps", [(0.6, 0.6), (1.0, 0.6), (1.5, 0.6), (1.0, 0.5), (1.0, 0.34), (1.0, 0.32), (1.5, 0.3)])
def test_a_mower_setting_off_is_looked_at_often_enough_to_register_every_step(accel_mps2, top_mps):
    """From standing (a row's end) to its speed at up to 1.5 m/s², at every phase of the ticks: no step beyond 9 cm (what
    the shipped view registers; 10 cm does not), and the camera strides again once the speed holds."""
    worst, strided = 0.0, 0
    for phase in np.linspace(0.0, TICK_S, 10, endpoint=False):
        def x(t: float) -> float:
            moving = max(0.0, t - 1.0 - phase)  # stands for a second, then sets off
            ramp = min(moving, top_mps / accel_mps2)
            return 0.5 * accel_mps2 * ramp**2 + top_mps * (moving - ramp)

        steps, looks = _looked_steps(x, 60)
        worst = max(worst, steps.max())
        strided += sum(1 for a, b in zip(looks, looks[1:]) if b - a > 1.5 * TICK_S and a > 2.0 + phase + top_mps / accel_mps2)
    assert worst <= 0.09 + 1e-9, worst  # the shipped view registers 9 cm, not 10
    span = 2.1 * TICK_S  # two ticks, the second late
    assert (strided > 0) == (top_mps * span + 0.5 * span**2 <= 0.5 * DEPTH_M)  # it strides where its top speed allows


def test_a_resting_cameras_long_look_is_no_speed_to_stride_by():
    stride = Stride(StrideSettings(), TICK_S)
    for t in (0.0, 0.4, 0.8):  # looks 0.4 s apart: a camera resting, the blade off
        stride.step(None if t == 0 else (0.0, 0.0, 0.0), 1.0, t)
    assert not stride.skip(0.9, DEPTH_M)  # the blade may be on: it wakes, and reads until two short steps hold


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


def test_a_mower_that_speeds_up_just_after_an_unread_tick_still_registers():
    """Cruising at 0.32 m/s (about the fastest that strides), then 1 m/s² to 0.6 m/s, at every phase: each step within 9 cm."""
    worst = 0.0
    for phase in np.linspace(0.0, 2 * TICK_S, 20, endpoint=False):
        def x(t: float) -> float:
            faster = min(max(0.0, t - 2.0 - phase), 0.28)  # speeding up from t = 2 s + phase, 0.28 s to 0.6 m/s
            return 0.32 * t + 0.5 * faster**2 + 0.28 * max(0.0, t - 2.0 - phase - 0.28)

        worst = max(worst, _looked_steps(x, 50)[0].max())
    assert worst <= 0.09 + 1e-9, worst  # the shipped view registers 9 cm, not 10


@pytest.mark.parametrize("moved, quality", [((math.nan, 0.0, 0.0), 1.0), ((math.inf, 0.0, 0.0), 1.0), ((0.01, 0.0, 1e6), 1.0),
                                             ((0.01, 0.0, 0.0), math.nan)])
def test_a_step_of_nonsense_never_leaves_a_tick_unread(moved, quality):
    stride = Stride(StrideSettings(), TICK_S)
    stride.step(None, 0.0, 0.0)
    stride.step((0.03, 0.0, 0.0), 1.0, 0.1)
    stride.step(moved, quality, 0.2)
    assert not stride.skip(0.3, DEPTH_M)
