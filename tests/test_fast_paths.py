"""The embedder's fast path gives the reference path's input and embeddings (issue #16).

Fast: :class:`~shared.backbones.batch.InputBatch` (strict decode straight into a reused
channels-last buffer, the crop's window resized alone) and :meth:`Backbone.embed_nhwc`.
Reference: ``decode_jpeg`` → ``preprocess_bgr`` → ``embed_images``. Also the border-only
padding inside EfficientNet-Lite0, the opt-in DCT-scaled decode, and the OpenMP wait policy.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image
from skimage import data as skdata

from services.camera.sources.sim import SyntheticSettings, SyntheticSource
from shared.backbones import EfficientNetLite0Settings, PlantNetResNet50Settings, load_backbone, save_plantnet_checkpoint
from shared.backbones.batch import InputBatch
from shared.backbones.efficientnet_lite0 import pad_zeros
from shared.backbones.jpeg import ImageCorruptError, ImageSizeError, decode_image
from shared.backbones.preprocess import TF_LITE, decode_jpeg, preprocess_bgr
from shared.backbones.resnet50 import ResNet50, randomize_
from tests import jpegs
from tests.harness import REPO


def _jpeg(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, "JPEG", quality=90)
    return buf.getvalue()


def _frame(photo, width: int, height: int) -> np.ndarray:
    return cv2.resize(photo(), (width, height), interpolation=cv2.INTER_AREA)


def _lawn(width: int, height: int, n: int = 3) -> list[np.ndarray]:
    """RGB views of the synthetic camera's lawn, as the shipped camera sends them."""
    with SyntheticSource(SyntheticSettings(width=width, height=height, drive="lock-step")) as source:  # the same frames every run
        return [np.ascontiguousarray(source.read()[:, :, ::-1]) for _ in range(n)]


def _grey_levels(fast_nhwc: np.ndarray, reference_nchw: np.ndarray) -> np.ndarray:
    return np.abs(fast_nhwc.transpose(0, 3, 1, 2) - reference_nchw) * 255.0 * np.asarray(TF_LITE.std)[:, None, None]


def _fast_inputs(frames: list[bytes], size: tuple[int, int], draft: bool = False) -> np.ndarray:
    batch = InputBatch(TF_LITE, len(frames), jpeg_draft=draft)
    for data in frames:
        batch.add_jpeg(data, *size)
    return batch.nhwc


def _min_cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.min(np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)))


@pytest.fixture(scope="module", params=["jit", "onnxruntime"])
def lite0(request):
    """Both engines the shipped configs may run: the fast route must hold for each."""
    return load_backbone(EfficientNetLite0Settings(threads=1, max_batch=4, engine=request.param))


# -- the input ------------------------------------------------------------------------------------
def test_input_equals_the_reference_exactly_when_no_resize_is_needed():
    frames = [_jpeg(rgb) for rgb in _lawn(455, 256)]  # the shipped camera's frame size
    fast = _fast_inputs(frames, (455, 256))
    reference = np.stack([preprocess_bgr(decode_jpeg(f), TF_LITE) for f in frames])
    assert np.array_equal(fast.transpose(0, 3, 1, 2), reference)


@pytest.mark.parametrize(
    "size", [pytest.param((1920, 1080), id="1920x1080"), pytest.param((1280, 720), id="1280x720"),
             pytest.param((720, 1280), id="portrait"), pytest.param((300, 200), id="enlarged")])
def test_input_is_within_one_grey_level_of_the_reference_when_resizing(size):
    frames = [_jpeg(_frame(p, *size)) for p in (skdata.astronaut, skdata.coffee, skdata.chelsea)]
    reference = np.stack([preprocess_bgr(decode_jpeg(f), TF_LITE) for f in frames])
    assert _grey_levels(_fast_inputs(frames, size), reference).max() <= 1.0


def test_a_refused_frame_adds_nothing_and_the_buffer_is_reused():
    good = _jpeg(_lawn(455, 256, 1)[0])
    batch = InputBatch(TF_LITE, 2)
    batch.add_jpeg(good, 455, 256)
    first = batch.nhwc
    with pytest.raises(ImageSizeError):
        batch.add_jpeg(good, 1920, 1080)  # the Frame's size is not the JPEG's
    with pytest.raises(ImageCorruptError):
        batch.add_jpeg(jpegs.zeroed(good, 0.5), 455, 256)
    assert len(batch) == 1
    batch.add_jpeg(good, 455, 256)
    with pytest.raises(OverflowError, match="full"):
        batch.add_jpeg(good, 455, 256)
    batch.clear()
    batch.add_jpeg(good, 455, 256)
    assert len(batch) == 1 and np.shares_memory(batch.nhwc, first)


# -- the embeddings -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("frames", "size"),
    [pytest.param(lambda: _lawn(455, 256, 4), (455, 256), id="lawn-455x256"),
     pytest.param(lambda: _lawn(1920, 1080, 2) + [_frame(skdata.astronaut, 1920, 1080), _frame(skdata.chelsea, 1920, 1080)],
                  (1920, 1080), id="1920x1080")],
)
def test_fast_path_embeddings_match_the_reference(lite0, frames, size):
    data = [_jpeg(rgb) for rgb in frames()]
    fast = lite0.embed_nhwc(_fast_inputs(data, size))
    reference = lite0.embed_images([decode_jpeg(d) for d in data])
    assert _min_cosine(fast, reference) >= 0.999


@pytest.mark.parametrize("size", [pytest.param((455, 256), id="455x256"), pytest.param((1920, 1080), id="1920x1080"),
                                  pytest.param((720, 1280), id="portrait")])
def test_whole_view_batches_are_the_reference_exactly_and_so_are_their_patches(lite0, size):
    data = [_jpeg(rgb) for rgb in _lawn(*size, 2)]
    batch = InputBatch(TF_LITE, 2, view="whole")
    for d in data:
        batch.add_jpeg(d, *size)
    reference = np.stack([preprocess_bgr(decode_jpeg(d), TF_LITE, view="whole") for d in data])
    assert np.array_equal(batch.nhwc.transpose(0, 3, 1, 2), reference)
    fast, offline = lite0.embed_with_patches_nhwc(batch.nhwc)[1], lite0.embed_images_with_patches([decode_jpeg(d) for d in data])[1]
    assert _min_cosine(fast.reshape(-1, fast.shape[-1]), offline.reshape(-1, offline.shape[-1])) >= 0.999


@pytest.mark.parametrize("engine", ["jit", "onnxruntime"])
@pytest.mark.parametrize("backbone", ["efficientnet-lite0", "plantnet-resnet50"])
def test_both_layouts_run_the_same_graph(tmp_path, backbone, engine):
    """N x H x W x C (fast) and N x C x H x W (reference) inputs give the same features."""
    if backbone == "plantnet-resnet50":
        weights = tmp_path / "resnet50_weights_best_acc.tar"
        save_plantnet_checkpoint(randomize_(ResNet50(), seed=0).state_dict(), weights)
        net = load_backbone(PlantNetResNet50Settings(weights=weights, threads=1, max_batch=2, engine=engine))
    else:
        net = load_backbone(EfficientNetLite0Settings(threads=1, max_batch=2, engine=engine))
    nhwc = np.random.default_rng(0).uniform(-2, 2, (3, 224, 224, 3)).astype(np.float32)  # 3 > max_batch: chunked
    np.testing.assert_allclose(net.embed_nhwc(nhwc), net.embed(np.ascontiguousarray(nhwc.transpose(0, 3, 1, 2))),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "shape_pad",
    [pytest.param(((1, 96, 112, 112), (0, 1, 0, 1)), id="k3-stride2"),
     pytest.param(((2, 144, 56, 56), (1, 2, 1, 2)), id="k5-stride2"),
     pytest.param(((1, 3, 7, 9), (2, 0, 0, 3)), id="uneven")],
)
@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last], ids=["nchw", "channels-last"])
def test_border_only_padding_is_f_pad(shape_pad, layout):
    shape, (left, right, top, bottom) = shape_pad
    x = torch.randn(shape).contiguous(memory_format=layout)
    padded = pad_zeros(x, left, right, top, bottom)
    assert torch.equal(padded, F.pad(x, (left, right, top, bottom)))
    assert padded.is_contiguous(memory_format=layout)


# -- the opt-in DCT-scaled decode -----------------------------------------------------------------
def test_draft_decode_is_half_size_and_close_to_the_reference_but_not_within_the_bar(lite0):
    """Why ``jpeg_draft`` is off by default: up to 8 grey levels off, and one lawn view at 0.9989.

    The numbers the docs give (docs/bench-pipeline.md): cosine 0.9989–0.9999, at most 1–8 grey
    levels from the reference per frame; the full decode stays within 1 grey level.
    """
    frames = _lawn(1920, 1080, 3) + [_frame(p, 1920, 1080) for p in (skdata.astronaut, skdata.coffee, skdata.chelsea)]
    data = [_jpeg(rgb) for rgb in frames]
    assert decode_image(data[0], 1920, 1080, draft=(910, 512)).size == (960, 540)
    reference_inputs = np.stack([preprocess_bgr(decode_jpeg(d), TF_LITE) for d in data])
    draft_inputs = _fast_inputs(data, (1920, 1080), draft=True)
    assert _grey_levels(draft_inputs, reference_inputs).max() > 1.0  # the parity bound does not hold
    cosine = _min_cosine(lite0.embed_nhwc(draft_inputs), lite0.embed(reference_inputs))
    assert 0.998 <= cosine < 0.999


DAMAGE = [
    pytest.param(lambda j: jpegs.zeroed(j, 0.5), id="200-zero-bytes-mid-scan"),
    pytest.param(lambda j: jpegs.zeroed(j, 0.2), id="200-zero-bytes-early"),
    pytest.param(lambda j: jpegs.flipped(j, 0.5), id="flipped-byte"),
    pytest.param(lambda j: jpegs.truncated(j, 0.5) + b"\xff\xd9", id="cut-then-eoi"),
]


@pytest.mark.parametrize("damage", DAMAGE)
def test_draft_decode_refuses_damaged_frames_as_the_full_decode_does(damage):
    damaged = damage(_jpeg(_frame(skdata.astronaut, 1920, 1080)))
    for draft in (False, True):
        with pytest.raises(ImageCorruptError):
            InputBatch(TF_LITE, 1, jpeg_draft=draft).add_jpeg(damaged, 1920, 1080)


# -- thread pools ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("exported", "expected"), [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")], ids=["default", "exported"])
def test_backbones_make_openmp_threads_sleep_unless_the_user_says_otherwise(exported, expected):
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if exported is not None:
        env["OMP_WAIT_POLICY"] = exported
    code = "import shared.backbones, os; print(os.environ['OMP_WAIT_POLICY'])"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
