"""Spare the spot on the real bus: the density's rarity map before its decision, and an actuator that lifts only over spots.

Real zenoh on loopback, the real density service and actuator in threads; the embedder is played
by a publisher of Embedding v2 with patches (the backbone's patches are tested in
tests/test_backbone_patches.py), the camera's pose by a publisher of Pose.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.actuator.service import main as actuator_main
from services.actuator.settings import ActuatorSettings
from services.actuator.spots import SpotSettings
from services.density.service import main as density_main
from services.density.settings import DensityServiceSettings
from shared.blade_rule import SafetySettings
from shared.codec import decode, encode
from shared.density.settings import DensitySettings, PatchSettings, PatrolSettings, SpareShareRule
from shared.keys import Keys
from shared.ground import ViewModel
from shared.messages import BladeState, CameraInfo, Decision, Embedding, FrameRef, Heartbeat, Pose, RarityMap, Stats
from shared.pose import PoseChecks
from shared.spots import PlannerSettings
from tests.harness import Collector, ServiceThread, Upstream, wait_matched, wait_until

KEYS = Keys()
GRID, C = (14, 14), 8


def ref(seq: int) -> FrameRef:
    return FrameRef(robot_id="mower", camera_id="front", seq=seq, capture_ns=time.time_ns(), capture_mono_ns=time.monotonic_ns())


def view(rng: np.random.Generator, flower: bool) -> np.ndarray:
    p = rng.normal(0, 1, (*GRID, C)).astype(np.float32)
    if flower:
        p[2:5, 6:9, 0] += 8.0  # far edge of the view, in the middle
    return p.astype(np.float16)


def density_with_patches(bus, tmp_path, **settings) -> ServiceThread:
    return ServiceThread(density_main, DensityServiceSettings(
        bus=bus, state_dir=tmp_path / "state", patrol=PatrolSettings(switch_after_n=20), recalibrate="never", heartbeat_hz=10,
        density=DensitySettings(k=5, update="none"),
        patches=PatchSettings(memory=600, min_patrol_views=10, tau=SpareShareRule(share=0.05)), **settings,
    )).start()


def describe_camera(client, model: ViewModel | None, size: tuple[int, int] = (455, 256)) -> None:
    """The camera's CameraInfo on camera/model, as the camera service publishes it after a frame."""
    pub = wait_matched(client.declare_publisher(KEYS.camera_model))
    pub.put(encode(CameraInfo(robot_id="mower", camera_id="front", time_ns=time.time_ns(), width=size[0], height=size[1],
                              model=model, origin="the synthetic source's own view")))


def density_stats(client) -> Stats:
    return decode(next(iter(client.get(KEYS.density_stats, timeout=5))).ok.payload.to_bytes(), Stats)


def test_the_density_publishes_a_rarity_map_with_its_spots_before_each_decision(bus, client, tmp_path):
    """No [camera] block: the camera's own model, heard on camera/model, places the spots, and the stats say so."""
    service = density_with_patches(bus, tmp_path)
    maps, decisions = Collector(client, KEYS.rarity, RarityMap), Collector(client, KEYS.decision, Decision)
    pub, poses = client.declare_publisher(KEYS.embedding), client.declare_publisher(KEYS.pose)
    rng = np.random.default_rng(0)
    try:
        wait_matched(pub)
        describe_camera(client, ViewModel(frame_size=(455, 256)))
        for seq in range(23):
            flower = seq == 22
            frame = ref(seq)
            poses.put(encode(Pose(robot_id="mower", seq=seq, time_ns=frame.capture_ns, mono_ns=frame.capture_mono_ns,
                                  x=2.0, y=1.0, heading=0.0)))
            pub.put(encode(Embedding(frame=frame, backbone="bb", weights_hash="h", dim=4, vector=rng.normal(5, 1, 4).astype(np.float32),
                                     inference_ms=1.0, view="whole", patches=view(rng, flower))))
            decisions.wait_for(seq + 1, timeout=15)
        last = decisions.messages[-1]
        assert last.stage == "mow" and last.spots is not None and last.action == "spare"
        rarity = maps.wait_where(lambda m: m.frame.seq == 22)
        assert rarity.spared[2:5, 6:9].all() and rarity.spared.sum() < 60  # the flower, its smoothed rim, some noise
        assert len(rarity.spots) == rarity.spared.sum()
        np.testing.assert_array_equal(last.spots, rarity.spots)  # the decision carries them: the blade never waits on the map
        np.testing.assert_array_equal(last.lawn_spots, rarity.lawn_spots)
        flower = np.zeros(GRID, bool)
        flower[2:5, 6:9] = True
        mine = flower[rarity.spared]  # spots come in the spared cells' row-major order
        forward, right = rarity.spots[mine, 0], rarity.spots[mine, 1]
        assert forward.min() > 0.3 and abs(float(right.mean())) < 0.05  # the far middle of the view: ahead, centred
        np.testing.assert_allclose(rarity.lawn_spots[mine, 0], 2.0 + forward, atol=1e-5)  # heading 0: ahead is +x
        grass = maps.wait_where(lambda m: m.frame.seq == 21)
        assert not grass.spared[2:5, 6:9].all() and grass.action in ("mow", "spare")
        detail = density_stats(client).detail
        said = detail.camera_model
        assert said.startswith("camera model view from camera 'front' on camera/model") and "455x256" in said
        ground = detail.rarity  # the share of the ground spared this session, beside the aim (issue 33 item 5)
        assert (ground.aim_share, ground.session_cells) == (0.05, 3 * 196) and 0 < ground.session_share < 1
    finally:
        service.shutdown()


def test_a_camera_model_for_another_frame_size_is_refused_and_every_view_spared_whole(bus, client, tmp_path):
    """The density's [camera] block was measured on 1280x720 frames; the camera sends 455x256: no spots, the blade stays off."""
    service = density_with_patches(bus, tmp_path, camera=ViewModel(frame_size=(1280, 720)))
    decisions = Collector(client, KEYS.decision, Decision)
    pub = wait_matched(client.declare_publisher(KEYS.embedding))
    rng = np.random.default_rng(0)
    try:
        describe_camera(client, ViewModel(frame_size=(455, 256)))
        for seq in range(23):
            pub.put(encode(Embedding(frame=ref(seq), backbone="bb", weights_hash="h", dim=4, vector=rng.normal(5, 1, 4).astype(np.float32),
                                     inference_ms=1.0, view="whole", patches=view(rng, seq % 2 == 0))))
            decisions.wait_for(seq + 1, timeout=15)  # one at a time: the patrol ends between two
        mowing = [d for d in decisions.messages if d.stage == "mow"]
        assert mowing and all(d.action == "spare" and d.spots is None for d in mowing)  # a frame-level spare: the actuator's hold
        assert "1280x720" in mowing[0].reason and "455x256" in mowing[0].reason
        stats = density_stats(client)
        assert stats.heartbeat.counters["rejected_camera_model"] == len(mowing)
        assert stats.detail.camera_model.startswith("camera model refused: the camera model is for 1280x720 frames")
    finally:
        service.shutdown()


def start_spot_actuator(router, client, pose: PoseChecks, answer_poses: bool = True):
    safety = SafetySettings(deadman_s=1.0, max_age_s=1.0, heartbeat_timeout_s=1.0, min_off_s=0.0, spare_hold_s=5.0)
    spots = SpotSettings(planner=PlannerSettings(latency_s=0.0, relay_s=0.0, slack_m=0.0, step_m=0.0), pose_max_age_s=0.5, pose=pose,
                         answer_poses=answer_poses)
    thread = ServiceThread(actuator_main, ActuatorSettings(bus=router.client_settings(), safety=safety, spots=spots,
                                                           watchdog={"enabled": False}, heartbeat_hz=10)).start()
    upstream = Upstream(client)
    states = Collector(client, KEYS.blade_state, BladeState)
    states.wait_for(1, timeout=15)  # the actuator is up and subscribed
    return thread, upstream, states


@pytest.fixture
def spot_actuator(router, client):
    # The tests place the robot where they like, faster than it drives: the pose checks' speed limits are off here.
    thread, upstream, states = start_spot_actuator(router, client, PoseChecks(max_speed_mps=None, max_turn_deg_s=None))
    yield client, upstream, states
    upstream.close()
    thread.shutdown()


@pytest.fixture
def checked_spot_actuator(router, client):
    """With the shipped pose checks."""
    thread, upstream, states = start_spot_actuator(router, client, PoseChecks())
    yield client, upstream, states
    upstream.close()
    thread.shutdown()


@pytest.mark.parametrize("answer_poses", [False, True])
def test_poses_are_answered_with_a_blade_state_only_where_asked(router, client, answer_poses):
    """Shipped (off), a 10 Hz pose stream is not echoed by 10 blade states a second (issue 34: every sample crosses the
    router to the camera, the recorder and the page); the demo's lock-step (on) gets an answer to each pose."""
    thread, upstream, states = start_spot_actuator(router, client, PoseChecks(max_speed_mps=None, max_turn_deg_s=None),
                                                   answer_poses=answer_poses)
    try:
        poses = wait_matched(client.declare_publisher(KEYS.pose))
        first = len(states.messages)
        for n in range(30):
            poses.put(encode(Pose(robot_id="mower", seq=n, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(),
                                  x=1.0 + 0.003 * n, y=1.0, heading=0.0)))
            if answer_poses:  # as the lock-step drive does: the next pose once this one is answered
                states.wait_where(lambda s, n=n: s.pose_seq == n)
            else:
                time.sleep(0.02)
        if not answer_poses:
            time.sleep(0.6)  # a periodic state (2 Hz) after the last pose
        answered = {s.pose_seq for s in states.messages[first:] if s.pose_seq is not None}
        if answer_poses:
            assert answered >= set(range(30)), f"poses left unanswered: {sorted(set(range(30)) - answered)}"
        else:
            assert len(answered) <= 4, f"{len(answered)} poses answered in 1.2 s at state_hz 2 with nothing changing"
            assert max(answered, default=-1) >= 25  # the periodic state still names a recent pose
    finally:
        upstream.close()
        thread.shutdown()


def spare_with_spots(upstream, seq: int, lawn_spots: np.ndarray | None) -> None:
    """A spare decision carrying its spots (``lawn_spots`` None: a frame-level spare)."""
    spots = None if lawn_spots is None else np.column_stack([np.zeros((len(lawn_spots), 2), np.float32), lawn_spots[:, 2]])
    upstream._decisions.put(encode(Decision(frame=ref(seq), stage="mow", density=1.0, tau=2.0, action="spare", reason="spots",
                                            spots=spots, lawn_spots=lawn_spots)))


def test_the_blade_runs_beside_a_spot_and_lifts_over_it(spot_actuator):
    client, upstream, states = spot_actuator
    poses = wait_matched(client.declare_publisher(KEYS.pose))

    def at(x: float, seq: int) -> None:
        poses.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(), x=x, y=1.0, heading=0.0)))

    spot = np.array([[3.0, 1.0, 0.02]], np.float32)
    seq = [0]

    def step(x: float) -> BladeState:
        """Pose, map and decision of one frame at ``x``; the blade once the actuator has all three."""
        n = seq[0]
        at(x, n)
        spare_with_spots(upstream, n, spot)
        seq[0] += 1
        answered = lambda s: s.pose_seq == n and s.frame is not None and s.frame.seq == n  # noqa: E731
        states.wait_where(answered)
        return [s for s in states.messages if answered(s)][-1]

    deadline = time.monotonic() + 30
    while not step(2.0).on:  # the upstream's tokens and heartbeats reach the actuator first
        seen = [(m.on, m.reason, m.pose_seq, m.frame and m.frame.seq) for m in states.messages[-6:]]
        assert time.monotonic() < deadline, f"the blade never came on a metre before the spot: {seen}"
    over = step(2.95)
    assert not over.on and over.reason == "spot"
    assert step(3.5).on  # past it again


def test_a_robot_faster_than_the_planners_margins_is_counted_one_within_them_is_not(checked_spot_actuator):
    """The planner's speed_max_mps (0.4) sizes every spot's margin: 0.3 m/s for 1.5 s counts nothing, 0.8 m/s then does."""
    client, upstream, states = checked_spot_actuator
    beats = Collector(client, KEYS.heartbeat("actuator"), Heartbeat)
    poses = wait_matched(client.declare_publisher(KEYS.pose))
    x, seq = 1.0, 0
    for speed, steps in ((0.3, 15), (0.8, 15)):
        for _ in range(steps):
            x += speed * 0.1
            poses.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(), x=x, y=1.0,
                                  heading=0.0, source="visual")))
            seq += 1
            time.sleep(0.1)
        if speed == 0.3:
            slow = beats.wait_for(len(beats.messages) + 1, timeout=10)[-1]  # a heartbeat after the slow part
            assert slow.counters.get("pose_over_speed_max", 0) == 0
    fast = beats.wait_where(lambda b: b.counters.get("pose_over_speed_max", 0) >= 5, timeout=10)
    assert fast.counters.get("rejected_pose_jump", 0) == 0  # 0.8 m/s is within the pose checks' 1.0: trusted, and too fast


def test_a_localiser_slower_than_pose_max_age_is_counted_and_named(checked_spot_actuator):
    """A moving robot's poses 0.5 s apart (over spots.pose_max_age_s, 0.3 s) are counted pose_slower_than_max_age."""
    client, upstream, states = checked_spot_actuator
    beats = Collector(client, KEYS.heartbeat("actuator"), Heartbeat)
    poses = wait_matched(client.declare_publisher(KEYS.pose))
    for seq in range(12):
        poses.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(), x=1.0 + 0.1 * seq,
                              y=1.0, heading=0.0, source="visual")))
        time.sleep(0.5)
    slow = beats.wait_where(lambda b: b.counters.get("pose_slower_than_max_age", 0) >= 2, timeout=10)
    assert slow.counters.get("rejected_pose_jump", 0) == 0


def test_a_spare_without_spots_holds_the_whole_frame(spot_actuator):
    client, upstream, states = spot_actuator
    wait_until(lambda: (upstream.decide("mow"), any(s.on for s in states.messages))[1], timeout=20, interval=0.05,
               what="the blade on")
    spare_with_spots(upstream, 500, None)
    states.wait_where(lambda s: s.frame is not None and s.frame.seq == 500 and not s.on, timeout=10)
    upstream._seq = 501
    upstream.decide("mow")  # within the frame's spare hold: the whole frame is spared, as without spots
    states.wait_where(lambda s: s.frame is not None and s.frame.seq == 501 and not s.on and s.reason == "spare", timeout=10)


def test_a_strangers_pose_and_spots_are_refused_counted_and_the_blade_comes_back(checked_spot_actuator):
    """Red team: a teleport to (99990, 99990) and a radius of 1e30 crashed the guard or held the blade off for good."""
    client, upstream, states = checked_spot_actuator
    beats = Collector(client, KEYS.heartbeat("actuator"), Heartbeat)
    poses = wait_matched(client.declare_publisher(KEYS.pose))
    seq = [0]

    def at(x: float) -> None:
        poses.put(encode(Pose(robot_id="mower", seq=seq[0], time_ns=time.time_ns(), mono_ns=time.monotonic_ns(), x=x, y=1.0, heading=0.0)))
        seq[0] += 1

    at(1.0)
    wait_until(lambda: (upstream.decide("mow"), any(s.on for s in states.messages))[1], timeout=20, interval=0.05, what="the blade on")
    at(99990.0)  # a teleport: refused, counted; the pose is stale now
    at(1.0)
    huge = np.array([[1.2, 1.0, 1e30]], np.float32)
    upstream._decisions.put(encode(Decision(frame=ref(900), stage="mow", density=1.0, tau=2.0, action="spare", reason="spots",
                                            spots=huge, lawn_spots=huge)))
    states.wait_where(lambda s: not s.on and s.reason == "malformed", timeout=10)
    counters = beats.wait_where(lambda b: b.counters.get("rejected_spots", 0) >= 1 and b.counters.get("rejected_pose_jump", 0) >= 1).counters
    assert counters["rejected_spots"] == 1 and counters["rejected_pose_jump"] == 1
    assert counters["relay_switches"] >= 2  # on, then off for the refused decision: every switch is counted
    upstream._seq = 901
    wait_until(lambda: (upstream.decide("mow"), states.messages[-1].on)[1], timeout=10, interval=0.05,
               what="the blade on again under plain mow decisions")
