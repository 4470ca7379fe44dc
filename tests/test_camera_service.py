"""The camera as a real subprocess: frames in seq order with decodable JPEGs; SIGTERM stops it; frames by travel."""

from __future__ import annotations

import signal
import threading
import time

import cv2
import numpy as np
import pytest

from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.camera.sources import FolderSettings, SyntheticSettings
from shared.codec import decode, encode
from shared.keys import Keys
from shared.messages import BladeState, CameraStats, Frame, Heartbeat, Pose, Stats
from tests.harness import Collector, ServiceThread, service_process, wait_until, write_config

pytestmark = pytest.mark.process


def test_camera_process_publishes_frames_in_order_with_decodable_jpegs(router, client, tmp_path):
    config = write_config(tmp_path / "camera.json", CameraSettings(bus=router.client_settings(), fps=30, jpeg_quality=80))
    frames = Collector(client, Keys().frame, Frame)
    with service_process("camera", config) as camera:
        got = frames.wait_for(20, timeout=30)[:20]
        assert camera.proc.poll() is None
    seqs = [f.seq for f in got]
    assert seqs == list(range(seqs[0], seqs[0] + 20))
    for frame in got:
        image = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape == (frame.height, frame.width, 3) == (256, 455, 3)
    assert all(a.capture_mono_ns < b.capture_mono_ns for a, b in zip(got, got[1:]))


def test_sigterm_stops_the_camera_within_two_seconds(router, client, tmp_path):
    config = write_config(tmp_path / "camera.json", CameraSettings(bus=router.client_settings()))
    frames = Collector(client, Keys().frame, Frame)
    with service_process("camera", config) as camera:
        frames.wait_for(1, timeout=30)
        t0 = time.monotonic()
        camera.signal(signal.SIGTERM)
        assert camera.wait(timeout=2.0) == 0
        assert time.monotonic() - t0 < 2.0
        assert "stopped" in camera.output()


def test_bad_config_exits_2_naming_the_field(tmp_path):
    bad = tmp_path / "camera.toml"
    bad.write_text("fps = -3\n")
    with service_process("camera", bad) as camera:
        assert camera.wait(timeout=30) == 2
        assert "fps" in camera.output()


def test_corrupt_image_in_folder_is_counted_and_the_loop_goes_on(bus, client, tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("a", "c"):
        cv2.imwrite(str(folder / f"{name}.png"), np.full((40, 60, 3), 128, np.uint8))
    (folder / "b.jpg").write_bytes(b"\xff\xd8broken")
    frames = Collector(client, Keys().frame, Frame)
    heartbeats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    settings = CameraSettings(bus=bus, fps=0, capture="clock", retry_s=0.01, source=FolderSettings(path=folder, loop=True),
                              heartbeat_hz=20)
    camera = ServiceThread(camera_main, settings).start()
    try:
        frames.wait_for(4, timeout=20)
        heartbeats.wait_where(lambda h: h.counters.get("source_errors", 0) >= 2)
    finally:
        camera.shutdown()
    assert [f.seq for f in frames.messages] == list(range(len(frames.messages)))


def test_max_frames_ends_the_run(bus):
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=0, capture="clock", max_frames=5)).start()
    assert camera.join(timeout=20) == 5


@pytest.fixture
def opencv_threads():
    """OpenCV's thread count is process-wide: put back what the other tests had."""
    before = cv2.getNumThreads()
    yield
    cv2.setNumThreads(before)


def test_the_camera_runs_opencv_on_the_threads_it_is_given(bus, opencv_threads):
    cv2.setNumThreads(2)
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=0, capture="clock", max_frames=1)).start()
    assert camera.join(timeout=20) == 1
    assert cv2.getNumThreads() == CameraSettings().threads == 1


def test_synthetic_frames_are_the_same_bytes_on_any_number_of_threads(opencv_threads):
    from services.camera.service import encode_jpeg
    from services.camera.sources import SyntheticSettings, make_source

    frames = {}
    for threads in (1, 2):
        cv2.setNumThreads(threads)
        with make_source(SyntheticSettings(drive="lock-step")) as source:
            frames[threads] = [encode_jpeg(source.read(), 90) for _ in range(10)]
    assert frames[1] == frames[2]


# -- frames by travel (issue 22) ---------------------------------------------------------------------
def _stats(client, robot_id: str = "mower") -> CameraStats:
    replies = [r for r in client.get(Keys(robot_id).stats("camera"), timeout=5.0) if r.ok is not None]
    stats = decode(replies[0].ok.payload.to_bytes(), Stats)
    assert isinstance(stats.detail, CameraStats)
    return stats.detail


def _synthetic(bus, robot_id: str, drive: str, speed: float = 1.0) -> CameraSettings:
    source = SyntheticSettings(width=128, height=72, plant_patches=0, drive=drive, speed_mps=speed)
    return CameraSettings(bus=bus, robot_id=robot_id, fps=10, source=source, heartbeat_hz=10)


def test_travel_capture_sends_fewer_frames_standing_than_driving(bus, client):
    """No actuator heard, so the blade may be on: standing gets the 4 Hz floor, driving 1 m/s a frame each 0.09 m."""
    standing_frames = Collector(client, Keys("standing").frame, Frame)
    driving_frames = Collector(client, Keys("driving").frame, Frame)
    standing = ServiceThread(camera_main, _synthetic(bus, "standing", "standing")).start()
    driving = ServiceThread(camera_main, _synthetic(bus, "driving", "real-time")).start()
    try:
        standing_frames.wait_for(1, timeout=30)
        driving_frames.wait_for(1, timeout=30)
        n_standing, n_driving = len(standing_frames.messages), len(driving_frames.messages)
        driving_frames.wait_for(n_driving + 30, timeout=30)
        new_standing = len(standing_frames.messages) - n_standing
        stood, drove = _stats(client, "standing"), _stats(client, "driving")
    finally:
        standing.shutdown()
        driving.shutdown()
    assert new_standing < 0.7 * 30  # the floor (4 Hz) against every tick (10 Hz)
    assert stood.capture == drove.capture == "travel"
    assert stood.frames_by_travel == 1 and stood.frames_by_floor >= 1 and stood.travelled_m == 0
    assert drove.frames_by_travel >= 30 and drove.frames_by_floor == 0 and drove.travelled_m > 30 * 0.09


@pytest.mark.parametrize("on, ground", [(False, False), (True, False), (True, True)],
                         ids=["blade-off-nothing", "blade-on-floor", "blade-on-by-ground-ground-floor"])
def test_standing_the_camera_sends_the_floor_only_while_the_blade_is_on(bus, client, on, ground):
    """Off: nothing; on: the 4 Hz floor; on and judged by ground (issue 34): the 1.5 Hz ground floor."""
    pub = client.declare_publisher(Keys().blade_state)
    stop = threading.Event()

    def blade_off() -> None:
        while not stop.wait(0.05):
            pub.put(encode(BladeState(robot_id="mower", on=on, reason="decision" if on else "patrol", time_ns=time.time_ns(),
                                      ground=ground)))

    heartbeats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    sender = threading.Thread(target=blade_off, daemon=True)
    sender.start()
    camera = ServiceThread(camera_main, _synthetic(bus, "mower", "standing")).start()
    try:
        first = heartbeats.wait_where(lambda h: h.counters.get("received", 0) >= 10 and h.counters.get("processed", 0) >= 1,
                                      timeout=30)
        states = 40 if ground else 20
        later = heartbeats.wait_where(lambda h: h.counters.get("received", 0) >= first.counters["received"] + states, timeout=30)
    finally:
        stop.set()
        camera.shutdown()
    assert later.counters["frames_by_travel"] == 1
    floor_frames = later.counters.get("frames_by_floor", 0) - first.counters.get("frames_by_floor", 0)
    if ground:  # 40 blade states are 2 s: about 3 ground-floor frames, where the 4 Hz floor gives about 8
        assert 1 <= floor_frames <= 4
    elif on:  # 20 blade states are 1 s: about 4 floor frames
        assert floor_frames >= 2
    else:
        assert later.counters["processed"] == first.counters["processed"] == 1


def test_without_a_pose_travel_falls_back_to_the_clock_and_says_so(router, client, tmp_path):
    """A folder has no pose of its own: clock until poses come on localisation/pose, clock again once they stop."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.full((40, 60, 3), 90, np.uint8))
    settings = CameraSettings(bus=router.client_settings(), fps=10, pose_timeout_s=0.5, heartbeat_hz=10,
                              source=FolderSettings(path=folder, loop=True))
    heartbeats = Collector(client, Keys().heartbeat("camera"), Heartbeat)
    poses = client.declare_publisher(Keys().pose)
    with service_process("camera", write_config(tmp_path / "camera.json", settings)) as camera:
        heartbeats.wait_where(lambda h: h.counters.get("frames_by_clock", 0) >= 5, timeout=30)
        assert _stats(client).capture == "clock (no pose)"
        for seq in range(60):  # a parked mower's odometry at 20 Hz for 3 s; from 42 on every third pose a stranger's jump
            x = 99_990.0 if seq >= 42 and seq % 3 == 0 else 1.0
            poses.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(),
                                  x=x, y=2.0, heading=0.5, source="odometry")))
            if seq == 40:
                during = _stats(client)
            if seq == 58:
                jumping = _stats(client)
            time.sleep(0.05)
        wait_until(lambda: _stats(client).capture == "clock (no pose)", timeout=10, what="the clock again after the poses stop")
        assert camera.proc.poll() is None
        camera.signal(signal.SIGTERM)
        assert camera.wait(timeout=5) == 0
        log = camera.output()
    assert during.capture == "travel" and during.frames_by_travel == 1 and during.frames_by_floor >= 2
    assert jumping.capture == "clock (no pose)"  # a stream that jumps is no pose: a frame every tick, no ground missed
    assert heartbeats.messages[-1].counters.get("rejected_pose_jump", 0) >= 5
    assert "capture: clock (no pose)" in log and "capture: travel (pose is back)" in log
