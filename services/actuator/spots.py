"""The actuator's spot guard: the blade lifts only over a view's spare spots (issue 21, ARCHITECTURE §4b).

Every §6 rule still decides whether the blade may run at all (a fresh decision, the mow stage,
healthy services); this decides where. A decision that carries its rarity map's spots hands them
to the planner (``shared.spots``) instead of holding the blade off for the whole frame:

* with a fresh pose (``pose_max_age_s``) the spots are placed in the lawn frame and the blade is
  off exactly while the disc, grown by the planner's margin, overlaps one;
* without a pose (none, or stale) each spot is a time window from its distance ahead;
* a decision without spots (the frame's own) keeps the frame's spare hold, and lawn spots the
  planner can no longer place (the pose went stale) hold the blade off for ``safety.spare_hold_s``
  after they came, as a frame-level spare would.

The guard also keeps what the disc cut (its own pose and blade), so a spot on ground already cut
this session is dropped: freshly cut grass looks rare to a memory of the patrol's uncut lawn.
"""

from __future__ import annotations

import time

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.codec import DecodeError
from shared.ground import LawnAxes, to_lawn
from shared.inbox import Inbox, put_then_wake
from shared.messages import Decision, Pose
from shared.runtime import Runtime
from shared.spots import PlannerSettings, SpotPlanner

NS = 1_000_000_000


class SpotSettings(BaseModel):
    """The actuator's ``spots`` block: lift the blade only over spare spots (needs the density's rarity map)."""

    model_config = ConfigDict(extra="forbid")
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    pose_max_age_s: float = Field(default=0.3, gt=0, le=5, description="an older pose cannot place the blade: no-pose time windows")
    blade_offset_m: tuple[float, float] = Field(
        default=(0.0, 0.0), description="the blade centre relative to the pose: forward, right (metres)",
    )
    lawn_axes: LawnAxes = Field(default="y-down", description="the pose's lawn frame: y down (the sim's) or y up")
    heading_lead: bool = Field(
        default=True, description="the disc moves where the robot heads: the planner's lead is laid ahead of it only, the slack "
        "all round (false for a robot that mows in reverse; an offset blade always takes the margin all round)",
    )


class SpotGuard:
    """Poses and rarity maps in, spots in the planner, and the word on whether the disc may run here and now."""

    def __init__(self, rt: Runtime, settings: SpotSettings, spare_hold_s: float, loop: Inbox) -> None:
        self.settings = settings
        self.planner = SpotPlanner(settings.planner)
        self._hold_ns = round(spare_hold_s * NS)
        self.pose: Pose | None = None
        self._pose_rx_ns: int | None = None
        self._lawn_spots_ns: int | None = None  # when lawn-frame spots last came
        self.answered_pose = True  # whether the latest pose has been answered with a BladeState
        self.poses = Inbox(64, "drop-oldest", rt.counters)
        rt.own(rt.session.declare_subscriber(rt.keys.pose, rt.sample_handler(rt.keys.pose, put_then_wake(self.poses, loop))))

    def take(self, rt: Runtime, robot_id: str, blade_on: bool) -> None:
        """Take in the poses that came; the disc cut between them if the blade was on."""
        for item in self.poses.get_batch(64, timeout=0):
            try:
                pose = rt.decode(item, Pose)
            except DecodeError:
                continue
            if pose is None or pose.robot_id != robot_id:
                continue
            if blade_on and self.pose is not None and self._fresh(item.recv_mono_ns):
                self.planner.cut(self._blade_at(self.pose), self._blade_at(pose))
            self.pose, self._pose_rx_ns = pose, item.recv_mono_ns
            self.answered_pose = False

    def spotted(self, decision: Decision) -> bool:
        """Whether the decision's spots are now in the planner; False (a frame-level decision): the frame's own hold applies."""
        if decision.spots is None:
            return False
        t = decision.frame.capture_mono_ns / NS
        if decision.lawn_spots is not None:
            self.planner.add_lawn(decision.lawn_spots, t)
            self._lawn_spots_ns = time.monotonic_ns()
        elif len(decision.spots):
            self.planner.add_ahead(decision.spots, t)
        return True

    def allows(self, now_ns: int) -> bool:
        """Whether the disc may run now, as far as the spots go (the blade rule still has the first word)."""
        now = now_ns / NS
        if not self.planner.clear_ahead(now):
            return False
        if self.pose is not None and self._fresh(now_ns):
            x, y = self._blade_at(self.pose)
            ahead = self.settings.heading_lead and self.settings.blade_offset_m == (0.0, 0.0)
            return self.planner.clear_at(x, y, now, self.pose.heading if ahead else None)
        # no pose to place the disc: lawn spots that came lately hold the blade off as a frame's spare would
        return self._lawn_spots_ns is None or now_ns - self._lawn_spots_ns >= self._hold_ns

    def next_change_ns(self, now_ns: int) -> int | None:
        """When :meth:`allows` may change with no input (a time window, a pose going stale, the hold ending)."""
        limits = []
        start = self.planner.next_window_s(now_ns / NS)
        if start is not None:
            limits.append(round(start * NS))
        if self._pose_rx_ns is not None:
            limits.append(self._pose_rx_ns + round(self.settings.pose_max_age_s * NS) + 1)
        if self._lawn_spots_ns is not None:
            limits.append(self._lawn_spots_ns + self._hold_ns)
        return min((t for t in limits if t > now_ns), default=None)

    def _fresh(self, now_ns: int) -> bool:
        return self._pose_rx_ns is not None and now_ns - self._pose_rx_ns <= self.settings.pose_max_age_s * NS

    def _blade_at(self, pose: Pose) -> tuple[float, float]:
        offset = self.settings.blade_offset_m
        if offset == (0.0, 0.0):
            return pose.x, pose.y
        x, y = to_lawn(np.array(offset, np.float64), (pose.x, pose.y, pose.heading), self.settings.lawn_axes)
        return float(x), float(y)
