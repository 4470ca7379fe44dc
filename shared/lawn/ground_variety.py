"""A ground as varied as a real lawn's: several grasses in soft regions, moss, bare soil, fallen leaves, clippings.

All of it is drawn into the grass texture before the mown, long and meadow looks are derived
from it (``shared.lawn.grass``), so a moss patch stays moss when cut and a bare patch stays bare:
on a real lawn they are the ground, not a layer on it. Clippings are the one exception: they lie
on the grass just cut and fade over the days after (:func:`clippings_look`; the lawn paints them
where it cuts, ``shared.lawn.looks`` fades them).

Ground truth is unchanged: all of this is grass (kind 0), as a mower and a gardener see it.
"""

from __future__ import annotations

import cv2
import numpy as np

from shared.lawn.grass import _blob_mask, _smooth_noise, draw_grass
from shared.lawn.settings import GrassSettings
from shared.lawn.variety import VarietySettings

__all__ = ["clippings_look", "vary_ground"]

# BGR gains of the other grass looks against the drawn one, and how each is drawn: fine-leaved
# fescue (blue-green, short thin blades), broad-leaved ryegrass/meadow grass (yellow-green, wider
# blades: drawn at half resolution), and a dark, dense shade grass.
_LOOKS = (
    {"gain": (1.18, 0.98, 0.80), "blade": 0.7, "density": 1.3, "coarse": False},
    {"gain": (0.78, 1.08, 1.22), "blade": 1.3, "density": 0.8, "coarse": True},
    {"gain": (0.85, 0.80, 0.78), "blade": 1.0, "density": 1.6, "coarse": False},
    {"gain": (1.0, 1.12, 1.15), "blade": 0.8, "density": 1.1, "coarse": True},
    {"gain": (1.1, 0.92, 0.92), "blade": 1.6, "density": 0.65, "coarse": False},
)
_MOSS = np.array([(40, 118, 108), (34, 98, 80), (52, 132, 126)], np.float32)  # BGR yellow-green to olive
_SOIL = np.array([(46, 72, 98), (60, 90, 118), (38, 56, 72)], np.float32)  # BGR browns, dry to damp
_LEAVES = np.array([(40, 110, 170), (30, 80, 140), (50, 150, 200), (40, 60, 95), (60, 130, 150)], np.float32)


def _other_grass(look: dict, base: GrassSettings, shape: tuple[int, int], ppm: float, rng: np.random.Generator) -> np.ndarray:
    """One other grass look over the whole lawn (H×W×3 uint8)."""
    s = base.model_copy(update={"blade_length_m": base.blade_length_m * look["blade"], "density": base.density * look["density"],
                                "bare_patches": 0})
    if look["coarse"]:  # blades twice as wide: drawn at half the resolution and scaled up
        h, w = shape
        small = draw_grass(s, ((h + 1) // 2, (w + 1) // 2), ppm / 2, rng)
        img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    else:
        img = draw_grass(s, shape, ppm, rng)
    return np.clip(img.astype(np.float32) * np.array(look["gain"], np.float32), 0, 255).astype(np.uint8)


def _blend_looks(texture: np.ndarray, v: VarietySettings, base: GrassSettings, ppm: float, rng: np.random.Generator) -> None:
    """Blend ``v.grass_looks - 1`` other grasses into ``texture`` (in place), each holding soft regions of ~``look_region_m``."""
    h, w = texture.shape[:2]
    n = v.grass_looks
    scores = [_smooth_noise(rng, (h, w), v.look_region_m * ppm) for _ in range(n)]
    # A softmax of smooth fields: large regions, each mostly one look, meeting over ~20 cm.
    stack = np.stack(scores) * 3.0
    weights = np.exp(stack - stack.max(axis=0))
    weights /= weights.sum(axis=0)
    out = texture.astype(np.float32) * weights[0][..., None]
    for i in range(1, n):
        out += _other_grass(_LOOKS[(i - 1) % len(_LOOKS)], base, (h, w), ppm, rng).astype(np.float32) * weights[i][..., None]
    texture[:] = np.clip(out, 0, 255).astype(np.uint8)


def _patches(texture: np.ndarray, count: int, radius_m: tuple[float, float], ppm: float, rng: np.random.Generator, paint) -> None:
    """``count`` soft blobs of ``radius_m``; ``paint(roi, alpha, rng)`` draws each into its region of ``texture``."""
    h, w = texture.shape[:2]
    for _ in range(count):
        r = rng.uniform(*radius_m) * ppm
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        x0, x1 = max(0, int(cx - 1.5 * r)), min(w, int(cx + 1.5 * r) + 1)
        y0, y1 = max(0, int(cy - 1.5 * r)), min(h, int(cy + 1.5 * r) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        alpha = _blob_mask(rng, (y1 - y0, x1 - x0), (cx - x0, cy - y0), r)
        paint(texture[y0:y1, x0:x1], alpha, rng, ppm)


def _moss(roi: np.ndarray, alpha: np.ndarray, rng: np.random.Generator, ppm: float) -> None:
    """Moss: a fine, springy, yellow-green cushion with a few grass blades still through it."""
    h, w = alpha.shape
    tone = np.clip(0.5 + 0.35 * _smooth_noise(rng, (h, w), max(2.0, 0.05 * ppm)), 0, 0.999) * (len(_MOSS) - 1)
    i = tone.astype(np.int32)
    f = (tone - i)[..., None]
    colour = _MOSS[i] * (1 - f) + _MOSS[np.minimum(i + 1, len(_MOSS) - 1)] * f
    fine = 1 + 0.22 * _smooth_noise(rng, (h, w), max(1.0, 0.004 * ppm))  # the shoots, ~4 mm
    colour *= fine[..., None]
    a = (0.9 * alpha * (rng.random((h, w)) > 0.12))[..., None]  # some blades show through
    roi[:] = np.clip(roi * (1 - a) + colour * a, 0, 255).astype(np.uint8)


def _bare(roi: np.ndarray, alpha: np.ndarray, rng: np.random.Generator, ppm: float) -> None:
    """Bare soil: brown earth with clods and small stones, a few blades at its edge."""
    h, w = alpha.shape
    soil = _SOIL[int(rng.integers(len(_SOIL)))] * (1 + 0.2 * _smooth_noise(rng, (h, w), max(2.0, 0.015 * ppm)))[..., None]
    soil = soil * (1 + 0.1 * _smooth_noise(rng, (h, w), max(1.0, 0.003 * ppm)))[..., None]
    n_stones = int(alpha.sum() / max(1.0, (0.03 * ppm) ** 2))
    for _ in range(n_stones):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        r = rng.uniform(0.002, 0.008) * ppm
        grey = float(rng.uniform(110, 170))
        cv2.circle(soil, (int(x), int(y)), max(1, int(r)), (grey, grey * 1.02, grey * 1.05), -1, cv2.LINE_AA)
    a = np.clip(alpha * 1.2, 0, 0.95)[..., None]
    roi[:] = np.clip(roi * (1 - a) + soil * a, 0, 255).astype(np.uint8)


def _fallen_leaves(texture: np.ndarray, n: int, ppm: float, rng: np.random.Generator) -> None:
    """``n`` tree leaves, 4–9 cm, clustered under one or two trees beyond the lawn's edge, some curled."""
    h, w = texture.shape[:2]
    trees = rng.uniform((0, 0), (w, h), (int(rng.integers(1, 3)), 2))
    for _ in range(n):
        tx, ty = trees[int(rng.integers(len(trees)))]
        x, y = tx + rng.normal(0, 0.35 * w), ty + rng.normal(0, 0.35 * h)
        if not (0 <= x < w and 0 <= y < h):
            continue
        length = rng.uniform(0.04, 0.09) * ppm
        width = length * rng.uniform(0.3, 0.55) * (0.5 if rng.random() < 0.3 else 1.0)  # curled leaves look narrow
        angle = rng.uniform(0, 180)
        colour = _LEAVES[int(rng.integers(len(_LEAVES)))] * rng.uniform(0.8, 1.1)
        centre = (int(x * 16), int(y * 16))
        axes = (max(1, int(length / 2 * 16)), max(1, int(width / 2 * 16)))
        cv2.ellipse(texture, centre, axes, angle, 0, 360, tuple(float(c) for c in colour), -1, cv2.LINE_AA, 4)
        a = np.radians(angle)
        dx, dy = np.cos(a) * length / 2, np.sin(a) * length / 2
        vein = tuple(float(c) for c in np.clip(colour * 0.7, 0, 255))
        cv2.line(texture, (int((x - dx) * 16), int((y - dy) * 16)), (int((x + dx * 1.2) * 16), int((y + dy * 1.2) * 16)),
                 vein, 1, cv2.LINE_AA, 4)


def vary_ground(texture: np.ndarray, v: VarietySettings, grass: GrassSettings, ppm: float, rng: np.random.Generator) -> None:
    """Draw the ground's variety into ``texture`` (H×W×3 uint8 BGR grass, in place), seeded by ``rng``."""
    h, w = texture.shape[:2]
    area = h * w / ppm**2
    if v.grass_looks > 1:
        _blend_looks(texture, v, grass, ppm, rng)
    _patches(texture, round(v.moss_per_m2 * area), v.moss_radius_m, ppm, rng, _moss)
    _patches(texture, round(v.bare_per_m2 * area), v.bare_radius_m, ppm, rng, _bare)
    if v.leaves_per_m2 > 0:
        _fallen_leaves(texture, round(v.leaves_per_m2 * area), ppm, rng)


def clippings_look(mown: np.ndarray, ppm: float, rng: np.random.Generator) -> np.ndarray:
    """The mown look with fresh clippings lying on it: short light-green and straw strips, 1–4 cm.

    A robot mower cuts a few millimetres at a time and leaves them as mulch; seen from ~20 cm the
    fresh bits are paler than the sward, the older ones straw. Returns H×W×3 uint8 BGR.
    """
    h, w = mown.shape[:2]
    out = mown.copy()
    n = int(0.06 * h * w / max(1.0, 0.02 * ppm))  # strips covering ~6 % of the ground
    length = (rng.uniform(0.01, 0.04, n) * ppm).astype(np.int32) + 1
    x0, y0 = rng.random(n) * w, rng.random(n) * h
    angle = rng.uniform(0, 2 * np.pi, n)
    fresh = rng.random(n) < 0.7
    colour = np.where(fresh[:, None], np.array((90, 190, 160), np.float32), np.array((120, 185, 200), np.float32))
    colour = colour * rng.uniform(0.85, 1.1, (n, 1))
    for j in range(int(length.max()) if n else 0):
        on = length > j
        xs = (x0[on] + np.cos(angle[on]) * j).astype(np.int64) % w
        ys = (y0[on] + np.sin(angle[on]) * j).astype(np.int64) % h
        out[ys, xs] = np.clip(colour[on], 0, 255).astype(np.uint8)
    return cv2.GaussianBlur(out, (3, 3), 0.5)
