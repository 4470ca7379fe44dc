"""A pose that says how sure it is (issue 32, the visual pose): trusted only when sure enough for a spot's placement.

Pure: the gate and the actuator's spot guard with an explicit clock; the message's v1 still decodes.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from services.actuator.spots import SpotGuard, SpotSettings
from shared.codec import decode, encode
from shared.messages import Decision, FrameRef, Pose
from shared.pose import CovarianceWindow, PoseChecks, PoseGate, TimedPose
from shared.spots import PlannerSettings

NS = 1_000_000_000
MS = 1_000_000


def visual(seq: int, t_ns: int, x: float, var_xy: float, quality: float = 0.9, var_h: float = 0.0) -> Pose:
    return Pose(robot_id="mower", seq=seq, time_ns=t_ns, mono_ns=t_ns, x=x, y=1.0, heading=0.0, source="visual",
                covariance=(var_xy / 2, var_xy / 2, var_h), quality=quality)


def test_a_v1_pose_decodes_without_covariance_or_quality():
    body = {"robot_id": "mower", "seq": 3, "time_ns": 1, "mono_ns": 2, "x": 1.0, "y": 2.0, "heading": 0.5, "source": "odometry"}
    back = decode(msgpack.packb({"schema": "biomow.Pose", "version": 1, "body": body}, use_bin_type=True), Pose)
    assert back.covariance is None and back.quality is None and back.source == "odometry"


def test_a_visual_pose_round_trips_with_its_covariance_and_quality():
    p = visual(0, NS, 0.5, 1e-4, quality=0.7, var_h=1e-5)
    assert decode(encode(p), Pose) == p
    assert msgpack.unpackb(encode(p))["version"] == Pose.VERSION == 2


@pytest.mark.parametrize("field, value", [("quality", 1.5), ("quality", -0.1), ("covariance", (-1.0, 0.0, 0.0)),
                                          ("covariance", (math.nan, 0.0, 0.0)), ("covariance", (0.0, 1e30, 0.0))],
                         ids=["quality-high", "quality-low", "variance-negative", "variance-nan", "variance-huge"])
def test_a_pose_with_a_quality_or_covariance_out_of_range_is_refused_at_decoding(field, value):
    with pytest.raises(ValueError):
        Pose(robot_id="mower", seq=0, time_ns=0, mono_ns=0, x=0.0, y=0.0, heading=0.0, source="visual", **{field: value})


def drive(gate: PoseGate, n: int, grow_per_m: float, quality: float = 0.9, t0: int = NS, x0: float = 0.0, var0: float = 0.0):
    """A visual pose stream along +x at 0.3 m/s, 3 cm apart, whose position variance grows ``grow_per_m`` m² per metre."""
    out = []
    for i in range(n):
        t, x = t0 + i * 100 * MS, x0 + 0.03 * i
        v = gate.judge(TimedPose(t, x, 1.0, 0.0), "visual", t, quality, (var0 + grow_per_m * (x - x0) / 2,) * 2 + (0.0,))
        out.append(v)
    return out


def test_a_visual_pose_sure_enough_is_trusted_however_far_it_drove():
    """The covariance from the patrol's start grows for ever; its growth over a spot's way is what counts."""
    gate = PoseGate()
    grow = 0.006 ** 2 / 0.4  # 6 mm sd over the 0.4 m a spot travels
    assert all(v.use for v in drive(gate, 500, grow))  # 15 m: 9 cm sd from the start, trusted all along


def test_a_pose_that_grows_too_uncertain_over_a_spots_way_is_refused_as_covariance():
    verdicts = drive(PoseGate(), 50, 0.02 ** 2 / 0.4)  # 2 cm sd over 0.4 m: a spot would be missed
    assert all(not v.use for v in verdicts[1:]) and {v.refused for v in verdicts[1:]} == {"pose_covariance"}


def test_a_low_quality_pose_is_refused_and_casts_no_doubt_on_the_next():
    gate = PoseGate()
    grow = 0.005 ** 2 / 0.4
    assert all(v.use for v in drive(gate, 10, grow))
    low = drive(gate, 1, grow, quality=0.2, t0=NS + 10 * 100 * MS, x0=0.3, var0=grow * 0.3)[0]
    assert not low.use and low.refused == "pose_quality"
    assert drive(gate, 1, grow, t0=NS + 11 * 100 * MS, x0=0.33, var0=grow * 0.33)[0].use


def test_a_bad_step_keeps_poses_untrusted_until_the_robot_drove_past_the_ground_it_blurred():
    """A bump adds 2 cm sd at once: every spot seen before it is misplaced until the disc passed it."""
    window = CovarianceWindow(0.4)
    grown = []
    for i in range(40):
        x = 0.03 * i
        var = 1e-6 * x + (0.02 ** 2 if i >= 10 else 0.0)
        grown.append(window.add(x, 1.0, (var / 2, var / 2, 0.0)))
    assert max(grown[:10]) < 0.001
    assert all(g > 0.019 for g in grown[10:23])  # 0.4 m after the bump (13 steps) the jump is still in the window
    assert all(g < 0.001 for g in grown[25:])  # once it has driven past: only the steady growth


def test_heading_variance_counts_at_the_spots_lever():
    window = CovarianceWindow(0.4)
    window.add(0.0, 0.0, (0.0, 0.0, 0.0))
    assert window.add(0.4, 0.0, (0.0, 0.0, math.radians(2) ** 2)) == pytest.approx(0.4 * math.radians(2))
    assert window.add(0.4, 0.0, (0.0, 0.0, math.radians(2) ** 2)) == pytest.approx(0.4 * math.radians(2))  # standing: no more


def test_a_pose_without_covariance_or_quality_is_not_judged_so():
    gate = PoseGate(PoseChecks(min_quality=0.99, max_placement_sd_m=1e-6))
    assert gate.judge(TimedPose(NS, 0.0, 0.0, 0.0), "odometry", NS).use


def guard_decision(seq: int, t_ns: int, ahead: np.ndarray, lawn: np.ndarray) -> Decision:
    ref = FrameRef(robot_id="mower", camera_id="cam0", seq=seq, capture_ns=t_ns, capture_mono_ns=t_ns)
    return Decision(frame=ref, stage="mow", density=1.0, tau=2.0, action="spare", reason="test", spots=ahead, lawn_spots=lawn)


@pytest.mark.parametrize("quality, var_xy", [(0.2, 1e-6), (0.9, 0.05 ** 2)], ids=["low-quality", "covariance-grown"])
def test_the_spot_guard_holds_by_time_on_a_visual_pose_it_does_not_trust(quality, var_xy):
    guard = SpotGuard(SpotSettings(planner=PlannerSettings(latency_s=0, relay_s=0, slack_m=0, step_m=0)))
    t = 10 * NS
    assert guard.take_pose(visual(0, t, 1.0, 0.0), t, blade_on=False).use
    v = guard.take_pose(visual(1, t + 30 * MS, 1.0, var_xy, quality=quality), t + 30 * MS, blade_on=False)
    assert not v.use and guard.pose is None  # as a stale pose
    ahead = np.array([[0.05, 0.0, 0.02]], np.float32)
    lawn = np.array([[1.05, 1.0, 0.02]], np.float32)
    now = t + 40 * MS
    assert guard.spotted(guard_decision(0, now, ahead, lawn), now) is False  # the frame's own hold, not lawn spots
    assert not guard.allows(now + 100 * MS)  # and the spot's time window holds the disc off as it passes
