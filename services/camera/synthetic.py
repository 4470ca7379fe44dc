"""A procedurally drawn lawn, so the camera's default needs no files or hardware.

The lawn is drawn once (grass blades in several greens, with patches of flowers, clover and
broad-leaved herbs); frames are views of it along a slow diagonal drive, like a mower's camera.
"""

from __future__ import annotations

import numpy as np
import cv2

# BGR colours of the plants scattered in the grass.
_FLOWERS = {
    "dandelion": (30, 210, 250),
    "daisy": (245, 245, 245),
    "clover": (180, 120, 200),
    "buttercup": (20, 230, 255),
    "selfheal": (170, 60, 120),
}


def draw_lawn(width: int, height: int, rng: np.random.Generator, plant_patches: int) -> np.ndarray:
    """A ``height × width × 3`` uint8 BGR lawn image."""
    base = np.empty((height, width, 3), np.uint8)
    base[:] = (40, 110, 50)
    noise = rng.normal(0, 12, (height // 8 + 1, width // 8 + 1, 3)).astype(np.float32)
    noise = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
    lawn = np.clip(base.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    n_blades = width * height // 30
    xs = rng.integers(0, width, n_blades)
    ys = rng.integers(0, height, n_blades)
    lengths = rng.integers(6, 18, n_blades)
    angles = rng.normal(-np.pi / 2, 0.35, n_blades)
    shades = rng.integers(-35, 35, n_blades)
    for x, y, length, angle, shade in zip(xs, ys, lengths, angles, shades):
        colour = (int(np.clip(35 + shade // 2, 0, 255)), int(np.clip(125 + shade, 0, 255)), int(np.clip(45 + shade // 3, 0, 255)))
        end = (int(x + length * np.cos(angle)), int(y + length * np.sin(angle)))
        cv2.line(lawn, (int(x), int(y)), end, colour, 1, cv2.LINE_AA)
    names = list(_FLOWERS)
    for _ in range(plant_patches):
        cx, cy = int(rng.integers(0, width)), int(rng.integers(0, height))
        radius = int(rng.integers(25, 70))
        kind = names[int(rng.integers(0, len(names)))]
        if rng.random() < 0.3:  # broad-leaved herb rosette under the flowers
            for _ in range(8):
                a = rng.uniform(0, 2 * np.pi)
                tip = (int(cx + radius * 0.7 * np.cos(a)), int(cy + radius * 0.7 * np.sin(a)))
                cv2.ellipse(lawn, ((cx + tip[0]) // 2, (cy + tip[1]) // 2), (radius // 3, radius // 8), np.degrees(a), 0, 360, (30, 150, 90), -1, cv2.LINE_AA)
        for _ in range(int(rng.integers(6, 20))):
            fx = int(cx + rng.normal(0, radius / 2))
            fy = int(cy + rng.normal(0, radius / 2))
            r = int(rng.integers(3, 9))
            cv2.circle(lawn, (fx, fy), r, _FLOWERS[kind], -1, cv2.LINE_AA)
            cv2.circle(lawn, (fx, fy), max(1, r // 3), (0, 160, 230), -1, cv2.LINE_AA)
    return lawn


class SyntheticLawn:
    """Views of a drawn lawn along a wrapping diagonal drive."""

    def __init__(self, width: int, height: int, seed: int = 0, plant_patches: int = 12, step_px: int = 24) -> None:
        rng = np.random.default_rng(seed)
        self.width, self.height, self.step_px = width, height, step_px
        self.lawn = draw_lawn(width * 4, height * 4, rng, plant_patches)
        self._t = 0

    def next_view(self) -> np.ndarray:
        """The next ``height × width × 3`` BGR view; the drive wraps around the lawn."""
        lh, lw = self.lawn.shape[:2]
        x = (self._t * self.step_px) % (lw - self.width)
        y = (self._t * self.step_px // 3) % (lh - self.height)
        self._t += 1
        return self.lawn[y : y + self.height, x : x + self.width].copy()
