"""Camera publisher settings.

How frames are taken (issue 22, shared/capture.py): ``capture = "travel"`` takes one each
``travel_step_m`` the mower drives, ``= view depth × (1 − overlap)`` unless set (0.18 m × 0.5 →
0.09 m: every spot seen twice), with ``floor_hz`` frames at least while the blade may be on and
``fps`` frames at most. The floor keeps the actuator's decisions fresh: one frame every
``1 / floor_hz`` s must stay within half of its ``min(safety.deadman_s, safety.max_age_s)``
(0.5 s shipped → ≥ 4 Hz; :func:`shared.capture.floor_problem`, checked on the shipped configs by
tests/test_capture_by_travel.py). ``capture = "clock"`` takes ``fps`` frames a second, as does
travel while no pose is known (the stats and heartbeat say so).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from services.camera.sources import SourceSettings, SyntheticSettings
from services.camera.visual import PosePublishing, VisualPoseSettings
from shared.capture import travel_step_m
from shared.ground import read_camera_file
from shared.keys import IDENT
from shared.pose import PoseChecks
from shared.runtime import ServiceSettings

#: the paper's view, 0.32 × 0.18 m of ground ahead of the blades: the depth when neither the settings nor the source give one.
DEFAULT_VIEW_DEPTH_M = 0.18


class CameraSettings(ServiceSettings):
    camera_id: str = Field(default="front", pattern=IDENT)
    source: SourceSettings = Field(default_factory=SyntheticSettings)
    fps: float = Field(default=10.0, ge=0, le=240, description="publish rate (travel: the ceiling); 0 = as fast as the source gives")
    capture: Literal["travel", "clock"] = Field(
        default="travel",
        description="travel: a frame each travel_step_m driven (pose from the source, the camera's own visual pose or localisation/pose), floor_hz at "
        "least while the blade may be on, fps at most; clock: fps frames a second (travel falls back to it without a pose)",
    )
    overlap: float = Field(default=0.5, ge=0, lt=1, description="share of the view depth consecutive frames share (travel)")
    view_depth_m: float | None = Field(
        default=None, gt=0, le=10,
        description=f"ground depth of the view along the heading, m; None: the simulated lawn's own, else {DEFAULT_VIEW_DEPTH_M}",
    )
    travel_step_m: float | None = Field(default=None, gt=0, le=5, description="travel between frames, m; None: view depth × (1 − overlap)")
    turn_deg: float = Field(default=5.0, gt=0, le=180, description="a frame once the mower drives on this far off the last frame's heading")
    floor_hz: float = Field(
        default=4.0, gt=0, le=240,
        description="frames at least this often while the blade may be on (on, or its state unknown): 1/floor_hz must stay "
        "within half the actuator's min(deadman_s, max_age_s); never more than fps, the ceiling",
    )
    ground_floor_hz: float = Field(
        default=1.5, gt=0, le=240,
        description="the floor while the actuator's blade/state says it judges by ground (issue 34: a trusted pose, views "
        "on the lawn): 1/ground_floor_hz must stay within half its spots.ground.deadman_s (1.5 s shipped → ≥ 1.33 Hz); "
        "1.5 Hz lets the travel step lead down to 0.135 m/s",
    )
    blade_timeout_s: float = Field(default=1.5, gt=0, le=30, description="a blade/state older than this is unknown: the blade may be on")
    pose_timeout_s: float = Field(default=1.0, gt=0, le=30, description="a pose (the camera's own or from localisation/pose) older than this counts as none")
    publish_pose: PosePublishing = Field(
        default="auto",
        description="the pose the camera publishes on localisation/pose: source (the simulated lawn's own: truth or odometry), "
        "visual (visual odometry on its raw frames, issue 32), off; auto: visual for device, video and synthetic, the "
        "closed-loop sim's own pose setting, none for a folder of photos or without a camera model",
    )
    visual: VisualPoseSettings = Field(default_factory=VisualPoseSettings, description="the visual pose's registration and noise")
    pose: PoseChecks = Field(
        default_factory=PoseChecks,
        description="what a pose (the camera's own or from localisation/pose) must be to pace the frames; a refused one counts as none "
        "(a frame every tick: no ground missed)",
    )
    model_file: Path | None = Field(
        default=None,
        description="this camera's model, as `biomow calibrate --save FILE` wrote it (a [camera] table), published on "
        "camera/model for every service; the simulated sources know their own",
    )
    jpeg_quality: int = Field(default=90, ge=1, le=100)
    max_frames: int | None = Field(default=None, ge=1, description="stop after this many frames (None: run on)")
    retry_s: float = Field(default=0.5, gt=0, le=60, description="pause after a source error before retrying")
    threads: int = Field(
        default=1, ge=1, le=64,
        description="OpenCV's worker threads (the sim render, resizing): at 455x256 a second thread saves nothing "
        "and wakes 6 times a frame; the frames are the same bytes either way",
    )

    @model_validator(mode="after")
    def _travel_has_a_ceiling(self) -> CameraSettings:
        if self.capture == "travel" and self.fps == 0:
            raise ValueError("capture = 'travel' polls the pose at fps, its ceiling, so fps = 0 (as fast as the source gives) "
                             "would spin; set fps > 0 (e.g. 10) or capture = 'clock'")
        return self

    @model_validator(mode="after")
    def _a_rest_keeps_the_pose_fresh(self) -> CameraSettings:
        rest = self.visual.rest
        if rest.on and self.publish_pose in ("auto", "visual") and rest.tick_s >= self.pose_timeout_s:
            raise ValueError(f"visual.rest.tick_s = {rest.tick_s:g} s: a resting camera's poses would come no more often than "
                             f"pose_timeout_s = {self.pose_timeout_s:g} s, so its own frames would fall back to the clock and wake "
                             "it at once; keep tick_s below pose_timeout_s (0.4 and 1.0 shipped)")
        return self

    @field_validator("model_file")
    @classmethod
    def _model_file_holds_a_model(cls, path: Path | None) -> Path | None:
        if path is not None:
            read_camera_file(path)  # checked before anything opens: a missing or bad file names itself and its key
        return path

    @model_validator(mode="after")
    def _simulated_sources_know_their_model(self) -> CameraSettings:
        if self.model_file is not None and self.source.type in ("synthetic", "sim"):
            raise ValueError(f"model_file: the {self.source.type} source publishes its own view as its camera model; "
                             "model_file is for a real camera (device, video, folder)")
        return self

    def step_m(self, source_depth_m: float | None = None) -> float:
        """Travel between frames: ``travel_step_m``, else the view depth (settings, the source's, the paper's) × (1 − overlap)."""
        if self.travel_step_m is not None:
            return self.travel_step_m
        return travel_step_m(self.view_depth_m or source_depth_m or DEFAULT_VIEW_DEPTH_M, self.overlap)
