"""Plants as a camera finds them on a real lawn: flower heads in bud or closed, patches half under the grass, every size.

:func:`shared.lawn.plants.place_patches` draws each patch by its kind (open flowers, full size,
on top of the grass); a :class:`PatchStages` given to it changes a patch after it is drawn:

* size — a patch's radius is its kind's times a log-normal factor (young rosettes to old clumps);
* bud / closed — each flower head (a compact blob of flower colour in the patch) is replaced by
  a small green bud, or by a closed head: green bracts with a tip of the flower's colour (a
  dandelion or daisy closes in dull light and in the evening);
* half hidden — grass blades from the ground beneath are drawn back over part of the patch.

The ground truth stays the plant as drawn (a hidden plant is still a plant), except where a flower
head shrinks: the pixels it no longer covers show the ground again and are not plant. Chance comes
from its own generator, so a lawn with stages keeps the ``easy`` lawn's draws for everything else.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared.lawn.plants import PlantKind
from shared.lawn.variety import VarietySettings

__all__ = ["PatchStages", "flower_heads"]

_BRACT = np.array((58, 128, 86), np.float32)  # BGR green of the bracts round a closed head
_BUD = np.array((62, 140, 104), np.float32)


def flower_heads(canvas: np.ndarray, mask: np.ndarray) -> tuple[int, np.ndarray]:
    """Compact blobs of flower colour among a patch's plant pixels.

    Thin flower-coloured strokes (midribs, runners, spines) are left out by an opening of 3×3.

    Args:
        canvas: h×w×3 uint8 BGR, the patch as drawn.
        mask: h×w uint8, >0 where plant.
    Returns:
        (number of heads + 1, h×w int32 labels; 0: no head), as ``cv2.connectedComponents``.
    """
    hsv = cv2.cvtColor(canvas, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    flower = ((((h < 35) | (h > 95)) & (s > 60)) | ((s < 60) & (v > 150))) & (mask > 0)
    flower = cv2.morphologyEx(flower.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    flower = cv2.dilate(flower, np.ones((3, 3), np.uint8)) & (mask > 0)
    return cv2.connectedComponents(flower.astype(np.uint8), connectivity=8)


class PatchStages:
    """Changes each patch :func:`~shared.lawn.plants.place_patches` draws, by ``settings`` (a :class:`VarietySettings`)."""

    def __init__(self, settings: VarietySettings, px_per_m: float, rng: np.random.Generator) -> None:
        self.s, self.ppm, self.rng = settings, px_per_m, rng

    def scale(self, kind: PlantKind) -> float:
        """The factor on this patch's radius (1 without a size spread)."""
        if self.s.size_spread <= 0:
            return 1.0
        return float(np.clip(np.exp(self.rng.normal(0.0, self.s.size_spread)), 0.35, 2.5))

    def __call__(self, kind: PlantKind, ground: np.ndarray, canvas: np.ndarray, mask: np.ndarray) -> None:
        """Stage the patch just drawn into ``canvas``/``mask`` (in place) over ``ground`` (the region before it)."""
        if self.s.bud_share > 0 or self.s.closed_share > 0:
            self._heads(ground, canvas, mask)
        if self.rng.random() < self.s.hidden_share:
            self._hide(ground, canvas, mask)

    def _heads(self, ground: np.ndarray, canvas: np.ndarray, mask: np.ndarray) -> None:
        n, labels = flower_heads(canvas, mask)
        for i in range(1, n):
            u = self.rng.random()
            if u >= self.s.bud_share + self.s.closed_share:
                continue  # open
            ys, xs = np.nonzero(labels == i)
            colour = canvas[ys, xs].astype(np.float32).mean(axis=0)
            # What the head covered shows what lies beneath: the leaves next to it, else the ground.
            leaf = (mask > 0) & (labels == 0)
            canvas[ys, xs] = ground[ys, xs]
            mask[ys, xs] = 0
            if leaf.any():
                near = cv2.dilate(leaf.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)[ys, xs]
                fill = canvas[leaf].astype(np.float32).mean(axis=0)
                canvas[ys[near], xs[near]] = np.clip(fill + self.rng.normal(0, 6, (int(near.sum()), 3)), 0, 255).astype(np.uint8)
                mask[ys[near], xs[near]] = 255
            cx, cy = float(xs.mean()), float(ys.mean())
            r = max(1.0, float(np.sqrt(len(xs) / np.pi)))
            if u < self.s.bud_share:  # a bud: small, tight, green with a hint of its colour
                body = _BUD * 0.88 + colour * 0.12
                self._blob(canvas, mask, cx, cy, 0.35 * r, 0.28 * r, body)
            else:  # closed: green bracts a little larger than a bud, the flower's colour showing at the tip
                body = _BRACT * 0.75 + colour * 0.25
                a = self._blob(canvas, mask, cx, cy, 0.55 * r, 0.38 * r, body)
                tip = (cx + np.cos(a) * 0.3 * r, cy + np.sin(a) * 0.3 * r)
                self._blob(canvas, mask, tip[0], tip[1], 0.25 * r, 0.2 * r, colour * 0.85 + _BRACT * 0.15, angle=a)

    def _blob(self, canvas, mask, cx, cy, a, b, colour, angle: float | None = None) -> float:
        angle = self.rng.uniform(0, np.pi) if angle is None else angle
        c = (int(round(cx * 16)), int(round(cy * 16)))
        axes = (max(1, int(round(a * 16))), max(1, int(round(b * 16))))
        bgr = tuple(float(v) for v in np.clip(colour, 0, 255))
        cv2.ellipse(canvas, c, axes, float(np.degrees(angle)), 0, 360, bgr, -1, cv2.LINE_AA, 4)
        cv2.ellipse(mask, c, axes, float(np.degrees(angle)), 0, 360, 255, -1, cv2.LINE_8, 4)
        return angle

    def _hide(self, ground: np.ndarray, canvas: np.ndarray, mask: np.ndarray) -> None:
        """Grass blades leaning over the patch: strokes of the ground's own pixels over about half of it."""
        plant = mask > 0
        if not plant.any():
            return
        ys, xs = np.nonzero(plant)
        blade = max(3, int(0.022 * self.ppm))
        n = int(0.5 * len(xs) / blade) + 1
        pick = self.rng.integers(0, len(xs), n)
        angle = self.rng.uniform(0, 2 * np.pi, n)
        strokes = np.zeros(mask.shape, np.uint8)
        for x, y, a in zip(xs[pick], ys[pick], angle):
            L = blade * self.rng.uniform(0.6, 1.2)
            cv2.line(strokes, (int(x), int(y)), (int(x + np.cos(a) * L), int(y + np.sin(a) * L)), 1, 1, cv2.LINE_8)
        over = strokes.astype(bool)
        # The blades are the grass around: its pixels, a little lighter as they lean into the light.
        canvas[over] = np.clip(ground[over].astype(np.float32) * 1.08 + 4, 0, 255).astype(np.uint8)
