"""Compose a lawn from the user's own photos: grass photos tile the ground, plant photos are patches.

Sorting rule (documented in docs/lawn-simulator.md): every image file under the folder,
recursively, whose path *below the folder* contains "grass" in any file or folder name (case
ignored) is a grass photo; every other image is a plant photo. A plant photo's kind is the name
of the folder it lies in (``plants/daisy/01.jpg`` → "daisy"), or for a file directly in the
folder its name without trailing digits and separators (``poppy_03.png`` → "poppy").

A plant photo is pasted as an ellipse inscribed in it with a feathered edge, or, for a PNG with
an alpha channel, through that alpha; the pasted pixels (alpha ≥ 50 %) are ground truth "plant".
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from shared.imagefiles import IMAGE_SUFFIXES

__all__ = ["IMAGE_SUFFIXES", "PhotoError", "PhotoSet", "find_photos", "paste_photo_patches", "photo_folder_problem", "tile_grass"]



class PhotoError(ValueError):
    """A photo folder holds no usable images, or an image in it cannot be read."""


@dataclass(frozen=True)
class PhotoSet:
    """The photos found in a folder, sorted into grass and plant photos (paths sorted, so runs repeat)."""

    grass: tuple[Path, ...]
    plants: tuple[tuple[Path, str], ...]  # (path, kind name)


def _kind_name(rel: Path) -> str:
    if len(rel.parts) > 1:
        return rel.parent.name
    name = re.sub(r"[\s_\-.]*\d+$", "", rel.stem)
    return name or "photo"


def find_photos(folder: Path) -> PhotoSet:
    """Sort the images under ``folder`` into grass and plant photos (see the module docstring)."""
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        msg = f"no images ({', '.join(IMAGE_SUFFIXES)}) under photos_dir {str(folder)!r}; add grass and plant photos"
        raise PhotoError(msg)
    grass, plants = [], []
    for p in files:
        rel = p.relative_to(folder)
        if any("grass" in part.lower() for part in rel.parts):
            grass.append(p)
        else:
            plants.append((p, _kind_name(rel)))
    return PhotoSet(tuple(grass), tuple(plants))


def photo_folder_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot compose a lawn (no folder, no images, a file OpenCV cannot read), or None.

    Checked before any process starts (``biomow demo --photos``, ``biomow season --photos``): only
    the headers are read, which is cheap and what composing the lawn would stop on.
    """
    if not folder.is_dir():
        return f"no such folder (looked at {folder.resolve()})"
    try:
        photos = find_photos(folder)
    except PhotoError as exc:
        return str(exc)
    unreadable = [p for p in [*photos.grass, *(p for p, _ in photos.plants)] if not cv2.haveImageReader(str(p))]
    if unreadable:
        return (f"{len(unreadable)} file(s) are no image OpenCV can read, e.g. {unreadable[0]}; "
                "remove or re-save them as JPEG/PNG")
    return None


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim not in (2, 3):
        msg = f"cannot read image {str(path)!r}; remove it from photos_dir or re-save it as JPEG/PNG"
        raise PhotoError(msg)
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img


def tile_grass(paths: tuple[Path, ...], shape: tuple[int, int], tile_px: int, rng: np.random.Generator) -> np.ndarray:
    """Cover ``shape`` (rows, cols) with square tiles cut from the grass photos.

    Tiles overlap by a quarter and are blended with a tent window, so seams do not show; each is a
    random photo, randomly cropped, flipped and turned by a multiple of 90°.

    Returns:
        H×W×3 uint8 BGR.
    """
    h, w = shape
    photos = [_read(p)[..., :3] for p in paths]
    step = max(1, int(tile_px * 0.75))
    acc = np.zeros((h + tile_px, w + tile_px, 3), np.float32)
    weight = np.zeros((h + tile_px, w + tile_px, 1), np.float32)
    ramp = 1 - np.abs(np.linspace(-1, 1, tile_px, dtype=np.float32))
    window = (np.outer(ramp, ramp) + 1e-3)[..., None]
    for y in range(0, h, step):
        for x in range(0, w, step):
            img = photos[int(rng.integers(len(photos)))]
            s = tile_px / min(img.shape[:2]) * rng.uniform(1.0, 1.4)
            img = cv2.resize(img, (max(tile_px, round(img.shape[1] * s)), max(tile_px, round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
            oy = int(rng.integers(0, img.shape[0] - tile_px + 1))
            ox = int(rng.integers(0, img.shape[1] - tile_px + 1))
            tile = np.rot90(img[oy : oy + tile_px, ox : ox + tile_px], int(rng.integers(4)))
            if rng.random() < 0.5:
                tile = tile[:, ::-1]
            acc[y : y + tile_px, x : x + tile_px] += tile * window
            weight[y : y + tile_px, x : x + tile_px] += window
    return np.clip(acc[:h, :w] / np.maximum(weight[:h, :w], 1e-6), 0, 255).astype(np.uint8)


def paste_photo_patches(
    texture: np.ndarray,
    kind_px: np.ndarray,
    plants: tuple[tuple[Path, str], ...],
    *,
    cover: float,
    count: tuple[int, int] | None,
    radius_m: tuple[float, float],
    px_per_m: float,
    rng: np.random.Generator,
) -> dict[int, str]:
    """Paste plant photos onto ``texture`` as patches and record them in ``kind_px``, in place.

    Patches are added until ``cover`` of the pixels are plant or, with ``count``, a number drawn
    from that range has been placed. Each patch is a random photo scaled so its longer side is
    the patch diameter, turned by a random angle.

    Args:
        texture: H×W×3 uint8 BGR.
        kind_px: H×W uint8, 0 = grass; set to the kind id where a photo is pasted.
        plants: (path, kind name) per photo.
        radius_m: (min, max) patch radius.
    Returns:
        ``{kind id: name}``, ids from 1 in the sorted order of the names.
    """
    names = sorted({k for _, k in plants})
    ids = {n: i + 1 for i, n in enumerate(names)}
    if len(names) > 254:
        msg = f"{len(names)} plant kinds in photos_dir; at most 254 (kind ids are uint8)"
        raise PhotoError(msg)
    photos = []
    for path, name in plants:
        img = _read(path)
        if img.shape[2] == 4:
            rgb, alpha = img[..., :3], img[..., 3]
        else:
            rgb = img
            alpha = np.zeros(img.shape[:2], np.uint8)
            cv2.ellipse(alpha, (img.shape[1] // 2, img.shape[0] // 2), (img.shape[1] // 2, img.shape[0] // 2), 0, 0, 360, 255, -1)
            k = max(3, (min(img.shape[:2]) // 12) | 1)
            alpha = cv2.GaussianBlur(alpha, (k, k), 0)
        photos.append((np.ascontiguousarray(rgb), alpha, ids[name]))
    h, w = kind_px.shape
    target = int(cover * h * w)
    n_patches = None if count is None else int(rng.integers(count[0], count[1] + 1))
    plant_px, placed = int(np.count_nonzero(kind_px)), 0
    while (placed < n_patches) if n_patches is not None else (plant_px < target and placed < 5000):
        rgb, alpha, kind_id = photos[int(rng.integers(len(photos)))]
        d = 2 * rng.uniform(*radius_m) * px_per_m
        s = d / max(rgb.shape[:2])
        size = (max(2, round(rgb.shape[1] * s)), max(2, round(rgb.shape[0] * s)))
        img = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        a = cv2.resize(alpha, size, interpolation=cv2.INTER_AREA)
        # Turn by a random angle about the centre, on a canvas large enough for any angle.
        side = int(np.ceil(np.hypot(*size))) + 2
        m = cv2.getRotationMatrix2D((size[0] / 2, size[1] / 2), float(rng.uniform(0, 360)), 1.0)
        m[:, 2] += ((side - size[0]) / 2, (side - size[1]) / 2)
        img = cv2.warpAffine(img, m, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        a = cv2.warpAffine(a, m, (side, side), flags=cv2.INTER_LINEAR, borderValue=0)
        x0, y0 = int(rng.uniform(0, w) - side / 2), int(rng.uniform(0, h) - side / 2)
        tx0, ty0, tx1, ty1 = max(0, x0), max(0, y0), min(w, x0 + side), min(h, y0 + side)
        if tx1 <= tx0 or ty1 <= ty0:
            placed += 1
            continue
        src = (slice(ty0 - y0, ty1 - y0), slice(tx0 - x0, tx1 - x0))
        af = a[src].astype(np.float32)[..., None] / 255.0
        roi = texture[ty0:ty1, tx0:tx1]
        roi[:] = np.clip(roi * (1 - af) + img[src] * af, 0, 255).astype(np.uint8)
        kroi = kind_px[ty0:ty1, tx0:tx1]
        before = int(np.count_nonzero(kroi))
        kroi[a[src] >= 128] = kind_id
        plant_px += int(np.count_nonzero(kroi)) - before
        placed += 1
    return {i: n for n, i in ids.items()}
