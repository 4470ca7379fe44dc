"""Joining frames to the robot's poses by capture time.

Poses (``localisation/pose``) and frames travel separately and at their own rates; a frame's
place is the pose at its ``capture_mono_ns``, interpolated between the two poses around it, or the
nearest one within ``max_gap``. A frame with no pose close enough in time is decided without a
place, and the join says why: ``missing`` (no pose near it) or ``late`` (poses stopped arriving
before the frame was taken, e.g. the localiser hangs).

Before a pose is joined or places a spot it passes :class:`PoseGate` (ARCHITECTURE §4c): a pose
is a stranger's until it is finite, on the lawn, no faster than the robot drives or turns from the
last trusted one, and of the one source the consumer uses; a pose that says how sure it is (a
visual pose, issue 32) must also be sure enough: its quality at least ``min_quality``, and the
drift it gathered over the last ``placement_m`` driven — the way a spot travels from the
camera's view to the disc — within ``max_placement_sd_m``. Pure: no bus, no clock.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.messages import Pose, PoseSource

__all__ = ["JoinResult", "PoseChecks", "PoseGate", "PoseTrack", "PoseVerdict", "TimedPose"]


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


# -- checking poses before use (ARCHITECTURE §4c) -------------------------------------------

#: a pose refused for one of these makes every pose doubtful for ``PoseChecks.doubt_s``; a pose of
#: another source is only ignored (a known second localiser on the key, not a stranger's jump).
DOUBTING = frozenset({"pose_jump", "pose_bounds", "pose_stamp", "pose_order", "pose_invalid"})


class PoseChecks(BaseModel):
    """What a pose must be before anything places a spot or a blade with it.

    A pose from the home WiFi (an anonymous MQTT broker, through the bridge) is a stranger's: it
    may be NaN, a kilometre off, two localisers may share the key. A refused pose is a stale pose:
    the spot guard falls back to its time hold, the density decides the frame without a place.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_speed_mps: float | None = Field(
        1.0, gt=0, le=50, allow_inf_nan=False,
        description="a pose further from the last trusted one than this speed (plus slack_m) allows is a jump; "
        "above every mower's speed (0.3-0.6 m/s); None: unchecked (a lock-step simulation's poses come faster than real time)",
    )
    max_turn_deg_s: float | None = Field(
        360.0, gt=0, le=36000, allow_inf_nan=False,
        description="likewise for the heading (the sim turns on the spot at 120 deg/s); None: unchecked",
    )
    slack_m: float = Field(0.05, ge=0, le=10, allow_inf_nan=False, description="position noise allowed between two poses (a GNSS fix's jitter)")
    slack_deg: float = Field(10.0, ge=0, le=180, allow_inf_nan=False, description="heading noise allowed between two poses")
    source: PoseSource | None = Field(
        None, description="the one source used (truth, odometry, localisation, recording, visual); None: the first heard, "
        "poses of any other are refused and counted (pose_source): name it wherever two publishers may share the key",
    )
    bounds_m: tuple[float, float, float, float] | None = Field(
        None, description="the lawn's extent (x_min, y_min, x_max, y_max) in the pose's frame; a pose further than "
        "margin_m outside it is refused; None: only the message's ±100 km",
    )
    margin_m: float = Field(1.0, ge=0, le=100, allow_inf_nan=False, description="slack around bounds_m")
    max_future_s: float = Field(0.05, ge=0, le=5, allow_inf_nan=False,
                                description="a pose stamped this much after it was received is not this board's clock")
    relocate_after: int = Field(3, ge=1, le=100, description="this many consistent poses after a jump are a relocalisation: the track starts there")
    doubt_s: float = Field(
        1.0, ge=0, le=60, allow_inf_nan=False,
        description="after a refused pose (a jump, off the lawn, a bad stamp) no pose is used for this long: "
        "a stream that keeps jumping is never trusted",
    )
    min_quality: float = Field(
        0.5, ge=0, le=1, allow_inf_nan=False,
        description="a pose whose quality (its localiser's trust in its latest step, 0-1) is below this is not used "
        "(pose_quality); a pose without one is not judged so",
    )
    placement_m: float = Field(
        0.4, gt=0, le=5, allow_inf_nan=False,
        description="the way a spot travels from the camera's view to the disc (the sim's view reaches 0.39 m ahead): "
        "the stretch over which a pose's drift is judged",
    )
    max_placement_sd_m: float = Field(
        0.01, gt=0, le=10, allow_inf_nan=False,
        description="a pose that may have drifted more than this (position sd) over the last placement_m driven is not used "
        "(pose_covariance): 1 cm sd is the issue's 2 cm placement at p95 (2.45 sd in the plane); a pose that does not "
        "say its drift is not judged so",
    )

    @model_validator(mode="after")
    def _bounds_ordered(self) -> PoseChecks:
        b = self.bounds_m
        if b is not None and (not all(math.isfinite(v) for v in b) or b[0] >= b[2] or b[1] >= b[3]):
            raise ValueError(f"bounds_m must be finite (x_min, y_min, x_max, y_max) with min < max, got {b}")
        return self


@dataclass(frozen=True, slots=True)
class PoseVerdict:
    """Whether a pose may be used now; ``refused`` names its counter when it was refused."""

    use: bool
    refused: str | None = None
    why: str = ""

    @property
    def ignored(self) -> bool:
        """A pose of another source: it says nothing of this consumer's own, which stays as it was (not stale)."""
        return self.refused == "pose_source"


class PoseGate:
    """Judges each pose against the last trusted one; one per consumer of ``localisation/pose``.

    Pure: the caller passes each pose with its receive time (CLOCK_MONOTONIC ns) and counts what
    is refused. The state is three poses at most, whatever comes in.
    """

    def __init__(self, checks: PoseChecks | None = None) -> None:
        self.checks = checks or PoseChecks()
        self.source: str | None = self.checks.source
        self._anchor: TimedPose | None = None  # the last trusted pose
        self._chain: TimedPose | None = None  # the last of the poses refused since, if they agree with each other
        self._chained = 0
        self._doubt_until_ns: int | None = None
        self.relocations = 0

    def judge(self, pose: TimedPose, source: str, rx_ns: int, quality: float | None = None,
              drift: tuple[float, float] | None = None) -> PoseVerdict:
        """The verdict on ``pose`` (from ``source``, with its ``quality`` and ``drift`` (sd, over way; m) if it says), received at ``rx_ns``."""
        c = self.checks
        if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.heading)):
            return self._refuse("pose_invalid", "not finite", rx_ns)
        if self.source is None:
            self.source = source
        if source != self.source:
            return PoseVerdict(False, "pose_source", f"from {source!r}, while this consumer uses {self.source!r} (one source per key)")
        unsure = self._unsure(quality, drift)
        if unsure is not None:
            return unsure
        if c.bounds_m is not None:
            x0, y0, x1, y1 = c.bounds_m
            m = c.margin_m
            if not (x0 - m <= pose.x <= x1 + m and y0 - m <= pose.y <= y1 + m):
                return self._refuse("pose_bounds", f"({pose.x:.2f}, {pose.y:.2f}) m lies outside the lawn {c.bounds_m}", rx_ns)
        if pose.mono_ns - rx_ns > c.max_future_s * 1e9:
            return self._refuse("pose_stamp", f"stamped {(pose.mono_ns - rx_ns) / 1e9:.3f} s after it arrived", rx_ns)
        anchor = self._anchor
        if anchor is not None and pose.mono_ns <= anchor.mono_ns:
            return self._refuse("pose_order", "not newer than the last trusted pose", rx_ns)
        if anchor is None or self._consistent(anchor, pose):
            self._anchor, self._chain, self._chained = pose, None, 0
            return self._verdict(rx_ns)
        # a jump: refused, unless the poses since the last trusted one agree with each other for long enough
        if self._chain is not None and pose.mono_ns > self._chain.mono_ns and self._consistent(self._chain, pose):
            self._chained += 1
        else:
            self._chained = 1
        self._chain = pose
        why = f"{math.hypot(pose.x - anchor.x, pose.y - anchor.y):.2f} m from the last trusted pose in {(pose.mono_ns - anchor.mono_ns) / 1e9:.3f} s"
        if self._chained >= c.relocate_after:
            self._anchor, self._chain, self._chained = pose, None, 0
            self.relocations += 1
        return self._refuse("pose_jump", why, rx_ns)

    def judge_pose(self, pose: Pose, rx_ns: int) -> PoseVerdict:
        """:meth:`judge` for a ``biomow.Pose`` message."""
        drift = None if pose.drift_sd_m is None or pose.drift_way_m is None else (pose.drift_sd_m, pose.drift_way_m)
        return self.judge(TimedPose(pose.mono_ns, pose.x, pose.y, pose.heading), pose.source, rx_ns, pose.quality, drift)

    def check(self, pose: Pose, rx_ns: int, reject: Callable[[str, str], object]) -> bool:
        """Whether ``pose`` may be used now; a refusal goes to ``reject(counter, why)`` (a service's ``rt.reject``)."""
        verdict = self.judge_pose(pose, rx_ns)
        if verdict.refused is not None:
            reject(verdict.refused, f"pose {pose.seq} refused: {verdict.why}")
        return verdict.use

    def trusted(self, rx_ns: int) -> bool:
        """Whether poses are trusted at ``rx_ns`` (no refusal within ``doubt_s``)."""
        return self._doubt_until_ns is None or rx_ns >= self._doubt_until_ns

    def _unsure(self, quality: float | None, drift: tuple[float, float] | None) -> PoseVerdict | None:
        """Refused as not sure enough (the pose's own word on itself: no doubt cast on the next), or None."""
        c = self.checks
        if quality is not None and quality < c.min_quality:
            return PoseVerdict(False, "pose_quality", f"quality {quality:.2f} below min_quality {c.min_quality:g}")
        if drift is not None:
            sd, way = drift  # at placement_m of way as a random walk's (from a tenth of it: the drive's start is no standstill)
            sd *= math.sqrt(c.placement_m / max(way, c.placement_m / 10))
            if sd > c.max_placement_sd_m:
                return PoseVerdict(False, "pose_covariance", f"may have drifted {sd * 100:.1f} cm (sd) over the last {c.placement_m:g} m, "
                                   f"more than max_placement_sd_m {c.max_placement_sd_m * 100:g} cm")
        return None

    def _verdict(self, rx_ns: int) -> PoseVerdict:
        if self.trusted(rx_ns):
            return PoseVerdict(True)
        return PoseVerdict(False, None, "in doubt after a refused pose")

    def _refuse(self, counter: str, why: str, rx_ns: int) -> PoseVerdict:
        if counter in DOUBTING:
            self._doubt_until_ns = rx_ns + round(self.checks.doubt_s * 1e9)
        return PoseVerdict(False, counter, why)

    def _consistent(self, a: TimedPose, b: TimedPose) -> bool:
        c = self.checks
        dt = (b.mono_ns - a.mono_ns) / 1e9
        if c.max_speed_mps is not None and math.hypot(b.x - a.x, b.y - a.y) > c.max_speed_mps * dt + c.slack_m:
            return False
        if c.max_turn_deg_s is not None:
            turn = abs((b.heading - a.heading + math.pi) % (2 * math.pi) - math.pi)
            if math.degrees(turn) > c.max_turn_deg_s * dt + c.slack_deg:
                return False
        return True

