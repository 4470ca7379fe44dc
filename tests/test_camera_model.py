"""The camera describes itself (ARCHITECTURE §4c): what it publishes on camera/model, and which model the density takes."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from services.camera.model import CameraDescription
from services.camera.settings import CameraSettings
from services.camera.sources import make_source
from services.density.camera import CameraChoice
from services.tools.calibrate.__main__ import cli as calibrate
from shared.config import ConfigError
from shared.ground import HomographyModel, ViewModel, read_camera_file
from shared.messages import CameraInfo

LOG = logging.getLogger("test")
CALIBRATED = HomographyModel(image_points=[(0, 0), (1, 0), (1, 1), (0, 1)], ground_points=[(0.8, -0.4), (0.8, 0.4), (0.25, 0.15), (0.25, -0.15)],
                             frame_size=(1280, 720))


def info(model, size=(1280, 720)) -> CameraInfo:
    return CameraInfo(robot_id="mower", camera_id="front", time_ns=1, width=size[0], height=size[1], model=model, origin="a test")


@pytest.mark.parametrize("configured, heard, want", [
    (None, None, "camera model none yet"),
    (None, info(None), "camera model none: camera 'front' is not calibrated"),
    (None, info(CALIBRATED), "camera model homography from camera 'front' on camera/model (a test), 1280x720 frames"),
    (None, info(CALIBRATED, (640, 480)), "camera model refused: the camera model is for 1280x720 frames, the camera sends 640x480"),
    (ViewModel(), None, "camera model view from the density's [camera] setting, not checked"),
    (ViewModel(), info(CALIBRATED, (640, 480)), "camera model view from the density's [camera] setting, 640x480 frames; "
                                                "it overrides the camera's own homography model (a test)"),
    (CALIBRATED, info(ViewModel(), (455, 256)), "camera model refused: the camera model is for 1280x720 frames, the camera sends 455x256"),
], ids=["unheard", "uncalibrated", "the-cameras", "the-cameras-for-another-size", "settings-unchecked", "settings-win",
        "settings-for-another-size"])
def test_the_density_takes_the_settings_or_the_cameras_model_and_says_which(configured, heard, want):
    choice = CameraChoice(configured)
    if heard is not None:
        assert choice.hear(heard) == choice.describe()  # a change is a line for the log
        assert choice.hear(heard) is None  # the same again is not
    assert choice.describe().startswith(want)
    assert (choice.current()[0] is None) == ("none" in want or "refused" in want)


def test_the_synthetic_camera_publishes_its_view_after_the_first_frame_and_once_a_second():
    sent: list[CameraInfo] = []
    settings = CameraSettings(source={"type": "synthetic", "width": 64, "height": 36, "plant_patches": 0})
    with make_source(settings.source) as source:
        describe = CameraDescription(settings, source, sent.append, LOG)
        for t in (0.0, 0.5, 0.99, 1.0, 1.5):
            describe.frame(64, 36, now_s=t)
    assert len(sent) == 2
    model = sent[0].model
    assert isinstance(model, ViewModel) and model.frame_size == (64, 36) and model == source.camera_model()
    assert (sent[0].width, sent[0].height) == (64, 36) and "synthetic source's own view" in sent[0].origin


def test_a_real_cameras_model_comes_from_the_file_biomow_calibrate_saves(tmp_path, capsys):
    saved, photo = tmp_path / "camera-model.toml", tmp_path / "frame.png"
    cv2.imwrite(str(photo), np.full((256, 455, 3), 90, np.uint8))  # the pixels do not matter here, the frame size does
    assert calibrate(["--photo", str(photo), "--pixels", "--out", str(tmp_path / "calib.png"), "--save", str(saved),
                      "--image-points", "57,43", "398,43", "398,213", "57,213",
                      "--ground-points", "0.36,-0.12", "0.36,0.12", "0.24,0.12", "0.24,-0.12"]) == 0
    assert f'model_file = "{saved}"' in capsys.readouterr().out
    settings = CameraSettings(source={"type": "folder", "path": tmp_path}, model_file=saved)
    sent: list[CameraInfo] = []
    describe = CameraDescription(settings, make_source(settings.source), sent.append, LOG)
    describe.frame(455, 256, now_s=0.0)
    assert sent[0].model == read_camera_file(saved) and sent[0].model.frame_size == (455, 256)
    assert f"calibration file {saved}" == sent[0].origin
    with pytest.raises(ValueError, match="model_file is for a real camera"):
        CameraSettings(model_file=saved)  # the synthetic source knows its own
    (tmp_path / "bad.toml").write_text('[camera]\ntype = "homography"\n')
    with pytest.raises(ConfigError, match="image_points"):
        read_camera_file(tmp_path / "bad.toml")
    for wrong, words in (("bad.toml", "image_points"), ("nope.toml", "does not exist")):  # refused before the camera opens
        with pytest.raises(ValueError, match=words):
            CameraSettings(source={"type": "folder", "path": tmp_path}, model_file=tmp_path / wrong)


def test_a_camera_model_on_a_line_is_refused_on_the_bus_not_when_a_cell_is_placed():
    """A stranger's (or a broken camera's) degenerate homography is invalid input: refused at decode, counted, the density keeps running."""
    import msgpack

    from shared.codec import DecodeError, decode, encode
    from shared.ground import ViewModel
    from shared.messages import CameraInfo

    ok = CameraInfo(robot_id="mower", camera_id="usb", time_ns=1, width=640, height=360,
                    model=ViewModel(ahead_m=0.2, width_m=0.32, depth_m=0.18), origin="test")
    d = msgpack.unpackb(encode(ok), raw=False)
    d["body"]["model"] = {"type": "homography", "image_points": [[0, 0], [1, 0], [1, 1], [0, 1]],
                          "ground_points": [[0.5, 0.1]] * 4}
    with pytest.raises(DecodeError, match="lie on a line") as refused:
        decode(msgpack.packb(d), CameraInfo)
    assert refused.value.reason == "invalid"
