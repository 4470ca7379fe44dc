"""The per-backbone crop and normalisation, with OpenCV (no torchvision).

``decode_jpeg`` and ``ImageDecodeError`` live in :mod:`.jpeg` and are re-exported here, so a
caller finds the whole frame → network-input path in one place.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .jpeg import MAX_PIXELS, MAX_SIDE, ImageDecodeError, check_jpeg, decode_jpeg

RESIZE_SHORT = 256
CROP = 224

__all__ = [
    "CROP", "IMAGENET", "MAX_PIXELS", "MAX_SIDE", "RESIZE_SHORT", "TF_LITE", "ImageDecodeError",
    "Normalization", "center_crop", "check_jpeg", "decode_jpeg", "preprocess_bgr",
    "resize_short_side",
]


@dataclass(frozen=True)
class Normalization:
    """Per-channel RGB normalisation, ``(pixel / 255 - mean) / std``, in [0, 1] units."""

    mean: tuple[float, float, float]
    std: tuple[float, float, float]


IMAGENET = Normalization(mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225))
# TF EfficientNet-Lite: (pixel - 127) / 128, i.e. [-1, 1].
TF_LITE = Normalization(mean=(127.0 / 255,) * 3, std=(128.0 / 255,) * 3)


def resize_short_side(image: np.ndarray, size: int = RESIZE_SHORT) -> np.ndarray:
    """Scales so the short side is ``size`` (1920x1080 → 455x256), area interpolation.

    The long side is truncated like torchvision's ``Resize(256)``, which the Pl@ntNet
    weights were trained behind.
    """
    h, w = image.shape[:2]
    if h <= w:
        new_h, new_w = size, int(size * w / h)
    else:
        new_h, new_w = int(size * h / w), size
    if (new_h, new_w) == (h, w):
        return image
    return cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)


def center_crop(image: np.ndarray, size: int = CROP) -> np.ndarray:
    """Central ``size`` x ``size`` window, rounded like torchvision's ``CenterCrop``."""
    h, w = image.shape[:2]
    if h < size or w < size:
        raise ValueError(f"image {w}x{h} is smaller than the {size}x{size} crop")
    top = int(round((h - size) / 2.0))
    left = int(round((w - size) / 2.0))
    return image[top : top + size, left : left + size]


def preprocess_bgr(
    bgr: np.ndarray, norm: Normalization, resize: int = RESIZE_SHORT, crop: int = CROP
) -> np.ndarray:
    """BGR frame → network input: short side to ``resize``, centre ``crop``, normalise.

    Args:
        bgr: H x W x 3 uint8 BGR image (OpenCV's order), any size.
        norm: the backbone's normalisation.
        resize: short side after resizing, in pixels.
        crop: output side in pixels.

    Returns:
        3 x crop x crop float32, RGB, normalised.
    """
    if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
        raise ValueError(f"expected an H x W x 3 uint8 BGR image, got {bgr.dtype} {bgr.shape}")
    patch = center_crop(resize_short_side(bgr, resize), crop)
    std = np.asarray(norm.std, np.float32)
    scale = (1.0 / (255.0 * std))[:, None, None]
    bias = (-np.asarray(norm.mean, np.float32) / std)[:, None, None]
    chw = patch[:, :, ::-1].transpose(2, 0, 1).astype(np.float32)  # RGB, C x H x W
    return chw * scale + bias
