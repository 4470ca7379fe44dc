"""The camera as a real subprocess: frames in seq order with decodable JPEGs; SIGTERM stops it."""

from __future__ import annotations

import signal
import time

import cv2
import numpy as np
import pytest

from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.camera.sources import FolderSettings
from shared.keys import Keys
from shared.messages import Frame, Heartbeat
from tests.harness import Collector, ServiceThread, service_process, write_config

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
    settings = CameraSettings(bus=bus, fps=0, retry_s=0.01, source=FolderSettings(path=folder, loop=True), heartbeat_hz=20)
    camera = ServiceThread(camera_main, settings).start()
    try:
        frames.wait_for(4, timeout=20)
        heartbeats.wait_where(lambda h: h.counters.get("source_errors", 0) >= 2)
    finally:
        camera.shutdown()
    assert [f.seq for f in frames.messages] == list(range(len(frames.messages)))


def test_max_frames_ends_the_run(bus):
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=0, max_frames=5)).start()
    assert camera.join(timeout=20) == 5


@pytest.fixture
def opencv_threads():
    """OpenCV's thread count is process-wide: put back what the other tests had."""
    before = cv2.getNumThreads()
    yield
    cv2.setNumThreads(before)


def test_the_camera_runs_opencv_on_the_threads_it_is_given(bus, opencv_threads):
    cv2.setNumThreads(2)
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=0, max_frames=1)).start()
    assert camera.join(timeout=20) == 1
    assert cv2.getNumThreads() == CameraSettings().threads == 1


def test_synthetic_frames_are_the_same_bytes_on_any_number_of_threads(opencv_threads):
    from services.camera.service import encode_jpeg
    from services.camera.sources import SyntheticSettings, make_source

    frames = {}
    for threads in (1, 2):
        cv2.setNumThreads(threads)
        with make_source(SyntheticSettings()) as source:
            frames[threads] = [encode_jpeg(source.read(), 90) for _ in range(10)]
    assert frames[1] == frames[2]
