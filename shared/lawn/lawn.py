"""The virtual lawn: its current look, and ground truth per cell (what grows, what was done to it).

Ground truth lives on a grid of square cells (``cell_m``, default 5 cm): the kind that grows in
each cell (0 = grass, >0 = a plant kind) and its state (intact, mown, lost). Cutting changes both
the state and the texture, so a later pass of the camera sees mown grass where it cut, and
stubble where a plant was: the robot drives over the same ground again and again.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from shared.lawn.grass import derive_mown, draw_grass, fill_plants
from shared.lawn.ground_variety import clippings_look, vary_ground
from shared.lawn.objects import ObjectLayer, place_objects
from shared.lawn.photos import find_photos, paste_photo_patches, tile_grass
from shared.lawn.plants import PLANT_KINDS, place_patches
from shared.lawn.settings import LawnSettings
from shared.lawn.stages import PatchStages

if TYPE_CHECKING:
    from shared.lawn.life import LawnLife

__all__ = ["CellState", "CutReport", "Lawn"]

_SHIFT = 4


class CellState(IntEnum):
    """What has happened to a cell. Grass goes INTACT → MOWN, a plant INTACT → LOST."""

    INTACT = 0
    MOWN = 1
    LOST = 2


@dataclass(frozen=True)
class CutReport:
    """Cells newly changed by one pass of the blades (or under them with the blades off)."""

    cells: int  # cells whose centre lies under the polygon
    mown: int  # grass cells newly mown
    lost: int  # plant cells newly lost
    run_over: int = 0  # objects (hedgehog, toy, ...) a blade-on pass newly came onto (shared.lawn.objects)


class Lawn:
    """A lawn's texture and ground truth. Build one with :meth:`generate` or from arrays.

    Not thread-safe: cut and render from one thread (or hold a lock around both).

    Args:
        texture: H×W×3 uint8 BGR, the lawn as it looks now; kept (not copied) and changed by cuts.
        kind_px: H×W uint8, kind id per pixel (0 = grass), as drawn.
        px_per_m: texture pixels per metre.
        cell_m: side of a ground-truth cell; ``cell_m × px_per_m`` must be a whole number.
        kind_names: ``{id: name}`` of the plant kinds.
        mown_texture: H×W×3 uint8 BGR, how every pixel looks once cut; None: derived from texture.
        cell_min_fraction: a cell is plant when this share of its pixels is.
        grass_texture: H×W×3 uint8 BGR, the grass without plants (what a dead plant uncovers);
            None: filled in from the grass around the plants.

    A lawn drawn with variety (``LawnSettings.variety``, :mod:`shared.lawn.variety`) also keeps
    :attr:`clippings_texture` (the mown look with fresh clippings: what a cut paints) and
    :attr:`objects` (things that are no plant, :class:`~shared.lawn.objects.ObjectLayer`); both None otherwise.

    Between sessions :func:`shared.lawn.dynamics.advance` lets the lawn grow: it keeps the
    per-cell life in :attr:`life` and the looks it paints from in :attr:`looks` (both None until
    the first call), and it changes :attr:`kind` as plants die and seedlings establish.
    """

    def __init__(
        self,
        texture: np.ndarray,
        kind_px: np.ndarray,
        *,
        px_per_m: float,
        cell_m: float,
        kind_names: dict[int, str],
        mown_texture: np.ndarray | None = None,
        cell_min_fraction: float = 0.5,
        grass_texture: np.ndarray | None = None,
    ) -> None:
        h, w = kind_px.shape
        if texture.shape != (h, w, 3) or texture.dtype != np.uint8:
            msg = f"texture must be {h}×{w}×3 uint8 like kind_px, got {texture.shape} {texture.dtype}"
            raise ValueError(msg)
        cpx = cell_m * px_per_m
        if abs(cpx - round(cpx)) > 1e-6 or round(cpx) < 1 or h % round(cpx) or w % round(cpx):
            msg = f"cells of {cell_m} m at {px_per_m} px/m must tile the {w}×{h} px texture in whole pixels"
            raise ValueError(msg)
        if mown_texture is None:
            mown_texture = derive_mown(texture, np.random.default_rng(0), px_per_m)
        if mown_texture.shape != texture.shape or mown_texture.dtype != np.uint8:
            msg = f"mown_texture must be {texture.shape} uint8, got {mown_texture.shape} {mown_texture.dtype}"
            raise ValueError(msg)
        if grass_texture is not None and (grass_texture.shape != texture.shape or grass_texture.dtype != np.uint8):
            msg = f"grass_texture must be {texture.shape} uint8, got {grass_texture.shape} {grass_texture.dtype}"
            raise ValueError(msg)
        self.texture = texture
        self.mown_texture = mown_texture
        self.kind_px = kind_px
        self.px_per_m = float(px_per_m)
        self.cell_m = float(cell_m)
        self.cell_px = round(cpx)
        self.kind_names = dict(kind_names)
        self.rows, self.cols = h // self.cell_px, w // self.cell_px
        self.kind = self._cell_kinds(kind_px, cell_min_fraction)
        self.state = np.zeros((self.rows, self.cols), np.uint8)
        self.visited = np.zeros((self.rows, self.cols), bool)
        yc = (np.arange(self.rows) + 0.5) * self.cell_m
        xc = (np.arange(self.cols) + 0.5) * self.cell_m
        self._cell_x, self._cell_y = xc, yc
        # What the dynamics repaint from: the grass without plants, and the plants as drawn (their
        # pixels only; the texture itself changes with every cut).
        self.grass_texture = grass_texture if grass_texture is not None else fill_plants(texture, kind_px > 0, px_per_m)
        self.drawn_plant_px = texture[kind_px > 0]
        self.life: LawnLife | None = None
        # shared.lawn.looks.LawnLooks, built by the dynamics' first advance (looks paint a lawn, so
        # they know this class and not the other way round)
        self.looks: Any = None
        self.clippings_texture: np.ndarray | None = None
        self.clippings_fade_days = 2.0
        self.objects: ObjectLayer | None = None

    # ------------------------------------------------------------------ building

    @classmethod
    def generate(cls, settings: LawnSettings) -> Lawn:
        """Draw a lawn (or compose it from ``settings.photos_dir``); deterministic by ``settings.seed``."""
        grass_rng, plant_rng, mown_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(3))
        # Variety draws from streams of its own, so the easy lawn's draws stay what they were.
        ground_rng, stage_rng, clip_rng, object_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence([settings.seed, 31]).spawn(4)
        )
        shape, ppm, v = settings.shape_px, settings.resolution, settings.variety
        photos = find_photos(settings.photos_dir) if settings.photos_dir is not None else None
        if photos is not None and photos.grass:
            texture = tile_grass(photos.grass, shape, max(2, round(settings.photo_tile_m * ppm)), grass_rng)
            v_ground = v.model_copy(update={"grass_looks": 1})  # the photos are the grass; moss, soil and leaves still lie on it
        else:
            texture = draw_grass(settings.grass, shape, ppm, grass_rng)
            v_ground = v
        if v_ground.ground:
            vary_ground(texture, v_ground, settings.grass, ppm, ground_rng)
        mown = derive_mown(texture, mown_rng, ppm)
        grass = texture.copy()
        kind_px = np.zeros(shape, np.uint8)
        p = settings.plants
        if photos is not None and photos.plants:
            kind_names = paste_photo_patches(
                texture, kind_px, photos.plants, cover=p.cover, count=p.count,
                radius_m=tuple(r * p.size_scale for r in (p.radius_m or (0.08, 0.25))), px_per_m=ppm, rng=plant_rng,
            )
        else:
            place_patches(
                texture, kind_px, mix=p.mix, cover=p.cover, count=p.count, radius_m=p.radius_m,
                size_scale=p.size_scale, px_per_m=ppm, rng=plant_rng,
                stages=PatchStages(v, ppm, stage_rng) if v.stages else None,
            )
            kind_names = {k.id: k.name for k in PLANT_KINDS.values()}  # all, so ids mean the same everywhere
        lawn = cls(
            texture, kind_px, px_per_m=ppm, cell_m=settings.cell_m, kind_names=kind_names,
            mown_texture=mown, cell_min_fraction=p.cell_min_fraction, grass_texture=grass,
        )
        if v.clippings:
            lawn.clippings_texture = clippings_look(mown, ppm, clip_rng)
            lawn.clippings_fade_days = v.clippings_fade_days
        if v.objects:
            lawn.objects = place_objects(lawn.texture, lawn.cell_px, v, ppm, object_rng)
        return lawn

    def _cell_kinds(self, kind_px: np.ndarray, min_fraction: float) -> np.ndarray:
        c = self.cell_px
        blocks = kind_px.reshape(self.rows, c, self.cols, c)
        plant_share = (blocks > 0).mean(axis=(1, 3))
        kind = np.zeros((self.rows, self.cols), np.uint8)
        best = np.zeros((self.rows, self.cols), np.int32)
        for k in np.unique(kind_px):
            if k == 0:
                continue
            n = (blocks == k).sum(axis=(1, 3))
            better = n > best
            kind[better], best[better] = k, n[better]
        kind[plant_share < min_fraction] = 0
        return kind

    # ------------------------------------------------------------------ geometry

    @property
    def width_m(self) -> float:
        return self.texture.shape[1] / self.px_per_m

    @property
    def height_m(self) -> float:
        return self.texture.shape[0] / self.px_per_m

    @property
    def plant_cells(self) -> np.ndarray:
        """rows×cols bool: ground truth says a plant grows here."""
        return self.kind > 0

    def plant_share(self) -> float:
        """Share of the lawn's cells that are plant."""
        return float(self.plant_cells.mean())

    def cell_at(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The truth cell of each lawn point ``xy`` (..., 2) metres: (rows, cols, inside), same leading shape;
        a point beyond the lawn is not inside (its row and col are clipped to the edge only so they index)."""
        xy = np.asarray(xy, np.float64)
        col = np.floor(xy[..., 0] / self.cell_m).astype(np.int64)
        row = np.floor(xy[..., 1] / self.cell_m).astype(np.int64)
        inside = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
        return np.clip(row, 0, self.rows - 1), np.clip(col, 0, self.cols - 1), inside

    def cells_under(self, polygon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) index arrays of the cells whose centre lies inside ``polygon``.

        Args:
            polygon: N×2 float, vertices in metres (x, y), any simple polygon.
        """
        poly = np.asarray(polygon, np.float64).reshape(-1, 2)
        c0 = max(0, int(np.floor(poly[:, 0].min() / self.cell_m)))
        c1 = min(self.cols, int(np.ceil(poly[:, 0].max() / self.cell_m)) + 1)
        r0 = max(0, int(np.floor(poly[:, 1].min() / self.cell_m)))
        r1 = min(self.rows, int(np.ceil(poly[:, 1].max() / self.cell_m)) + 1)
        if c1 <= c0 or r1 <= r0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        px, py = np.meshgrid(self._cell_x[c0:c1], self._cell_y[r0:r1])
        px, py = px.ravel(), py.ravel()
        # Even-odd ray casting, all cells against all edges at once.
        x1, y1 = poly[:, 0], poly[:, 1]
        x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
        straddle = (y1[None, :] > py[:, None]) != (y2[None, :] > py[:, None])
        with np.errstate(divide="ignore", invalid="ignore"):
            xcross = x1 + (py[:, None] - y1) * (x2 - x1) / (y2 - y1)
        inside = (straddle & (px[:, None] < xcross)).sum(axis=1) % 2 == 1
        rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
        return rr.ravel()[inside], cc.ravel()[inside]

    # ------------------------------------------------------------------ cutting

    def drive_over(self, polygon: np.ndarray, blade_on: bool) -> CutReport:
        """The blades pass over ``polygon`` (N×2 metres): mark it visited and, if on, cut it.

        Cutting turns grass cells MOWN and plant cells LOST (for good: a lost plant stays lost,
        mown grass stays mown), and paints the mown look into the texture under the polygon, so
        cut grass looks shorter and lighter and cut plants are gone.
        """
        rows, cols = self.cells_under(polygon)
        self.visited[rows, cols] = True
        if not blade_on or rows.size == 0:
            return CutReport(int(rows.size), 0, 0)
        run_over = self.objects.run_over(rows, cols) if self.objects is not None else 0
        state = self.state[rows, cols]
        plant = self.kind[rows, cols] > 0
        intact = state == CellState.INTACT
        self.state[rows, cols] = np.where(plant, CellState.LOST, np.maximum(state, CellState.MOWN))
        self._paint_mown(polygon)
        return CutReport(int(rows.size), int((intact & ~plant).sum()), int((intact & plant).sum()), run_over)

    def cut(self, polygon: np.ndarray) -> CutReport:
        """Cut under ``polygon`` (N×2 metres); same as ``drive_over(polygon, blade_on=True)``."""
        return self.drive_over(polygon, True)

    def _paint_mown(self, polygon: np.ndarray) -> None:
        h, w = self.kind_px.shape
        pts = np.asarray(polygon, np.float64).reshape(-1, 2) * self.px_per_m - 0.5  # to pixel-centre coordinates
        x0, y0 = max(0, int(np.floor(pts[:, 0].min()))), max(0, int(np.floor(pts[:, 1].min())))
        x1, y1 = min(w, int(np.ceil(pts[:, 0].max())) + 2), min(h, int(np.ceil(pts[:, 1].max())) + 2)
        if x1 <= x0 or y1 <= y0:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        local = np.round((pts - (x0, y0)) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillPoly(mask, [local], 1, cv2.LINE_8, _SHIFT)
        look = self.mown_texture if self.clippings_texture is None else self.clippings_texture
        np.copyto(self.texture[y0:y1, x0:x1], look[y0:y1, x0:x1], where=mask[..., None].astype(bool))
        if self.objects is not None:  # they lie on top: the blades cut around them, the look stays
            self.objects.stamp(self.texture, (y0, y1, x0, x1))
