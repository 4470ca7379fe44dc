"""A pose that says how sure it is (issue 32, the visual pose): trusted only when sure enough to place a spot.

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
from shared.pose import PoseChecks, PoseGate, TimedPose
from shared.spots import PlannerSettings

NS = 1_000_000_000
MS = 1_000_000


def visual(seq: int, t_ns: int, x: float, drift_sd: float, quality: float = 0.9, way: float = 0.4) -> Pose:
    return Pose(robot_id="mower", seq=seq, time_ns=t_ns, mono_ns=t_ns, x=x, y=1.0, heading=0.0, source="visual",
                covariance=(1e-4, 1e-4, 1e-4), quality=quality, drift_sd_m=drift_sd, drift_way_m=way)


def test_a_v1_pose_decodes_without_covariance_quality_or_drift():
    body = {"robot_id": "mower", "seq": 3, "time_ns": 1, "mono_ns": 2, "x": 1.0, "y": 2.0, "heading": 0.5, "source": "odometry"}
    back = decode(msgpack.packb({"schema": "biomow.Pose", "version": 1, "body": body}, use_bin_type=True), Pose)
    assert back.covariance is None and back.quality is None and back.drift_sd_m is None and back.source == "odometry"


def test_a_visual_pose_round_trips_with_its_covariance_and_quality():
    p = visual(0, NS, 0.5, 0.004, quality=0.7)
    assert decode(encode(p), Pose) == p
    assert msgpack.unpackb(encode(p))["version"] == Pose.VERSION == 2


@pytest.mark.parametrize("bad", [{"quality": 1.5}, {"quality": -0.1}, {"covariance": (-1.0, 0.0, 0.0)},
                                 {"covariance": (math.nan, 0.0, 0.0)}, {"covariance": (0.0, 1e30, 0.0)},
                                 {"drift_sd_m": 0.01}, {"drift_sd_m": -0.01, "drift_way_m": 0.4},
                                 {"drift_sd_m": 0.01, "drift_way_m": -0.4}],
                         ids=["quality-high", "quality-low", "variance-negative", "variance-nan", "variance-huge", "drift-without-way",
                              "drift-negative", "way-negative"])
def test_a_pose_with_a_quality_or_covariance_out_of_range_is_refused_at_decoding(bad):
    # each with its pair where it has one, so only the value named is out of range
    with pytest.raises(ValueError):
        Pose(robot_id="mower", seq=0, time_ns=0, mono_ns=0, x=0.0, y=0.0, heading=0.0, source="visual", **bad)


def drive(gate: PoseGate, n: int, drift_sd: float, quality: float = 0.9, t0: int = NS, x0: float = 0.0, way: float = 0.4):
    """A visual pose stream along +x at 0.3 m/s, 3 cm apart, each saying it drifted ``drift_sd`` over ``way``."""
    out = []
    for i in range(n):
        t, x = t0 + i * 100 * MS, x0 + 0.03 * i
        out.append(gate.judge(TimedPose(t, x, 1.0, 0.0), "visual", t, quality, (drift_sd, way)))
    return out


def test_a_visual_pose_sure_enough_is_trusted():
    assert all(v.use for v in drive(PoseGate(), 50, 0.006))


def test_a_pose_that_may_have_drifted_too_far_over_a_spots_way_is_refused_as_covariance():
    verdicts = drive(PoseGate(), 5, 0.02)  # 2 cm sd over 0.4 m: a spot would be missed
    assert not any(v.use for v in verdicts) and {v.refused for v in verdicts} == {"pose_covariance"}


@pytest.mark.parametrize("sd, way, use", [(0.008, 0.8, True), (0.016, 0.8, False), (0.004, 0.1, True), (0.006, 0.1, False)],
                         ids=["longer-way-fine", "longer-way-too-far", "shorter-way-fine", "shorter-way-too-far"])
def test_the_drift_is_read_at_a_spots_way(sd, way, use):
    """A drift said over another way counts at placement_m (0.4 m) as a random walk's: × √(0.4 / way)."""
    assert drive(PoseGate(), 1, sd, way=way)[0].use is use


def test_a_low_quality_pose_is_refused_and_casts_no_doubt_on_the_next():
    gate = PoseGate()
    assert all(v.use for v in drive(gate, 10, 0.005))
    low = drive(gate, 1, 0.005, quality=0.2, t0=NS + 10 * 100 * MS, x0=0.3)[0]
    assert not low.use and low.refused == "pose_quality"
    assert drive(gate, 1, 0.005, t0=NS + 11 * 100 * MS, x0=0.33)[0].use


def test_a_pose_without_drift_or_quality_is_not_judged_so():
    gate = PoseGate(PoseChecks(min_quality=0.99, max_placement_sd_m=1e-6))
    assert gate.judge(TimedPose(NS, 0.0, 0.0, 0.0), "odometry", NS).use


def guard_decision(seq: int, t_ns: int, ahead: np.ndarray, lawn: np.ndarray) -> Decision:
    ref = FrameRef(robot_id="mower", camera_id="cam0", seq=seq, capture_ns=t_ns, capture_mono_ns=t_ns)
    return Decision(frame=ref, stage="mow", density=1.0, tau=2.0, action="spare", reason="test", spots=ahead, lawn_spots=lawn)


@pytest.mark.parametrize("quality, drift_sd", [(0.2, 0.001), (0.9, 0.05)], ids=["low-quality", "drifted"])
def test_the_spot_guard_holds_by_time_on_a_visual_pose_it_does_not_trust(quality, drift_sd):
    guard = SpotGuard(SpotSettings(planner=PlannerSettings(latency_s=0, relay_s=0, slack_m=0, step_m=0)))
    t = 10 * NS
    assert guard.take_pose(visual(0, t, 1.0, 0.001), t, blade_on=False).use
    v = guard.take_pose(visual(1, t + 30 * MS, 1.0, drift_sd, quality=quality), t + 30 * MS, blade_on=False)
    assert not v.use and guard.pose is None  # as a stale pose
    ahead = np.array([[0.05, 0.0, 0.02]], np.float32)
    lawn = np.array([[1.05, 1.0, 0.02]], np.float32)
    now = t + 40 * MS
    assert guard.spotted(guard_decision(0, now, ahead, lawn), now) is False  # the frame's own hold, not lawn spots
    assert not guard.allows(now + 100 * MS)  # and the spot's time window holds the disc off as it passes
