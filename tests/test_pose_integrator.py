"""Visual and wheel steps into a lawn-frame pose with its covariance (issue 32 item 2): pure inputs, no images.

The steps here are made from the simulator's true drive (shared.lawn.Robot) with noise drawn as
each source's StepNoise says, and the wheels' from the sim's drifting Odometry model; what the
estimator itself achieves on images is docs/odometry.md's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.ground import to_lawn
from shared.lawn import Robot, RobotSettings
from shared.lawn.odometry import Odometry, OdometrySettings
from shared.pose_integrator import IntegratorSettings, PoseIntegrator, Step, fuse, wheel_step

MS = 1_000_000


def step(forward: float, right: float = 0.0, turn: float = 0.0, quality: float = 1.0, t_ns: int = 0) -> Step:
    return Step(forward, right, turn, quality, t_ns, (1e-6, 1e-6, 1e-6))


def test_forward_runs_along_the_heading_and_right_is_the_lawn_frames_right():
    integ = PoseIntegrator()
    integ.add(step(0.5))
    p = integ.add(step(0.0, 0.2))
    expected = to_lawn(np.array([0.0, 0.2]), (0.5, 0.0, 0.0), "y-down")
    assert (p.x, p.y, p.heading) == pytest.approx((*expected, 0.0))


@pytest.mark.parametrize("axes", ["y-down", "y-up"])
def test_a_square_of_quarter_turns_comes_back_to_its_start(axes):
    integ = PoseIntegrator(IntegratorSettings(lawn_axes=axes), start=(2.0, 1.0, 0.3))
    for _ in range(4):
        integ.add(step(1.0))
        integ.add(step(0.0, turn=math.pi / 2))
    p = integ.pose
    assert (p.x, p.y) == pytest.approx((2.0, 1.0), abs=1e-9) and p.heading == pytest.approx(0.3, abs=1e-9)


@pytest.mark.parametrize("axes", ["y-down", "y-up"])
def test_the_true_drive_as_steps_integrates_back_to_the_true_path(axes):
    robot = Robot(RobotSettings(seed=4), 6.0, 4.0)
    flip = 1.0 if axes == "y-down" else -1.0  # the same drive in a y-up frame: y and heading mirrored
    def seen(p): return (p.x, flip * p.y, flip * p.heading)
    integ = PoseIntegrator(IntegratorSettings(lawn_axes=axes), start=seen(robot.pose))
    before = seen(robot.pose)
    for i in range(1, 600):  # 0.5 s steps: 90 m with turns at the walls
        after = seen(robot.step(0.5))
        f, r, t, q, ns = wheel_step(before, after, 1.0, i * 500 * MS, axes)
        p = integ.add(Step(f, r, t, q, ns, (0.0, 0.0, 0.0)))
        before = after
    assert robot.turns > 5
    assert (p.x, p.y) == pytest.approx(after[:2], abs=1e-6)
    assert math.cos(p.heading - after[2]) == pytest.approx(1.0)


def test_the_covariance_grows_with_the_way_and_more_for_a_step_it_could_not_see():
    integ = PoseIntegrator()
    var = []
    for i in range(1, 21):
        p = integ.add(integ.visual(step(0.09, t_ns=i * 300 * MS)))
        var.append(p.variances[0] + p.variances[1])
    assert all(b > a for a, b in zip(var, var[1:]))
    assert np.all(np.linalg.eigvalsh(p.covariance) >= -1e-15)
    good = integ.visual(step(0.09, quality=0.9, t_ns=21 * 300 * MS))
    blind = integ.visual(step(0.0, quality=0.0, t_ns=21 * 300 * MS))  # a lift: the registration saw nothing
    assert sum(blind.variance[:2]) > 100 * sum(good.variance[:2])
    assert math.sqrt(blind.variance[0]) == pytest.approx(0.3 * 0.6 + 0.0002 / 0.05)  # the way it could have gone in 0.3 s, and its floor


def test_fusing_takes_each_component_by_its_weight_and_either_alone_is_itself():
    a = Step(0.10, 0.0, 0.02, 0.9, 5, (1e-4, 1e-4, 1e-4))
    b = Step(0.08, 0.01, 0.00, 0.6, 5, (1e-4, 4e-4, 1e-2))
    f = fuse(a, b)
    assert f.forward_m == pytest.approx(0.09) and f.right_m == pytest.approx(0.002)
    assert f.turn_rad == pytest.approx(0.02 * 100 / 101)
    assert all(v <= min(x, y) for v, x, y in zip(f.variance, a.variance, b.variance)) and f.quality == 0.9
    assert fuse(a, None) is a and fuse(None, b) is b and fuse(None, None) is None


def drives(seed: int, n: int = 300):
    """The true poses of a 0.3 s-step drive (27 m), and the sim's drifting wheel odometry along it."""
    robot = Robot(RobotSettings(seed=seed), 6.0, 4.0)
    odo = Odometry(robot.pose, OdometrySettings(seed=seed))
    truth, wheels = [robot.pose], [robot.pose]
    for _ in range(n):
        wheels.append(odo.step(robot.step(0.3)))
        truth.append(robot.pose)
    return truth, wheels


def visual_steps(truth, integ: PoseIntegrator, rng: np.random.Generator):
    """The true steps with the noise the visual StepNoise says (a perfect model of the estimator's errors)."""
    out = []
    for i, (a, b) in enumerate(zip(truth, truth[1:]), start=1):
        f, r, t, _, ns = wheel_step(a, b, 1.0, i * 300 * MS)
        var = integ.settings.visual.variance(f, r, 1.0, 0.3)
        noise = rng.standard_normal(3) * np.sqrt(var)
        out.append(Step(f + noise[0], r + noise[1], t + noise[2], 1.0, ns, var))
    return out


def run(truth, wheels, seed: int, use_visual: bool, use_wheels: bool, settings: IntegratorSettings | None = None) -> tuple[float, float]:
    """(position error at the end, its normalised square against the covariance) of one drive."""
    integ = PoseIntegrator(settings, start=truth[0])
    vis = visual_steps(truth, integ, np.random.default_rng(seed))
    for i, v in enumerate(vis):
        w = integ.wheel(type("W", (), dict(zip(("forward_m", "right_m", "turn_rad", "quality", "mono_ns"),
                                              wheel_step(wheels[i], wheels[i + 1], 1.0, v.mono_ns))))) if use_wheels else None
        p = integ.add(fuse(v if use_visual else None, w))
    err = np.array([p.x - truth[-1].x, p.y - truth[-1].y])
    return float(np.hypot(*err)), float(err @ np.linalg.solve(p.covariance[:2, :2], err))


def test_fused_steps_drift_no_more_than_the_better_source_and_the_covariance_says_how_far():
    """Shipped noise models: the visual steps' drawn as theirs says, the wheels' from the sim's own drifting Odometry."""
    results = {k: [run(*drives(s), s, *k) for s in range(24)] for k in [(True, False), (False, True), (True, True)]}
    rms = {k: math.sqrt(np.mean([e ** 2 for e, _ in r])) for k, r in results.items()}
    assert rms[(True, True)] < 0.5 * rms[(True, False)] and rms[(True, True)] < 1.1 * rms[(False, True)]
    nees = np.mean([n for _, n in results[(True, False)]])
    assert 0.8 < nees < 4.0  # the visual steps' noise drawn exactly as their model says: ≈ 2 (two dims)


if __name__ == "__main__":  # the figures the commit message quotes
    for k in [(True, False), (False, True), (True, True)]:
        r = [run(*drives(s), s, *k) for s in range(24)]
        print(k, "rms end error %.3f m" % math.sqrt(np.mean([e ** 2 for e, _ in r])), "mean NEES %.2f" % np.mean([n for _, n in r]))


def test_the_drift_over_a_spots_way_stays_bounded_while_the_covariance_from_the_start_grows():
    integ = PoseIntegrator()
    drifts, sds = [], []
    for i in range(1, 400):  # 36 m in 9 cm steps, with a 30 deg turn every 2 m
        p = integ.add(integ.visual(step(0.09, turn=math.radians(30) if i % 22 == 0 else 0.0, t_ns=i * 300 * MS)))
        drifts.append(p.drift_sd_m * math.sqrt(0.4 / max(p.drift_way_m, 0.04)))  # at a spot's way, as the gate reads it
        sds.append(math.sqrt(p.variances[0] + p.variances[1]))
        assert i * 0.09 < 0.4 or 0.4 - 0.09 <= p.drift_way_m <= 0.8 + 0.09  # one to two spots' way, less a step at most
    assert sds[-1] > 20 * max(drifts[100:])  # metres of way lever the old heading's doubt; a spot's way does not see it
    assert max(drifts[100:]) < 0.01  # the shipped visual noise places a spot within the gate's 1 cm sd
    assert max(drifts[100:]) == pytest.approx(min(drifts[100:]), rel=0.5)  # steady: the same way, the same drift


def test_a_blind_step_shows_in_the_drift_for_a_spots_way_then_leaves_it():
    integ = PoseIntegrator()
    t = 0
    for _ in range(20):
        t += 300 * MS
        integ.add(integ.visual(step(0.09, t_ns=t)))
    before = integ.pose.drift_sd_m
    t += 300 * MS
    after = integ.add(integ.visual(step(0.0, quality=0.0, t_ns=t))).drift_sd_m  # a lift: nothing seen
    assert after > 0.1 > 10 * before
    later = []
    for _ in range(20):
        t += 300 * MS
        later.append(integ.add(integ.visual(step(0.09, t_ns=t))).drift_sd_m)
    assert all(d > 0.1 for d in later[:4])  # 0.36 m on: spots seen before the lift are still misplaced
    assert later[-1] < 2 * before  # 1.8 m on: both copies restarted since


@pytest.mark.parametrize("axes", ["y-down", "y-up"])
def test_a_visual_step_moves_the_pose_as_the_estimator_says_it_should(axes):
    """The estimator's own VisualStep convention (shared.visual_odometry.advance), both lawn frames."""
    from shared.visual_odometry import VisualStep, advance

    start = (1.0, 2.0, 0.7)
    integ = PoseIntegrator(IntegratorSettings(lawn_axes=axes), start=start)
    pose = start
    for i, (f, r, t) in enumerate([(0.09, 0.002, 0.01), (0.0, 0.0, -0.2), (0.05, -0.01, 0.0)], start=1):
        step = VisualStep(f, r, t, 0.9, i * 100 * MS)
        p = integ.add(integ.visual(step))
        pose = advance(pose, step, axes)
    assert (p.x, p.y, p.heading) == pytest.approx(pose)


@pytest.mark.parametrize("fps", [5, 10, 30])
def test_a_camera_meeting_the_targets_at_any_rate_states_a_drift_the_gate_trusts(fps):
    """The drift a visual pose states over a spot's way comes from its noise model, whose floors are per step: a faster
    camera gathers more of them, yet stays under the gate's 1 cm at 0.3 m/s up to 30 fps."""
    from shared.pose import PoseGate, TimedPose

    step_m = 0.3 / fps
    integ, gate = PoseIntegrator(), PoseGate()
    for i in range(1, round(3.0 / step_m)):
        t = round(i * 1e9 / fps)
        p = integ.add(integ.visual(step(step_m, t_ns=t)))
        assert gate.judge(TimedPose(t, p.x, p.y, p.heading), "visual", t, p.quality, (p.drift_sd_m, p.drift_way_m)).use
