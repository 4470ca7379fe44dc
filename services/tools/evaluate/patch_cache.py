"""The patch features of ``biomow evaluate``'s photos, for the rarity map, cached beside the embeddings.

The frame decision uses the embeddings of :func:`shared.offline.embed_inputs` (the paper's centre
crop, cached by that module). The rarity map needs a grid over the whole photo, as the live
embedder insists (``patches = true`` needs ``view = "whole"``): its cells are then the
thumbnail's, row 0 at the top. So the map takes one more forward pass per photo, on the whole
view, read with the same loader as the embeddings (Pillow, EXIF orientation ignored).

Cached per folder under ``<cache>/<weights_hash>/patches/``, keyed like the embedding cache by the
folder's path, newest modification time and file count: a second run over the same photos takes
no forward pass. A file holds what was computed so far, so a run stopped with Ctrl-C keeps its
photos and the next one computes only the rest. A cache file this version cannot use (another
format, network, view or grid) is computed again, with a warning naming it.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from shared.backbones.backbone import Backbone
from shared.backbones.jpeg import load_image
from shared.offline import DatasetError

log = logging.getLogger("biomow.evaluate")

SCHEMA, VERSION = "biomow.patches", 1
VIEW = "whole"

__all__ = ["patches_of"]


def cache_file(cache: Path, backbone: Backbone, folder: Path) -> Path:
    """Where ``folder``'s patches are cached: changes whenever a file in it does."""
    files = list(folder.iterdir())
    newest = max((p.stat().st_mtime_ns for p in files), default=folder.stat().st_mtime_ns)
    fingerprint = f"{folder.resolve()}|dir|{newest}|{len(files)}|{VIEW}|{backbone.patch_grid}|{backbone.patch_dim}"
    return cache / backbone.weights_hash / "patches" / f"{hashlib.sha256(fingerprint.encode()).hexdigest()[:24]}.npz"


def _read(path: Path, backbone: Backbone) -> dict[str, np.ndarray]:
    """name → (gh, gw, c) float16 from a cache file; {} (with a warning) for one this version cannot use."""
    if not path.exists():
        return {}
    want = (*backbone.patch_grid, backbone.patch_dim)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = (str(z["schema"]), int(z["version"]), str(z["weights_hash"]), str(z["view"]))
            patches, items = z["patches"], z["items"].tolist()
        if meta != (SCHEMA, VERSION, backbone.weights_hash, VIEW) or patches.shape[1:] != want or len(items) != len(patches):
            raise ValueError(f"holds {meta[0]} v{meta[1]}, {meta[2]}, view {meta[3]}, cells {patches.shape[1:]}")
    except (OSError, KeyError, ValueError) as exc:
        log.warning("patch cache %s is not usable (%s): computing the patches again", path, exc)
        return {}
    return dict(zip(items, patches))


def _write(path: Path, backbone: Backbone, done: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    names = sorted(done)
    tmp = path.with_name(path.stem + ".tmp.npz")
    with tmp.open("wb") as f:
        np.savez_compressed(
            f, schema=SCHEMA, version=VERSION, weights_hash=backbone.weights_hash, backbone=backbone.id, view=VIEW,
            items=np.asarray(names, dtype=str),
            patches=np.stack([done[n] for n in names]) if names else np.zeros((0, *backbone.patch_grid, backbone.patch_dim), np.float16),
        )
    tmp.replace(path)


def patches_of(
    folder: Path,
    names: list[str],
    backbone: Backbone,
    cache: Path | None,
    batch: int = 16,
    progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Patch features of the photos ``names`` of ``folder``, whole view, in the order of ``names``.

    Args:
        names: file names in ``folder`` (the items of its :class:`~shared.offline.EmbeddedSet`).
        cache: the cache folder, or None to compute everything and keep nothing.

    Returns:
        (n, gh, gw, c) float16, (gh, gw) = ``backbone.patch_grid``: rows top → bottom of the
        photo, columns left → right; float16 as the embedder publishes them.

    Raises:
        DatasetError: a photo that was read for its embedding cannot be read now.
    """
    path = cache_file(cache, backbone, folder) if cache is not None else None
    done = _read(path, backbone) if path is not None else {}
    todo = [n for n in dict.fromkeys(names) if n not in done]
    if progress:
        progress(len(names) - len(todo))
    computed = 0
    try:
        for i in range(0, len(todo), batch):
            chunk = todo[i : i + batch]
            images = []
            for name in chunk:
                try:
                    images.append(load_image(folder / name))
                except (OSError, ValueError) as exc:
                    raise DatasetError(f"{folder / name} could not be read again for its patches: {exc}") from None
            _, grids = backbone.embed_images_with_patches(images, view=VIEW)
            done.update(zip(chunk, grids.astype(np.float16)))
            computed += len(chunk)
            if progress:
                progress(len(chunk))
    finally:  # Ctrl-C too: what was computed stays for the next run
        if path is not None and computed:
            _write(path, backbone, done)
    return np.stack([done[n] for n in names]) if names else np.zeros((0, *backbone.patch_grid, backbone.patch_dim), np.float16)
