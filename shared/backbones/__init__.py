"""CNN backbones that turn a camera frame into the embedding the density method rests on.

Pure core (torch/numpy/OpenCV, no I/O beyond reading the weights file); the embedder service
wraps it. See ARCHITECTURE §5.
"""

from .backbone import Backbone
from .engine import PrecisionError, cpu_has_bf16
from .preprocess import ImageDecodeError, decode_jpeg, preprocess_bgr
from .registry import efficientnet_lite0_weights_path, load_backbone
from .settings import BackboneSettings, EfficientNetLite0Settings, PlantNetResNet50Settings
from .weights import WeightsError, save_plantnet_checkpoint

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
