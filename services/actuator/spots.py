"""The actuator's spot guard: the blade lifts only over a view's spare spots (issue 21, ARCHITECTURE §4b).

Every §6 rule still decides whether the blade may run at all (a fresh decision, the mow stage,
healthy services); this decides where. A decision that carries its rarity map's spots hands them
to the planner (``shared.spots``) instead of holding the blade off for the whole frame:

* with a fresh pose (``pose_max_age_s``) the spots are placed in the lawn frame and the blade is
  off exactly while the disc, grown by the planner's margin, overlaps one;
* without a pose (none, or stale) each spot is a time window from its distance ahead;
* a decision without spots (the frame's own) keeps the frame's spare hold;
* lawn spots that come while the guard has no trusted pose are a frame-level spare (the frame's
  hold) and their robot-relative time windows; lawn spots already in the planner when the pose
  goes stale keep their time windows too: a stale pose never gives less protection than a
  frame-level spare.

Nothing from the bus is trusted as it comes: a pose passes :class:`shared.pose.PoseGate` (finite,
on the lawn, no faster than the robot drives or turns, one source) or counts as none; a decision's
spots must be finite, of radius within (0, ``max_spot_radius_m``], at most
``max_spots_per_decision`` of them, or the decision is refused (counted ``rejected_spots``) and the
blade is off as for a malformed one.

With ``ground`` set (issue 34) the guard also keeps the ground the views of fresh mow decisions
covered (:class:`shared.ground_cover.GroundCover`, from each decision's ``view``): while the pose is
trusted and the latest decision's view was placed, the ground rule is in force (:meth:`on_ground`)
and the blade may run only while the disc's footprint lies on that ground; the blade rule then
takes the ground's deadman. A refused pose, a frame-level decision (no spots) or a decision without
a view ends it until the next placed view: the rule's own 0.5 s limits apply again.

The guard also keeps what the disc cut (its own pose and blade), so a spot on ground already cut
this session is dropped: freshly cut grass looks rare to a memory of the patrol's uncut lawn.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from itertools import islice
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.blade_rule import OFF_THE_COVER, BladeRule, BladeVerdict
from shared.codec import DecodeError
from shared.config import FALSE_IS_NONE
from shared.ground import LawnAxes, to_lawn
from shared.ground_cover import GroundCover, GroundSettings, Reach
from shared.inbox import Inbox, put_then_wake
from shared.messages import Decision, Pose
from shared.pose import PoseChecks, PoseGate, PoseVerdict
from shared.runtime import Runtime
from shared.spots import PlannerSettings, SpotPlanner

NS = 1_000_000_000
#: the way over which the robot's speed is checked against the planner's margins (a pose's jitter averages out)
SPEED_WINDOW_NS = NS // 2
SLOW_POSES = 8  # gaps between trusted poses over which a pose stream is judged too slow for pose_max_age_s
SLOW_MOVED_M = 0.05  # over those, a robot that moved less stood (a resting camera publishes every second)
#: the verdict while the disc would run over a spare spot (spots on).
OVER_A_SPOT = BladeVerdict(False, "spot")


def judge(rule: BladeRule, spots: SpotGuard | None, now_ns: int) -> tuple[BladeVerdict, bool]:
    """The blade rule's verdict with the spots' and the ground's word (before the relay hold), and whether ground judged it.

    The rule speaks first, so a fault is always named; with the ground rule in force it takes
    the ground's deadman, and the disc off covered ground is OFF ``ground``; over a spot, ``spot``.
    """
    on_ground = spots.on_ground(now_ns) if spots is not None else None  # None: the ground rule is not in force
    verdict = rule.verdict(now_ns, on_ground=on_ground is not None)
    if verdict.on and on_ground is False:
        verdict = OFF_THE_COVER
    if verdict.on and spots is not None and not spots.allows(now_ns):
        verdict = OVER_A_SPOT
    return verdict, on_ground is not None


class SpotSettings(BaseModel):
    """The actuator's ``spots`` block: lift the blade only over spare spots (needs the density's rarity map)."""

    model_config = ConfigDict(extra="forbid")
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    pose_max_age_s: float = Field(default=0.3, gt=0, le=5, description="an older pose cannot place the blade: no-pose time windows")
    blade_offset_m: tuple[float, float] = Field(
        default=(0.0, 0.0), description="the blade centre relative to the pose: forward, right (metres)",
    )
    lawn_axes: LawnAxes = Field(default="y-down", description="the pose's lawn frame: y down (the sim's) or y up")
    max_spots_per_decision: int = Field(
        256, ge=1, le=100_000,
        description="a decision with more spots is refused (blade off): a 14 x 14 rarity map spares at most 196 cells",
    )
    max_spot_radius_m: float = Field(
        0.5, gt=0, le=10, allow_inf_nan=False,
        description="a spot wider than this is refused with its decision (a cell's spot is a few cm; a 1e30 m one would hold the blade off for good)",
    )
    pose: PoseChecks = Field(default_factory=PoseChecks, description="what a pose must be before it places the disc")
    answer_poses: bool = Field(
        default=False,
        description="answer every pose with a BladeState: a lock-step simulation waits on each answer before it drives on "
        "(biomow demo sets it); off: a BladeState on every change and at state_hz, not 10 a second beside the poses",
    )
    ground: Annotated[GroundSettings | None, FALSE_IS_NONE] = Field(
        default=None,
        description="with a trusted pose and views on the lawn, the blade runs only on ground fresh mow decisions' views "
        "covered, under a longer deadman (docs/safety.md, issue 34); the camera's ground_floor_hz may then replace "
        "its floor_hz; None (false in a file): the rule's 0.5 s limits always",
    )

class SpotGuard:
    """Poses and rarity maps in, spots in the planner, and the word on whether the disc may run here and now.

    Pure, with the caller's clock (CLOCK_MONOTONIC ns): the service decodes, counts and feeds it
    (:class:`PoseFeed`), the property tests drive it directly.
    """

    def __init__(self, settings: SpotSettings) -> None:
        self.settings = settings
        self.planner = SpotPlanner(settings.planner)
        self.gate = PoseGate(settings.pose)
        self.pose: Pose | None = None  # the latest trusted pose; None while there is none (or it was refused)
        self._pose_rx_ns: int | None = None
        self.pose_seq: int | None = None  # the latest pose of its source, trusted or not: the BladeState names it (answer_poses: each one)
        self.answered_pose = True  # whether the latest pose has been answered with a BladeState
        p = settings.planner
        shift = p.speed_max_mps * settings.pose_max_age_s  # the disc may be this far past the freshest pose used
        self.cover = None if settings.ground is None else GroundCover(settings.ground, p.blade_radius_m + p.slack_m, p.lead_m, shift)
        self._viewed = False  # the latest decision's view was placed on the lawn (the ground rule may be in force)
        self.relied = False  # the ground rule has been in force: from then on it fails closed (on_ground)
        self._cover_key: tuple | None = None
        self._clear: tuple[int, float] | None = None  # (the planner's spot set, the disc's clear way from the pose)
        self._reach: Reach | None = None
        self._way: deque[tuple[int, float, float]] = deque()  # trusted poses, the newest half second's and one before
        self.too_fast_mps: float | None = None  # the speed the latest trusted pose shows, when above the planner's margins
        self._arrivals: deque[tuple[int, float, float]] = deque(maxlen=SLOW_POSES + 1)  # trusted poses: received, x, y
        self.slow_gap_s: float | None = None  # the median gap between a moving robot's trusted poses, when over pose_max_age_s

    def take_pose(self, pose: Pose, rx_ns: int, blade_on: bool) -> PoseVerdict:
        """A pose of this robot, received at ``rx_ns``; the disc cut since the last trusted one if the blade was on."""
        verdict = self.gate.judge_pose(pose, rx_ns)
        if verdict.ignored:  # another publisher's pose (counted): the disc's own pose stands, ageing as it would, unanswered
            return verdict
        self.pose_seq, self.answered_pose = pose.seq, False
        if not verdict.use:
            self.pose = self._pose_rx_ns = None  # a refused pose is a stale pose
            self._way.clear()  # and no way to measure a speed over (a relocation's jump is none)
            self._arrivals.clear()
            self.too_fast_mps = self.slow_gap_s = None
            if self.cover is not None:
                self.cover.clear()  # the views were placed by poses the gate now doubts
            self.planner.cut_ground.distrust()  # and so was the ground cut so far
            return verdict
        ground = self.planner.cut_ground
        ground.drift(pose.drift_sd_m, pose.drift_way_m)
        if self.pose is not None:
            a, b = self._blade_at(self.pose), self._blade_at(pose)
            if blade_on and self._fresh(rx_ns):
                self.planner.cut(a, b)  # stamped with the way at a: the step's squares age from its start
            ground.drove(a, b)
        self.pose, self._pose_rx_ns = pose, rx_ns
        self._clear = None  # the clear way is the new pose's
        self.too_fast_mps = self._too_fast(pose)
        self.slow_gap_s = self._slow(pose, rx_ns)
        return verdict

    def _slow(self, pose: Pose, rx_ns: int) -> float | None:
        """The median gap between the last trusted poses while the robot moved, when it is over ``pose_max_age_s``: the
        pose is then stale most of the time, so spots fall back to time windows and the ground rule (which fails closed)
        holds the blade off. None: poses come often enough, too few yet, or the robot stood (a resting camera's)."""
        arrivals = self._arrivals
        arrivals.append((rx_ns, pose.x, pose.y))
        if len(arrivals) <= SLOW_POSES:
            return None
        gap = statistics.median(b[0] - a[0] for a, b in zip(arrivals, islice(arrivals, 1, None))) / NS
        moved = math.hypot(pose.x - arrivals[0][1], pose.y - arrivals[0][2]) > SLOW_MOVED_M
        return gap if moved and gap > self.settings.pose_max_age_s else None

    def _too_fast(self, pose: Pose) -> float | None:
        """The robot's speed over the last half second or more, when it is above the planner's ``speed_max_mps`` (+10 %):
        every spot's margin is sized for that speed, so a faster mower's disc reaches a spot before a stop takes effect.
        None: within it, not yet half a second of poses, or the speed unchecked (a lock-step simulation's poses)."""
        if self.settings.pose.max_speed_mps is None:
            return None
        way = self._way
        way.append((pose.mono_ns, pose.x, pose.y))
        while len(way) > 2 and pose.mono_ns - way[1][0] >= SPEED_WINDOW_NS:
            way.popleft()
        t0, x0, y0 = way[0]
        if pose.mono_ns - t0 < SPEED_WINDOW_NS:
            return None
        speed = math.hypot(pose.x - x0, pose.y - y0) / ((pose.mono_ns - t0) / NS)
        return speed if speed > 1.1 * self.settings.planner.speed_max_mps else None

    def refusal(self, decision: Decision) -> str | None:
        """Why the decision's spots cannot be taken (the decision is then refused); None: they can."""
        spots = decision.spots
        if spots is None:
            return None
        s = self.settings
        if len(spots) > s.max_spots_per_decision:
            return f"{len(spots)} spots, more than max_spots_per_decision = {s.max_spots_per_decision}"
        for name, array in (("spots", spots), ("lawn_spots", decision.lawn_spots)):
            if array is None or not len(array):
                continue
            r = array[:, 2]
            if not np.isfinite(array).all() or (r <= 0).any() or (r > s.max_spot_radius_m).any():
                return (f"{name} radius {float(r.min()):g}..{float(r.max()):g} m outside (0, {s.max_spot_radius_m:g}] "
                        "(max_spot_radius_m) or not finite")
        return None

    def spotted(self, decision: Decision, now_ns: int) -> bool:
        """Whether the decision's spots are now in the planner; False: the frame's own hold applies.

        A decision without spots is the frame's own. Lawn spots with no trusted pose to place the
        disc are a frame-level spare (False) and their robot-relative windows besides; with one,
        they are placed in the lawn frame and their windows kept in case the pose goes stale.
        Robot-relative spots alone (no localiser anywhere) are the no-pose time windows.
        """
        if decision.spots is None:
            return False
        t = decision.frame.capture_mono_ns / NS
        if decision.lawn_spots is None:
            if len(decision.spots):
                self.planner.add_ahead(decision.spots, t)
            return True
        if len(decision.spots):
            self.planner.add_ahead(decision.spots, t, fallback=True)
        if not self._fresh(now_ns):
            return not len(decision.spots)
        self.planner.add_lawn(decision.lawn_spots, t)
        return True

    def take_view(self, decision: Decision, fresh: bool, now_ns: int) -> None:
        """After :meth:`spotted`: the decision's view covers its ground if it was placed (ground rule on).

        ``fresh``: the decision was no older than the rule's ``max_age_s`` when it arrived. Only a
        fresh mow-stage decision with spots placed in the lawn frame under a trusted pose covers
        ground; a frame-level decision (a whole view spared) uncovers everything.
        """
        if self.cover is None:
            return
        if decision.spots is None:
            self.cover.clear()
        placed = decision.view is not None and decision.lawn_spots is not None and self._fresh(now_ns)
        self._viewed = placed and fresh and decision.stage == "mow"
        if self._viewed:
            self.cover.add(decision.view, decision.frame.capture_mono_ns / NS)

    def on_ground(self, now_ns: int) -> bool | None:
        """Whether the disc is on covered ground now; None: the ground rule is not in force (no trusted pose, no view,
        and never yet: once it has been, False until both are back).

        The disc may have driven on from its pose at up to the planner's ``speed_max_mps``: it is on
        covered ground while that way stays within the cover's reach.
        """
        if self.cover is None:
            return None
        if not self._viewed or not self._fresh(now_ns):
            # Once a pose has placed the disc, it fails closed: a pose gone stale or refused (a visual pose untrusted
            # after a turn) is no reason to run over ground no view has shown; off until a trusted pose and views are back.
            return False if self.relied else None
        self.relied = True
        limit = self._ground_limit_ns(now_ns)
        return limit is not None and now_ns < limit

    def _ground_limit_ns(self, now_ns: int) -> int | None:
        """The first instant the disc may be off covered ground (kept until the pose or the views change); None: it is now."""
        key = (self.pose.seq, self.pose.x, self.pose.y, self.pose.heading, self.cover.version)
        if key != self._cover_key or self._reach is None or self._reach.until_s * NS <= now_ns:
            x, y = self._blade_at(self.pose)
            centred = self.settings.blade_offset_m == (0.0, 0.0)
            self._reach = self.cover.reach(x, y, self.pose.heading if centred else None, now_ns / NS)
            self._cover_key = (self.pose.seq, self.pose.x, self.pose.y, self.pose.heading, self.cover.version)
        if self._reach is None:
            return None
        speed = self.settings.planner.speed_max_mps
        driven_ns = self._pose_rx_ns + (self._reach.shift_m / speed) * NS if math.isfinite(self._reach.shift_m) else math.inf
        return int(min(self._reach.until_s * NS, driven_ns))

    def allows(self, now_ns: int) -> bool:
        """Whether the disc may run now, as far as the spots go (the blade rule still has the first word)."""
        now = now_ns / NS
        placed = self._fresh(now_ns)
        if not self.planner.clear_ahead(now, fallback=not placed):
            return False
        if placed:
            return self._clear_lead_m(now_ns) > self._lead_m(now_ns)
        return True

    def _clear_lead_m(self, now_ns: int) -> float:
        """How far the disc may move from its pose before it nears a spot (cached per pose and spot set)."""
        assert self.pose is not None
        if self._clear is None or self._clear[0] != self.planner.version:  # take_pose resets it with each pose
            x, y = self._blade_at(self.pose)
            centred = self.settings.blade_offset_m == (0.0, 0.0)  # an offset disc swings round a pivot: margin all round
            clear = self.planner.clear_lead_m(x, y, now_ns / NS, self.pose.heading if centred else None)
            self._clear = self.planner.version, clear  # after forget(): its version
        return self._clear[1]

    def _lead_m(self, now_ns: int) -> float:
        """The lead the disc's way is checked over now: the planner's, and the way it may have driven since its pose.

        A pose is used until ``pose_max_age_s``; one 0.25 s old (a late pose over WiFi) has let a disc at 0.4 m/s
        move 10 cm on, past the planner's lead. A lock-step drive (``answer_poses``) is where its last pose says."""
        p = self.settings.planner
        return p.lead_m + p.speed_max_mps * max(0.0, self._pose_age_s(now_ns) - p.latency_s)

    def _pose_age_s(self, now_ns: int) -> float:
        if self.settings.answer_poses or self.pose is None or self._pose_rx_ns is None:
            return 0.0
        return max(0.0, (now_ns - self._pose_since_ns()) / NS)

    def _pose_since_ns(self) -> int:
        """Since when the trusted pose has aged: the older of its stamp and its arrival."""
        assert self.pose is not None and self._pose_rx_ns is not None
        return min(self.pose.mono_ns, self._pose_rx_ns)

    def next_change_ns(self, now_ns: int) -> int | None:
        """When :meth:`allows` may change with no input (a time window, a pose going stale)."""
        limits = []
        start = self.planner.next_window_s(now_ns / NS, fallback=not self._fresh(now_ns))
        if start is not None:
            limits.append(round(start * NS))
        if self._pose_rx_ns is not None:
            limits.append(self._pose_rx_ns + round(self.settings.pose_max_age_s * NS) + 1)
        if self.on_ground(now_ns):
            limits.append(self._ground_limit_ns(now_ns))
        if self._fresh(now_ns) and not self.settings.answer_poses:  # the lead grows with the pose's age: when it reaches a spot
            p = self.settings.planner
            clear = self._clear_lead_m(now_ns)
            if math.isfinite(clear):
                age_s = p.latency_s + (clear - p.lead_m) / p.speed_max_mps  # _lead_m's age at which it is ``clear``
                limits.append(self._pose_since_ns() + math.ceil(age_s * NS) + 1)
        return min((t for t in limits if t > now_ns), default=None)

    def _fresh(self, now_ns: int) -> bool:
        return self.pose is not None and self._pose_rx_ns is not None and now_ns - self._pose_rx_ns <= self.settings.pose_max_age_s * NS

    def _blade_at(self, pose: Pose) -> tuple[float, float]:
        offset = self.settings.blade_offset_m
        if offset == (0.0, 0.0):
            return pose.x, pose.y
        x, y = to_lawn(np.array(offset, np.float64), (pose.x, pose.y, pose.heading), self.settings.lawn_axes)
        return float(x), float(y)


class PoseFeed:
    """The guard's shell: ``localisation/pose`` into an inbox that wakes the actuator's loop, decoded and counted."""

    def __init__(self, rt: Runtime, guard: SpotGuard, loop: Inbox) -> None:
        self.guard = guard
        self._warned_ns: int | None = None  # the last over-speed warning (one each 10 s at most; the counter counts all)
        self._slow_warned_ns: int | None = None  # the last slow-pose warning (the same)
        self.poses = Inbox(64, "drop-oldest", rt.counters)
        rt.own(rt.session.declare_subscriber(rt.keys.pose, rt.sample_handler(rt.keys.pose, put_then_wake(self.poses, loop))))

    def take(self, rt: Runtime, robot_id: str, blade_on: bool) -> None:
        """Take in the poses that came, in order; what the gate refuses is counted (``rejected_pose_*``)."""
        for item in self.poses.get_batch(64, timeout=0):
            try:
                pose = rt.decode(item, Pose)
            except DecodeError:
                continue
            if pose is None:
                continue
            if pose.robot_id != robot_id:
                rt.reject("identity", f"pose of robot {pose.robot_id!r}, not {robot_id!r}")
                continue
            verdict = self.guard.take_pose(pose, item.recv_mono_ns, blade_on)
            if verdict.refused is not None:
                rt.reject(verdict.refused, f"pose {pose.seq} refused: {verdict.why}")
            elif (speed := self.guard.too_fast_mps) is not None:
                rt.counters.inc("pose_over_speed_max")
                now = item.recv_mono_ns
                if self._warned_ns is None or now - self._warned_ns >= 10 * NS:
                    self._warned_ns = now
                    rt.log.warning("the robot drives %.2f m/s, faster than spots.planner.speed_max_mps = %g that sizes every "
                                   "spot's margin: the disc may reach a spot before the blade stops; set it to the mower's top "
                                   "speed (docs/robot-guide.md)", speed, self.guard.settings.planner.speed_max_mps)
            if verdict.use and (gap := self.guard.slow_gap_s) is not None:
                rt.counters.inc("pose_slower_than_max_age")
                now = item.recv_mono_ns
                if self._slow_warned_ns is None or now - self._slow_warned_ns >= 10 * NS:
                    self._slow_warned_ns = now
                    ground = self.guard.cover is not None
                    rt.log.warning("poses of a moving robot arrive every %.2f s (median), more than spots.pose_max_age_s = %g: "
                                   "most of the time no pose places the disc, so %s; a localiser this slow must not run the "
                                   "ground rule (docs/safety.md)", gap, self.guard.settings.pose_max_age_s,
                                   "the ground rule holds the blade off (reason ground)" if ground
                                   else "spots are time windows between poses")
