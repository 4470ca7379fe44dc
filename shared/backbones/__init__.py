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

#: where each public name lives: imported on first use (PEP 562), so reading the settings
#: (``shared.backbones.settings``, a tool checking its command line) does not load torch.
_HOMES = {
    "Backbone": "backbone",
    "PrecisionError": "engine",
    "cpu_has_bf16": "engine",
    "ImageDecodeError": "preprocess",
    "decode_jpeg": "preprocess",
    "preprocess_bgr": "preprocess",
    "efficientnet_lite0_weights_path": "registry",
    "load_backbone": "registry",
    "BackboneSettings": "settings",
    "EfficientNetLite0Settings": "settings",
    "PlantNetResNet50Settings": "settings",
    "WeightsError": "weights",
    "save_plantnet_checkpoint": "weights",
}


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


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
