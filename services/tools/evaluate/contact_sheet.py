"""A contact sheet: thumbnails of mown frames and of spared frames, side by side in two panels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

THUMB = (160, 90)  # width, height
HEADER = 36


def _panel(title: str, images: list[np.ndarray], columns: int, colour: tuple[int, int, int]) -> np.ndarray:
    tw, th = THUMB
    rows = max(1, -(-len(images) // columns))
    panel = np.full((HEADER + rows * (th + 4) + 4, columns * (tw + 4) + 4, 3), 255, np.uint8)
    cv2.rectangle(panel, (0, 0), (panel.shape[1] - 1, HEADER - 4), colour, -1)
    cv2.putText(panel, title, (8, HEADER - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2, cv2.LINE_AA)
    for i, image in enumerate(images):
        r, c = divmod(i, columns)
        y, x = HEADER + 4 + r * (th + 4), 4 + c * (tw + 4)
        panel[y : y + th, x : x + tw] = cv2.resize(image, THUMB, interpolation=cv2.INTER_AREA)
    return panel


def contact_sheet(
    mown: list[Path], spared: list[Path], out: Path, per_panel: int = 24, columns: int = 4, note: str = ""
) -> Path:
    """Write a PNG with up to ``per_panel`` thumbnails of each class (evenly sampled).

    ``note`` (e.g. the evaluation mode) goes into both panel titles, so the image says how its
    decisions were made.
    """

    def sample(paths: list[Path]) -> list[np.ndarray]:
        if len(paths) > per_panel:
            paths = [paths[int(i)] for i in np.linspace(0, len(paths) - 1, per_panel)]
        images = [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths]
        return [im for im in images if im is not None]

    tail = f", {note}" if note else ""
    left = _panel(f"MOW ({len(mown)}{tail})", sample(mown), columns, (60, 140, 60))
    right = _panel(f"SPARE ({len(spared)}{tail})", sample(spared), columns, (40, 90, 200))
    height = max(left.shape[0], right.shape[0])
    pad = lambda p: np.vstack([p, np.full((height - p.shape[0], p.shape[1], 3), 255, np.uint8)])  # noqa: E731
    sheet = np.hstack([pad(left), np.full((height, 12, 3), 255, np.uint8), pad(right)])
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise OSError(f"could not write {out}")
    return out
