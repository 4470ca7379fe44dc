"""Patch features (issue 21): shapes, PatchCore's arithmetic, every engine agreeing, the whole
view, and a drawn flower standing out from the grass where it lies.

EfficientNet-Lite0 with its real ImageNet weights; the ResNet50 with random weights in the
Pl@ntNet-300K format (which proves the graphs equal, not that the features mean anything).
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from shared.backbones import EfficientNetLite0Settings, PlantNetResNet50Settings, load_backbone
from shared.backbones.efficientnet_lite0 import PATCH_BLOCKS, EfficientNetLite0
from shared.backbones.onnx_engine import export_onnx
from shared.backbones.patches import local_patches
from shared.backbones.resnet50 import ResNet50
from shared.lawn import PLANT_KINDS, Lawn, LawnSettings, PlantSettings, ViewSettings, render_view
from shared.lawn.plants import Painter
from tests.backbone_rig import (  # noqa: F401 - fixtures, used by name
    FAST_PATHS,
    lite0_ref,
    min_cosine,
    photos,
    plantnet_file,
    resnet_net,
    resnet_ref,
)

CAT_CLASSES = set(range(281, 286))


@pytest.fixture(scope="module")
def lite0():
    """The shipped default engine (onnxruntime), one thread as in the service."""
    return load_backbone(EfficientNetLite0Settings(threads=1, max_batch=4))


def _patch_cosine(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest cosine between matching patch vectors of two N x gh x gw x C arrays."""
    return min_cosine(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]))


# -- shapes and the API ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["lite0", "resnet"])
def test_one_pass_gives_the_embedding_and_a_14x14_grid(name, lite0_ref, resnet_ref, photos):
    backbone = lite0_ref if name == "lite0" else resnet_ref
    dim, channels = (1280, 152) if name == "lite0" else (2048, 192)
    assert backbone.patch_grid == (14, 14) and backbone.patch_dim == channels
    embedding, patches = backbone.embed_images_with_patches(photos[:3])  # max_batch 8: one chunk
    assert embedding.shape == (3, dim) and embedding.dtype == np.float32
    assert patches.shape == (3, 14, 14, channels) and patches.dtype == np.float32
    assert np.all(np.isfinite(patches))
    # The embedding is the frame-level one of the same input, patches or not.
    inputs = np.stack([backbone.preprocess(p, view="whole") for p in photos[:3]])
    np.testing.assert_allclose(embedding, backbone.embed(inputs), rtol=1e-5, atol=1e-6)


def test_nhwc_twin_and_chunking_give_the_same_patches(photos):
    backbone = load_backbone(EfficientNetLite0Settings(threads=1, max_batch=2))
    nchw = np.stack([backbone.preprocess(p, view="whole") for p in photos[:3]])  # 3 > max_batch: chunked
    g1, p1 = backbone.embed_with_patches(nchw)
    g2, p2 = backbone.embed_with_patches_nhwc(np.ascontiguousarray(nchw.transpose(0, 2, 3, 1)))
    np.testing.assert_allclose(p1, p2, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(g1, g2, rtol=1e-5, atol=1e-6)
    _, alone = backbone.embed_with_patches(nchw[2:])
    assert _patch_cosine(p1[2:], alone) >= 0.999


def test_no_images_give_empty_arrays_of_the_right_shape(lite0_ref):
    embedding, patches = lite0_ref.embed_images_with_patches([])
    assert embedding.shape == (0, 1280) and patches.shape == (0, 14, 14, 152)


def test_the_lite0_taps_are_the_stride_8_and_stride_16_stage_ends():
    net = EfficientNetLite0().eval()
    with torch.inference_mode():
        _, taps = net._trunk(torch.zeros(1, 3, 224, 224), PATCH_BLOCKS)
        after = net._trunk(torch.zeros(1, 3, 224, 224), tuple(b + 1 for b in PATCH_BLOCKS))[1]
    assert [tuple(t.shape[1:]) for t in taps] == [(40, 28, 28), (112, 14, 14)]
    assert [tuple(t.shape[1:]) for t in after] == [(80, 14, 14), (192, 7, 7)]  # the next blocks start new stages


# -- PatchCore's arithmetic -----------------------------------------------------------------------
@pytest.mark.parametrize(("c1", "c2", "channels"), [(40, 112, None), (512, 1024, 192)], ids=["lite0", "resnet50"])
def test_local_patches_is_patchcore_pooling_in_the_order_the_brief_gives(c1, c2, channels):
    """Pool the shallow stage 2 x 2, concatenate, AvgPool2d(3, 1, 1), adaptive-average the channels."""
    g = torch.Generator().manual_seed(0)
    shallow, deep = torch.randn(2, c1, 28, 28, generator=g), torch.randn(2, c2, 14, 14, generator=g)
    x = torch.nn.AvgPool2d(3, 1, 1)(torch.cat([F.avg_pool2d(shallow, 2), deep], dim=1))
    if channels is not None:
        n, c, h, w = x.shape
        x = F.adaptive_avg_pool1d(x.permute(0, 2, 3, 1).reshape(-1, 1, c), channels).reshape(n, h, w, channels)
    else:
        x = x.permute(0, 2, 3, 1)
    torch.testing.assert_close(local_patches(shallow, deep, channels), x, rtol=1e-5, atol=1e-6)


def test_channels_that_do_not_divide_are_refused():
    with pytest.raises(ValueError, match="cannot be averaged down to 100"):
        local_patches(torch.zeros(1, 40, 28, 28), torch.zeros(1, 112, 14, 14), 100)


def _cpu_flags() -> list[str]:
    cpuinfo = Path("/proc/cpuinfo")
    return cpuinfo.read_text().split() if cpuinfo.exists() else []


def _nchwc_block() -> int:
    """ORT's NCHWc block: 16 channels where MLAS runs its AVX-512 kernels, else 8."""
    return 16 if "avx512f" in _cpu_flags() else 8


@pytest.mark.parametrize("net, shallow", [(EfficientNetLite0, 40), (ResNet50, 512)], ids=["lite0", "resnet50"])
def test_the_patch_outputs_keep_onnxruntime_in_its_blocked_layout(tmp_path, net, shallow):
    """Exporting the patches beside the embedding adds pooling in ORT's NCHWc layout and one
    reorder per output (or per stage), never a round trip through NCHW inside the network.

    A stage whose channels are no multiple of the block (Lite0's stride-8 stage, 40 channels,
    on an AVX-512 CPU's 16) leaves the blocked layout for its two pools, after the network:
    plain pools and one more transpose."""
    import onnx
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.optimized_model_filepath = str(tmp_path / "optimised.onnx")
    options.log_severity_level = 3
    ort.InferenceSession(export_onnx(net().eval(), 224), options, providers=["CPUExecutionProvider"])
    nodes = onnx.load(tmp_path / "optimised.onnx").graph.node
    ops = collections.Counter((n.domain, n.op_type) for n in nodes)
    nchwc = "com.microsoft.nchwc"
    plain = 2 if shallow % _nchwc_block() else 0  # the shallow stage's 2 x 2 onto the deep grid and its 3 x 3
    assert ops[("", "Conv")] == 0 and ops[("", "Pad")] == 0 and ops[("", "AveragePool")] == plain
    assert ops[(nchwc, "AveragePool")] == 3 - plain  # 2 x 2 onto the deep grid, and 3 x 3 on each stage
    assert ops[("", "Transpose")] == 1 + (plain > 0)  # the input's; the patches leave by ReorderOutput(channels_last)
    assert ops[(nchwc, "ReorderOutput")] <= 3 and ops[(nchwc, "ReorderInput")] == 0


# -- every engine gives the reference's patches ---------------------------------------------------
#: bf16's bar for the patches: the stride-8 stage's features keep fewer bits than the pooled vector (cosine 0.9955 to
#: fp32 on an AVX-512-BF16 CPU without AMX; with AMX the 0.999 of every other path holds); bf16 is opt-in, fp32 ships
BF16_PATCH_COSINE = 0.999 if "amx_bf16" in _cpu_flags() else 0.995


@pytest.mark.parametrize("fast", FAST_PATHS)
def test_lite0_patches_match_the_reference_on_every_path(lite0_ref, photos, fast):
    fast_bb = load_backbone(EfficientNetLite0Settings(max_batch=2, **fast))
    g, p = fast_bb.embed_images_with_patches(photos)
    g_ref, p_ref = lite0_ref.embed_images_with_patches(photos)
    bar = BF16_PATCH_COSINE if fast.get("precision") == "bf16" else 0.999
    assert _patch_cosine(p, p_ref) >= bar and min_cosine(g, g_ref) >= 0.999


@pytest.mark.parametrize("fast", FAST_PATHS)
def test_resnet_patches_match_the_reference_on_every_path(resnet_ref, plantnet_file, photos, fast):
    fast_bb = load_backbone(PlantNetResNet50Settings(weights=plantnet_file, max_batch=2, **fast))
    bar = BF16_PATCH_COSINE if fast.get("precision") == "bf16" else 0.999
    assert _patch_cosine(fast_bb.embed_images_with_patches(photos)[1], resnet_ref.embed_images_with_patches(photos)[1]) >= bar


# -- what the whole view sees ---------------------------------------------------------------------
def test_the_squashed_cat_is_still_a_cat(lite0, photos):
    """The whole view squashes chelsea (451 x 300) 2.0 x 1.3; ImageNet's classes survive it."""
    logits = lite0.classify(np.stack([lite0.preprocess(photos[0], view="whole")]))
    assert set(np.argsort(-logits[0])[:5].tolist()) & CAT_CLASSES


VIEW = ViewSettings()
POSE = (1.0, 1.2, 0.0)  # heading +x: the view's top row is the far edge (+x), its right the robot's right (+y)


@pytest.fixture(scope="module")
def grass_lawn() -> Lawn:
    return Lawn.generate(LawnSettings(width_m=2, height_m=2, seed=3, plants=PlantSettings(cover=0)))


@pytest.fixture(scope="module")
def patrol(grass_lawn, lite0) -> np.ndarray:
    """The patch memory of a patrol over grass elsewhere on the lawn: (16 * 196) x 152."""
    views = [render_view(grass_lawn, (0.3 + 0.25 * i, 0.4 + 0.3 * j, 0.0)) for i in range(4) for j in range(4)]
    return lite0.embed_images_with_patches(views)[1].reshape(-1, lite0.patch_dim)


def _with_daisy(lawn: Lawn, row: float, col: float, radius_m: float = 0.03) -> np.ndarray:
    """The view at POSE with a daisy drawn at (row, col), shares of the view from its top-left."""
    ppm = lawn.px_per_m
    x = POSE[0] + VIEW.ahead_m + VIEW.depth_m / 2 - row * VIEW.depth_m
    y = POSE[1] - VIEW.width_m / 2 + col * VIEW.width_m
    half = int(2 * radius_m * ppm)
    x0, y0 = int(x * ppm) - half, int(y * ppm) - half
    saved = lawn.texture.copy()
    try:
        canvas = lawn.texture[y0 : y0 + 2 * half, x0 : x0 + 2 * half]
        PLANT_KINDS["daisy"].draw(Painter(canvas, np.zeros(canvas.shape[:2], np.uint8)), x * ppm - x0, y * ppm - y0,
                                  radius_m * ppm, np.random.default_rng(0), ppm)
        return render_view(lawn, POSE)
    finally:
        lawn.texture[:] = saved


@pytest.mark.parametrize(("row", "col"), [(0.25, 0.25), (0.7, 0.6), (0.5, 0.85)], ids=["far-left", "near-middle", "right"])
def test_a_daisy_on_the_grass_is_the_farthest_patch_where_it_lies(grass_lawn, patrol, lite0, row, col):
    """kNN (k = 1) against the patrol's patches, PatchCore's score: the daisy's cells score
    higher than any grass cell of the same view does, and the highest lies under the daisy
    (so rows run far → near and columns left → right)."""
    patches = lite0.embed_images_with_patches([_with_daisy(grass_lawn, row, col)])[1][0]
    flat = patches.reshape(-1, 1, patches.shape[-1])
    score = np.sqrt(((flat - patrol[None]) ** 2).sum(-1)).min(axis=1).reshape(lite0.patch_grid)
    centre = np.array([row, col]) * 14 - 0.5  # the daisy's centre in cell units
    r, c = np.indices(score.shape)
    far = np.hypot(r - centre[0], c - centre[1]) > 4
    peak = np.unravel_index(score.argmax(), score.shape)
    assert np.hypot(*(np.array(peak) - centre)) <= 1.5, f"peak at {peak}, the daisy at {centre}"
    assert score.max() > 1.5 * score[far].max()
