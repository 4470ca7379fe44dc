"""Offline embedding of image folders and videos, cached by backbone hash.

The same backbone and preprocessing as the embedder service, for the tools that look at a lawn's
recordings after the fact (``biomow embed``, ``evaluate``, ``analyze``). Images are read as the
live embedder decodes frames (Pillow, EXIF orientation ignored), so the same photo gives the same
embedding both ways. Videos are sampled at a fixed interval and resized like the paper's pipeline
(short side 256, i.e. 1920×1080 → 455×256) as soon as they are read, which keeps memory low and
changes nothing: the network input is resized to that size anyway.
Each input file's embeddings are cached under ``<cache>/<weights_hash>/`` keyed by the file's
path, size and modification time, so a second run over the same lawn is instant. The files that
could not be read are cached with them, so every run reports them, not only the first. A run
stopped half-way (Ctrl-C) keeps what it embedded of the input in progress (``*.partial.npz``)
and the next run goes on from there.
"""

from __future__ import annotations

import hashlib
import logging
from typing import TYPE_CHECKING
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from PIL import Image

if TYPE_CHECKING:  # torch is loaded only when a network runs: a cached re-run needs none
    from shared.backbones.backbone import Backbone

from shared.backbones.preprocess import load_image, resize_short_side
from shared.imagefiles import IMAGE_SUFFIXES

log = logging.getLogger("biomow.offline")

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
DEFAULT_CACHE = Path.home() / ".cache" / "biomow" / "embeddings"


class DatasetError(ValueError):
    """An input is missing, empty or unreadable as a dataset."""


@dataclass
class EmbeddedSet:
    """Embeddings of one or more datasets.

    Attributes:
        vectors: (N, dim) float32.
        items: N names (``file`` or ``video@seconds``).
        datasets: N dataset labels (the folder or video name given).
        backbone, weights_hash, dim: identity of the network that made them.
        skipped: inputs that could not be read, with why.
    """

    vectors: np.ndarray
    items: list[str]
    datasets: list[str]
    backbone: str
    weights_hash: str
    dim: int
    skipped: list[str] = field(default_factory=list)

    def save(self, path: Path) -> Path:
        """Write an ``.npz`` at exactly ``path`` (numpy would add ``.npz`` to a name without it)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            np.savez_compressed(
                f, vectors=self.vectors, items=np.asarray(self.items, dtype=str), datasets=np.asarray(self.datasets, dtype=str),
                backbone=self.backbone, weights_hash=self.weights_hash, dim=self.dim,
                skipped=np.asarray(self.skipped, dtype=str),
            )
        return path

    @classmethod
    def load(cls, path: Path) -> EmbeddedSet:
        try:
            with np.load(path, allow_pickle=False) as z:
                skipped = z["skipped"].tolist() if "skipped" in z.files else []
                return cls(z["vectors"], z["items"].tolist(), z["datasets"].tolist(), str(z["backbone"]),
                           str(z["weights_hash"]), int(z["dim"]), skipped)
        except (OSError, KeyError, ValueError) as exc:
            raise DatasetError(f"{path} is not a biomow embeddings file: {exc}") from None

    def of(self, dataset: str) -> np.ndarray:
        """(n, dim) embeddings of one dataset."""
        mask = np.asarray(self.datasets) == dataset
        return self.vectors[mask]


def skipped_line(tool: str, skipped: list[str]) -> str | None:
    """The one line a tool prints about inputs it could not read: how many, and the first; None: none."""
    if not skipped:
        return None
    return f"biomow {tool}: skipped {len(skipped)} unreadable file(s), e.g. {skipped[0]}"


def _read_image(path: Path) -> np.ndarray | None:
    """BGR pixels of one image file, or None (logged) when Pillow cannot read it."""
    try:
        return load_image(path)
    except (OSError, ValueError, Image.DecompressionBombError) as exc:
        log.debug("%s: %s", path, exc)
        return None


def frames_of(path: Path, interval_s: float, done: frozenset[str] = frozenset()) -> Iterator[tuple[str, np.ndarray | None]]:
    """(name, BGR image or None if unreadable) for an image folder's files or a video's samples.

    Names in ``done`` are passed over (a folder's files are then not even read).
    """
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        for f in files:
            if f.name not in done:
                yield f.name, _read_image(f)
        return
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DatasetError(f"cannot open video {path}")
    fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
    step = max(1, int(round(interval_s * fps)))
    index = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            name = f"{path.name}@{index / fps:.2f}s"
            if index % step == 0 and name not in done:
                yield name, resize_short_side(frame, 256)
            index += 1
    finally:
        cap.release()


def count_frames(path: Path, interval_s: float) -> int:
    """How many samples :func:`frames_of` will yield (for the progress bar)."""
    if path.is_dir():
        return sum(1 for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    cap = cv2.VideoCapture(str(path))
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) or 25.0
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    step = max(1, int(round(interval_s * fps)))
    return (n + step - 1) // step


def _cache_file(cache: Path, weights_hash: str, path: Path, interval_s: float) -> Path:
    st = path.stat()
    if path.is_dir():
        newest = max((p.stat().st_mtime_ns for p in path.iterdir()), default=st.st_mtime_ns)
        fingerprint = f"{path.resolve()}|dir|{newest}|{len(list(path.iterdir()))}"
    else:
        fingerprint = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{interval_s}"
    key = hashlib.sha256(fingerprint.encode()).hexdigest()[:24]
    return cache / weights_hash / f"{key}.npz"


def _set(block: np.ndarray, names: list[str], label: str, backbone: Backbone, bad: list[str]) -> EmbeddedSet:
    return EmbeddedSet(block, list(names), [label] * len(names), backbone.id, backbone.weights_hash, backbone.dim, list(bad))


def _resume(partial: Path | None, progress: Callable[[int], None] | None) -> tuple[list[str], list[np.ndarray], list[str]]:
    """Names and embedding blocks an interrupted run left in ``partial``, and no unreadable files (read again)."""
    if partial is None or not partial.exists():
        return [], [], []
    try:
        done = EmbeddedSet.load(partial)
    except DatasetError:
        partial.unlink(missing_ok=True)
        return [], [], []
    if progress:
        progress(len(done.items))
    return list(done.items), [done.vectors], []


def cached_inputs(inputs: list[Path], weights_hash: str, interval_s: float, cache: Path) -> EmbeddedSet | None:
    """What :func:`embed_inputs` would give, from the cache alone; None unless every input is cached.

    Needs the weights' hash only (:func:`shared.backbones.identity.weights_hash`), not the network:
    a second run over the same lawn reads files, it does not import torch or build a backbone.
    """
    hits = []
    for path in inputs:
        if not path.exists():
            return None
        cached = _cache_file(cache, weights_hash, path, interval_s)
        if not cached.exists():
            return None
        try:
            hits.append((path.name or str(path), EmbeddedSet.load(cached)))
        except DatasetError:
            return None
    if not hits:
        return None
    first = hits[0][1]
    return EmbeddedSet(np.concatenate([h.vectors for _, h in hits]), [i for _, h in hits for i in h.items],
                       [label for label, h in hits for _ in h.items], first.backbone, first.weights_hash, first.dim,
                       [b for _, h in hits for b in h.skipped])


def embed_inputs(
    inputs: list[Path],
    backbone: Backbone,
    interval_s: float = 1.0,
    cache: Path | None = DEFAULT_CACHE,
    batch: int = 16,
    progress: Callable[[int], None] | None = None,
) -> EmbeddedSet:
    """Embed image folders and videos; one dataset per input, labelled by its name.

    Raises:
        DatasetError: an input does not exist or holds no readable frame.
    """
    vectors, items, datasets, skipped = [], [], [], []
    for path in inputs:
        if not path.exists():
            raise DatasetError(f"{path} does not exist (looked at {path.resolve()})")
        if path.is_file() and path.suffix.lower() not in VIDEO_SUFFIXES:
            raise DatasetError(f"{path} is neither an image folder nor a video ({', '.join(VIDEO_SUFFIXES)})")
        label = path.name or str(path)
        cached = _cache_file(cache, backbone.weights_hash, path, interval_s) if cache is not None else None
        if cached is not None and cached.exists():
            hit = EmbeddedSet.load(cached)
            vectors.append(hit.vectors)
            items += hit.items
            datasets += [label] * len(hit.items)
            skipped += hit.skipped
            if progress:
                progress(len(hit.items) + len(hit.skipped))
            continue
        partial = cached.with_name(cached.stem + ".partial.npz") if cached is not None else None
        names, feats, bad = _resume(partial, progress)
        pending: list[tuple[str, np.ndarray]] = []

        def flush() -> None:
            if pending:
                feats.append(backbone.embed_images([im for _, im in pending]))
                names.extend(n for n, _ in pending)
                if progress:
                    progress(len(pending))
                pending.clear()

        try:
            for name, image in frames_of(path, interval_s, frozenset(names)):
                if image is None:
                    bad.append(f"{path / name}")
                    if progress:
                        progress(1)
                    continue
                pending.append((name, image))
                if len(pending) >= batch:
                    flush()
            flush()
        except BaseException:  # Ctrl-C above all: keep what was embedded for the next run
            if partial is not None and names:
                _set(np.concatenate(feats), names, label, backbone, bad).save(partial)
            raise
        if not names:
            raise DatasetError(f"{path} holds no readable frames" + (f" ({len(bad)} unreadable)" if bad else ""))
        block = np.concatenate(feats)
        if cached is not None:
            _set(block, names, label, backbone, bad).save(cached)
            partial.unlink(missing_ok=True)
        vectors.append(block)
        items += names
        datasets += [label] * len(names)
        skipped += bad
    for line in skipped:
        log.info("%s", line)  # the tools print one line for all (skipped_line)
    return EmbeddedSet(np.concatenate(vectors), items, datasets, backbone.id, backbone.weights_hash, backbone.dim, skipped)
