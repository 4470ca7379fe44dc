"""The four point pairs of a calibration: read from the command line, and checked before any drawing.

Image points are ``(u, v)``, 0…1 across and down the photo; ground points are ``(forward, right)``
metres from the blade centre (``shared.ground``). A plane-to-plane map through them exists for
any four pairs with no three on a line, but only pairs that go round a convex shape, in the same
turning sense, with the whole photo on the near side of the horizon, describe a camera looking at
the ground: anything else is a mistyped or misordered measurement and is refused, naming the point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import combinations

import numpy as np

from shared.ground import HomographyModel, project

__all__ = ["PointsError", "check_points", "parse_pairs", "to_unit"]

#: A triangle of three of the points whose height is under this share of its longest side counts as a line.
_FLAT = 0.01
_ORDER_FIX = "give them round the shape, e.g. far-left, far-right, near-right, near-left, and the ground points in the same order"


class PointsError(ValueError):
    """Four points that cannot make a camera model (exit code 2): the message names the point and the fix."""


def parse_pairs(texts: Sequence[str], flag: str) -> np.ndarray:
    """``["a,b", ...]`` → (4, 2) float64; exactly four pairs of finite numbers.

    Raises:
        PointsError: not four, not two numbers each, or NaN/infinite.
    """
    pairs = []
    for i, text in enumerate(texts, 1):
        parts = text.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise PointsError(f"{flag} point {i} {text!r}: give two numbers separated by a comma, e.g. 0.25,0.8") from None
        if not (math.isfinite(a) and math.isfinite(b)):
            raise PointsError(f"{flag} point {i} {text!r} is not finite (NaN or infinity): give two real numbers")
        pairs.append((a, b))
    if len(pairs) != 4:
        raise PointsError(f"{flag}: give exactly four points (one per mark on the ground), got {len(pairs)}")
    return np.asarray(pairs, np.float64)


def to_unit(pixels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(4, 2) pixel (x, y) in a ``size`` = (width, height) photo → (4, 2) (u, v) 0…1; refuses points off the photo."""
    w, h = size
    for i, (x, y) in enumerate(pixels, 1):
        if not (0 <= x <= w and 0 <= y <= h):
            raise PointsError(f"image point {i} ({x:g}, {y:g}) px is off the {w} x {h} photo")
    return pixels / np.array([w, h], np.float64)


def _turns(points: np.ndarray) -> np.ndarray:
    """(4,) the cross product of each corner's two sides, going round the points in the order given."""
    edges = np.roll(points, -1, axis=0) - points
    nxt = np.roll(edges, -1, axis=0)
    return edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]


def _flat_triple(points: np.ndarray) -> tuple[int, int, int] | None:
    """The first three points (1-based) that lie on a line, or None."""
    for i, j, k in combinations(range(4), 3):
        a, b, c = points[i], points[j], points[k]
        longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
        area2 = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        if longest == 0 or area2 / longest**2 < _FLAT:
            return i + 1, j + 1, k + 1
    return None


def check_points(image: np.ndarray, ground: np.ndarray) -> None:
    """Refuse four pairs that are not a camera looking at the ground ahead of the blade.

    Args:
        image: (4, 2) (u, v), 0…1 across and down the photo.
        ground: (4, 2) (forward, right), metres from the blade centre.
    Raises:
        PointsError: naming the point(s) and what to change.
    """
    for i, (u, v) in enumerate(image, 1):
        if not (0 <= u <= 1 and 0 <= v <= 1):
            raise PointsError(f"image point {i} ({u:g}, {v:g}) is off the photo: u and v run 0…1 across and down it "
                              "(for pixels, add --pixels)")
    for i, (f, r) in enumerate(ground, 1):
        if f <= 0:
            raise PointsError(f"ground point {i} ({f:g}, {r:g}) is not in front of the blade: forward is measured from "
                              "the blade centre along the heading and must be > 0 m (give forward first, then right)")
    for name, pts in (("image", image), ("ground", ground)):
        if (triple := _flat_triple(pts)) is not None:
            a, b, c = triple
            raise PointsError(f"{name} points {a}, {b} and {c} lie on a line (or two are the same point): no plane maps "
                              f"through them; use four marks at the corners of a shape, no three in a row")
    for name, pts in (("image", image), ("ground", ground)):
        turns = _turns(pts)
        if not (np.all(turns > 0) or np.all(turns < 0)):
            raise PointsError(f"the {name} points, in the order given, do not go round a convex four-sided shape "
                              f"(two sides cross, or a corner points inward): {_ORDER_FIX}")
    if np.sign(_turns(image)[0]) != np.sign(_turns(ground)[0]):
        raise PointsError("the ground points go round the other way from the image points (a mirror image): right is "
                          "positive to the right of the blade, and each ground point must be the one under the image "
                          "point of the same place in the list")
    _check_horizon(image, ground)


def _check_horizon(image: np.ndarray, ground: np.ndarray) -> None:
    """The whole photo must lie below the horizon these points imply, or its far cells have no ground under them."""
    h = HomographyModel(image_points=image.tolist(), ground_points=ground.tolist()).homography()  # what the density will use
    _, w_points = project(h, image)
    ahead, w_corners = project(h, np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64))
    sign = np.sign(w_points[0])
    if np.any(np.sign(w_points) != sign) or np.any(w_corners * sign <= 1e-9 * np.abs(w_points).max()):
        raise PointsError("these points put the horizon inside the photo: the rarity map's cells beyond it would see "
                          "no ground. Check the points (far marks higher in the image than near ones), or tilt the "
                          "camera down until it sees only the ground")
    if np.any(ahead[:, 0] > 50):
        raise PointsError(f"these points put the photo's far edge {ahead[:, 0].max():.0f} m ahead: the camera sees almost "
                          "to the horizon; check the points, or tilt the camera down")
