"""Joining frames to the robot's poses by capture time.

Poses (``localisation/pose``) and frames travel separately and at their own rates; a frame's
place is the pose at its ``capture_mono_ns``, interpolated between the two poses around it, or the
nearest one within ``max_gap``. A frame with no pose close enough in time is decided without a
place, and the join says why: ``missing`` (no pose near it) or ``late`` (poses stopped arriving
before the frame was taken, e.g. the localiser hangs). Pure: no bus, no clock.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["JoinResult", "PoseTrack", "TimedPose"]


@dataclass(frozen=True, slots=True)
class TimedPose:
    """A pose on the board's monotonic clock (ns)."""

    mono_ns: int
    x: float
    y: float
    heading: float


@dataclass(frozen=True, slots=True)
class JoinResult:
    """The pose for a frame, or why there is none."""

    pose: TimedPose | None
    why: Literal["joined", "missing", "late"]


def _lerp_angle(a: float, b: float, w: float) -> float:
    d = (b - a + math.pi) % (2 * math.pi) - math.pi
    return a + w * d


class PoseTrack:
    """The last ``size`` poses in time order; :meth:`at` finds the one for a capture time.

    Poses arriving out of order are inserted in place; a pose at a time already held replaces it.
    """

    def __init__(self, size: int = 512) -> None:
        self._size = size
        self._times: list[int] = []  # ascending; bisected in place, no copy per lookup
        self._poses: list[TimedPose] = []

    def __len__(self) -> int:
        return len(self._poses)

    def add(self, pose: TimedPose) -> None:
        """Keep ``pose``; the oldest falls out once ``size`` are held."""
        i = bisect.bisect_left(self._times, pose.mono_ns)
        if i < len(self._times) and self._times[i] == pose.mono_ns:
            self._poses[i] = pose
            return
        if len(self._times) == self._size and i == 0:
            return  # older than everything held in a full track: of no use
        self._times.insert(i, pose.mono_ns)
        self._poses.insert(i, pose)
        if len(self._times) > self._size:
            del self._times[0], self._poses[0]

    def at(self, mono_ns: int, max_gap_ns: int) -> JoinResult:
        """The pose at ``mono_ns``: interpolated between neighbours both within ``max_gap_ns``, else the nearest within it."""
        times = self._times
        if not times:
            return JoinResult(None, "missing")
        i = bisect.bisect_left(times, mono_ns)
        if i == len(times):
            last = self._poses[-1]
            if mono_ns - last.mono_ns <= max_gap_ns:
                return JoinResult(last, "joined")
            return JoinResult(None, "late")
        after = self._poses[i]
        if after.mono_ns == mono_ns:
            return JoinResult(after, "joined")
        before = self._poses[i - 1] if i > 0 else None
        near_after = after.mono_ns - mono_ns <= max_gap_ns
        near_before = before is not None and mono_ns - before.mono_ns <= max_gap_ns
        if near_after and near_before:
            assert before is not None
            w = (mono_ns - before.mono_ns) / (after.mono_ns - before.mono_ns)
            return JoinResult(
                TimedPose(
                    mono_ns, before.x + w * (after.x - before.x), before.y + w * (after.y - before.y),
                    _lerp_angle(before.heading, after.heading, w),
                ),
                "joined",
            )
        if near_before:
            assert before is not None
            return JoinResult(before, "joined")
        if near_after:
            return JoinResult(after, "joined")
        return JoinResult(None, "missing")
