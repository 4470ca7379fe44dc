"""Frame decoding refuses bad JPEGs; crop and normalisation follow the weights' training."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data as skdata

from shared.backbones.preprocess import (
    IMAGENET,
    TF_LITE,
    ImageDecodeError,
    center_crop,
    decode_jpeg,
    preprocess_bgr,
    resize_short_side,
)


def _jpeg(image: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, list(params))
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def cat_jpeg() -> bytes:
    return _jpeg(np.ascontiguousarray(skdata.chelsea()[:, :, ::-1]))


def _with_size(data: bytes, width: int, height: int) -> bytes:
    """The same JPEG with its frame header claiming another size."""
    i = data.find(b"\xff\xc0")
    b = bytearray(data)
    b[i + 5 : i + 7] = height.to_bytes(2, "big")
    b[i + 7 : i + 9] = width.to_bytes(2, "big")
    return bytes(b)


def test_decode_returns_bgr_of_the_header_size(cat_jpeg):
    image = decode_jpeg(cat_jpeg)
    assert image.shape == (300, 451, 3) and image.dtype == np.uint8
    # chelsea is an orange cat: red (BGR index 2) dominates blue.
    assert image[..., 2].mean() > image[..., 0].mean() + 20


@pytest.mark.parametrize(
    "params",
    [pytest.param((), id="baseline"),
     pytest.param((cv2.IMWRITE_JPEG_PROGRESSIVE, 1), id="progressive"),
     pytest.param((cv2.IMWRITE_JPEG_RST_INTERVAL, 2), id="restart-markers")],
)
def test_valid_variants_decode(params):
    image = np.ascontiguousarray(skdata.coffee()[:, :, ::-1])
    assert decode_jpeg(_jpeg(image, *params)).shape == image.shape


def test_grey_jpeg_becomes_three_channels():
    assert decode_jpeg(_jpeg(skdata.camera())).shape == (512, 512, 3)


BAD_INPUTS = [
    pytest.param(lambda j: b"", "empty", id="empty"),
    pytest.param(lambda j: cv2.imencode(".png", skdata.chelsea())[1].tobytes(), "not a JPEG",
                 id="png"),
    pytest.param(lambda j: b"GIF89a" + j, "not a JPEG", id="gif-magic"),
    pytest.param(lambda j: j[:2], "truncated", id="soi-only"),
    pytest.param(lambda j: j[:600], "truncated", id="header-only"),
    pytest.param(lambda j: j[: len(j) // 2], "truncated", id="cut-in-half"),
    pytest.param(lambda j: j[:2] + bytes(range(7, 255)) * 20, "corrupt", id="random-after-soi"),
    pytest.param(
        lambda j: j[:700] + np.random.default_rng(0).integers(0, 256, len(j) - 702, np.uint8)
        .tobytes() + b"\xff\xd9", "corrupt", id="garbage-scan"),
    pytest.param(lambda j: _with_size(j, 60000, 60000), "above the limit", id="60000px"),
    pytest.param(lambda j: _with_size(j, 8000, 8000), "above the limit", id="64-megapixel"),
    pytest.param(lambda j: _with_size(j, 451, 0), "zero dimension", id="zero-height"),
]


@pytest.mark.parametrize(("make", "message"), BAD_INPUTS)
def test_bad_input_raises_image_decode_error(cat_jpeg, make, message):
    with pytest.raises(ImageDecodeError, match=message):
        decode_jpeg(make(cat_jpeg))


def test_image_decode_error_is_a_value_error():
    assert issubclass(ImageDecodeError, ValueError)


def test_short_side_resize_keeps_aspect_like_torchvision():
    frame = np.zeros((1080, 1920, 3), np.uint8)
    assert resize_short_side(frame).shape == (256, 455, 3)
    assert resize_short_side(frame.transpose(1, 0, 2)).shape == (455, 256, 3)


def test_small_frames_are_scaled_up_before_cropping():
    assert preprocess_bgr(np.zeros((120, 160, 3), np.uint8), IMAGENET).shape == (3, 224, 224)


def test_center_crop_takes_the_middle():
    image = np.arange(256 * 300).reshape(256, 300)
    crop = center_crop(image)
    assert crop.shape == (224, 224)
    assert crop[0, 0] == image[16, 38]


def test_preprocess_turns_bgr_into_normalised_rgb():
    blue = np.zeros((256, 256, 3), np.uint8)
    blue[..., 0] = 255  # BGR: pure blue
    x = preprocess_bgr(blue, IMAGENET)
    assert x.shape == (3, 224, 224) and x.dtype == np.float32
    expected = (np.array([0.0, 0.0, 1.0]) - IMAGENET.mean) / np.array(IMAGENET.std)
    np.testing.assert_allclose(x, np.broadcast_to(expected[:, None, None], x.shape), rtol=1e-5)


def test_tf_lite_normalisation_spans_minus_one_to_one():
    x = preprocess_bgr(np.full((224, 224, 3), (0, 127, 255), np.uint8), TF_LITE)
    np.testing.assert_allclose(x[:, 0, 0], [255 / 128 - 127 / 128, 0.0, -127 / 128], atol=1e-6)


def test_preprocess_refuses_non_uint8_or_wrong_channels():
    with pytest.raises(ValueError, match="uint8 BGR"):
        preprocess_bgr(np.zeros((224, 224), np.uint8), IMAGENET)
    with pytest.raises(ValueError, match="uint8 BGR"):
        preprocess_bgr(np.zeros((224, 224, 3), np.float32), IMAGENET)
