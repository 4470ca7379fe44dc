"""The ground rule (issue 34): with a trusted pose and views on the lawn, the blade runs on covered ground.

The actuator's own composition (:func:`services.actuator.spots.judge`: the blade rule, the
ground cover, the spot guard) on a robot driving the shipped view (0.21-0.39 m ahead of the
blade) along +x, with an explicit clock: the blade stays on across a gap in frames longer than
today's deadman while the disc is on covered ground, and goes off when decisions stop and the
disc drives past that ground, when the robot stands beyond the bound, when decisions stop on a
standing robot, and when the pose goes stale or turns into a stranger's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.actuator.spots import SpotGuard, SpotSettings, judge
from shared.blade_rule import BladeRule, BladeVerdict, SafetySettings
from shared.ground import ViewModel, view_on_lawn
from shared.ground_cover import GroundCover, GroundSettings, footprint
from shared.messages import Decision, FrameRef, Pose

NS = 1_000_000_000
MS = 1_000_000
TICK = 10 * MS  # the test's clock step
NONE = np.zeros((0, 3), np.float32)


class Robot:
    """A robot on the lawn with the actuator's rule and guard, healthy upstream services, and its own clock."""

    def __init__(self, ground: GroundSettings | None = GroundSettings(), speed: float = 0.3) -> None:
        self.rule = BladeRule(SafetySettings(), ground=ground)
        self.guard = SpotGuard(SpotSettings(ground=ground))
        for service in ("density", "embedder"):
            self.rule.liveliness(service, True)
        self.t = NS
        self.x, self.speed = 1.0, speed
        self.seq = 0
        self.stranger = False
        self.poses_on = True

    def decide(self) -> None:
        """The density's decision about a frame captured now: mow, no spot spared, its view placed at the pose."""
        ref = FrameRef(robot_id="mower", camera_id="front", seq=self.seq, capture_ns=self.t, capture_mono_ns=self.t)
        view = view_on_lawn(ViewModel(), (self.x, 1.0, 0.0))
        d = Decision(frame=ref, stage="mow", density=2.0, tau=1.0, action="mow", reason="test", spots=NONE, lawn_spots=NONE, view=view)
        self.rule.decision(d, self.t, spotted=self.guard.spotted(d, self.t))
        self.guard.take_view(d, True, self.t)
        self.seq += 1

    def step(self) -> BladeVerdict:
        """One tick: drive, beat, send a pose every 50 ms (a stranger's far away if so told), judge."""
        self.t += TICK
        self.x += self.speed * TICK / NS
        for service in ("density", "embedder"):
            self.rule.heartbeat(service, self.t)
        if self.poses_on and (self.t // TICK) % 5 == 0:
            x = 500.0 if self.stranger else self.x
            self.guard.take_pose(Pose(robot_id="mower", seq=self.seq, time_ns=self.t, mono_ns=self.t, x=x, y=1.0, heading=0.0,
                                      source="localisation"), self.t, blade_on=True)
        return judge(self.rule, self.guard, self.t)[0]

    def drive(self, seconds: float, every_s: float | None = None) -> list[tuple[float, BladeVerdict]]:
        """Drive for ``seconds``, a decision each ``every_s`` (None: none); the verdicts with their times from the start."""
        start, last, out = self.t, -math.inf, []
        while self.t - start < seconds * NS:
            if every_s is not None and (self.t - last) >= every_s * NS:
                self.decide()
                last = self.t
            out.append(((self.t - start) / NS, self.step()))
        return out


def first_off(verdicts: list[tuple[float, BladeVerdict]]) -> tuple[float, str] | None:
    return next(((t, v.reason) for t, v in verdicts if not v.on), None)


def mowing(robot: Robot) -> None:
    """Poses flowing and a decision each travel step (0.09 m) until the disc is on covered ground and the blade on."""
    robot.drive(0.6 / robot.speed, every_s=0.09 / robot.speed)  # the disc's footprint on views from 0.33 m on
    assert judge(robot.rule, robot.guard, robot.t)[0].on, "the blade should be on while mowing on covered ground"


def test_the_blade_stays_on_across_a_gap_in_frames_while_the_disc_is_on_covered_ground():
    """0.6 s without a decision at 0.3 m/s: past today's 0.5 s deadman, still on the last view's ground."""
    robot = Robot()
    mowing(robot)
    robot.decide()  # the last decision before the gap
    assert first_off(robot.drive(0.6)) is None
    assert judge(robot.rule, robot.guard, robot.t)[1]  # judged by ground: the camera may take fewer floor frames
    today = Robot(ground=None)
    mowing(today)
    today.decide()
    assert first_off(today.drive(0.6)) == (pytest.approx(0.5, abs=0.011), "deadman")


@pytest.mark.parametrize("speed", [0.15, 0.2, 0.3, 0.4], ids=lambda v: f"{v}mps")
def test_decisions_stop_the_blade_goes_off_when_the_disc_drives_past_the_covered_ground(speed):
    """The last view reaches 0.39 m ahead of the blade, the disc's footprint with its lead 0.182 m: 0.208 m to go.

    The disc may be up to 50 ms of top speed (0.4 m/s) past its latest pose (20 Hz): it goes off that much early at most.
    """
    robot = Robot(speed=speed)
    mowing(robot)
    robot.decide()  # the last one
    t_off, reason = first_off(robot.drive(3.0))
    planner = SpotSettings().planner
    left_s = (0.39 - (planner.blade_radius_m + planner.slack_m + planner.lead_m)) / speed
    assert left_s < GroundSettings().deadman_s  # at speed_min (0.15 m/s) and faster the ground ends first
    early_m = planner.speed_max_mps * 0.05 + GroundSettings().sample_m  # the pose's age at top speed, a sample
    assert reason == "ground"
    assert left_s - early_m / speed - 0.02 <= t_off <= left_s + 0.01


def test_a_standing_robot_keeps_no_blade_on_beyond_the_cover_bound():
    """Decisions go on at the ground floor (1.5 Hz) but only show the ground ahead: off once the disc's ground is cover_s old."""
    robot = Robot()
    mowing(robot)
    robot.speed = 0.0
    t_off, reason = first_off(robot.drive(5.0, every_s=1 / 1.5))
    assert reason == "ground"
    assert t_off <= GroundSettings().cover_s  # the ground under the disc was seen before the robot stopped
    assert all(not v.on for t, v in robot.drive(3.0, every_s=1 / 1.5))  # and it stays off while it stands


def test_a_hung_pipeline_on_a_standing_robot_turns_the_blade_off_after_the_ground_deadman():
    robot = Robot(speed=0.6)
    mowing(robot)
    robot.speed = 0.0
    t_off, reason = first_off(robot.drive(3.0))
    assert reason == "deadman" and t_off <= GroundSettings().deadman_s + TICK / NS


def test_a_stale_pose_turns_the_blade_off_and_keeps_it_off_until_poses_and_views_are_back():
    """Poses stop during a gap in frames: off by the time the pose is stale (0.3 s) — sooner, as the ground rule allows
    for the disc driving on at top speed from its last pose — and, the rule having placed the disc, it fails closed:
    decisions go on coming, the blade stays off (``ground``), not on by today's 0.5 s rules over ground no view has
    shown (a visual pose untrusted after a turn ran a season's disc over a toy so, docs/season.md). Poses back: on."""
    robot = Robot()
    mowing(robot)
    robot.decide()
    robot.drive(0.2)  # 0.2 s into a gap, on covered ground
    robot.poses_on = False
    t_off, reason = first_off(robot.drive(1.0))
    assert reason == "ground" and t_off <= SpotSettings().pose_max_age_s + 0.05
    stale = robot.drive(2.0, every_s=0.3)  # decisions each travel step, no pose
    assert not any(v.on for _, v in stale) and {v.reason for _, v in stale} == {"ground"}
    robot.poses_on = True
    assert robot.drive(1.5, every_s=0.3)[-1][1].on  # a trusted pose and fresh views: mowing again


def test_a_strangers_pose_ends_the_ground_rule_and_uncovers_the_ground():
    robot = Robot()
    mowing(robot)
    robot.drive(0.1)
    robot.stranger = True
    t_off, reason = first_off(robot.drive(1.0))
    assert reason == "ground" and t_off <= 0.1  # at the stranger's first pose: the ground rule fails closed
    assert len(robot.guard.cover) == 0  # the views were placed by poses the gate now doubts
    assert not any(v.on for _, v in robot.drive(2.0, every_s=0.3))  # decisions go on, the stranger's poses too: off


def test_a_frame_level_spare_uncovers_everything():
    robot = Robot()
    mowing(robot)
    ref = FrameRef(robot_id="mower", camera_id="front", seq=999, capture_ns=robot.t, capture_mono_ns=robot.t)
    whole = Decision(frame=ref, stage="mow", density=0.5, tau=1.0, action="spare", reason="no camera model")
    robot.rule.decision(whole, robot.t, spotted=robot.guard.spotted(whole, robot.t))
    robot.guard.take_view(whole, True, robot.t)
    assert len(robot.guard.cover) == 0 and not robot.step().on


def test_a_decision_that_arrived_stale_covers_no_ground():
    robot = Robot()
    robot.drive(0.5)  # poses flowing
    ref = FrameRef(robot_id="mower", camera_id="front", seq=1, capture_ns=robot.t, capture_mono_ns=robot.t - 600 * MS)
    d = Decision(frame=ref, stage="mow", density=2.0, tau=1.0, action="mow", reason="late", spots=NONE, lawn_spots=NONE,
                 view=view_on_lawn(ViewModel(), (robot.x, 1.0, 0.0)))
    robot.rule.decision(d, robot.t, spotted=robot.guard.spotted(d, robot.t))
    robot.guard.take_view(d, False, robot.t)
    assert len(robot.guard.cover) == 0
    assert robot.rule.verdict(robot.t, on_ground=True).reason == "stale"


def test_without_a_view_or_ground_settings_the_rule_is_todays():
    robot = Robot()
    robot.drive(0.5)
    ref = FrameRef(robot_id="mower", camera_id="front", seq=1, capture_ns=robot.t, capture_mono_ns=robot.t)
    d = Decision(frame=ref, stage="mow", density=2.0, tau=1.0, action="mow", reason="old density", spots=NONE, lawn_spots=NONE)
    robot.rule.decision(d, robot.t, spotted=robot.guard.spotted(d, robot.t))
    robot.guard.take_view(d, True, robot.t)
    assert robot.guard.on_ground(robot.t) is None
    assert first_off(robot.drive(1.0)) == (pytest.approx(0.5, abs=0.011), "deadman")


def test_the_footprint_is_the_disc_swept_by_its_lead_and_its_outline():
    pts = footprint(0.12, 0.06, 0.02)
    assert np.allclose(pts.min(axis=0), [-0.12, -0.12], atol=1e-9) and np.allclose(pts.max(axis=0), [0.18, 0.12], atol=1e-9)
    along = np.clip(pts[:, 0], 0, 0.06)
    assert (np.hypot(pts[:, 0] - along, pts[:, 1]) <= 0.12 + 1e-9).all()


def test_a_gap_between_views_as_narrow_as_a_missed_frame_is_seen():
    """Views 0.09 m deep, one a step of 0.09 m, with one missing: the disc across the gap is not covered."""
    cover = GroundCover(GroundSettings(), radius_m=0.12, lead_m=0.06, shift_m=0.0)
    view = ViewModel(depth_m=0.09, ahead_m=0.255)  # 0.21-0.30 m ahead
    for x in (0.0, 0.18, 0.27):  # lawn x 0.21-0.30, 0.39-0.48, 0.48-0.57: 0.30-0.39 never seen
        cover.add(view_on_lawn(view, (x, 1.0, 0.0)), 1.0)
    assert cover.reach(0.36, 1.0, 0.0, 1.0) is None  # the footprint spans x 0.24-0.54
    cover.add(view_on_lawn(view, (0.09, 1.0, 0.0)), 1.5)
    assert cover.reach(0.36, 1.0, 0.0, 1.0).until_s == pytest.approx(1.0 + GroundSettings().cover_s)
    assert cover.reach(0.36, 1.0, 0.0, 1.0 + GroundSettings().cover_s + 0.01) is None  # the older views ran out


def test_a_non_convex_or_crossed_view_never_covers_ground_outside_it():
    """A stranger's quadrilateral that is not convex: the left-of-every-edge check covers at most its kernel (it errs short)."""
    cover = GroundCover(GroundSettings(), radius_m=0.12, lead_m=0.06, shift_m=0.0)
    arrow = np.array([[-5, -5], [5, 0], [-5, 5], [-2, 0]], np.float32)  # its notch, x -5..-2 about y 0, is outside it
    for quad in (arrow, arrow[::-1]):
        cover.clear()
        cover.add(quad, 1.0)
        assert cover.reach(1.0, 0.0, 0.0, 1.0) is not None  # well inside the arrow
        assert cover.reach(-4.0, 0.0, 0.0, 1.0) is None  # in the notch
    cover.clear()
    cover.add(np.array([[-5, -5], [5, 5], [5, -5], [-5, 5]], np.float32), 1.0)  # a bow tie crossing at the disc
    assert cover.reach(0.0, 0.0, 0.0, 1.0) is None


def test_a_view_travels_with_its_lawn_spots_and_a_version_2_decision_or_blade_state_still_reads():
    import msgpack

    from shared.codec import decode, encode
    from shared.messages import BladeState

    ref = FrameRef(robot_id="mower", camera_id="front", seq=1, capture_ns=1, capture_mono_ns=1)
    view = view_on_lawn(ViewModel(), (1.0, 1.0, 0.0))
    back = decode(encode(Decision(frame=ref, stage="mow", action="mow", reason="r", spots=NONE, lawn_spots=NONE, view=view)), Decision)
    assert back.view.tolist() == view.tolist()
    for bad, why in ((view[:3], "shape"), (view.astype(np.float64), "float32"), (np.full((4, 2), np.nan, np.float32), "finite")):
        with pytest.raises(ValueError, match="view must be finite float32"):
            Decision(frame=ref, stage="mow", action="mow", reason=why, spots=NONE, lawn_spots=NONE, view=bad)
    with pytest.raises(ValueError, match="view corners must lie within"):  # it would cover every pose's ground
        Decision(frame=ref, stage="mow", action="mow", reason="huge", spots=NONE, lawn_spots=NONE, view=view * np.float32(1e30))
    with pytest.raises(ValueError, match="without lawn_spots"):
        Decision(frame=ref, stage="mow", action="mow", reason="r", spots=NONE, view=view)
    for message, cls in ((Decision(frame=ref, stage="mow", action="mow", reason="r"), Decision),
                         (BladeState(robot_id="mower", on=True, reason="decision", time_ns=1), BladeState)):
        body = msgpack.unpackb(encode(message))["body"]
        body.pop("view", None), body.pop("ground", None)
        old = decode(msgpack.packb({"schema": cls.SCHEMA, "version": 2, "body": body}, use_bin_type=True), cls)
        assert getattr(old, "view", None) is None and getattr(old, "ground", False) is False
