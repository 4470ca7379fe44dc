"""What the blades cover: the cutting disc at a pose, and the strip it sweeps between poses.

The paper's robot has one cutting disc under its body (Landroid M500, ~0.18–0.2 m), so the
footprint is a disc about the blade centre and a straight drive sweeps a capsule; a turn on the
spot sweeps nothing new. Cutting the sweep rather than the disc at each frame's pose keeps the
mown strip gap-free whatever the frame rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from shared.lawn.lawn import CutReport, Lawn
from shared.lawn.robot import Pose

__all__ = ["blade_footprint", "blade_sweep", "cut_along", "stretches"]

_N = 24  # vertices of a disc; its area is within 1.2 % of the true disc


def blade_footprint(pose: Pose, blade_width_m: float = 0.2, n: int = _N) -> np.ndarray:
    """The area under the blades at ``pose``: an n-gon disc of diameter ``blade_width_m``.

    Returns:
        n×2 float64 polygon, metres (x, y).
    """
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = blade_width_m / 2
    return np.stack([pose[0] + r * np.cos(a), pose[1] + r * np.sin(a)], 1)


def _capsule(p0: Pose, p1: Pose, r: float, n: int) -> np.ndarray:
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    if math.hypot(dx, dy) < 1e-9:
        return blade_footprint(p1, 2 * r, n)
    a = math.atan2(dy, dx)
    half = n // 2 + 1
    front = np.linspace(a - np.pi / 2, a + np.pi / 2, half)
    back = np.linspace(a + np.pi / 2, a + 3 * np.pi / 2, half)
    return np.concatenate(
        [
            np.stack([p1[0] + r * np.cos(front), p1[1] + r * np.sin(front)], 1),
            np.stack([p0[0] + r * np.cos(back), p0[1] + r * np.sin(back)], 1),
        ]
    )


def blade_sweep(waypoints: Sequence[Pose], blade_width_m: float = 0.2, n: int = _N) -> list[np.ndarray]:
    """Polygons covering what the disc swept along straight segments between ``waypoints``.

    Pass a robot's ``last_waypoints`` to get exactly one step's swept area.

    Returns:
        One convex polygon (k×2 metres) per segment; one disc for a single waypoint.
    """
    pts = list(waypoints)
    if len(pts) == 1:
        return [blade_footprint(pts[0], blade_width_m, n)]
    return [_capsule(a, b, blade_width_m / 2, n) for a, b in zip(pts[:-1], pts[1:])]


def cut_along(lawn: Lawn, waypoints: Sequence[Pose], blade_width_m: float, blade_on: bool) -> CutReport:
    """Drive the disc along ``waypoints`` over ``lawn``, cutting if ``blade_on``; summed report."""
    cells = mown = lost = run_over = 0
    for poly in blade_sweep(waypoints, blade_width_m):
        r = lawn.drive_over(poly, blade_on)
        cells, mown, lost, run_over = cells + r.cells, mown + r.mown, lost + r.lost, run_over + r.run_over
    return CutReport(cells, mown, lost, run_over)


def stretches(waypoints: list[Pose], switch_m: float) -> list[tuple[Pose, Pose]]:
    """A step's polyline cut into straight stretches of at most ``switch_m`` (turns on the spot kept as they are)."""
    out = []
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        n = max(1, math.ceil(math.hypot(b.x - a.x, b.y - a.y) / switch_m))
        points = [Pose(a.x + (b.x - a.x) * i / n, a.y + (b.y - a.y) * i / n, b.heading) for i in range(n + 1)]
        out += list(zip(points[:-1], points[1:]))
    return out
