"""CNN backbones that turn a camera frame into the embedding the density method rests on.

Pure core (torch/numpy/OpenCV, no I/O beyond reading the weights file); the embedder service
wraps it. See ARCHITECTURE §5.
"""

import os

# torch's OpenMP threads spin after each parallel region by default (GNU libgomp, which reads
# this once, when torch loads): with threads = 2 that tripled the CPU per image here (38 against
# 12 ms, docs/bench-pipeline.md) and takes the core from whoever shares it. Set before torch is
# imported; a value the user exported wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .backbone import Backbone  # noqa: E402
from .engine import PrecisionError, cpu_has_bf16  # noqa: E402
from .preprocess import ImageDecodeError, decode_jpeg, preprocess_bgr  # noqa: E402
from .registry import efficientnet_lite0_weights_path, load_backbone  # noqa: E402
from .settings import BackboneSettings, EfficientNetLite0Settings, PlantNetResNet50Settings  # noqa: E402
from .weights import WeightsError, save_plantnet_checkpoint  # noqa: E402

__all__ = [
    "Backbone",
    "BackboneSettings",
    "EfficientNetLite0Settings",
    "ImageDecodeError",
    "PlantNetResNet50Settings",
    "PrecisionError",
    "WeightsError",
    "cpu_has_bf16",
    "decode_jpeg",
    "efficientnet_lite0_weights_path",
    "load_backbone",
    "preprocess_bgr",
    "save_plantnet_checkpoint",
]
