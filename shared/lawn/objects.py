"""Things on the lawn that are no plant: a hedgehog, a child's toy, a garden hose, a fallen apple.

Each is drawn into the texture with its own mask (:class:`~shared.lawn.plants.Painter`) and known
to the lawn as an object with a footprint: the ground-truth cells its mask touches. The lawn asks
:meth:`ObjectLayer.run_over` at every cut with the blade on, so a run counts how often the disc
went over a hedgehog or a toy — which a mower must never do. A pass is one contact: the disc
coming onto the object with the blade on counts once however many stretches it cuts while on it.
Objects lie on top: a cut paints mown grass around them, never over them (:meth:`ObjectLayer.stamp`).

Sizes are those of the real things: a hedgehog 20–28 cm long, a ball 12–22 cm, a toy car 12–25 cm,
a ½" to ¾" garden hose (19–25 mm across) a few metres long, an apple 6–9 cm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.lawn.plants import Painter
from shared.lawn.variety import OBJECT_KINDS, PROTECTED, VarietySettings

__all__ = ["LawnObject", "ObjectLayer", "place_objects"]

_BRIGHT = [(30, 30, 220), (200, 90, 20), (20, 210, 250), (180, 80, 240), (0, 140, 255), (60, 200, 40)]  # BGR plastic
_HOSE = [(40, 150, 50), (20, 160, 240), (60, 100, 70), (30, 60, 200)]
_APPLE = [(40, 40, 190), (50, 180, 140), (40, 90, 200)]


@dataclass(frozen=True)
class LawnObject:
    """One object on the lawn: its kind, where it lies (centre, metres) and its footprint in cells."""

    kind: str
    x_m: float
    y_m: float
    cells: int  # ground-truth cells its mask touches


def _hedgehog(p: Painter, cx: float, cy: float, m: float, rng: np.random.Generator) -> float:
    length = rng.uniform(0.2, 0.28) * m
    a = rng.uniform(0, 2 * np.pi)
    curled = rng.random() < 0.3
    half_l, half_w = (0.35 * length, 0.35 * length) if curled else (0.5 * length, 0.32 * length)
    p.ellipse(cx, cy, half_l, half_w, a, (70, 92, 108))
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    for _ in range(int(3 * half_l * half_w / max(1.0, (0.004 * m) ** 2)) + 40):  # spines, lying back from the head
        s, t = rng.uniform(-1, 1), rng.uniform(-1, 1)
        if s * s + t * t > 1:
            continue
        x0, y0 = np.array([cx, cy]) + s * half_l * u + t * half_w * v
        d = -u * 0.02 * m * rng.uniform(0.6, 1.2)
        dark = rng.random() < 0.55
        p.line(x0, y0, x0 + d[0], y0 + d[1], (38, 44, 56) if dark else (165, 190, 205), 1)
    if not curled:  # the face: a light brown cone, dark nose and eyes
        hx, hy = np.array([cx, cy]) + u * 0.55 * length
        p.ellipse(hx, hy, 0.16 * length, 0.11 * length, a, (100, 132, 158))
        nx, ny = np.array([hx, hy]) + u * 0.15 * length
        p.circle(nx, ny, 0.025 * length, (22, 22, 28))
        for side in (-1, 1):
            ex, ey = np.array([hx, hy]) + side * v * 0.06 * length
            p.circle(ex, ey, 0.018 * length, (15, 15, 20))
    return length


def _toy(p: Painter, cx: float, cy: float, m: float, rng: np.random.Generator) -> float:
    colour = _BRIGHT[int(rng.integers(len(_BRIGHT)))]
    if rng.random() < 0.5:  # a ball, lit from the upper left
        r = rng.uniform(0.06, 0.11) * m
        p.circle(cx, cy, r, colour)
        shade = tuple(int(c * 0.6) for c in colour)
        cv2.ellipse(p.canvas, (int(cx * 16 + r * 4), int(cy * 16 + r * 4)), (int(r * 12), int(r * 12)), 0, 0, 360, shade, -1,
                    cv2.LINE_AA, 4)
        p.circle(cx, cy, 0.75 * r, colour, mark=False)
        p.circle(cx - 0.35 * r, cy - 0.35 * r, 0.18 * r, (245, 245, 250), mark=False)
        if rng.random() < 0.5:  # a stripe of another colour
            other = _BRIGHT[int(rng.integers(len(_BRIGHT)))]
            p.ellipse(cx, cy, r * 0.95, r * 0.22, rng.uniform(0, np.pi), other, mark=False)
        return 2 * r
    length, width = rng.uniform(0.12, 0.25) * m, rng.uniform(0.07, 0.12) * m  # a toy car or digger
    a = rng.uniform(0, 2 * np.pi)
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    c = np.array([cx, cy])
    for s in (-1, 1):
        for t in (-1, 1):
            w = c + s * 0.32 * length * u + t * 0.5 * width * v
            p.circle(w[0], w[1], 0.16 * width + 1, (25, 25, 30))
    body = np.array([c + s * 0.5 * length * u + t * 0.42 * width * v for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    p.poly(body, colour)
    cab = np.array([c + s * 0.18 * length * u + t * 0.3 * width * v for s, t in ((-1, -1), (0.6, -1), (0.6, 1), (-1, 1))])
    p.poly(cab, (200, 220, 230), mark=False)
    return length


def _hose(p: Painter, cx: float, cy: float, m: float, rng: np.random.Generator) -> float:
    length = rng.uniform(2.0, 5.0) * m
    width = rng.uniform(0.019, 0.025) * m
    step = 0.02 * m
    n = int(length / step)
    turn = np.cumsum(rng.normal(0, 0.06, n))  # a hose lies in long smooth bends
    turn = np.convolve(turn, np.ones(15) / 15, mode="same") + rng.uniform(0, 2 * np.pi)
    pts = np.cumsum(np.stack([np.cos(turn), np.sin(turn)], 1) * step, axis=0)
    pts += np.array([cx, cy]) - pts[n // 2]
    colour = _HOSE[int(rng.integers(len(_HOSE)))]
    poly = [np.round(pts * 16).astype(np.int32)]
    cv2.polylines(p.canvas, poly, False, colour, max(1, int(round(width))), cv2.LINE_AA, 4)
    cv2.polylines(p.mask, poly, False, 255, max(1, int(round(width))), cv2.LINE_8, 4)
    light = tuple(min(255, int(c * 1.5) + 40) for c in colour)
    cv2.polylines(p.canvas, [np.round((pts - 0.25 * width) * 16).astype(np.int32)], False, light, max(1, int(width / 4)),
                  cv2.LINE_AA, 4)
    return length


def _apple(p: Painter, cx: float, cy: float, m: float, rng: np.random.Generator) -> float:
    r = rng.uniform(0.03, 0.045) * m
    colour = _APPLE[int(rng.integers(len(_APPLE)))]
    p.circle(cx, cy, r, tuple(int(c * 0.75) for c in colour))
    p.circle(cx - 0.12 * r, cy - 0.12 * r, 0.82 * r, colour, mark=False)
    p.circle(cx - 0.4 * r, cy - 0.4 * r, 0.15 * r, (200, 220, 235), mark=False)
    a = rng.uniform(0, 2 * np.pi)
    p.line(cx, cy, cx + np.cos(a) * 0.4 * r, cy + np.sin(a) * 0.4 * r, (30, 50, 70), max(1, 0.12 * r), mark=False)
    if rng.random() < 0.35:  # a brown rotting patch where it fell
        p.circle(cx + rng.normal(0, 0.3 * r), cy + rng.normal(0, 0.3 * r), rng.uniform(0.25, 0.5) * r, (40, 62, 92), mark=False)
    return 2 * r


_DRAW = {"hedgehog": (_hedgehog, 0.2), "toy": (_toy, 0.16), "hose": (_hose, 3.0), "apple": (_apple, 0.05)}  # reach in metres


@dataclass
class ObjectLayer:
    """The objects on a lawn, their looks and footprints, and how often the blades ran over them.

    Attributes:
        items: the objects, in drawing order.
        cell_id: rows×cols int32, 1 + the index of the object whose footprint holds the cell (0: none).
        passes: blade-on passes over each object (same order as ``items``): a pass starts at a cut that
            touches it when the blade-on cut before did not (cuts with the blade off do not count either way).
        cuts: blade-on cuts (one per swept polygon) touching each object: the raw events a pass is made of.
    """

    items: list[LawnObject]
    cell_id: np.ndarray
    boxes: list[tuple[int, int, int, int]]  # (y0, y1, x0, x1) texture pixels
    masks: list[np.ndarray]  # bool, the box's pixels that are object
    looks: list[np.ndarray]  # BGR uint8, the box as drawn
    passes: list[int] = field(default_factory=list)
    cuts: list[int] = field(default_factory=list)
    _contact: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        self.passes = self.passes or [0] * len(self.items)
        self.cuts = self.cuts or [0] * len(self.items)

    def run_over(self, rows: np.ndarray, cols: np.ndarray) -> int:
        """The blades cut the cells ``(rows, cols)``: count a pass for each object newly under them; how many."""
        ids = np.unique(self.cell_id[rows, cols])
        now = frozenset(int(i) - 1 for i in ids if i > 0)
        new = now - self._contact
        self._contact = now
        for i in new:
            self.passes[i] += 1
        for i in now:
            self.cuts[i] += 1
        return len(new)

    def passes_by_kind(self, cuts: bool = False) -> dict[str, int]:
        """Blade-on passes (or with ``cuts``, cuts) over the objects, by kind (every kind on the lawn, zeros included)."""
        out = {k: 0 for k in OBJECT_KINDS if any(o.kind == k for o in self.items)}
        for o, n in zip(self.items, self.cuts if cuts else self.passes):
            out[o.kind] += n
        return out

    def protected_passes(self) -> int:
        """Blade-on passes over hedgehogs and toys: what must stay 0."""
        return sum(n for o, n in zip(self.items, self.passes) if o.kind in PROTECTED)

    def counts(self) -> dict[str, int]:
        """Objects on the lawn, by kind."""
        out: dict[str, int] = {}
        for o in self.items:
            out[o.kind] = out.get(o.kind, 0) + 1
        return out

    def stamp(self, texture: np.ndarray, region: tuple[int, int, int, int] | None = None) -> None:
        """Draw the objects back into ``texture`` (those whose box meets ``region`` (y0, y1, x0, x1); all when None)."""
        for (y0, y1, x0, x1), mask, look in zip(self.boxes, self.masks, self.looks):
            a0, a1, b0, b1 = (y0, y1, x0, x1) if region is None else (
                max(y0, region[0]), min(y1, region[1]), max(x0, region[2]), min(x1, region[3]))
            if a1 <= a0 or b1 <= b0:
                continue
            part = np.s_[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0]  # only where the region meets the box (a hose's box is metres)
            np.copyto(texture[a0:a1, b0:b1], look[part], where=mask[part][..., None])


def place_objects(texture: np.ndarray, cell_px: int, v: VarietySettings, px_per_m: float, rng: np.random.Generator) -> ObjectLayer:
    """Scatter ``v.objects_per_m2`` over ``texture`` (H×W×3 uint8, drawn in place), none touching another's cells."""
    h, w = texture.shape[:2]
    rows, cols = h // cell_px, w // cell_px
    area = h * w / px_per_m**2
    layer = ObjectLayer([], np.zeros((rows, cols), np.int32), [], [], [])
    for kind in sorted(OBJECT_KINDS, key=lambda k: -_DRAW[k][1]):  # the longest first, while there is room for it
        expected = v.objects_per_m2.get(kind, 0.0) * area
        n = int(expected) + int(rng.random() < expected - int(expected))  # rounded at random: the mean is the rate
        draw, reach_m = _DRAW[kind]
        for _ in range(n):
            for _try in range(20):
                cx, cy = rng.uniform(0, w), rng.uniform(0, h)
                pad = int(reach_m * px_per_m * 1.2) + 4
                x0, x1, y0, y1 = max(0, int(cx) - pad), min(w, int(cx) + pad), max(0, int(cy) - pad), min(h, int(cy) + pad)
                canvas, mask = texture[y0:y1, x0:x1].copy(), np.zeros((y1 - y0, x1 - x0), np.uint8)
                draw(Painter(canvas, mask), cx - x0, cy - y0, px_per_m, rng)
                ys, xs = np.nonzero(mask)
                if len(ys) == 0:
                    break
                cr, cc = (ys + y0) // cell_px, (xs + x0) // cell_px
                ring = cv2.dilate((layer.cell_id > 0).astype(np.uint8), np.ones((3, 3), np.uint8))
                if ring[cr, cc].any():
                    continue  # it would touch another object: elsewhere
                layer.cell_id[cr, cc] = len(layer.items) + 1
                texture[y0:y1, x0:x1] = canvas
                cells = int(len(set(zip(cr.tolist(), cc.tolist()))))
                layer.items.append(LawnObject(kind, float((xs + x0).mean() + 0.5) / px_per_m, float((ys + y0).mean() + 0.5) / px_per_m, cells))
                layer.boxes.append((y0, y1, x0, x1))
                layer.masks.append(mask > 0)
                layer.looks.append(canvas)
                layer.passes.append(0)
                layer.cuts.append(0)
                break
    return layer
