"""The actuator's spot guard against a stranger's poses and spots (issue 36), pure, with an explicit clock.

The property test drives what the actuator's loop composes — the blade rule, the spot guard, the
relay hold — with random pose streams (jumps, teleports, a second source, gaps) and random spot
sets (sizes, radii, counts), and checks the relay never switches ON sooner than ``min_off_s``
after an OFF, memory stays bounded, and the disc is never over a known spot while the pose is
trusted.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from services.actuator.spots import SpotGuard, SpotSettings
from shared.blade_rule import BladeRule, BladeVerdict, RelayHold, SafetySettings
from shared.messages import Decision, FrameRef, Pose
from shared.pose import PoseChecks
from shared.spots import CutGround, PlannerSettings

NS = 1_000_000_000
MS = 1_000_000


def pose(seq: int, t_ns: int, x: float, y: float, heading: float = 0.0, source: str = "localisation") -> Pose:
    return Pose(robot_id="mower", seq=seq, time_ns=t_ns, mono_ns=t_ns, x=x, y=y, heading=heading, source=source)


def decision(seq: int, t_ns: int, spots: np.ndarray | None, lawn_spots: np.ndarray | None, action: str = "spare") -> Decision:
    ref = FrameRef(robot_id="mower", camera_id="cam0", seq=seq, capture_ns=t_ns, capture_mono_ns=t_ns)
    return Decision(frame=ref, stage="mow", density=1.0, tau=2.0, action=action, reason="test", spots=spots, lawn_spots=lawn_spots)


def spots_of(lawn: np.ndarray) -> np.ndarray:
    """Robot-relative spots for lawn spots (the property test's robot drives along +x at y = 1)."""
    return lawn.astype(np.float32)


@pytest.mark.parametrize("radius, count, why", [
    (-0.5, 1, "radius"), (0.0, 1, "radius"), (1e30, 1, "radius"), (0.02, 257, "max_spots_per_decision"),
], ids=["negative", "zero", "huge", "too-many"])
def test_spots_a_density_cannot_have_made_refuse_the_decision(radius, count, why):
    guard = SpotGuard(SpotSettings())
    lawn = np.tile(np.array([[1.0, 1.0, radius]], np.float32), (count, 1))
    assert why in guard.refusal(decision(0, NS, lawn, lawn))
    assert guard.refusal(decision(0, NS, np.array([[1.0, 1.0, 0.02]], np.float32), None)) is None


def test_lawn_spots_without_a_trusted_pose_are_the_frames_hold_and_time_windows():
    """A stale pose never gives less protection than a frame-level spare (red team: ON 94 % over a spot)."""
    guard = SpotGuard(SpotSettings(planner=PlannerSettings(latency_s=0, relay_s=0, slack_m=0, step_m=0)))
    t = 10 * NS
    ahead = np.array([[0.05, 0.0, 0.02]], np.float32)  # 5 cm ahead of the blade
    lawn = np.array([[1.05, 1.0, 0.02]], np.float32)
    assert guard.spotted(decision(0, t, ahead, lawn), t) is False  # no pose at all: the frame's own hold
    assert not guard.allows(t + 100 * MS)  # and the spot's time window holds the disc off as it passes
    guard.take_pose(pose(0, t, 1.0, 1.0), t, blade_on=False)
    assert guard.spotted(decision(1, t, ahead, lawn), t) is True  # a fresh pose: placed, the rest is mown
    assert not guard.allows(t)  # the disc at x = 1.0 overlaps the spot at 1.05
    stale = t + 2 * NS
    assert not guard._fresh(stale)
    # the lawn spot's fallback window has ended too by now; a new one, with the pose stale, holds again
    assert guard.spotted(decision(2, stale, ahead, lawn), stale) is False
    assert not guard.allows(stale + 100 * MS)


def test_a_teleporting_pose_is_stale_and_costs_no_memory():
    guard = SpotGuard(SpotSettings())
    t = NS
    for i in range(20):
        guard.take_pose(pose(i, t, 1.0 + 0.03 * i, 1.0), t, blade_on=True)
        t += 100 * MS
    v = guard.take_pose(pose(20, t, 99990.0, 99990.0), t, blade_on=True)
    assert v.refused == "pose_jump" and guard.pose is None
    for i in range(21, 200):  # the stranger steps 1 cm at a time far away: consistent, so it may relocate the track
        t += 10 * MS
        guard.take_pose(pose(i, t, 99990.0 + 0.01 * i, 99990.0), t, blade_on=True)
    assert len(guard.planner.cut_ground._squares) <= 8  # tiles of ground cut, not a grid from here to there


def test_the_cut_ground_is_bounded_by_tiles_whatever_the_coordinates():
    ground = CutGround(0.1, 0.02, 0.15)
    ground._squares.max_tiles = 16
    for i in range(100):
        x = -90_000.0 + 1_800.0 * i
        ground.cut((x, x), (x + 0.1, x))
    assert len(ground._squares) == 16
    assert ground.holds(np.array([[-90_000.0 + 1_800.0 * 99 + 0.05, -90_000.0 + 1_800.0 * 99]])).all()  # the newest kept
    assert not ground.holds(np.array([[-90_000.0 + 0.05, -90_000.0]])).any()  # the oldest forgotten: spared again


class Relay:
    """What the relay did: each switch and when."""

    def __init__(self) -> None:
        self.on = False
        self.switches: list[tuple[int, bool]] = []


def _random_spots(rng: random.Random, x: float) -> tuple[np.ndarray, np.ndarray]:
    n = rng.choice([0, 0, 0, 0, 1, 1, 2, 3, 20, 196, 257, 650])  # 257 and 650: more than a map has, refused
    radius = rng.choice([0.02, 0.04, -0.5, 0.0, 1e30, 0.6]) if rng.random() < 0.2 else 0.03
    forward = np.array([rng.uniform(0.05, 0.4) for _ in range(n)])
    right = np.array([rng.uniform(-1.0, 1.0) for _ in range(n)])
    ahead = np.column_stack([forward, right, np.full(n, radius)]).astype(np.float32)
    lawn = np.column_stack([x + forward, 1.0 + right, np.full(n, radius)]).astype(np.float32)
    return ahead, lawn


@pytest.mark.parametrize("seed", range(6))
def test_random_poses_and_spots_never_chatter_the_relay_nor_run_over_a_known_spot(seed):
    rng = random.Random(seed)
    safety = SafetySettings(deadman_s=0.5, max_age_s=0.5, heartbeat_timeout_s=1.0, min_off_s=0.2, max_on_per_min=60)
    planner = PlannerSettings(latency_s=0.0, relay_s=0.0, slack_m=0.0, step_m=0.0, merge_m=0.0, cut_cell_m=0.0)
    settings = SpotSettings(planner=planner, pose=PoseChecks(doubt_s=rng.choice([0.0, 0.5, 1.0])))
    guard, rule, hold, relay = SpotGuard(settings), BladeRule(safety), RelayHold(safety.min_off_s, safety.max_on_per_min), Relay()
    known: list[tuple[float, float, float]] = []  # spots the guard took in the lawn frame (a test-side list)
    for service in safety.watch:
        rule.liveliness(service, True)
    t, x, seq, judged_on = NS, 0.5, 0, 0
    for _ in range(600):
        t += rng.choice([5, 20, 50, 100]) * MS
        for service in safety.watch:
            rule.heartbeat(service, t)
        x += 0.3 * 0.05  # the true robot: 0.3 m/s along +x at y = 1 (about)
        kind = rng.random()
        if kind < 0.45:
            if rng.random() < 0.05:  # a stranger's: a jump, a teleport, another source
                stranger = rng.choice([(99990.0, 99990.0, "localisation"), (500.0, 500.0, "localisation"),
                                       (x + rng.uniform(-3, 3), 1.0, "localisation"), (230.0, 1.0, "odometry")])
                guard.take_pose(pose(seq, t, stranger[0], stranger[1], source=stranger[2]), t, relay.on)
            elif rng.random() > 0.1:  # a gap now and then: the pose goes stale
                guard.take_pose(pose(seq, t - rng.choice([0, 0, 5]) * MS, x, 1.0 + rng.uniform(-0.01, 0.01)), t, relay.on)
        else:
            ahead, lawn = _random_spots(rng, x)
            d = decision(seq, t - rng.choice([0, 10, 30]) * MS, ahead, lawn, action=rng.choice(["spare", "spare", "mow"]))
            if guard.refusal(d) is not None:
                rule.malformed()  # what the actuator does with a refused decision
            else:
                placed = guard._fresh(t)
                rule.decision(d, t, spotted=guard.spotted(d, t))
                if placed and len(lawn):
                    known += [tuple(map(float, s)) for s in lawn]
        seq += 1
        verdict = rule.verdict(t)
        if verdict.on and not guard.allows(t):
            verdict = BladeVerdict(False, "spot")
        verdict = hold.admit(verdict, relay.on, t)
        if verdict.on != relay.on:
            relay.on = verdict.on
            relay.switches.append((t, relay.on))
            hold.switched(relay.on, t)
        if relay.on and guard._fresh(t):
            judged_on += 1
            bx, by = guard.pose.x, guard.pose.y
            for sx, sy, r in known:
                assert math.hypot(sx - bx, sy - by) > planner.blade_radius_m + r, f"the disc at ({bx:.3f}, {by:.3f}) over a spot"
    offs = [ts for ts, on in relay.switches if not on]
    for ts, on in relay.switches:
        if on:
            before = [o for o in offs if o < ts]
            assert not before or ts - before[-1] >= safety.min_off_s * NS
    ons = [ts for ts, on in relay.switches if on]
    assert all(b - a >= 60 * NS for a, b in zip(ons, ons[safety.max_on_per_min:]))
    assert len(guard.planner) <= 3 * planner.max_spots
    assert len(guard.planner.cut_ground._squares) <= guard.planner.cut_ground._squares.max_tiles
    assert judged_on > 10  # the blade ran with a trusted pose: the spot property was exercised


def test_a_flood_of_spots_keeps_at_most_max_spots_the_newest():
    """Memory sized by the input is bounded: the oldest spots go first (the property test above never reaches the bound)."""
    guard = SpotGuard(SpotSettings(planner=PlannerSettings(max_spots=100)))
    t = NS
    guard.take_pose(pose(0, t, 0.0, 0.0), t, blade_on=False)
    for i in range(50):  # 50 decisions of 196 spots, each batch somewhere new
        lawn = np.column_stack([np.full(196, 10.0 + i), np.linspace(0, 1.95, 196), np.full(196, 0.02)]).astype(np.float32)
        seen = t + i * MS  # each decision a millisecond after the last
        guard.spotted(decision(i, seen, lawn * np.float32([0, 1, 1]), lawn), seen)
    assert len(guard.planner._lawn) == 100
    assert (guard.planner._lawn[:, 0] == 59.0).sum() == 100  # every one kept is of the last decision
    assert len(guard.planner._fallback) <= 100


def test_a_robot_faster_than_the_planners_margins_is_told_and_one_within_them_is_not():
    """The margins are sized for speed_max_mps (0.4): 0.6 m/s is flagged over half a second of poses, 0.35 m/s never,
    and a pose's jitter at a standstill does not add up to a speed."""
    rng = np.random.default_rng(0)
    for speed, flagged in ((0.6, True), (0.35, False), (0.0, False)):
        guard = SpotGuard(SpotSettings())
        seen = []
        for i in range(20):  # 10 Hz for 2 s
            t = (10 + i // 10) * NS + (i % 10) * NS // 10
            x = 1.0 + speed * i / 10 + float(rng.normal(0, 0.003))
            guard.take_pose(pose(i, t, x, 1.0, source="visual"), t, blade_on=True)
            seen.append(guard.too_fast_mps)
        assert seen[:4] == [None] * 4  # under half a second of poses: nothing said yet
        if flagged:
            assert all(s == pytest.approx(speed, abs=0.05) for s in seen[6:])
        else:
            assert seen == [None] * 20


@pytest.mark.parametrize("localiser", ["truth", "visual", "visual-refused"])
def test_the_ground_a_drifting_pose_cut_long_ago_no_longer_drops_a_spot(localiser):
    """Issue 32: the visual pose, 0.9 m off late in a session, dropped a toy's spot as ground cut this session. The
    guard keeps a spot on ground cut longer ago (in way) than the pose, by its own drift, stays within the slack;
    a localiser that says no drift keeps the whole session's cut ground, and a refused pose breaks the track."""
    guard = SpotGuard(SpotSettings(pose=PoseChecks(max_speed_mps=None, max_turn_deg_s=None)))
    drift = {} if localiser == "truth" else {"source": "visual", "quality": 0.9, "drift_sd_m": 0.0055, "drift_way_m": 0.4}
    t, seq = NS, 0
    for x in np.arange(0.0, 3.0, 0.03):  # 3 m along y = 1, the blade on, a pose each 3 cm
        p = Pose(robot_id="mower", seq=seq, time_ns=t, mono_ns=t, x=float(x), y=1.0, heading=0.0, **drift)
        assert guard.take_pose(p, t, blade_on=True).use
        t, seq = t + 100 * MS, seq + 1
    if localiser == "visual-refused":
        bad = Pose(robot_id="mower", seq=seq, time_ns=t, mono_ns=t, x=3.0, y=1.0, heading=0.0, **(drift | {"quality": 0.1}))
        assert guard.take_pose(bad, t, blade_on=True).refused == "pose_quality"
        t, seq = t + 100 * MS, seq + 1
        guard.take_pose(Pose(robot_id="mower", seq=seq, time_ns=t, mono_ns=t, x=3.0, y=1.0, heading=0.0, **drift), t, blade_on=False)
    early, late = [0.5, 1.0, 0.02], [2.95, 1.0, 0.02]  # on ground cut 2.5 m of way ago, and just now
    guard.spotted(decision(0, t, np.array([early, late], np.float32), np.array([early, late], np.float32)), t)
    kept = {tuple(np.round(row[:2], 2)) for row in guard.planner._lawn}
    assert ((0.5, 1.0) in kept) == (localiser != "truth")
    assert ((2.95, 1.0) in kept) == (localiser == "visual-refused")


@pytest.mark.parametrize("answer_poses", [False, True])
def test_a_late_pose_lays_a_longer_lead_the_disc_may_have_driven_on(answer_poses):
    """A pose is used until pose_max_age_s (0.3 s): 0.25 s after one, a disc at speed_max_mps 0.4 may be 10 cm on,
    past the planner's 6 cm lead. The lead grows with the pose's age, and the loop wakes when it reaches a spot; a
    lock-step drive (answer_poses) is where its last pose says."""
    guard = SpotGuard(SpotSettings(answer_poses=answer_poses))
    p = guard.settings.planner
    t = 10 * NS
    assert guard.take_pose(pose(0, t, 1.0, 1.0), t, blade_on=True).use
    gap = 0.05  # the spot's slack lies 5 cm beyond the lead: clear now
    edge = 1.0 + p.blade_radius_m + p.slack_m + p.lead_m + gap + 0.02
    spot = np.array([[edge, 1.0, 0.02]], np.float32)
    guard.spotted(decision(0, t, spot, spot), t)
    assert guard.allows(t)
    wake = guard.next_change_ns(t)
    reach_ns = t + round((p.latency_s + gap / p.speed_max_mps) * NS)  # 60 ms of latency + 125 ms to drive the 5 cm
    if answer_poses:
        assert guard.allows(t + 250 * MS)
        assert wake == t + round(guard.settings.pose_max_age_s * NS) + 1  # only the pose going stale
    else:
        assert abs(wake - reach_ns) < 10_000  # the spot in float32: within 10 µs
        assert guard.allows(wake - 2 * MS) and not guard.allows(wake + MS)
        assert not guard.allows(t + 250 * MS)
    later = t + 100 * MS  # the next pose, 3 cm on: the lead from there
    guard.take_pose(pose(1, later, 1.03, 1.0), later, blade_on=True)
    assert guard.allows(later)


@pytest.mark.parametrize("gap_s, step_m, slow", [(0.1, 0.03, False), (0.5, 0.15, True), (1.0, 0.0, False)],
                         ids=["10 Hz driving", "2 Hz driving", "a resting camera, parked"])
def test_a_pose_stream_slower_than_pose_max_age_is_told_apart_from_a_resting_camera(gap_s, step_m, slow):
    """Poses 0.5 s apart are stale most of the time: spots are time windows and the ground rule holds the blade off.
    The actuator says so (pose_slower_than_max_age); a parked robot's camera that rests, a pose each second, is not it."""
    guard = SpotSettings(pose=PoseChecks(max_speed_mps=None, max_turn_deg_s=None))
    guard = SpotGuard(guard)
    t = NS
    for i in range(12):
        guard.take_pose(pose(i, t, 1.0 + step_m * i, 1.0), t, blade_on=False)
        t += round(gap_s * NS)
    assert (guard.slow_gap_s == pytest.approx(gap_s)) if slow else guard.slow_gap_s is None


def test_the_ground_a_step_cut_ages_from_the_steps_start():
    """A 15 cm step cut with the blade on is stamped with the way at its start: it ages out a step sooner, never later."""
    guard = SpotGuard(SpotSettings(pose=PoseChecks(max_speed_mps=None, max_turn_deg_s=None)))
    drift = {"source": "visual", "quality": 0.9, "drift_sd_m": 0.0055, "drift_way_m": 0.4}
    t = NS
    for seq, x in enumerate([0.0, 0.15, *np.arange(0.18, 0.63, 0.03)]):
        blade = seq == 1  # only the first step, 0 → 0.15 m, cuts
        guard.take_pose(Pose(robot_id="mower", seq=seq, time_ns=t, mono_ns=t, x=float(x), y=1.0, heading=0.0, **drift), t, blade)
        t += 100 * MS
    ground = guard.planner.cut_ground
    assert ground.horizon_m < ground.way_m - 0.02  # the start of the step lies beyond the horizon by now
    assert not ground.holds(np.array([[0.02, 1.0]]))[0]
    assert ground.holds(np.array([[0.02, 1.0]]), placed=False)[0]


def test_a_spot_that_comes_between_two_poses_stops_the_blade_at_once():
    """The clear way is cached per pose and spot set: a decision's new spot counts without waiting for a pose."""
    guard = SpotGuard(SpotSettings())
    t = 10 * NS
    guard.take_pose(pose(0, t, 1.0, 1.0), t, blade_on=True)
    assert guard.allows(t)
    spot = np.array([[1.1, 1.0, 0.02]], np.float32)
    guard.spotted(decision(0, t + 10 * MS, spot, spot), t + 10 * MS)
    assert not guard.allows(t + 10 * MS)
