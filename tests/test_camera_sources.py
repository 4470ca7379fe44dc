"""Camera sources: folder (with a corrupt file), a video OpenCV writes, the simulated lawn open and closed loop."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from services.camera.sources import (
    DeviceSettings,
    FolderSettings,
    SimSourceSettings,
    SourceError,
    SourceExhausted,
    SyntheticSettings,
    VideoSettings,
    make_source,
)
from shared.lawn import Lawn, LawnSettings, SimSettings


def _image(value: int, w: int = 64, h: int = 48) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = value
    return img


def test_folder_in_sorted_order_skips_a_corrupt_file(tmp_path):
    cv2.imwrite(str(tmp_path / "b.png"), _image(20))
    cv2.imwrite(str(tmp_path / "a.jpg"), _image(10))
    (tmp_path / "c.jpg").write_bytes(b"\xff\xd8\xff not really a jpeg")
    cv2.imwrite(str(tmp_path / "d.png"), _image(40))
    (tmp_path / "notes.txt").write_text("ignored")
    got, errors = [], []
    with make_source(FolderSettings(path=tmp_path)) as source:
        while True:
            try:
                got.append(int(source.read()[0, 0, 0]))
            except SourceError as exc:
                errors.append(str(exc))
            except SourceExhausted:
                break
    assert got[0] in range(8, 13) and got[1:] == [20, 40]
    assert len(errors) == 1 and "c.jpg" in errors[0]


def test_folder_loop_starts_over(tmp_path):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"{i}.png"), _image(i * 100))
    with make_source(FolderSettings(path=tmp_path, loop=True)) as source:
        values = [int(source.read()[0, 0, 0]) for _ in range(5)]
    assert values == [0, 100, 0, 100, 0]


def test_missing_or_empty_folder_says_where_it_looked(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_source(FolderSettings(path=tmp_path / "nope")).__enter__()
    with pytest.raises(FileNotFoundError, match="holds no images"):
        make_source(FolderSettings(path=tmp_path)).__enter__()


def test_video_file_written_with_opencv(tmp_path):
    path = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert writer.isOpened()
    for i in range(6):
        writer.write(_image(i * 40))
    writer.release()
    with make_source(VideoSettings(path=path)) as source:
        frames = []
        with pytest.raises(SourceExhausted):
            while True:
                frames.append(source.read())
    assert len(frames) == 6 and frames[0].shape == (48, 64, 3)
    means = [float(f.mean()) for f in frames]
    assert means == sorted(means)
    with make_source(VideoSettings(path=path, loop=True)) as source:
        assert len([source.read() for _ in range(9)]) == 9


def test_synthetic_lawn_is_green_varied_and_moves():
    with make_source(SyntheticSettings(width=128, height=96, seed=3, drive="lock-step")) as source:
        a, b = source.read(), source.read()
    assert a.shape == (96, 128, 3) and a.dtype == np.uint8
    b_mean, g_mean, r_mean = a.reshape(-1, 3).mean(0)
    assert g_mean > r_mean and g_mean > b_mean
    assert a.std() > 5
    assert not np.array_equal(a, b)


@pytest.mark.parametrize("width, height", [(455, 256), (128, 96), (32, 32), (4096, 32)], ids=["paper", "4:3", "square", "strip"])
def test_synthetic_frames_have_the_configured_size_and_square_pixels(width, height):
    view = SyntheticSettings(width=width, height=height).sim().view
    assert view.width_m / view.depth_m == pytest.approx(width / height)
    assert view.width_m * view.depth_m == pytest.approx(0.32 * 0.18)
    with make_source(SyntheticSettings(width=width, height=height, plant_patches=2)) as source:
        assert source.read().shape == (height, width, 3)


def test_synthetic_plant_patches_are_rare_and_zero_means_grass_only():
    assert 0 < Lawn.generate(SyntheticSettings().sim().lawn).plant_share() < 0.2
    assert Lawn.generate(SyntheticSettings(plant_patches=0).sim().lawn).plant_share() == 0
    assert SyntheticSettings(plant_patches=100_000).sim().lawn.plants.count == (5000, 5000)  # a config that worked still does


def _small_sim(**kw) -> SimSourceSettings:
    return SimSourceSettings(sim=SimSettings(lawn=LawnSettings(width_m=1.0, height_m=1.0, resolution=100)), **kw)


def test_sim_source_without_a_bus_drives_open_loop_and_writes_its_outputs(tmp_path):
    with make_source(_small_sim(out_dir=tmp_path)) as source:
        frames = [source.read() for _ in range(5)]
    assert frames[0].shape == (256, 455, 3) and not np.array_equal(frames[0], frames[-1])
    assert (tmp_path / "map.png").is_file()
    assert '"frames": 5' in (tmp_path / "lawn.json").read_text()


def test_missing_device_is_retried_not_fatal(caplog):
    caplog.set_level(logging.WARNING)
    with make_source(DeviceSettings(device="/dev/video-that-does-not-exist")) as source:
        for _ in range(2):
            with pytest.raises(SourceError, match="not available"):
                source.read()


def test_a_device_that_keeps_its_own_frame_queue_is_read_and_said_to_lag(tmp_path, caplog):
    """A capture that refuses a one-frame queue (here a video file opened as the device, OpenCV's FFmpeg backend; a V4L2
    camera takes it) still gives its frames, and the log says their capture times may lag."""
    import cv2

    path = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(3):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    caplog.set_level(logging.WARNING)
    with make_source(DeviceSettings(device=str(path))) as source:
        frames = [source.read() for _ in range(3)]
    assert [f.shape for f in frames] == [(48, 64, 3)] * 3
    assert "keeps its own frame queue" in caplog.text


class _V4l2Queue:
    """A V4L2 camera as OpenCV drives it, on a clock the test moves: the sensor exposes at 30 fps into the buffers queued to
    it and drops frames while none is; grab() hands back a buffer it holds unretrieved and takes the oldest filled one
    (waiting for the next exposure when none is), retrieve() hands its buffer back. A frame is its exposure time."""

    PERIOD_S = 1 / 30

    def __init__(self, *args) -> None:
        self.now, self._exposed, self._count = 0.0, 0.0, 4
        self._queued, self._filled, self._held = 0, [], None
        self._started = False

    def isOpened(self) -> bool:
        return True

    def set(self, prop, value) -> bool:
        import cv2

        if prop == cv2.CAP_PROP_BUFFERSIZE:
            self._count = int(value)
        return True

    def get(self, prop) -> float:
        return float(self._count)

    def advance(self, s: float) -> None:
        self.now += s
        while self._started and self._exposed + self.PERIOD_S <= self.now:
            self._exposed += self.PERIOD_S
            if self._queued:
                self._queued -= 1
                self._filled.append(self._exposed)

    def grab(self) -> bool:
        if not self._started:
            self._started, self._queued, self._exposed = True, self._count, self.now
        if self._held is not None:
            self._queued, self._held = self._queued + 1, None
        if not self._filled:
            self.advance(self._exposed + self.PERIOD_S - self.now)
        self._held = self._filled.pop(0)
        return True

    def retrieve(self):
        self._held, self._queued = None, self._queued + 1
        return True, np.zeros((4, 4, 3), np.uint8)

    def read(self):
        self.grab()
        self.last_exposure = self._held
        return self.retrieve()

    def release(self) -> None:
        pass


@pytest.mark.parametrize("buffers, fresh", [(1, True), (2, True), (None, False)])
def test_a_device_read_is_a_frame_exposed_after_the_read_began(monkeypatch, buffers, fresh):
    """Read every 0.2 s (a striding camera): with a queue of one dropped first, each frame was exposed after its read began
    (at most a camera period's wait); read as the driver's 4 buffers come, three reads old."""
    cameras = []
    monkeypatch.setattr("services.camera.sources.device.cv2.VideoCapture", lambda *a: cameras.append(_V4l2Queue()) or cameras[-1])
    with make_source(DeviceSettings(device=0, buffers=buffers)) as source:
        ages = []
        for _ in range(12):
            cameras[-1].advance(0.2)
            began = cameras[-1].now
            source.read()
            ages.append(began - cameras[-1].last_exposure)
    if fresh:
        assert max(ages[2:]) <= 0.0 and cameras[-1].now - began <= _V4l2Queue.PERIOD_S + 1e-9
    else:
        assert min(ages[4:]) > 0.5  # three reads of 0.2 s before


@pytest.mark.parametrize("settings", [SyntheticSettings(width=32, height=32), _small_sim()], ids=["synthetic", "sim"])
def test_source_cannot_be_reused_after_close(settings):
    source = make_source(settings)
    with pytest.raises(RuntimeError, match="new"):
        source.attach(None)
    with source:
        source.read()
    with pytest.raises(RuntimeError, match="closed"):
        source.read()
    with pytest.raises(RuntimeError, match="closed"):
        source.attach(None)
    with pytest.raises(RuntimeError, match="closed"):
        source.__enter__()


def test_attach_is_a_no_op_for_a_source_that_needs_no_bus(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), _image(7))
    with make_source(FolderSettings(path=tmp_path)) as source:
        source.attach(None)  # the camera service attaches every source; a folder ignores the bus
        assert int(source.read()[0, 0, 0]) == 7


# -- the drive: lock-step, real-time, standing (issue 22) -------------------------------------------
class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("drive, travelled", [("real-time", 0.6), ("lock-step", 0.15), ("standing", 0.0)],
                         ids=["real-time", "lock-step", "standing"])
def test_the_drive_moves_by_wall_clock_time_one_step_a_frame_or_not_at_all(drive, travelled):
    from services.camera.sources.sim import LawnDrive

    clock = _Clock()
    lawn = LawnDrive(_small_sim().sim.model_copy(update={"lawn": LawnSettings(width_m=4.0, height_m=3.0, resolution=20)}),
                     0.15, drive, clock=clock)
    lawn.advance()  # real-time: the clock starts here, not while the lawn was drawn
    start = lawn.robot.odometer_m
    clock.t += 2.0  # two seconds at 0.3 m/s
    lawn.advance()
    assert lawn.robot.odometer_m - start == pytest.approx(travelled)


def test_a_drive_pose_costs_no_render_and_the_next_frame_is_taken_there(monkeypatch):
    import shared.lawn.exposure as exposure  # the sim camera renders through it

    renders = []
    real = exposure.render_view
    monkeypatch.setattr(exposure, "render_view", lambda *a, **k: renders.append(a[1]) or real(*a, **k))
    with make_source(SyntheticSettings(width=64, height=36, plant_patches=0, speed_mps=2.0)) as source:
        poses = [source.drive_pose() for _ in range(5)]
        assert renders == []
        source.read()
    assert len(renders) == 1 and renders[0].x >= poses[-1][0] > poses[0][0]


@pytest.mark.parametrize("settings, paced", [(SyntheticSettings(), False), (SyntheticSettings(drive="lock-step"), True),
                                             (_small_sim(), True), (_small_sim(drive="real-time"), False)],
                         ids=["synthetic", "synthetic-lock-step", "sim", "sim-real-time"])
def test_lock_step_drives_are_paced_by_frames_and_give_no_drive_pose(settings, paced):
    with make_source(settings) as source:
        assert source.frame_paced is paced
        assert (source.drive_pose() is None) is paced
        assert source.view_depth_m() == pytest.approx(0.18, abs=1e-3)  # 455 × 256 keeps square pixels


def test_defaults_synthetic_drives_a_real_mower_and_the_demo_source_stays_lock_step():
    assert SyntheticSettings().drive == "real-time" and SyntheticSettings().speed_mps == 0.3
    assert SyntheticSettings().sim().robot.speed_mps == 0.3
    assert SimSourceSettings().drive == "lock-step"
    with pytest.raises(ValueError, match="substep_m .* lock-step"):
        SimSourceSettings(drive="real-time", substep_m=0.03)
