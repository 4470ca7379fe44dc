"""A driving camera registers by the way, not every tick: the visual pose's stride (issue 34, CPU per metre).

A camera with a visual pose registers a frame every tick (10 Hz) so that consecutive views overlap
enough to register: at 0.6 m/s a step of 6 cm. At 0.3 m/s, 3 cm a tick, half of those looks
are more than the registration needs, and each costs a look (a render or a capture), a
registration and a pose that the actuator, the density, the recorder and the router each take in
— together most of what the spots' path costs over per-frame decisions (docs/bench-pipeline.md).

So a tick goes unread when the step to the next tick — at the last trusted step's speed, a tick
late, and had the mower sped up at ``accel_mps2`` (1 m/s²) all the while — stays within ``share``
of the registered ground's depth (half: 9 cm of the shipped view's 18 cm registers in one step,
10 cm does not, tests/test_visual_odometry.py), it turns less than ``turn_deg``, the pose is no
older than ``max_s`` by then, and the last step was no faster than the one before it (a mower
speeding up harder is looked at every tick until its speed holds). At 0.3 m/s: 6.3 + 2.2 cm
≤ 9 cm, a tick in two; from ~0.32 m/s every tick. Any tick that takes
a frame is read (a frame goes out with a pose of its own capture). A step it cannot trust, none
yet, or one longer than ``max_s`` (a resting camera's look) makes every tick a look until two
short steps are trusted again. A faster mower is looked at every tick, as before.

The actuator takes a pose up to ``spots.pose_max_age_s`` (0.3 s) old, and lays the way the disc
may have driven since it over the spots (docs/spots.md); ``max_s`` 0.2 s keeps every pose within
that. Unlike every tick's, a pose lost on the bus then leaves a gap past it: the blade stops
until the next (the ground rule fails closed; docs/safety.md).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Stride", "StrideSettings"]

_LATE = 1.1  # a tick may come this much late: the step is sized for it
_JITTER = 0.5  # this tick may have come late by up to half a tick (a busy board): the next one is still due on time
_FASTER, _NOISE_MPS = 1.05, 0.02  # a step faster than the one before by more than this is speeding up (the registration's
                                  # noise is ~0.2 mm a step, 0.002 m/s); a mower setting off at 1 m/s² gains 0.1 m/s a tick


class StrideSettings(BaseModel):
    """When a driving camera may leave a tick unread."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    on: bool = Field(True, description="leave ticks unread while the step to the next stays registrable (false: every tick)")
    share: float = Field(0.5, gt=0, le=0.5, allow_inf_nan=False, description="the longest step left to the next tick, as a "
                         "share of the registered ground's depth (half: 9 cm of the shipped view's 18, the most it registers)")
    accel_mps2: float = Field(1.0, ge=0, le=5, allow_inf_nan=False, description="the mower may speed up this much meanwhile "
                              "(a robot mower's 1 m/s² at most, as services/camera/rest.py)")
    turn_deg: float = Field(5.0, ge=0, le=15, allow_inf_nan=False, description="and turning at most this much")
    max_s: float = Field(0.2, gt=0, le=0.25, allow_inf_nan=False, description="no pose older than this by the next tick (and "
                         "half a tick's jitter): within the actuator's spots.pose_max_age_s (0.3 s)")


class Stride:
    """Tick by tick: may this tick go unread while driving? Fed each registered step (caller's clock, seconds).

    Args:
        settings: the stride's.
        tick_s: the camera's tick (1 / fps).
    """

    def __init__(self, settings: StrideSettings, tick_s: float) -> None:
        self.settings = settings
        self.tick_s = tick_s
        self._looked_s: float | None = None
        self._rates: tuple[float, float] | None = None  # the last trusted step's speed (m/s) and turn rate (rad/s)
        self._speed_before: float | None = None  # the trusted step's before it (m/s)

    def skip(self, now_s: float, depth_m: float | None) -> bool:
        """Whether the tick at ``now_s`` may go unread, the registered ground being ``depth_m`` deep (None: unknown, read)."""
        s = self.settings
        if not s.on or depth_m is None or self._rates is None or self._looked_s is None or self._speed_before is None:
            return False
        if now_s + self.tick_s - self._looked_s > s.max_s + _JITTER * self.tick_s:  # the next tick would be past max_s
            return False
        speed, turn = self._rates
        if speed > _FASTER * self._speed_before + _NOISE_MPS:  # speeding up: the next step would outgrow the last speed's
            return False
        span = now_s + _LATE * self.tick_s - self._looked_s  # the step the next tick would register, were it late
        way = speed * span + 0.5 * s.accel_mps2 * span**2  # had the mower sped up all the while
        return way <= s.share * depth_m and math.degrees(turn * span) <= s.turn_deg

    def step(self, moved: tuple[float, float, float] | None, quality: float, now_s: float) -> None:
        """A frame registered at ``now_s``: its step (forward m, right m, turn rad; None: the first) and quality."""
        last, self._looked_s = self._looked_s, now_s
        dt = now_s - last if last is not None else 0.0
        if moved is None or not quality > 0 or not dt > 0 or dt > self.settings.max_s + _JITTER * self.tick_s:  # NaN: untrusted
            self.wake()  # every tick until two short steps are trusted again (a rest's 0.4 s look is no speed to go by)
            return
        self._speed_before = None if self._rates is None else self._rates[0]
        self._rates = math.hypot(moved[0], moved[1]) / dt, abs(moved[2]) / dt

    def wake(self) -> None:
        """Read the next ticks (a frame the odometry could not take): until two steps are trusted again."""
        self._rates = self._speed_before = None
