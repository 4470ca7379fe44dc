"""Motion of a random-bounce robotic mower: straight runs, a random turn at the boundary.

Commercial random mowers (the paper's Landroid among them, §III-A) drive straight until the
boundary wire, turn on the spot to a random heading back into the lawn, and drive on. Over time
this covers the whole lawn without a map. Deterministic by seed; time is explicit (``step(dt)``),
so the simulator can run faster or slower than the wall clock.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from shared.lawn.settings import RobotSettings

__all__ = ["Pose", "Robot"]

_EPS = 1e-9
_MIN_INWARD = math.sin(math.radians(5))  # a new heading leaves every touched wall by at least 5°


class Pose(NamedTuple):
    """Where the blade centre is (metres) and where the robot faces (radians from +x towards +y)."""

    x: float
    y: float
    heading: float


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Robot:
    """A random-bounce mower on a ``width_m × height_m`` lawn.

    Args:
        settings: speed, blade width, turning; ``start`` None puts the robot in the middle of the
            left edge facing into the lawn (the paper's robot started at one edge of the field).
        width_m, height_m: the lawn.
    """

    def __init__(self, settings: RobotSettings, width_m: float, height_m: float) -> None:
        m = settings.margin
        if width_m <= 2 * m or height_m <= 2 * m:
            msg = f"a {width_m}×{height_m} m lawn leaves no room for a robot keeping {m} m from the edge; lower margin_m"
            raise ValueError(msg)
        self.settings = settings
        self._box = (m, width_m - m, m, height_m - m)  # x_min, x_max, y_min, y_max of the blade centre
        self._rng = np.random.default_rng(settings.seed)
        self._speed = settings.speed_mps
        self._rate = math.radians(settings.turn_rate_deg_s)
        self._spread = math.radians(settings.turn_spread_deg)
        if settings.start is None:
            x, y, heading = m, height_m / 2, float(self._rng.uniform(-self._spread, self._spread))
        else:
            x, y, heading = settings.start
            x0, x1, y0, y1 = self._box
            if not (x0 - _EPS <= x <= x1 + _EPS and y0 - _EPS <= y <= y1 + _EPS):
                msg = f"start ({x}, {y}) is outside the area the blade centre may reach, [{x0}, {x1}] × [{y0}, {y1}] m"
                raise ValueError(msg)
        self._x, self._y, self._heading = float(x), float(y), _wrap(float(heading))
        self._target: float | None = None  # heading being turned to
        self.odometer_m = 0.0
        self.time_s = 0.0
        self.turns = 0
        self.last_waypoints: list[Pose] = [self.pose]

    @property
    def pose(self) -> Pose:
        return Pose(self._x, self._y, self._heading)

    @property
    def turning(self) -> bool:
        return self._target is not None

    @property
    def speed_mps(self) -> float:
        """Driving speed now; starts at ``settings.speed_mps``."""
        return self._speed

    @speed_mps.setter
    def speed_mps(self, value: float) -> None:
        """Change speed from the next step on (a drive with speed changes); 0 stands still (turns go on)."""
        if not (math.isfinite(value) and 0 <= value <= 5):
            msg = f"speed_mps must be in [0, 5] m/s, got {value}"
            raise ValueError(msg)
        self._speed = float(value)

    def step(self, dt: float) -> Pose:
        """Advance ``dt`` seconds; returns the new pose.

        ``last_waypoints`` then holds the start pose, every boundary hit within the step and the
        end pose: the blade's path is the straight segments between them (turns are on the spot).
        """
        if dt < 0 or not math.isfinite(dt):
            msg = f"dt must be a finite number of seconds >= 0, got {dt}"
            raise ValueError(msg)
        way = [self.pose]
        rem = float(dt)
        for _ in range(10_000):  # a step holds at most a few boundary hits; this bounds a bad setting
            if rem <= _EPS:
                break
            if self._target is not None:
                diff = _wrap(self._target - self._heading)
                if self._rate == 0 or abs(diff) <= self._rate * rem:
                    rem -= 0.0 if self._rate == 0 else abs(diff) / self._rate
                    self._heading, self._target = self._target, None
                else:
                    self._heading = _wrap(self._heading + math.copysign(self._rate * rem, diff))
                    rem = 0.0
                continue
            dist = self._speed * rem
            to_wall = self._distance_to_wall()
            if to_wall >= dist:
                self._move(dist)
                rem = 0.0
            else:
                self._move(to_wall)
                rem -= to_wall / self._speed
                way.append(self.pose)
                self._target = self._new_heading()
                self.turns += 1
        self.time_s += dt
        way.append(self.pose)
        self.last_waypoints = way
        return self.pose

    def _move(self, d: float) -> None:
        x0, x1, y0, y1 = self._box
        self._x = min(max(self._x + d * math.cos(self._heading), x0), x1)
        self._y = min(max(self._y + d * math.sin(self._heading), y0), y1)
        self.odometer_m += d

    def _distance_to_wall(self) -> float:
        x0, x1, y0, y1 = self._box
        dx, dy = math.cos(self._heading), math.sin(self._heading)
        tx = (x1 - self._x) / dx if dx > _EPS else (x0 - self._x) / dx if dx < -_EPS else math.inf
        ty = (y1 - self._y) / dy if dy > _EPS else (y0 - self._y) / dy if dy < -_EPS else math.inf
        return max(0.0, min(tx, ty))

    def _new_heading(self) -> float:
        """A random heading within the spread of the inward normal of the wall(s) just touched."""
        x0, x1, y0, y1 = self._box
        tol = 1e-6
        normals = []
        if self._x <= x0 + tol:
            normals.append((1.0, 0.0))
        if self._x >= x1 - tol:
            normals.append((-1.0, 0.0))
        if self._y <= y0 + tol:
            normals.append((0.0, 1.0))
        if self._y >= y1 - tol:
            normals.append((0.0, -1.0))
        if not normals:  # cannot happen after _move to a wall; keep going backwards to be safe
            return _wrap(self._heading + math.pi)
        nx, ny = sum(n[0] for n in normals), sum(n[1] for n in normals)
        centre = math.atan2(ny, nx)
        for _ in range(100):
            a = centre + float(self._rng.uniform(-self._spread, self._spread))
            if all(math.cos(a) * n[0] + math.sin(a) * n[1] >= _MIN_INWARD for n in normals):
                return _wrap(a)
        return _wrap(centre)
