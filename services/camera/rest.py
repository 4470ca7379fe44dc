"""A parked camera registers less often: the visual pose's rest (issue 34, standing with the blade off).

A camera with a visual pose registers a frame every tick (10 Hz) so that no step of the drive is
lost; parked with the blade off that is most of what the pipeline spends (8.2 % of a core, the
camera 4.45 % of it, and each pose it publishes is decoded by the actuator, the density and the
recorder). Once every step has been still for ``after_s`` while the blade is off, the camera rests:
it reads and registers a frame only every ``tick_s``, and publishes its pose less often still. The first step that moves, or
any it cannot trust, wakes it, as does a blade that may be on (its state says on, or is unknown):
the blade never runs on a resting camera's pose.

While resting it publishes only every ``publish_s`` (1 s, under the live page's 1.5 s before a pose
counts as gone) of those looks: with the blade off no
decision needs a fresh pose, and the pacer takes every look's pose in process. The first step that
moves wakes it and is published at once.

Why ``tick_s`` 0.4 s is safe for the pose: a mower that sets off accelerates (≤ 1 m/s² for a
robot mower) and has driven at most ½ · 1 · 0.4² = 8 cm by the next registered frame: the
shipped view registers 9 cm in one step, not 10 (tests/test_visual_odometry.py), so the margin is
a centimetre and ``tick_s`` is bounded at 0.5 s. A step lost all the same is a step of quality
0: the pose's drift grows and the gate refuses it, as for any lost step. Meanwhile nothing mows: with the blade off no floor
frames are taken, so no decision comes and the deadman keeps it off until the camera is awake.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Rest", "RestSettings"]


class RestSettings(BaseModel):
    """When a parked camera rests, and how often it looks while resting."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    on: bool = Field(True, description="rest while parked with the blade off (false: register every tick)")
    after_s: float = Field(1.0, gt=0, le=60, allow_inf_nan=False, description="still this long with the blade off: rest")
    tick_s: float = Field(0.4, gt=0, le=0.5, allow_inf_nan=False, description="while resting, a frame registered this often "
                          "(a mower setting off at 1 m/s² drives 8 cm in 0.4 s: still registrable)")
    still_m: float = Field(0.001, ge=0, le=0.005, allow_inf_nan=False, description="a step shorter than this is still "
                           "(the registration's noise is ~0.2 mm a step)")
    still_deg: float = Field(0.2, ge=0, le=10, allow_inf_nan=False, description="and turning less than this")
    publish_s: float = Field(1.0, gt=0, le=10, allow_inf_nan=False, description="while resting, its pose published this "
                             "often (the track's heartbeat: under the live page's 1.5 s before a pose counts as gone); each "
                             "look still paces the frames, and the first step that moves, or a frame taken, is published at once")


class Rest:
    """Tick by tick: may this tick go unread? Fed each registered step and whether the blade may be on (caller's clock)."""

    def __init__(self, settings: RestSettings) -> None:
        self.settings = settings
        self.resting = False
        self._still_since: float | None = None
        self._looked_s = -math.inf
        self._published_s = -math.inf

    def publish_due(self, now_s: float, frame_due: bool) -> bool:
        """Whether the pose of the frame registered at ``now_s`` goes on the bus now (then counted as published): always
        while awake or with a frame taken (which wakes it), each ``publish_s`` while resting (nothing mows then, and each
        pose published wakes the actuator, the density, the recorder)."""
        if frame_due:
            self.wake()
        due = not self.resting or now_s - self._published_s >= 0.95 * self.settings.publish_s
        if due:
            self._published_s = now_s
        return due

    def skip(self, now_s: float, blade_may_be_on: bool) -> bool:
        """Whether this tick may go unread: resting, the blade off, and the last look less than ``tick_s`` ago."""
        if blade_may_be_on:
            self.wake()
            return False
        return self.resting and now_s - self._looked_s < 0.95 * self.settings.tick_s  # a tick's jitter: not one late

    def step(self, moved: tuple[float, float, float] | None, quality: float, now_s: float, blade_may_be_on: bool) -> None:
        """A frame registered at ``now_s``: its step (forward m, right m, turn rad; None: the first) and quality."""
        s = self.settings
        self._looked_s = now_s
        still = moved is not None and quality > 0 and math.hypot(moved[0], moved[1]) < s.still_m \
            and abs(math.degrees(moved[2])) < s.still_deg
        if not still or blade_may_be_on or not s.on:
            self.wake()
            return
        if self._still_since is None:
            self._still_since = now_s
        self.resting = now_s - self._still_since >= s.after_s

    def wake(self) -> None:
        self.resting = False
        self._still_since = None
