"""Which files are images: one list of suffixes for the camera's folder source, the offline tools and the lawn's photos."""

from __future__ import annotations

from pathlib import Path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


def is_image(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_SUFFIXES


def count_images(folder: Path) -> int:
    """How many images ``folder`` holds (not its sub-folders); 0 for a folder that is not there."""
    return sum(1 for p in folder.iterdir() if is_image(p)) if folder.is_dir() else 0
