"""Frames by travel miss no ground: the capture rule the camera uses, on a simulated drive (no bus).

A robot drives a lawn with speed changes and turns on the spot; the camera polls
:class:`shared.capture.TravelRule` at its ceiling rate, exactly as services/camera does. Every
1 cm cell of ground the blade passes over must have been inside some frame's view
(``shared.lawn.view_corners``) before the disc reached it. The only ground no camera looking
ahead of the blades can see in time is the blind zone after a turn on the spot (or the start):
the disc's first ``ahead − depth/2`` (the view's near edge), plus the rule's guard against a
standing localiser's jitter (``RESUME_SHARE × step``) and one poll of travel. Outside
it the coverage must be 100 %; the figures, and those of a clock camera at the ceiling over the
same drive (which sees a little more inside the blind zones, from its frames during the turn),
are printed (``pytest -s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from shared.capture import RESUME_SHARE, TravelRule, floor_problem, travel_step_m
from shared.lawn import Robot, RobotSettings, ViewSettings, view_corners

FPS = 10.0  # the camera's ceiling: one poll of the rule per tick
SUB = 10  # robot sub-steps per tick, for the blade's reach times
CELL = 0.01
VIEW = ViewSettings()  # 0.32 × 0.18 m, 0.3 m ahead: the synthetic source's view at 455 × 256
LAWN = (3.0, 2.0)
SPEEDS = [(0.0, 0.3), (12.0, 0.6), (22.0, 0.15), (30.0, 1.0), (38.0, 0.45), (48.0, 0.3)]  # (from s, m/s)
DRIVE_S = 60.0


@dataclass
class Coverage:
    swath_cells: int
    blind_cells: int
    seen_in_time: int  # of all swath cells
    seen_in_time_outside_blind: int
    frames: int
    counts: dict[str, int]
    metres: float

    @property
    def outside_blind(self) -> float:
        return self.seen_in_time_outside_blind / (self.swath_cells - self.blind_cells)

    @property
    def overall(self) -> float:
        return self.seen_in_time / self.swath_cells


def _in_view(pose, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Which ground points lie inside the view rectangle at ``pose`` (by its four corners)."""
    c = view_corners(pose, VIEW)
    edges = list(zip(c, np.roll(c, -1, axis=0)))
    sign = np.sign(sum(a[0] * b[1] - b[0] * a[1] for a, b in edges))  # the corners' winding
    inside = np.ones(xs.shape, bool)
    for a, b in edges:  # convex: inside is on the same side of every edge
        inside &= sign * ((b[0] - a[0]) * (ys - a[1]) - (b[1] - a[1]) * (xs - a[0])) >= -1e-9
    return inside


def drive(capture: str, blade_on: bool = True) -> Coverage:
    """Drive the lawn for DRIVE_S seconds, frames by ``capture`` ("travel" or "clock"); coverage of the swath."""
    robot = Robot(RobotSettings(seed=4), *LAWN)
    r = robot.settings.blade_width_m / 2
    near = VIEW.ahead_m - VIEW.depth_m / 2
    rule = TravelRule(step_m=travel_step_m(VIEW.depth_m, 0.5), floor_s=0.25)
    rows, cols = round(LAWN[1] / CELL), round(LAWN[0] / CELL)
    gx, gy = np.meshgrid((np.arange(cols) + 0.5) * CELL, (np.arange(rows) + 0.5) * CELL)
    seen = np.full((rows, cols), np.inf)  # time a frame first showed the cell
    reach = np.full((rows, cols), np.inf)  # time the disc first covered it
    blind = np.zeros((rows, cols), bool)  # reached within the blind zone after a turn
    since_turn = 0.0  # travel since the robot last turned on the spot (or started)
    resume: float | None = None  # bound on the travel before the first view the new way (set at the first poll after the turn)
    frames, dt, counts = 0, 1.0 / FPS / SUB, {"travel": 0, "turn": 0, "floor": 0, "clock": 0}
    speeds = list(SPEEDS)
    for i in range(round(DRIVE_S * FPS * SUB) + 1):
        t = i * dt
        if speeds and t >= speeds[0][0] - 1e-9:
            robot.speed_mps = speeds.pop(0)[1]
        if i:
            before = robot.odometer_m
            robot.step(dt)
            since_turn = 0.0 if robot.turning else since_turn + robot.odometer_m - before
            resume = None if robot.turning else resume
        p = robot.pose
        if i % SUB == 0:  # a poll of the camera's loop
            if resume is None and not robot.turning:  # the rule's jitter guard, then at most one more poll
                resume = RESUME_SHARE * rule.step_m + robot.speed_mps / FPS
            pose = (p.x, p.y, p.heading)
            reason = rule.due(pose, t, blade_on) if capture == "travel" else "clock"
            if reason is not None:
                rule.took(reason, pose if capture == "travel" else None, t)
                frames += 1
                counts[reason] += 1
                box = _box(p, VIEW.ahead_m + VIEW.depth_m, rows, cols)
                sub = _in_view(p, gx[box], gy[box]) & np.isinf(seen[box])
                seen[box][sub] = t
        box = _box(p, r, rows, cols)
        new = ((gx[box] - p.x) ** 2 + (gy[box] - p.y) ** 2 <= r * r) & np.isinf(reach[box])
        reach[box][new] = t
        blind[box][new] = resume is None or since_turn < near + resume
    swath = np.isfinite(reach)
    in_time = swath & (seen < reach)
    return Coverage(int(swath.sum()), int((swath & blind).sum()), int(in_time.sum()), int((in_time & ~blind).sum()),
                    frames, counts, robot.odometer_m)


def _box(p, radius: float, rows: int, cols: int) -> tuple[slice, slice]:
    c0, c1 = max(0, int((p.x - radius) / CELL)), min(cols, int((p.x + radius) / CELL) + 2)
    r0, r1 = max(0, int((p.y - radius) / CELL)), min(rows, int((p.y + radius) / CELL) + 2)
    return slice(r0, r1), slice(c0, c1)


@pytest.fixture(scope="module")
def clock_drive() -> Coverage:
    return drive("clock")


@pytest.mark.parametrize("blade_on", [True, False], ids=["blade-on-floor", "blade-off-travel-only"])
def test_every_spot_the_blade_passes_was_seen_before_it_got_there(blade_on, clock_drive):
    travel = drive("travel", blade_on)
    print(f"\n{'blade on' if blade_on else 'blade off'}: {travel.metres:.1f} m over {DRIVE_S:.0f} s, swath {travel.swath_cells} cells, "
          f"blind zones after turns {100 * travel.blind_cells / travel.swath_cells:.1f} %; seen before the blade: "
          f"travel {100 * travel.outside_blind:.2f} % outside blind zones ({100 * travel.overall:.1f} % overall) with "
          f"{travel.frames} frames {travel.counts}; clock at {FPS:g} fps {100 * clock_drive.outside_blind:.2f} % "
          f"({100 * clock_drive.overall:.1f} % overall) with {clock_drive.frames} frames")
    assert turns_happened(), "the drive must include turns on the spot"
    assert travel.seen_in_time_outside_blind == travel.swath_cells - travel.blind_cells  # 100 %, no ground missed
    assert travel.frames < 0.6 * clock_drive.frames
    assert travel.counts["travel"] > 0 and travel.counts["turn"] > 0
    assert (travel.counts["floor"] > 0) == blade_on


def turns_happened() -> bool:
    robot = Robot(RobotSettings(seed=4), *LAWN)
    robot.step(DRIVE_S)
    return robot.turns >= 5


def _poll(rule: TravelRule, poses, blade_on: bool, hz: float = FPS) -> list[str]:
    taken = []
    for i, pose in enumerate(poses):
        reason = rule.due(pose, i / hz, blade_on)
        if reason is not None:
            rule.took(reason, pose, i / hz)
            taken.append(reason)
    return taken


def test_a_standing_mower_sends_only_the_floor_and_nothing_with_the_blade_off():
    rng = np.random.default_rng(0)
    jitter = [(1.0 + 0.005 * rng.standard_normal(), 1.0 + 0.005 * rng.standard_normal(), 0.02 * rng.standard_normal())
              for _ in range(100)]  # 10 s of a localiser's noise on a standing mower
    on = _poll(TravelRule(step_m=0.09, floor_s=0.25), jitter, blade_on=True)
    off = _poll(TravelRule(step_m=0.09, floor_s=0.25), jitter, blade_on=False)
    assert on[0] == "travel" and set(on[1:]) == {"floor"} and 30 <= len(on) <= 41  # 4 Hz at 10 Hz polls: every 3rd
    assert off == ["travel"]


def test_turning_on_the_spot_sends_only_the_floor_then_a_turn_frame_when_it_drives_on():
    spin = [(1.0, 1.0, math.radians(12 * i)) for i in range(11)]  # 120 °/s for 1 s; the last floor frame at 108°
    away = [(1.0 + 0.03 * (i + 1) * math.cos(spin[-1][2]), 1.0 + 0.03 * (i + 1) * math.sin(spin[-1][2]), spin[-1][2])
            for i in range(2)]
    taken = _poll(TravelRule(step_m=0.09, floor_s=0.25), spin + away, blade_on=True)
    assert taken[0] == "travel" and set(taken[1:-1]) == {"floor"} and taken[-1] == "turn"


def test_the_step_is_the_view_depth_less_the_overlap():
    assert travel_step_m(0.18, 0.5) == pytest.approx(0.09)
    assert travel_step_m(0.18, 0.0) == pytest.approx(0.18)
    with pytest.raises(ValueError, match="overlap"):
        travel_step_m(0.18, 1.0)


def test_the_shipped_floor_keeps_the_shipped_deadman_fed():
    from services.actuator.settings import ActuatorSettings
    from services.camera.settings import CameraSettings
    from shared.config import load_settings

    camera = load_settings(CameraSettings, "configs/camera.toml", environ={})
    safety = load_settings(ActuatorSettings, "configs/actuator.toml", environ={}).safety
    assert floor_problem(camera.floor_hz, safety.deadman_s, safety.max_age_s) is None
    assert "floor_hz >= 4" in floor_problem(2.0, safety.deadman_s, safety.max_age_s)


def test_the_ground_floor_keeps_the_ground_deadman_fed_and_the_travel_step_leads_it():
    """With the ground rule (issue 34) the camera's ground_floor_hz feeds spots.ground.deadman_s, and at the planner's
    slowest mowing speed a frame by travel comes before a floor frame would: no floor frames while mowing."""
    from services.actuator.settings import ActuatorSettings
    from services.camera.settings import CameraSettings
    from shared.config import load_settings
    from shared.ground_cover import GroundSettings

    camera = load_settings(CameraSettings, "configs/camera.toml", environ={})
    actuator = load_settings(ActuatorSettings, "configs/actuator.toml", environ={})
    ground = actuator.spots.ground or GroundSettings()
    safety = actuator.safety
    assert floor_problem(camera.ground_floor_hz, ground.deadman_s, safety.max_age_s + ground.deadman_s) is None
    assert camera.step_m() / actuator.spots.planner.speed_min_mps <= 1 / camera.ground_floor_hz
    rule = TravelRule(step_m=camera.step_m(), floor_s=1 / camera.floor_hz)
    reasons = []
    for tick in range(200):  # 20 s at 10 Hz polls, 0.15 m/s, the blade on and judged by ground
        t = tick / 10
        reason = rule.due((0.15 * t, 0.0, 0.0), t, True, floor_s=1 / camera.ground_floor_hz)
        if reason is not None:
            rule.took(reason, (0.15 * t, 0.0, 0.0), t)
            reasons.append(reason)
    assert "floor" not in reasons and len(reasons) >= 0.15 * 20 / 0.12
