"""Looks follow state: the lawn's texture repainted from its per-cell life after the days pass.

The camera must see what a person would: short grass after a cut, long grass and tall meadow
where the blades stayed away, soil in a gap, a rosette as leaves only until it flowers. So a
rosette out of flower is a green, low-contrast patch in green grass, as hard to tell from the
grass as on a real lawn, and a flowering one shows its flower colour.

Every look is a full H×W×3 texture built once per lawn (:class:`LawnLooks`); :func:`repaint`
blends them per pixel with weights taken from the cells and interpolated between cell centres,
so neighbouring cells in different states meet in a soft edge rather than a 5 cm staircase.
"""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING

import cv2
import numpy as np

from shared.lawn.grass import derive_bare, derive_long, derive_meadow
from shared.lawn.life import KindTable
from shared.lawn.settings import DynamicsSettings

if TYPE_CHECKING:
    from shared.lawn.lawn import Lawn

__all__ = ["LawnLooks", "grass_weights", "repaint", "sow"]

_LEAF_GREEN = (50.0, 110.0, 55.0)  # BGR, for a plant drawn with no leaf pixel at all
_LEAST_SEEN = 0.3  # share of a plant still seen from above between the blades of grass far taller than it


def _flower_pixels(img: np.ndarray, plant: np.ndarray) -> np.ndarray:
    """H×W bool: plant pixels whose colour is a flower's (yellow, white, pink, purple, red-brown), not a leaf's."""
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    coloured = ((h < 35) | (h > 95)) & (s > 60)
    white = (s < 60) & (v > 150)
    flower = (coloured | white) & plant
    return cv2.dilate(flower.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & plant


def _leaf_fill(img: np.ndarray, leaf: np.ndarray, px_per_m: float) -> np.ndarray:
    """H×W×3 uint8: the colour of the leaves near each pixel (within ~1 cm, else ~4 cm, else a leaf green)."""
    fill = np.empty(img.shape, np.float32)
    fill[:] = img[leaf].astype(np.float32).mean(axis=0) if leaf.any() else _LEAF_GREEN
    weight = leaf.astype(np.float32)
    for sigma_m, enough in ((0.04, 0.02), (0.01, 0.3)):  # wide first, the near leaves win where there are some
        sigma = max(1.0, sigma_m * px_per_m)
        den = cv2.GaussianBlur(weight, (0, 0), sigma)
        num = cv2.GaussianBlur(img.astype(np.float32) * weight[..., None], (0, 0), sigma)
        near = den > enough
        fill[near] = num[near] / den[near][:, None]
    fill += np.random.default_rng(0).normal(0, 5, img.shape[:2])[..., None].astype(np.float32)
    return np.clip(fill, 0, 255).astype(np.uint8)


class LawnLooks:
    """The textures a lawn is repainted from, each H×W×3 uint8 BGR; short and drawn grass are the lawn's own.

    The grass looks are derived on first use (a young lawn needs no meadow yet), each from its own
    seed, so which is built first changes nothing.

    Attributes:
        flowering: the plants as drawn, flowers and all (grass elsewhere).
        leaves: the same plants with their flowers replaced by the colour of the leaves around them.
    """

    def __init__(self, lawn: Lawn) -> None:
        self._grass, self._mown, self._ppm = lawn.grass_texture, lawn.mown_texture, lawn.px_per_m
        plant = lawn.kind_px > 0
        flowering = lawn.grass_texture.copy()
        flowering[plant] = lawn.drawn_plant_px
        flower = _flower_pixels(flowering, plant)
        leaves = flowering.copy()
        leaves[flower] = _leaf_fill(flowering, plant & ~flower, lawn.px_per_m)[flower]
        self.flowering, self.leaves = flowering, leaves

    @cached_property
    def long(self) -> np.ndarray:
        """Grass weeks uncut."""
        return derive_long(self._grass, np.random.default_rng(1), self._ppm)

    @cached_property
    def meadow(self) -> np.ndarray:
        """Tall meadow."""
        return derive_meadow(self.long, np.random.default_rng(2), self._ppm)

    @cached_property
    def bare(self) -> np.ndarray:
        """Soil in a gap."""
        return derive_bare(self._mown, np.random.default_rng(3), self._ppm)


def grass_weights(height_cm: np.ndarray, settings: DynamicsSettings) -> np.ndarray:
    """Weights of the four grass looks (mown, as drawn, long, meadow) by grass height.

    The anchors: the cut height (mown), the height of a fresh lawn (as drawn, so week 0 looks
    unchanged), the meadow height (reached after ``meadow_after_days``) and long grass halfway.

    Args:
        height_cm: rows×cols grass height.
    Returns:
        4×rows×cols float32, summing to 1 per cell.
    """
    s = settings
    short = s.cut_height_cm
    drawn = max(short + 0.5, min(s.max_height_cm, short + s.growth_cm_per_day * s.initial_days_uncut))
    meadow = max(drawn + 1.0, min(s.max_height_cm, short + s.growth_cm_per_day * s.meadow_after_days))
    anchors = np.array([short, drawn, (drawn + meadow) / 2, meadow])
    return np.stack([np.interp(height_cm, anchors, np.eye(4)[i]) for i in range(4)]).astype(np.float32)


def repaint(lawn: Lawn, settings: DynamicsSettings) -> None:
    """Paint ``lawn.texture`` (in place) from ``lawn.life``: grass by height, gaps, plants by leaf and flower."""
    life, looks = lawn.life, lawn.looks
    if life is None or looks is None:
        msg = "repaint needs the lawn's life and looks; advance the lawn first (shared.lawn.dynamics.advance)"
        raise ValueError(msg)
    h, w = lawn.kind_px.shape

    def up(cells: np.ndarray) -> np.ndarray:
        return cv2.resize(cells.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)

    ground = ~life.bare
    weights = grass_weights(life.height_cm, settings) * ground
    looks_by_height = (lambda: lawn.mown_texture, lambda: lawn.grass_texture, lambda: looks.long, lambda: looks.meadow)
    parts = [(layer, wt) for layer, wt in zip(looks_by_height, weights) if wt.any()]
    if lawn.clippings_texture is not None:  # the last cut's clippings on the short grass, fading day by day
        fresh = weights[0] * np.exp(-life.days_uncut / lawn.clippings_fade_days).astype(np.float32)
        if fresh.any():  # then the short grass's weight is non-zero: parts[0] is the mown look
            parts[0] = (parts[0][0], parts[0][1] - fresh)
            parts.append((lambda: lawn.clippings_texture, fresh))
    if life.bare.any():
        parts.append((lambda: looks.bare, life.bare))
    out, acc = None, None
    for layer, wt in parts:  # out = Σ wᵢ·lookᵢ, blended pairwise (cv2.blendLinear normalises by the weights' sum)
        wpx = up(wt)
        out, acc = (layer(), wpx) if out is None else (cv2.blendLinear(out, layer(), acc, wpx), acc + wpx)
    # A plant shorter than the grass around it is partly hidden by the blades leaning over it.
    kind_height = KindTable.build(lawn.kind_names, settings).height_cm[lawn.kind]
    seen = np.clip(kind_height / np.maximum(life.height_cm, 1e-3), _LEAST_SEEN, 1.0)
    plant = (lawn.kind > 0) * life.leaf * seen
    if plant.any():
        drawn = lawn.kind_px > 0
        a_flower, a_leaf = up(plant * life.flowering) * drawn, up(plant * ~life.flowering) * drawn
        a_plant = a_flower + a_leaf
        plants = cv2.blendLinear(looks.flowering, looks.leaves, a_flower, a_leaf)
        out = cv2.blendLinear(out, plants, 1 - a_plant, a_plant)
    np.copyto(lawn.texture, out)
    if lawn.objects is not None:  # things on the lawn lie on top of whatever grows
        lawn.objects.stamp(lawn.texture)


def sow(lawn: Lawn, new: np.ndarray, rng: np.random.Generator) -> None:
    """Give the plants that established in the ``new`` cells (rows×cols bool) a look: a round stamp of their kind.

    The stamp is a cell of the same kind elsewhere on the lawn (as drawn, turned at random), so a
    seedling of a kind from photos looks like its photos too.
    """
    looks, c = lawn.looks, lawn.cell_px
    if looks is None:
        msg = "sow needs the lawn's looks; advance the lawn first (shared.lawn.dynamics.advance)"
        raise ValueError(msg)
    yy, xx = np.mgrid[:c, :c]
    disc = np.hypot(yy - (c - 1) / 2, xx - (c - 1) / 2) <= 0.6 * c
    blocks = lawn.kind_px.reshape(lawn.rows, c, lawn.cols, c)
    rows, cols = np.nonzero(new & (lawn.kind > 0))
    sources: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for r, col in zip(rows, cols):
        k = int(lawn.kind[r, col])
        if k not in sources:
            share = (blocks == k).mean(axis=(1, 3))
            best = share.max()
            sources[k] = np.nonzero(share >= max(0.05, 0.8 * best)) if best > 0 else (np.zeros(0, int), np.zeros(0, int))
        src_r, src_c = sources[k]
        if src_r.size == 0:
            continue  # nothing of this kind was ever drawn: the cell stays grass-looking
        i, turn = int(rng.integers(src_r.size)), int(rng.integers(4))
        src = np.s_[src_r[i] * c : (src_r[i] + 1) * c, src_c[i] * c : (src_c[i] + 1) * c]
        dst = np.s_[r * c : (r + 1) * c, col * c : (col + 1) * c]
        kind_block = np.rot90(lawn.kind_px[src] == k, turn) & disc
        flowering, leaves = np.rot90(looks.flowering[src], turn).copy(), np.rot90(looks.leaves[src], turn).copy()
        lawn.kind_px[dst] = np.where(kind_block, k, 0)
        looks.flowering[dst], looks.leaves[dst] = flowering, leaves
