"""Camera sources over the simulated lawn (shared.lawn): a robot drives it, each frame is the ground ahead of the blades.

Two sources share the drive:

- ``synthetic`` (the camera's default) drives a small lawn open-loop: the blades never cut, no
  bus is needed, so the camera runs with no files, hardware or other service. It drives in
  real time at a Landroid-class mower's 0.3 m/s by default, so ``biomow up``'s CPU figures are
  per metre of a real mower's drive (issue 22).
Both publish the robot's pose with each frame (``localisation/pose``; the sim source its truth,
drifting odometry, or none, as its ``pose`` setting says), as a localiser on a real robot would.

- ``sim`` closes the loop for ``biomow demo``: it listens to ``blade/state`` and, before moving
  on, waits (bounded) until the actuator has answered the previous frame, so the run goes in
  lock-step at whatever speed the pipeline manages and its result does not depend on the
  machine (``drive = "lock-step"``, its default). While the blades are on, the ground under them is cut (grass: mown, plants: lost).
  At the end it writes map.png and lawn.json into ``out_dir``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np
from pydantic import Field, model_validator

from services.camera.sources.base import Source, SourceSettingsBase
from shared.codec import DecodeError, decode
from shared.ground import HomographyModel, ViewModel
from shared.lawn import (
    Lawn,
    LawnSettings,
    OpticsSettings,
    PlantSettings,
    Pose,
    Robot,
    RobotSettings,
    SimCamera,
    SimSettings,
    SimSourceSettings,
    ViewSettings,
    camera_model,
    compute_metrics,
    cut_along,
    view_footprint,
)
from shared.lawn.odometry import Odometry
from shared.lawn.settings import DriveMode
from shared.lawn.cutting import stretches
from shared.messages import BladeState
from shared.messages import Pose as PoseMessage

if TYPE_CHECKING:
    from shared.inbox import Inbox
    from shared.runtime import Runtime

log = logging.getLogger("biomow.camera")

# A 4 × 3 m lawn draws in about half a second; a dozen patches then cover ~7 % of it and show in
# about one frame in five: rare enough for the density service to spare them.
_SYNTHETIC_LAWN_M = (4.0, 3.0)
_SYNTHETIC_STEP_M = 0.15  # travel between frames, as the sim source's default
_MAX_PATCHES = 5000  # what the lawn simulator places at most


class SyntheticSettings(SourceSettingsBase):
    """The default source: a robot driving a small simulated lawn open-loop."""

    type: Literal["synthetic"] = "synthetic"
    width: int = Field(default=455, ge=32, le=4096, description="frame width in pixels")
    height: int = Field(default=256, ge=32, le=4096, description="frame height in pixels")
    seed: int = Field(default=0, description="seed of the lawn and of the robot's drive")
    plant_patches: int = Field(default=12, ge=0, description=f"plant patches on the 4 × 3 m lawn (at most {_MAX_PATCHES} are drawn)")
    drive: DriveMode = Field(
        default="real-time",
        description="real-time: the robot drives speed_mps in wall-clock time, as a real mower under a real camera; "
        f"lock-step: {_SYNTHETIC_STEP_M} m per frame, whatever the rate (the same frames on every machine); standing: parked",
    )
    speed_mps: float = Field(default=0.3, gt=0, le=5, description="the robot's speed (a Landroid-class mower drives ~0.3 m/s)")
    optics: OpticsSettings = Field(default_factory=OpticsSettings, description="the simulated camera: preset easy (top-down) "
                                   "or real (its mount in perspective, light, blur, noise); shared.lawn.optics")

    @model_validator(mode="after")
    def _mount_sees_the_frame(self) -> SyntheticSettings:
        self.optics.check_frame(self.width, self.height)  # a frame too tall for the mount's tilt looks at the sky
        return self

    def sim(self) -> SimSettings:
        """The lawn, robot and view these settings stand for.

        The view keeps the sim's ground area (0.32 × 0.18 m by default) in the frame's aspect, so
        pixels stay square at any ``width × height``.
        """
        n = min(self.plant_patches, _MAX_PATCHES)
        width_m, height_m = _SYNTHETIC_LAWN_M
        lawn = LawnSettings(width_m=width_m, height_m=height_m, seed=self.seed, plants=PlantSettings(count=(n, n)))
        default = ViewSettings()
        area, aspect = default.width_m * default.depth_m, self.width / self.height
        view = default.model_copy(
            update={"width_m": math.sqrt(area * aspect), "depth_m": math.sqrt(area / aspect), "out_w": self.width, "out_h": self.height,
                    "optics": self.optics}
        )
        return SimSettings(lawn=lawn, robot=RobotSettings(seed=self.seed, speed_mps=self.speed_mps), view=view)


class LawnDrive:
    """A lawn drawn once and a robot driving it: what both lawn sources share.

    Args:
        step_m: the lock-step drive's travel per :meth:`advance` (one frame).
        drive: lock-step, real-time (``clock()`` time since the last :meth:`advance` × the robot's
            speed; the clock starts at the first call, not while the lawn is drawn) or standing.
    """

    def __init__(self, sim: SimSettings, step_m: float, drive: DriveMode = "lock-step",
                 clock: Callable[[], float] = time.monotonic) -> None:
        t0 = time.monotonic()
        self.lawn = Lawn.generate(sim.lawn)
        self.robot = Robot(sim.robot, self.lawn.width_m, self.lawn.height_m)
        self.view = sim.view
        self.camera = SimCamera(sim.view)
        self.drive = drive
        self._dt = step_m / sim.robot.speed_mps
        self._clock = clock
        self._t: float | None = None
        self.t_s = 0.0  # the drive's own time: the light changes with it
        log.info("simulated lawn %.1f × %.1f m drawn in %.1f s; %s drive", self.lawn.width_m, self.lawn.height_m,
                 time.monotonic() - t0, drive)

    def advance(self) -> list[Pose]:
        """Drive on (one step, the time since the last call, or not at all); the blade centre's waypoints along it."""
        if self.drive == "lock-step":
            dt = self._dt
        elif self.drive == "real-time":
            now = self._clock()
            dt = 0.0 if self._t is None else max(0.0, now - self._t)
            self._t = now
        else:
            dt = 0.0
        self.robot.step(dt)
        self.t_s += dt
        return self.robot.last_waypoints

    def look(self) -> np.ndarray:
        """The camera's view at the robot's pose (with the light, blur and noise ``view.optics`` asks for): ``out_h × out_w × 3`` uint8 BGR."""
        robot = self.robot
        speed = 0.0 if robot.turning or self.drive == "standing" else robot.speed_mps
        return self.camera.shoot(self.lawn, robot.pose, self.t_s, speed)

    @property
    def frame_paced(self) -> bool:
        """Whether the drive's time is its frames (lock-step): every frame one step, taken by the clock."""
        return self.drive == "lock-step"

    @property
    def view_depth_m(self) -> float:
        near, far = view_footprint(self.view)
        return far - near

    def camera_model(self) -> ViewModel | HomographyModel:
        """The model of the view it renders, exactly, for its frame size: the rectangle top-down, the mount's
        homography in perspective (ARCHITECTURE §4c: the camera describes itself)."""
        return camera_model(self.view)


class _LawnSource(Source):
    """A source over a :class:`LawnDrive` (``self._drive``, made on open): its pacing, depth and model are the drive's."""

    _drive: LawnDrive

    @property
    def frame_paced(self) -> bool:
        return self._drive.frame_paced

    def view_depth_m(self) -> float | None:
        return self._drive.view_depth_m

    def camera_model(self) -> ViewModel | HomographyModel:
        return self._drive.camera_model()


class SyntheticSource(_LawnSource):
    """Views of a simulated lawn along an open-loop drive; the lawn never changes. Publishes the true pose."""

    def __init__(self, settings: SyntheticSettings) -> None:
        super().__init__()
        self.settings = settings
        self._frames = 0

    def pose(self) -> tuple[float, float, float, str] | None:
        p = self._drive.robot.pose
        return p.x, p.y, p.heading, "truth"

    def _open(self) -> None:
        self._drive = LawnDrive(self.settings.sim(), _SYNTHETIC_STEP_M, self.settings.drive)

    def _drive_pose(self) -> tuple[float, float, float] | None:
        if self.frame_paced:
            return None
        p = self._drive.advance()[-1]
        return p.x, p.y, p.heading

    def _read(self) -> np.ndarray:
        if self._frames or not self.frame_paced:
            self._drive.advance()
        self._frames += 1
        return self._drive.look()


class SimSource(_LawnSource):
    """A simulated lawn in closed loop with the actuator; cut where the blades were on."""

    def __init__(self, settings: SimSourceSettings) -> None:
        super().__init__()
        self.settings = settings
        self._blade_on = False
        self._answered_seq = -1
        self._frames = 0
        self._inbox: Inbox | None = None
        self.poses: list[Pose] = []
        self.blade_flags: list[bool] = []
        self.late = 0
        self._answered_pose = -1
        self._pose_seq = 0

    def _open(self) -> None:
        self._drive = LawnDrive(self.settings.sim, self.settings.step_m, self.settings.drive)
        self._odometry = Odometry(self._drive.robot.pose, self.settings.odometry)

    def _drive_pose(self) -> tuple[float, float, float] | None:
        if self.frame_paced:
            return None
        self._drive_on()
        if self.settings.pose == "off":  # a robot that does not localise: the camera captures by clock
            return None
        p = self._drive.robot.pose if self.settings.pose == "truth" else self._odometry.pose
        return p.x, p.y, p.heading

    def _drive_on(self) -> None:
        """Real-time and standing: drive to now, cutting the way with the blade as the actuator last said (no waiting)."""
        self._drain(wait_for_seq=-1)
        waypoints = self._drive.advance()
        self._odometry.step(self._drive.robot.pose)
        cut_along(self._drive.lawn, waypoints, self.settings.sim.robot.blade_width_m, self._blade_on)

    def pose(self) -> tuple[float, float, float, str] | None:
        """The pose the settings publish: the truth, the drifting odometry's estimate, or none.

        With sub-steps the source publishes every pose itself (each stretch's and the frame's), so none here.
        """
        if self.settings.pose == "off" or self.settings.substep_m is not None:
            return None
        p = self._drive.robot.pose if self.settings.pose == "truth" else self._odometry.pose
        return p.x, p.y, p.heading, self.settings.pose

    def _attach(self, runtime: Runtime) -> None:
        """Listen to the actuator's BladeState on the camera's session (and publish the sub-steps' poses there)."""
        self._inbox = runtime.inbox(runtime.keys.blade_state, maxsize=256, overflow="drop-oldest")
        if self.settings.substep_m is not None:
            self._publish_pose = runtime.publisher(runtime.keys.pose)
            self._robot_id = runtime.settings.robot_id

    def _drain(self, wait_for_seq: int, wait_for_pose: int | None = None) -> None:
        """Take in every BladeState queued, waiting (bounded) for the one answering frame ``wait_for_seq`` (and pose ``wait_for_pose``)."""
        if self._inbox is None:
            return
        deadline = time.monotonic() + self.settings.lockstep_timeout_s
        while True:
            waiting = self._answered_seq < wait_for_seq or (wait_for_pose is not None and self._answered_pose < wait_for_pose)
            item = self._inbox.get(max(0.0, deadline - time.monotonic()) if waiting else 0.0)
            if item is None:
                if waiting:
                    self.late += 1
                return
            try:
                state = decode(item.payload, BladeState)
            except DecodeError:
                continue
            self._blade_on = state.on
            if state.frame is not None:
                self._answered_seq = max(self._answered_seq, state.frame.seq)
            if state.pose_seq is not None:
                self._answered_pose = max(self._answered_pose, state.pose_seq)

    def _read(self) -> np.ndarray:
        if not self.frame_paced:
            self._drive_on()
        elif self._frames:
            self._drain(wait_for_seq=self._frames - 1)
            waypoints = self._drive.advance()
            self._odometry.step(self._drive.robot.pose)
            if self.settings.substep_m is None:
                cut_along(self._drive.lawn, waypoints, self.settings.sim.robot.blade_width_m, self._blade_on)
            else:
                self._cut_in_stretches(waypoints)
        if self.settings.substep_m is not None:
            self._pose_out(self._drive.robot.pose)  # the frame's own pose, just before it is captured
        self.poses.append(self._drive.robot.pose)
        self.blade_flags.append(self._blade_on)
        self._frames += 1
        return self._drive.look()

    def _cut_in_stretches(self, waypoints: list[Pose]) -> None:
        """Each stretch cut with the blade the actuator answered for the pose at its start (lock-step per stretch)."""
        width = self.settings.sim.robot.blade_width_m
        for a, b in stretches(waypoints, self.settings.substep_m):
            seq = self._pose_out(a)
            self._drain(wait_for_seq=self._frames - 1, wait_for_pose=seq)
            cut_along(self._drive.lawn, [a, b], width, self._blade_on)

    def _pose_out(self, pose: Pose) -> int:
        """Publish ``pose`` (the truth: sub-steps need the planner to know where the blade is) as the next pose; its seq."""
        seq = self._pose_seq
        self._pose_seq += 1
        if self.settings.pose != "off":
            p = pose if self.settings.pose == "truth" else self._odometry.pose
            self._publish_pose(PoseMessage(robot_id=self._robot_id, seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(),
                                           x=p[0], y=p[1], heading=p[2], source=self.settings.pose))
        return seq

    def _close(self) -> None:
        if self.settings.out_dir is not None:
            self.write_outputs(self.settings.out_dir)

    def write_outputs(self, out_dir: Path) -> None:
        """map.png and lawn.json (the lawn's metrics after this run, frames, late blade answers)."""
        from shared.lawn import save_map  # matplotlib only when a map is drawn

        out_dir.mkdir(parents=True, exist_ok=True)
        metrics = compute_metrics(self._drive.lawn, self.poses)
        doc = {**metrics.to_dict(), "frames": self._frames, "late_blade_answers": self.late}
        (out_dir / "lawn.json").write_text(json.dumps(doc, indent=2, default=float))
        save_map(self._drive.lawn, self.poses, self.blade_flags, out_dir / "map.png", metrics=metrics)
        log.info("sim outputs written to %s", out_dir)
