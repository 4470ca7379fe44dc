"""A parked camera with the blade off registers every 0.4 s, not every tick (services/camera/rest.py, issue 34 standing).

The rule alone, then the camera service on the synthetic lawn standing still: its visual poses come
0.4 s apart while the actuator says the blade is off, every tick again once the blade may be on.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from services.camera.rest import Rest, RestSettings
from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.camera.sources import SyntheticSettings
from shared.codec import encode
from shared.keys import Keys
from shared.messages import BladeState, Heartbeat, Pose
from tests.harness import Collector, ServiceThread

STILL = (0.0001, 0.0, 0.0)


def _looked(rest: Rest, t: float, moved=STILL, quality: float = 1.0, blade: bool = False) -> None:
    rest.step(moved, quality, t, blade)


def test_still_for_a_second_with_the_blade_off_rests_and_looks_every_tick_s():
    rest = Rest(RestSettings())
    for i in range(11):  # 1.0 s of still steps, one a tick
        assert not rest.skip(i * 0.1, False)
        _looked(rest, i * 0.1)
    assert rest.resting
    assert rest.skip(1.1, False) and rest.skip(1.3, False)  # within 0.4 s of the last look
    assert not rest.skip(1.4, False)  # time to look again
    _looked(rest, 1.4)
    assert rest.resting and rest.skip(1.5, False)


def test_a_step_that_moves_or_cannot_be_trusted_wakes_it():
    for moved, quality in [((0.004, 0.0, 0.0), 1.0), ((0.0, 0.0, math.radians(1)), 1.0), (STILL, 0.0), (None, 0.0)]:
        rest = Rest(RestSettings())
        for i in range(12):
            _looked(rest, i * 0.1)
        assert rest.resting
        _looked(rest, 1.6, moved, quality)
        assert not rest.resting and not rest.skip(1.7, False)  # every tick again
        for i in range(9):  # and a whole second still before it rests again
            _looked(rest, 1.7 + i * 0.1)
            assert not rest.resting


def test_a_blade_that_may_be_on_never_lets_it_rest():
    rest = Rest(RestSettings())
    for i in range(30):
        _looked(rest, i * 0.1, blade=True)
        assert not rest.resting and not rest.skip(i * 0.1 + 0.05, True)
    for i in range(12):
        _looked(rest, 3 + i * 0.1)
    assert rest.resting
    assert not rest.skip(4.25, True) and not rest.resting  # the blade's state says on (or none is heard): awake at once


def test_off_never_rests():
    rest = Rest(RestSettings(on=False))
    for i in range(30):
        _looked(rest, i * 0.1)
    assert not rest.resting and not rest.skip(3.05, False)


def test_a_rest_as_long_as_the_pose_timeout_is_refused():
    """Its frames would fall back to the clock between two resting looks and wake it at once: a flapping rest."""
    with pytest.raises(ValidationError, match="keep tick_s below pose_timeout_s"):
        CameraSettings.model_validate({"pose_timeout_s": 0.4, "visual": {"rest": {"tick_s": 0.4}}})
    CameraSettings.model_validate({"pose_timeout_s": 0.4, "visual": {"rest": {"on": False, "tick_s": 0.4}}})  # off: no rest
    assert CameraSettings().visual.rest.tick_s < CameraSettings().pose_timeout_s


def _gaps(poses: list[Pose]) -> np.ndarray:
    return np.diff([p.mono_ns for p in poses]) * 1e-9


def test_a_parked_camera_with_the_blade_off_looks_every_0_4_s_publishes_each_second_and_every_tick_once_the_blade_is_on(bus, client):
    blade = {"on": False}
    pub = client.declare_publisher(Keys().blade_state)
    stop = threading.Event()

    def actuator() -> None:  # the actuator's blade/state, 20 a second
        while not stop.wait(0.05):
            on = blade["on"]
            pub.put(encode(BladeState(robot_id="mower", on=on, reason="decision" if on else "patrol", time_ns=time.time_ns())))

    threading.Thread(target=actuator, daemon=True).start()
    poses = Collector(client, Keys().pose, Pose)
    beats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    source = SyntheticSettings(width=128, height=72, drive="standing")
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=10, source=source, heartbeat_hz=10)).start()
    try:
        first = poses.wait_for(1, timeout=30)[0]
        time.sleep(7.0)
        resting = [p for p in list(poses.messages) if p.mono_ns > first.mono_ns + 2e9]  # rested after 1 s still
        rested = beats.wait_where(lambda h: h.counters.get("rest_ticks", 0) >= 10 and h.counters.get("rest_poses_held", 0) >= 6,
                                  timeout=10)
        blade["on"] = True
        time.sleep(1.0)
        n = len(poses.messages)
        awake = poses.wait_for(n + 10, timeout=10)[n:]
    finally:
        stop.set()
        camera.shutdown()
    assert {p.source for p in resting} == {"visual"} and len(resting) >= 3
    assert np.min(_gaps(resting)) > 0.9, np.round(_gaps(resting), 2)  # one each third look: 1.2 s
    assert rested.counters["rest_ticks"] >= 10  # ticks unread between the looks,
    assert rested.counters["rest_poses_held"] >= 6  # and looks every 0.4 s whose poses stayed in the camera
    assert np.median(_gaps(awake)) < 0.25, np.round(_gaps(awake), 2)  # awake again with the blade on (each stride.max_s or tick)


def test_a_parked_camera_that_hears_no_actuator_never_rests(bus, client):
    poses = Collector(client, Keys().pose, Pose)
    source = SyntheticSettings(width=128, height=72, drive="standing")
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=10, source=source)).start()
    try:
        got = poses.wait_for(35, timeout=30)
    finally:
        camera.shutdown()
    gaps = _gaps(got[10:])  # the blade's state unknown: it may be on, no rest (0.4 s looks): a look each tick or stride.max_s
    assert np.median(gaps) < 0.25 and gaps.max() < 0.3, np.round(gaps, 2)
