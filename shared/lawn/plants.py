"""Plant kinds seen from above, drawn with OpenCV, and their scattering over a lawn.

Each kind draws one patch into a :class:`Painter`, which paints the colour image and, in step, a
mask of the pixels that are plant: that mask is the ground truth, so what is counted as plant is
exactly what was drawn. Sizes are in metres and scaled by the texture's pixels per metre, so a
lawn looks the same at any resolution (finer detail only).

Kind ids are fixed (1..10, 0 is grass) so ground truth from different lawns compares.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

__all__ = ["PLANT_KINDS", "Painter", "PlantKind", "place_patches"]

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT

BGR = tuple[int, int, int]


class Painter:
    """Draws filled shapes into a BGR canvas and, where ``mark``, into a plant mask too.

    Coordinates and sizes are float pixels in the canvas. The canvas gets anti-aliased edges;
    the mask hard ones (a pixel is plant or not).

    Args:
        canvas: h×w×3 uint8 BGR, drawn in place.
        mask: h×w uint8, set to 255 where plant, in place.
    """

    def __init__(self, canvas: np.ndarray, mask: np.ndarray) -> None:
        self.canvas, self.mask = canvas, mask

    @staticmethod
    def _pt(x: float, y: float) -> tuple[int, int]:
        return int(round(x * _ONE)), int(round(y * _ONE))

    def circle(self, x: float, y: float, r: float, colour: BGR, mark: bool = True) -> None:
        c, rr = self._pt(x, y), max(1, int(round(r * _ONE)))
        cv2.circle(self.canvas, c, rr, colour, -1, cv2.LINE_AA, _SHIFT)
        if mark:
            cv2.circle(self.mask, c, rr, 255, -1, cv2.LINE_8, _SHIFT)

    def ellipse(self, x: float, y: float, a: float, b: float, angle: float, colour: BGR, mark: bool = True) -> None:
        """Filled ellipse with semi-axes ``a`` (along ``angle``, radians) and ``b``."""
        c = self._pt(x, y)
        axes = (max(1, int(round(a * _ONE))), max(1, int(round(b * _ONE))))
        deg = float(np.degrees(angle))
        cv2.ellipse(self.canvas, c, axes, deg, 0, 360, colour, -1, cv2.LINE_AA, _SHIFT)
        if mark:
            cv2.ellipse(self.mask, c, axes, deg, 0, 360, 255, -1, cv2.LINE_8, _SHIFT)

    def poly(self, pts: np.ndarray, colour: BGR, mark: bool = True) -> None:
        """Filled polygon, ``pts`` N×2 float pixels."""
        p = [np.round(np.asarray(pts) * _ONE).astype(np.int32)]
        cv2.fillPoly(self.canvas, p, colour, cv2.LINE_AA, _SHIFT)
        if mark:
            cv2.fillPoly(self.mask, p, 255, cv2.LINE_8, _SHIFT)

    def line(self, x0: float, y0: float, x1: float, y1: float, colour: BGR, width: float, mark: bool = True) -> None:
        a, b, t = self._pt(x0, y0), self._pt(x1, y1), max(1, int(round(width)))
        cv2.line(self.canvas, a, b, colour, t, cv2.LINE_AA, _SHIFT)
        if mark:
            cv2.line(self.mask, a, b, 255, t, cv2.LINE_8, _SHIFT)


# ------------------------------------------------------------------ helpers


def _jit(rng: np.random.Generator, bgr: BGR, amount: float = 12) -> BGR:
    """``bgr`` with its brightness and each channel varied a little."""
    scale = rng.uniform(0.85, 1.15)
    c = np.asarray(bgr, np.float32) * scale + rng.uniform(-amount, amount, 3)
    return tuple(int(v) for v in np.clip(c, 0, 255))


def _scatter(rng: np.random.Generator, cx: float, cy: float, r: float, spacing: float) -> np.ndarray:
    """Points on a jittered grid inside an irregular blob of about radius ``r`` (M×2, shuffled)."""
    spacing = max(spacing, 0.5)
    n = int(np.ceil(r / spacing))
    g = (np.arange(-n, n + 1) * spacing).astype(np.float32)
    gx, gy = np.meshgrid(g, g)
    p = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-0.45, 0.45, (gx.size, 2)) * spacing
    theta = np.arctan2(p[:, 1], p[:, 0])
    edge = np.ones_like(theta)
    for k in (2, 3, 4):
        edge += rng.uniform(0, 0.16) * np.cos(k * theta + rng.uniform(0, 2 * np.pi))
    p = p[np.hypot(p[:, 0], p[:, 1]) <= r * edge]
    if len(p) == 0:
        p = np.zeros((1, 2), np.float32)
    return rng.permutation(p + (cx, cy))


def _toothed_leaf(
    x: float, y: float, angle: float, length: float, width: float, teeth: int, depth: float, sharp: bool = False
) -> np.ndarray:
    """Polygon (N×2) of a leaf from its base at (x, y) along ``angle``, with ``teeth`` lobes per side."""
    t = np.linspace(0, 1, max(8, teeth * 6))
    profile = width * np.sin(np.pi * t) ** 0.8
    if teeth:
        saw = (t * teeth) % 1.0
        profile = profile * (1 - depth * (saw if sharp else 0.5 - 0.5 * np.cos(2 * np.pi * saw)))
    u = np.stack([np.cos(angle), np.sin(angle)])
    v = np.stack([-np.sin(angle), np.cos(angle)])
    along = np.outer(t * length, u)
    left = along + np.outer(profile, v)
    right = along - np.outer(profile, v)
    return np.concatenate([left, right[::-1]]) + (x, y)


def _rosette(
    p: Painter, rng: np.random.Generator, cx: float, cy: float, n: int, length: float, draw_leaf: Callable[..., None]
) -> None:
    start = rng.uniform(0, 2 * np.pi)
    for i in range(n):
        a = start + 2 * np.pi * i / n + rng.normal(0, 0.2)
        draw_leaf(a, length * rng.uniform(0.7, 1.0))


# ------------------------------------------------------------------ the kinds
# Each draws a patch of radius r (px) centred at (cx, cy); m is pixels per metre.


def _daisy(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    leaf = (58, 128, 70)
    pts = _scatter(rng, cx, cy, r, 0.028 * m)
    for x, y in pts:
        for i in range(6):
            a = rng.uniform(0, 2 * np.pi)
            L = 0.013 * m * rng.uniform(0.8, 1.2)
            p.ellipse(x + np.cos(a) * L, y + np.sin(a) * L, L, 0.5 * L, a, _jit(rng, leaf))
    for x, y in pts[: max(1, int(0.9 * len(pts)))]:
        x, y = x + rng.normal(0, 0.006 * m), y + rng.normal(0, 0.006 * m)
        R = 0.008 * m * rng.uniform(0.8, 1.2)
        tip = (215, 205, 245) if rng.random() < 0.3 else (240, 240, 244)  # some pink-tipped
        p.circle(x, y, R, tip)
        p.circle(x, y, 0.8 * R, (246, 246, 248))
        if R > 3:
            for k in range(12):
                a = 2 * np.pi * k / 12
                p.line(x, y, x + np.cos(a) * R, y + np.sin(a) * R, (222, 222, 228), 1)
        p.circle(x, y, 0.33 * R, (25, 195, 245))


def _dandelion(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    n_ros = int(rng.integers(1, 4))
    for _ in range(n_ros):
        x = cx + rng.normal(0, 0.3 * r) if n_ros > 1 else cx
        y = cy + rng.normal(0, 0.3 * r) if n_ros > 1 else cy
        L = r * (0.75 if n_ros > 1 else 1.0)
        colour = _jit(rng, (38, 118, 50))

        def leaf(a: float, length: float, x: float = x, y: float = y, colour: BGR = colour) -> None:
            poly = _toothed_leaf(x, y, a, length, 0.3 * length, int(rng.integers(4, 7)), 0.45, sharp=True)
            p.poly(poly, _jit(rng, colour, 5))
            p.line(x, y, x + np.cos(a) * length * 0.85, y + np.sin(a) * length * 0.85, (80, 150, 120), 1)

        _rosette(p, rng, x, y, int(rng.integers(10, 16)), L, leaf)
        for _ in range(int(rng.integers(1, 4))):
            fx, fy = x + rng.normal(0, 0.25 * L), y + rng.normal(0, 0.25 * L)
            R = 0.018 * m * rng.uniform(0.85, 1.15)
            if rng.random() < 0.25:  # seed clock
                p.circle(fx, fy, 1.2 * R, (222, 226, 228))
                for _ in range(10):
                    p.circle(fx + rng.normal(0, 0.5 * R), fy + rng.normal(0, 0.5 * R), 0.12 * R, (170, 180, 185))
            else:
                p.circle(fx, fy, R, (30, 214, 250))
                for _ in range(14):
                    p.circle(fx + rng.normal(0, 0.4 * R), fy + rng.normal(0, 0.4 * R), 0.15 * R, (10, 190, 245))
                p.circle(fx, fy, 0.3 * R, (0, 170, 235))


def _buttercup(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    pts = _scatter(rng, cx, cy, r, 0.03 * m)
    for x, y in pts:
        a0 = rng.uniform(0, 2 * np.pi)
        colour = _jit(rng, (32, 102, 36))
        for k in range(3):
            a = a0 + 2 * np.pi * k / 3
            d = 0.008 * m
            p.circle(x + np.cos(a) * d, y + np.sin(a) * d, 0.009 * m * rng.uniform(0.8, 1.1), colour)
        p.line(x, y, x + np.cos(a0) * 0.012 * m, y + np.sin(a0) * 0.012 * m, (70, 150, 90), 1)
    for x, y in pts[: max(1, int(0.45 * len(pts)))]:
        x, y = x + rng.normal(0, 0.008 * m), y + rng.normal(0, 0.008 * m)
        R = 0.0055 * m
        a0 = rng.uniform(0, 2 * np.pi)
        for k in range(5):
            a = a0 + 2 * np.pi * k / 5
            p.circle(x + np.cos(a) * R * 0.8, y + np.sin(a) * R * 0.8, R * 0.75, (0, 212, 255))
        p.circle(x, y, 0.45 * R, (0, 170, 225))
        p.circle(x - 0.3 * R, y - 0.3 * R, 0.25 * R, (160, 245, 255))  # gloss


def _selfheal(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    pts = _scatter(rng, cx, cy, r, 0.026 * m)
    for x, y in pts:
        a = rng.uniform(0, np.pi)
        L = 0.011 * m
        colour = _jit(rng, (50, 100, 48))
        for s in (-1, 1):
            p.ellipse(x + s * np.cos(a) * L, y + s * np.sin(a) * L, L, 0.5 * L, a, colour)
    for x, y in pts[: max(1, int(0.35 * len(pts)))]:
        a = rng.uniform(0, np.pi)
        p.ellipse(x, y, 0.013 * m, 0.008 * m, a, (130, 48, 112))
        for _ in range(8):
            p.circle(x + rng.normal(0, 0.004 * m), y + rng.normal(0, 0.004 * m), 0.0022 * m, _jit(rng, (190, 100, 170), 20))


def _clover(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    pts = _scatter(rng, cx, cy, r, 0.017 * m)
    for x, y in pts:
        a0 = rng.uniform(0, 2 * np.pi)
        colour = _jit(rng, (72, 142, 56), 10)
        R = 0.0065 * m * rng.uniform(0.85, 1.2)
        for k in range(3):
            a = a0 + 2 * np.pi * k / 3
            lx, ly = x + np.cos(a) * R * 0.9, y + np.sin(a) * R * 0.9
            p.circle(lx, ly, R, colour)
            if R > 2.5:  # the pale chevron of white clover
                cv2.ellipse(
                    p.canvas, Painter._pt(lx, ly), (int(0.5 * R * _ONE), int(0.3 * R * _ONE)),
                    float(np.degrees(a)), 200, 340, (120, 190, 150), 1, cv2.LINE_AA, _SHIFT,
                )
    for x, y in pts[: max(1, int(0.07 * len(pts)))]:
        R = 0.0095 * m * rng.uniform(0.9, 1.1)
        p.circle(x, y, R, (205, 212, 226))
        for _ in range(12):
            p.circle(x + rng.normal(0, 0.45 * R), y + rng.normal(0, 0.45 * R), 0.2 * R, _jit(rng, (225, 225, 240), 15))
        p.circle(x + 0.4 * R, y + 0.4 * R, 0.35 * R, (150, 150, 190))  # browning florets


def _plantain(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    colour = _jit(rng, (58, 138, 66))
    vein = (100, 180, 130)

    def leaf(a: float, length: float) -> None:
        mx, my = cx + np.cos(a) * length * 0.55, cy + np.sin(a) * length * 0.55
        p.ellipse(mx, my, 0.52 * length, 0.33 * length, a, _jit(rng, colour, 6))
        for off in (-0.12, 0.0, 0.12):
            ox, oy = -np.sin(a) * off * length, np.cos(a) * off * length
            p.line(cx + ox * 0.3, cy + oy * 0.3, mx + np.cos(a) * 0.4 * length + ox, my + np.sin(a) * 0.4 * length + oy, vein, 1)

    _rosette(p, rng, cx, cy, int(rng.integers(6, 10)), r, leaf)
    for _ in range(int(rng.integers(0, 3))):
        a = rng.uniform(0, 2 * np.pi)
        L = r * rng.uniform(0.5, 0.9)
        p.line(cx, cy, cx + np.cos(a) * L, cy + np.sin(a) * L, (70, 110, 120), max(1, 0.003 * m))
        p.ellipse(cx + np.cos(a) * L, cy + np.sin(a) * L, 0.015 * m, 0.004 * m, a, (60, 95, 110))


def _yarrow(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    pts = _scatter(rng, cx, cy, r, 0.02 * m)
    for x, y in pts:
        a = rng.uniform(0, 2 * np.pi)
        L = 0.02 * m
        colour = _jit(rng, (62, 118, 64), 8)
        ex, ey = x + np.cos(a) * L, y + np.sin(a) * L
        p.line(x, y, ex, ey, colour, max(1, 0.0025 * m))
        for t in np.linspace(0.1, 0.95, 7):
            bx, by = x + np.cos(a) * L * t, y + np.sin(a) * L * t
            for s in (-1, 1):
                b = a + s * 1.1
                ll = 0.006 * m * (1.1 - t)
                p.line(bx, by, bx + np.cos(b) * ll, by + np.sin(b) * ll, colour, 1)
    for _ in range(max(1, int(len(pts) / 12))):
        fx, fy = cx + rng.normal(0, 0.4 * r), cy + rng.normal(0, 0.4 * r)
        R = 0.025 * m * rng.uniform(0.8, 1.2)
        for _ in range(40):
            d, a = R * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
            p.circle(fx + np.cos(a) * d, fy + np.sin(a) * d, 0.003 * m, _jit(rng, (232, 238, 238), 10))


def _thistle(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    colour = _jit(rng, (68, 118, 80))

    def leaf(a: float, length: float) -> None:
        poly = _toothed_leaf(cx, cy, a, length, 0.26 * length, int(rng.integers(4, 6)), 0.75, sharp=True)
        p.poly(poly, _jit(rng, colour, 6))
        p.line(cx, cy, cx + np.cos(a) * length * 0.9, cy + np.sin(a) * length * 0.9, (140, 180, 165), 1)
        for q in poly[:: max(1, len(poly) // 10)]:
            p.circle(q[0], q[1], max(0.6, 0.001 * m), (165, 195, 190))  # spines

    _rosette(p, rng, cx, cy, int(rng.integers(8, 12)), r, leaf)
    if rng.random() < 0.4:
        R = 0.014 * m
        p.circle(cx, cy, R * 1.2, (70, 120, 80))
        p.circle(cx, cy, R, (160, 60, 170))


def _ground_ivy(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    pts = _scatter(rng, cx, cy, r, 0.02 * m)
    for (x0, y0), (x1, y1) in zip(pts[:-1:3], pts[1::3]):
        if np.hypot(x1 - x0, y1 - y0) < 0.08 * m:
            p.line(x0, y0, x1, y1, (60, 80, 100), 1)  # runners
    for x, y in pts:
        R = 0.01 * m * rng.uniform(0.8, 1.2)
        colour = _jit(rng, (40, 96, 46) if rng.random() < 0.75 else (58, 84, 66), 8)
        p.circle(x, y, R, colour)
        if R > 2.5:
            for k in range(8):  # scalloped edge
                a = 2 * np.pi * k / 8
                p.circle(x + np.cos(a) * R, y + np.sin(a) * R, 0.25 * R, colour)
            p.line(x - 0.6 * R, y, x + 0.6 * R, y, (30, 66, 32), 1)
    for x, y in pts[: max(1, int(0.12 * len(pts)))]:
        a = rng.uniform(0, 2 * np.pi)
        for s in (-1, 1):
            p.ellipse(x + s * 0.004 * m * np.cos(a), y + s * 0.004 * m * np.sin(a), 0.005 * m, 0.003 * m, a, (175, 80, 125))


def _dock(p: Painter, cx: float, cy: float, r: float, rng: np.random.Generator, m: float) -> None:
    colour = _jit(rng, (36, 96, 46))

    def leaf(a: float, length: float) -> None:
        p.poly(_toothed_leaf(cx, cy, a, length, 0.3 * length, int(rng.integers(6, 10)), 0.1), _jit(rng, colour, 6))
        p.line(cx, cy, cx + np.cos(a) * length * 0.9, cy + np.sin(a) * length * 0.9, (60, 75, 125), 1)  # reddish midrib
        for t in np.linspace(0.2, 0.85, 5):
            bx, by = cx + np.cos(a) * length * t, cy + np.sin(a) * length * t
            for s in (-1, 1):
                b = a + s * 0.9
                ll = 0.12 * length
                p.line(bx, by, bx + np.cos(b) * ll, by + np.sin(b) * ll, (60, 120, 80), 1)

    _rosette(p, rng, cx, cy, int(rng.integers(6, 10)), r, leaf)


@dataclass(frozen=True)
class PlantKind:
    """A plant kind: its ground-truth id, name, group, typical patch radius and drawing."""

    id: int
    name: str
    group: str  # "flower" | "clover" | "herb" | "weed"
    radius_m: tuple[float, float]
    draw: Callable[[Painter, float, float, float, np.random.Generator, float], None]


PLANT_KINDS: dict[str, PlantKind] = {
    k.name: k
    for k in (
        PlantKind(1, "daisy", "flower", (0.05, 0.18), _daisy),
        PlantKind(2, "dandelion", "flower", (0.07, 0.17), _dandelion),
        PlantKind(3, "buttercup", "flower", (0.07, 0.22), _buttercup),
        PlantKind(4, "selfheal", "flower", (0.06, 0.16), _selfheal),
        PlantKind(5, "clover", "clover", (0.10, 0.38), _clover),
        PlantKind(6, "plantain", "herb", (0.07, 0.16), _plantain),
        PlantKind(7, "yarrow", "herb", (0.08, 0.20), _yarrow),
        PlantKind(8, "thistle", "weed", (0.09, 0.22), _thistle),
        PlantKind(9, "ground_ivy", "weed", (0.12, 0.32), _ground_ivy),
        PlantKind(10, "dock", "weed", (0.12, 0.30), _dock),
    )
}


def place_patches(
    texture: np.ndarray,
    kind_px: np.ndarray,
    *,
    mix: dict[str, float],
    cover: float,
    count: tuple[int, int] | None,
    radius_m: tuple[float, float] | None,
    size_scale: float,
    px_per_m: float,
    rng: np.random.Generator,
    stages: Any = None,
) -> dict[int, str]:
    """Scatter plant patches over ``texture`` and record them in ``kind_px``, in place.

    Patches are added until ``cover`` of the pixels are plant or, with ``count``, a number drawn
    from that range has been placed. A later patch may overlap an earlier one and wins there.

    Args:
        texture: H×W×3 uint8 BGR, the grass to draw on.
        kind_px: H×W uint8, 0 = grass; set to the kind id where a plant is drawn.
        mix: relative weight per kind name (keys of :data:`PLANT_KINDS`).
        stages: a :class:`shared.lawn.stages.PatchStages` that sizes each patch and changes it once
            drawn (buds, closed heads, grass over it); None: every patch as its kind draws it.
    Returns:
        ``{kind id: name}`` of the kinds in the mix.
    """
    h, w = kind_px.shape
    names = [n for n, wt in mix.items() if wt > 0]
    weights = np.array([mix[n] for n in names], np.float64)
    weights /= weights.sum()
    target = int(cover * h * w)
    n_patches = None if count is None else int(rng.integers(count[0], count[1] + 1))
    plant_px, placed = int(np.count_nonzero(kind_px)), 0
    while (placed < n_patches) if n_patches is not None else (plant_px < target and placed < 5000):
        kind = PLANT_KINDS[names[int(rng.choice(len(names), p=weights))]]
        lo, hi = radius_m if radius_m is not None else kind.radius_m
        r = rng.uniform(lo, hi) * size_scale * px_per_m * (1.0 if stages is None else stages.scale(kind))
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        pad = 1.35 * r + 0.03 * px_per_m  # flowers and leaf tips reach past the nominal radius
        x0, x1 = max(0, int(cx - pad)), min(w, int(cx + pad) + 1)
        y0, y1 = max(0, int(cy - pad)), min(h, int(cy + pad) + 1)
        canvas = texture[y0:y1, x0:x1].copy()
        mask = np.zeros(canvas.shape[:2], np.uint8)
        kind.draw(Painter(canvas, mask), cx - x0, cy - y0, r, rng, px_per_m)
        if stages is not None:
            stages(kind, texture[y0:y1, x0:x1], canvas, mask)
        roi = kind_px[y0:y1, x0:x1]
        before = int(np.count_nonzero(roi))
        texture[y0:y1, x0:x1] = canvas
        roi[mask > 0] = kind.id
        plant_px += int(np.count_nonzero(roi)) - before
        placed += 1
    return {PLANT_KINDS[n].id: n for n in names}
