"""Ground that fresh mow decisions' views covered, and whether the cutting disc is still on it (issue 34).

The deadman (``safety.deadman_s``, 0.5 s) asks for a decision every half second whatever the
robot does, so the camera takes floor frames at 4 Hz even where its travel step asks for fewer.
With a trusted pose and views placed on the lawn, what the blade needs is ground: it may run while
the disc, and the way it moves before a stop can take effect, lies inside views that fresh mow
decisions judged (their spare spots lifted by the planner), and for no longer than two absolute
bounds that hold however the robot moves:

* ``deadman_s`` (1.5 s): no valid decision for this long is a hung pipeline, whatever the ground;
  the heartbeat timeout (``safety.heartbeat_timeout_s``, 1.5 s) already lets a wedged density run
  the blade this long, and it is the smallest bound at which the travel step leads the floor at the
  slowest mowing speed (``2 × step / speed_min`` = 2 × 0.09 / 0.15 = 1.2 s, the floor rule of
  :func:`shared.capture.floor_problem`);
* ``cover_s`` (3 s): a view covers ground for this long after its capture, so a robot that stops
  does not keep its blade on for ever on ground it last saw long ago. It must outlast the way a
  patch travels from its last view to behind the disc at the slowest mowing speed, or a robot
  mowing at ``speed_min`` would lose its blade: (near edge of the view ahead of the blade + step +
  blade radius + slack) / speed_min = (0.21 + 0.09 + 0.10 + 0.02) / 0.15 = 2.8 s for the shipped
  view (0.21–0.39 m ahead of the blade centre).

The footprint is the disc grown by the slack, swept ``lead`` along the heading (the planner's
margins: what the disc covers before a decision taken now has stopped it) and further by how far
the disc may have moved since its pose (the robot's top speed times the pose's age), sampled every
``sample_m``, and the way allowed is cut short by one sample (the edge of the cover lies up to a
sample beyond the first point found open); a sliver of ground no view covered that is narrower
than the sampling, between two views, lies within the slack. Views are convex ground quadrilaterals (a camera model's image of the frame).

Pure: numpy (and shared.ground's to_lawn), times in seconds on the caller's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.ground import to_lawn

__all__ = ["GroundCover", "GroundSettings", "Reach", "footprint"]


class GroundSettings(BaseModel):
    """The actuator's ``spots.ground`` block: with a trusted pose, the blade runs on covered ground (issue 34)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    deadman_s: float = Field(
        1.5, gt=0, le=10,
        description="with the ground rule in force, blades off if no valid decision arrived for this long (a hung "
        "pipeline on a robot standing or creeping); the camera's ground_floor_hz must stay within half of it",
    )
    cover_s: float = Field(
        3.0, gt=0, le=60,
        description="a view covers its ground this long after capture; at least (the view's near edge ahead of the "
        "blade + travel step + blade radius + slack) / speed_min, 2.8 s for the shipped view",
    )
    sample_m: float = Field(0.02, gt=0.002, le=0.05, description="spacing of the footprint's check points (≤ the planner's slack)")
    max_views: int = Field(64, ge=4, le=4096, description="views kept at most (the oldest go first); 3 s at 10 fps is 30")


def footprint(radius_m: float, lead_m: float, sample_m: float) -> np.ndarray:
    """(n, 2) points (forward, right metres from the disc centre) of the disc of ``radius_m`` swept ``lead_m`` forward.

    A grid inside and points along the outline, so the outline itself is checked at the spacing.
    Symmetric left to right, so the lawn frame's handedness does not matter.
    """
    reach = radius_m + lead_m
    f, r = np.meshgrid(np.arange(-radius_m, reach + sample_m / 2, sample_m), np.arange(-radius_m, radius_m + sample_m / 2, sample_m),
                       indexing="ij")
    grid = np.column_stack([f.ravel(), r.ravel()])
    along = np.clip(grid[:, 0], 0.0, lead_m)
    grid = grid[np.hypot(grid[:, 0] - along, grid[:, 1]) <= radius_m]
    arc = np.linspace(0, 2 * math.pi, max(8, math.ceil(2 * math.pi * radius_m / sample_m)), endpoint=False)
    circle = radius_m * np.column_stack([np.cos(arc), np.sin(arc)])
    front = circle[circle[:, 0] >= 0] + [lead_m, 0.0]
    back = circle[circle[:, 0] < 0]
    sides = np.arange(0.0, lead_m + sample_m / 2, sample_m)
    edges = np.concatenate([np.column_stack([sides, np.full(len(sides), s * radius_m)]) for s in (-1, 1)])
    return np.concatenate([grid, front, back, edges])


@dataclass(frozen=True)
class Reach:
    """How far the disc may still go on covered ground: ``shift_m`` forward of the pose, until ``until_s``."""

    shift_m: float
    until_s: float


class GroundCover:
    """The views (lawn-frame quadrilaterals with their capture times) that may still cover ground."""

    def __init__(self, settings: GroundSettings, radius_m: float, lead_m: float, shift_m: float) -> None:
        """``radius_m``: the disc grown by the slack; ``lead_m``: how far it moves forward before a stop takes
        effect; ``shift_m``: how far beyond its pose it may be (the robot's top speed times the oldest pose used)."""
        self.settings = settings
        self._heading = footprint(radius_m, lead_m + shift_m, settings.sample_m)
        a, side = self._heading.T
        self._heading_entry = np.maximum(0.0, a - lead_m - np.sqrt(np.maximum(radius_m**2 - side**2, 0.0)))
        self._round = footprint(radius_m + lead_m + shift_m, 0.0, settings.sample_m)  # no heading (an offset disc): all round
        self._round_entry = np.maximum(0.0, np.hypot(*self._round.T) - radius_m - lead_m)
        self._views = np.zeros((0, 4, 2))
        self._t = np.zeros(0)
        self.version = 0  # changes with every view added or dropped (a caller may cache a check on it)

    def __len__(self) -> int:
        return len(self._t)

    def add(self, quad: np.ndarray, t: float) -> None:
        """A view's ground (4, 2: lawn x, y, its corners in order around it) judged by a fresh mow decision captured at ``t``."""
        quad = np.asarray(quad, np.float64).reshape(4, 2)
        x, y = quad.T
        if np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y) < 0:  # clockwise: turn it, so inside is left of every edge
            quad = quad[::-1]
        self._views = np.concatenate([self._views, quad[None]])[-self.settings.max_views:]
        self._t = np.append(self._t, t)[-self.settings.max_views:]
        self.version += 1

    def clear(self) -> None:
        """Nothing is covered any more (a whole view spared, the pose lost)."""
        if len(self._t):
            self._views, self._t = np.zeros((0, 4, 2)), np.zeros(0)
            self.version += 1

    def forget(self, now: float) -> None:
        """Drop views older than ``cover_s``."""
        keep = self._t >= now - self.settings.cover_s
        if not keep.all():
            self._views, self._t = self._views[keep], self._t[keep]
            self.version += 1

    def reach(self, x: float, y: float, heading: float | None, now: float) -> Reach | None:
        """How far and how long the disc at lawn (x, y), moving along ``heading`` (None: any way), stays on covered ground.

        Each point of the footprint swept a further ``shift_m`` is reached once the disc has moved
        its entry distance; the shift allowed is the least entry of a point no view covers, the time
        the first instant a point reached before it is only in views older than ``cover_s``. None:
        the footprint at the pose itself is not covered now.
        """
        self.forget(now)
        if not len(self._t):
            return None
        if heading is None:
            local, entry = self._round, self._round_entry
            points = local + [x, y]
        else:
            local, entry = self._heading, self._heading_entry
            points = to_lawn(local, (x, y, heading))  # the footprint is symmetric: the lawn's handedness does not matter
        lo, hi = points.min(axis=0), points.max(axis=0)
        near = (self._views.max(axis=1) >= lo).all(axis=1) & (self._views.min(axis=1) <= hi).all(axis=1)
        if not near.any():
            return None
        inside = _inside(self._views[near], points)  # (points, views)
        newest = np.where(inside, self._t[near][None, :], -np.inf).max(axis=1)
        open_ = np.isinf(newest)
        # a point no view covers lies up to a sample beyond the last one found open: a sample less, so the check errs short
        shift = float(entry[open_].min()) - self.settings.sample_m if open_.any() else math.inf
        if shift <= 0:
            return None
        until = float(newest[entry < shift].min()) + self.settings.cover_s
        return Reach(shift, until) if until > now else None


def _inside(quads: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(p, v) whether each of (p, 2) points lies in each of (v, 4, 2) convex counter-clockwise quadrilaterals, edges included.

    A point is inside when it lies left of (or on) all four edges: one (p, v) comparison per edge
    (a reduction over a trailing axis of 4 costs ten times more in numpy).
    """
    px, py = points[:, :1], points[:, 1:]
    inside = np.ones((len(points), len(quads)), bool)
    for k in range(4):
        a, b = quads[:, k], quads[:, (k + 1) % 4]
        nx, ny = a[:, 1] - b[:, 1], b[:, 0] - a[:, 0]  # the edge's left normal
        inside &= px * nx + py * ny >= a[:, 0] * nx + a[:, 1] * ny - 1e-12
    return inside
