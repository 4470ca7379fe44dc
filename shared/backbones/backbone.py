"""The loaded backbone: preprocessing, batched embedding and (where a head exists) logits."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from .batch import InputBatch
from .engine import FeatureFn
from .preprocess import CROP, Normalization, preprocess_bgr


class Backbone:
    """One network ready for inference; build it with :func:`shared.backbones.load_backbone`.

    Attributes:
        id: backbone name as in the config ``type``, e.g. "efficientnet-lite0".
        weights_hash: first 16 hex digits of the weights file's SHA-256; every Embedding
            carries it so a bank built with one network is never queried with another.
        dim: embedding length (1280 or 2048).
        input_size: side of the square network input, in pixels.
        norm: the input normalisation the weights were trained with.
        max_batch: largest batch one forward pass takes; longer inputs are chunked.
    """

    def __init__(
        self,
        *,
        id: str,
        weights_hash: str,
        dim: int,
        norm: Normalization,
        features: FeatureFn,
        head: tuple[np.ndarray, np.ndarray] | None,
        max_batch: int,
        input_size: int = CROP,
    ):
        self.id = id
        self.weights_hash = weights_hash
        self.dim = dim
        self.norm = norm
        self.input_size = input_size
        self.max_batch = max_batch
        self._features = features
        self._head = head

    def __repr__(self) -> str:
        return f"Backbone(id={self.id!r}, weights_hash={self.weights_hash!r}, dim={self.dim})"

    def preprocess(self, bgr: np.ndarray) -> np.ndarray:
        """H x W x 3 uint8 BGR frame → 3 x 224 x 224 float32 network input."""
        return preprocess_bgr(bgr, self.norm, crop=self.input_size)

    def embed(self, batch: np.ndarray) -> np.ndarray:
        """Penultimate-layer, global-average-pooled features (ARCHITECTURE §4).

        Args:
            batch: N x 3 x 224 x 224 float32, already preprocessed. N may exceed
                ``max_batch``; it is run in chunks.

        Returns:
            N x dim float32.
        """
        s = self.input_size
        if batch.ndim != 4 or batch.shape[1:] != (3, s, s):
            raise ValueError(f"expected N x 3 x {s} x {s}, got shape {batch.shape}")
        out = np.empty((batch.shape[0], self.dim), np.float32)
        x = torch.from_numpy(np.ascontiguousarray(batch, dtype=np.float32))
        with torch.inference_mode():
            for i in range(0, batch.shape[0], self.max_batch):
                out[i : i + self.max_batch] = self._features(x[i : i + self.max_batch]).numpy()
        return out

    def embed_nhwc(self, batch: np.ndarray) -> np.ndarray:
        """:meth:`embed` for inputs laid out N x 224 x 224 x 3 (RGB, normalised), without a copy.

        What :class:`~shared.backbones.batch.InputBatch` fills: its N x H x W x C buffer seen
        as N x C x H x W is the channels-last tensor the network runs on.

        Args:
            batch: N x 224 x 224 x 3 float32, C-contiguous.

        Returns:
            N x dim float32.
        """
        s = self.input_size
        if batch.ndim != 4 or batch.shape[1:] != (s, s, 3) or batch.dtype != np.float32:
            raise ValueError(f"expected N x {s} x {s} x 3 float32, got {batch.dtype} {batch.shape}")
        out = np.empty((batch.shape[0], self.dim), np.float32)
        x = torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2)
        with torch.inference_mode():
            for i in range(0, batch.shape[0], self.max_batch):
                out[i : i + self.max_batch] = self._features(x[i : i + self.max_batch]).numpy()
        return out

    def input_batch(self, jpeg_draft: bool = False) -> InputBatch:
        """A reusable buffer for up to ``max_batch`` frames' inputs, for :meth:`embed_nhwc`."""
        return InputBatch(self.norm, self.max_batch, self.input_size, jpeg_draft=jpeg_draft)

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """List of H x W x 3 uint8 BGR frames (any sizes) → N x dim float32."""
        if len(images) == 0:
            return np.empty((0, self.dim), np.float32)
        return self.embed(np.stack([self.preprocess(im) for im in images]))

    @property
    def num_classes(self) -> int | None:
        """Classes of the original classifier head, or None if the weights had none."""
        return None if self._head is None else int(self._head[0].shape[0])

    def classify(self, batch: np.ndarray) -> np.ndarray:
        """Logits of the original classifier on top of :meth:`embed`'s features.

        Goes through the same (possibly bf16, fused) feature path as embeddings, so a correct
        ImageNet class also proves the fast path right.

        Args:
            batch: N x 3 x 224 x 224 float32, preprocessed.

        Returns:
            N x num_classes float32 logits.
        """
        if self._head is None:
            raise NotImplementedError(f"{self.id} has no classifier head")
        weight, bias = self._head
        return self.embed(batch) @ weight.T + bias
