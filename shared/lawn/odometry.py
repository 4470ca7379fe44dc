"""Where a robot *thinks* it is: wheel odometry that drifts, for the sim's pose publisher.

A real mower without RTK integrates its wheel encoders: each step's travel and turn come with
a small error, and the errors add up — position drifts further the longer it drives, and a
heading error bends every later step. :class:`Odometry` integrates the true steps with seeded
noise of that kind, so per-place memory can be tried against an imperfect localiser, not only
the simulator's truth.
"""

from __future__ import annotations

import math

import numpy as np

from shared.lawn.robot import Pose
from shared.lawn.settings import OdometrySettings

__all__ = ["Odometry", "OdometrySettings"]


class Odometry:
    """Dead reckoning from the true poses' increments, with noise; starts at the true start."""

    def __init__(self, start: Pose, settings: OdometrySettings) -> None:
        self.settings = settings
        self._rng = np.random.default_rng([settings.seed, 0x0D0])
        self._true = start
        self.pose = start

    def step(self, true: Pose) -> Pose:
        """Advance by the true step to ``true`` (travel and turn) as the encoders measure it."""
        dx, dy = true.x - self._true.x, true.y - self._true.y
        travel = math.hypot(dx, dy)
        turn = (true.heading - self._true.heading + math.pi) % (2 * math.pi) - math.pi
        self._true = true
        s = self.settings
        measured = travel * (1 + s.travel_noise * self._rng.standard_normal())
        heading = self.pose.heading + turn + s.heading_noise_per_m * math.sqrt(travel) * self._rng.standard_normal()
        # the step's direction in the robot's own estimate, relative to its true direction of travel
        direction = (math.atan2(dy, dx) if travel > 0 else true.heading) - true.heading + heading
        heading = (heading + math.pi) % (2 * math.pi) - math.pi
        self.pose = Pose(self.pose.x + measured * math.cos(direction), self.pose.y + measured * math.sin(direction), heading)
        return self.pose
