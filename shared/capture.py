"""When the camera takes a frame: by distance driven, with a floor rate while the blade may be on (issue 22).

A clock-driven camera at 10 fps on a mower driving 0.3 m/s looks at every spot about six times
and spends the same CPU standing still; the budget a battery and a shared board feel is CPU per
metre. :class:`TravelRule` takes a frame when the views would stop overlapping by the share the
settings ask for, and otherwise only as often as the actuator's deadman needs:

- **travel**: the blade centre has moved ``step_m`` from where the last frame was taken
  (straight-line distance, so a localiser's jitter on a standing mower never adds up to a
  frame); ``step_m = view depth × (1 − overlap)`` (:func:`travel_step_m`);
- **turn**: the robot drives again in a heading ``turn_rad`` or more away from the last
  frame's, after turning on the spot: the ground ahead is new, so one frame at once;
- **floor**: no frame for ``floor_s`` while the blade may be on, so a fresh decision always
  reaches the actuator before its deadman or maximum age runs out (:func:`floor_problem`); while
  the actuator judges by ground (issue 34, ``shared.ground_cover``) the caller passes the longer
  floor that its ground deadman allows.

A standing or turning-on-the-spot mower therefore sends only the floor, and with the blade off
nothing. The caller polls at the camera's ceiling rate and takes at most one frame a poll, so
the realised spacing is ``step_m`` rounded up to whole polls: below ``step_m + speed / fps``,
which stays within the view depth (no gap) for any overlap ≥ 0.5 while ``speed ≤ depth × fps``.
The rule is pure (poses and times in, a reason out); the camera service and the no-ground-missed
test (tests/test_capture_by_travel.py) use the same class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["CaptureReason", "TravelRule", "floor_problem", "travel_step_m"]

#: why a frame was taken: by distance, after a turn, by the floor rate, or by the clock (no pose).
CaptureReason = Literal["travel", "turn", "floor", "clock"]

#: share of ``step_m`` the robot must have moved before a heading change counts as a turn frame:
#: more than a standing localiser's jitter, less than one poll's travel at a mower's speed.
RESUME_SHARE = 0.25


def travel_step_m(view_depth_m: float, overlap: float) -> float:
    """Travel between frames so consecutive views overlap by ``overlap`` of their depth (metres).

    The view is ``view_depth_m`` deep along the heading; a frame every ``depth × (1 − overlap)``
    means each spot is seen ``1 / (1 − overlap)`` times (0.5 → twice; 0.18 m → 0.09 m).
    """
    if not (view_depth_m > 0 and 0 <= overlap < 1):
        msg = f"need view depth > 0 and 0 <= overlap < 1, got depth {view_depth_m} m, overlap {overlap}"
        raise ValueError(msg)
    return view_depth_m * (1.0 - overlap)


def floor_problem(floor_hz: float, deadman_s: float, max_age_s: float) -> str | None:
    """Why a camera floor rate cannot keep an actuator's decisions fresh; None if it can.

    A decision is refused once its frame is ``max_age_s`` old, and the blade goes off after
    ``deadman_s`` without one. With a frame at least every ``1 / floor_hz`` seconds, the newest
    decision's frame is at most ``1 / floor_hz`` plus the pipeline's latency old. The rule keeps
    half of the tighter limit for the latency and the scheduling jitter of a shared board:
    ``1 / floor_hz ≤ min(deadman_s, max_age_s) / 2`` (0.5 s → a floor of at least 4 Hz).
    """
    limit = min(deadman_s, max_age_s)
    if floor_hz <= 0 or 1.0 / floor_hz > limit / 2:
        return (f"floor_hz = {floor_hz:g} leaves up to {math.inf if floor_hz <= 0 else 1 / floor_hz:.2f} s between frames "
                f"while the blade may be on, more than half the actuator's min(deadman_s, max_age_s) = {limit:g} s: "
                f"the blade would drop between frames; set floor_hz >= {2 / limit:g}")
    return None


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class TravelRule:
    """Decides, poll by poll, whether a frame is due, and keeps the figures the camera reports.

    Args:
        step_m: blade-centre travel between frames (metres), e.g. :func:`travel_step_m`.
        floor_s: longest time between frames while the blade may be on (seconds).
        turn_rad: heading change since the last frame that makes a turn frame once driving resumes.
    """

    step_m: float
    floor_s: float
    turn_rad: float = math.radians(5.0)
    travelled_m: float = 0.0  # path length of the polled poses (the camera's odometer)
    _frame_pose: tuple[float, float, float] | None = None
    _frame_t: float | None = None
    _last_pose: tuple[float, float, float] | None = None

    def due(self, pose: tuple[float, float, float] | None, now_s: float, blade_may_be_on: bool,
            floor_s: float | None = None) -> CaptureReason | None:
        """Whether to take a frame now, and why.

        Args:
            pose: (x, y, heading) of the blade centre, metres and radians; None: no pose (the clock decides).
            now_s: the caller's monotonic clock, seconds.
            blade_may_be_on: the blade is on, or its state is unknown (the floor applies).
            floor_s: the floor for this poll (the ground rule's); None: :attr:`floor_s`.
        Returns:
            The reason a frame is due, or None.
        """
        if pose is None:
            return "clock"
        self.observe(pose)
        if self._frame_pose is None or self._frame_t is None:
            return "travel"  # the first view, before the blade moves
        moved = math.hypot(pose[0] - self._frame_pose[0], pose[1] - self._frame_pose[1])
        if moved >= self.step_m:
            return "travel"
        if moved >= RESUME_SHARE * self.step_m and abs(_wrap(pose[2] - self._frame_pose[2])) >= self.turn_rad:
            return "turn"
        if blade_may_be_on and now_s - self._frame_t >= (self.floor_s if floor_s is None else floor_s):
            return "floor"
        return None

    def observe(self, pose: tuple[float, float, float]) -> None:
        """Add the way to ``pose`` to :attr:`travelled_m` (also when frames go by the clock, for per-metre figures)."""
        if self._last_pose is not None:
            self.travelled_m += math.hypot(pose[0] - self._last_pose[0], pose[1] - self._last_pose[1])
        self._last_pose = pose

    def took(self, reason: CaptureReason, pose: tuple[float, float, float] | None, now_s: float) -> None:
        """A frame was taken at ``pose`` and ``now_s`` for ``reason`` (distance and the floor start again)."""
        if pose is not None:
            self._frame_pose, self._frame_t = pose, now_s
        else:  # a clock frame: distance and floor start afresh with the next pose
            self._frame_pose = self._frame_t = None
