"""Camera sources: folder (with a corrupt file), a video OpenCV writes, the synthetic lawn."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from services.camera.sources import (
    DeviceSettings,
    FolderSettings,
    SourceError,
    SourceExhausted,
    SyntheticSettings,
    VideoSettings,
    make_source,
)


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
    with make_source(SyntheticSettings(width=128, height=96, seed=3)) as source:
        a, b = source.read(), source.read()
    assert a.shape == (96, 128, 3) and a.dtype == np.uint8
    b_mean, g_mean, r_mean = a.reshape(-1, 3).mean(0)
    assert g_mean > r_mean and g_mean > b_mean
    assert a.std() > 5
    assert not np.array_equal(a, b)


def test_missing_device_is_retried_not_fatal(caplog):
    caplog.set_level(logging.WARNING)
    with make_source(DeviceSettings(device="/dev/video-that-does-not-exist")) as source:
        for _ in range(2):
            with pytest.raises(SourceError, match="not available"):
                source.read()


def test_source_cannot_be_reused_after_close():
    source = make_source(SyntheticSettings(width=32, height=32))
    with source:
        source.read()
    with pytest.raises(RuntimeError, match="closed"):
        source.read()
    with pytest.raises(RuntimeError, match="closed"):
        source.__enter__()
