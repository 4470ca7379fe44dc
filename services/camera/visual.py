"""The camera's own pose (issue 32): visual odometry on the frames it takes, published on ``localisation/pose``.

It runs here, in the camera process, on the raw frame before its JPEG: no decode, no second copy
of the image on the bus, the capture time exact (docs/odometry.md, "Where the visual pose
runs"). Each frame is registered against the last (shared.visual_odometry), the step fused with
the source's wheel odometry where it has one (the sim's drifting Odometry; shared.pose_integrator)
and integrated in the lawn frame from the camera's first frame, the start of the session's drive;
the pose carries source ``visual``, its covariance and the step's quality, so every consumer's
PoseGate can refuse it when unsure (the spot guard then holds by time).

``publish_pose`` says which pose the camera publishes: ``source`` the source's own (the sim's
truth or odometry), ``visual`` this one, ``off`` none; ``auto`` is ``visual`` for a drive seen
by a camera (``device``, ``video``, ``synthetic``), the source's own for the closed-loop ``sim``
(whose ``pose`` setting the demo and the season's checks use), none for a ``folder`` of photos
(no drive to follow) and none where the camera has no model to register the ground with (a
real camera not yet calibrated: said once in the log).
"""

from __future__ import annotations

import time
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from services.camera.rest import RestSettings
from services.camera.stride import StrideSettings
from shared.ground import HomographyModel, ViewModel
from shared.messages import POSE_VARIANCE_LIMIT, Pose
from shared.pose_integrator import IntegratorSettings, PoseIntegrator, Step, fuse, wheel_step
from shared.visual_odometry import VisualOdometry, VisualOdometrySettings, VisualStep

__all__ = ["PosePublishing", "VisualPose", "VisualPoseSettings", "publishing"]

PosePublishing = Literal["auto", "source", "visual", "off"]


class VisualPoseSettings(BaseModel):
    """The camera's visual odometry: how it registers the ground, how unsure its steps are, whether wheels join in."""

    model_config = ConfigDict(extra="forbid")
    odometry: VisualOdometrySettings = Field(default_factory=VisualOdometrySettings, description="the registration (docs/odometry.md)")
    integrator: IntegratorSettings = Field(default_factory=IntegratorSettings, description="the steps' noise, the lawn frame's axes")
    fuse_wheels: bool = Field(True, description="fuse the source's wheel odometry (the sim's pose = 'odometry') with the visual steps")
    rest: RestSettings = Field(default_factory=RestSettings, description="parked with the blade off, register every tick_s only "
                               "(services/camera/rest.py)")
    stride: StrideSettings = Field(default_factory=StrideSettings, description="driving, leave a tick unread while the step "
                                   "to the next stays registrable (services/camera/stride.py)")


def publishing(choice: PosePublishing, source_type: str, model: ViewModel | HomographyModel | None) -> Literal["source", "visual", "off"]:
    """What ``publish_pose = choice`` comes to for this source and camera model."""
    if choice == "auto":
        if source_type == "sim":
            return "source"
        if source_type == "folder":  # photos one by one, not a drive: nothing to register one against the next
            return "off"
        return "visual" if model is not None else "off"
    return choice


class VisualPose:
    """Frames in, lawn-frame poses out: the visual odometry and the integrator of one camera, with the caller's clocks.

    Args:
        model: the camera model (its ground plane is what is registered).
        settings: the visual odometry's.
        robot_id: whose poses these are.
    """

    def __init__(self, model: ViewModel | HomographyModel, settings: VisualPoseSettings, robot_id: str) -> None:
        self.settings = settings
        self.robot_id = robot_id
        self.odometry = VisualOdometry(model, settings.odometry)
        self.integrator = PoseIntegrator(settings.integrator)
        self._wheels: tuple[float, float, float] | None = None
        self._seq = 0
        self.untrusted = 0  # steps of quality 0 (the heartbeat counts them by reason too)
        self.step_ms = 0.0  # the last frame's registration, for the stats
        self.last: VisualStep | None = None  # the last frame's step (None: the first, or a frame it could not take)

    @property
    def depth_m(self) -> float | None:
        """How deep the registered ground is along the heading (None before the first frame of a model without a frame size)."""
        ground = self.odometry.ground
        return None if ground is None else ground.shape[0] * ground.resolution_m

    def frame(self, image_bgr, mono_ns: int, time_ns: int, wheels: tuple[float, float, float] | None = None) -> tuple[Pose, str]:
        """The pose at this frame's capture, and why its step could not be trusted ("" when it could).

        ``wheels``: the source's wheel-odometry pose at the same capture (x, y, heading in its own frame), or None.
        """
        t0 = time.perf_counter()
        self.last = None
        step = self.last = self.odometry.step(image_bgr, mono_ns)
        self.step_ms = (time.perf_counter() - t0) * 1e3
        integ = self.integrator
        wheel = None
        if wheels is not None and self._wheels is not None and self.settings.fuse_wheels:
            f, r, t, q, ns = wheel_step(self._wheels, wheels, 1.0, mono_ns, self.settings.integrator.lawn_axes)
            wheel = integ.wheel(Step(f, r, t, q, ns, (0.0, 0.0, 0.0)))
        self._wheels = wheels
        why = ""
        if step is None and wheel is None:  # the first frame: the start of the drive, sure of itself
            integ.reset(start_ns=mono_ns)
            estimate = integ.pose
        else:
            if step is not None and step.quality == 0:
                self.untrusted += 1
                why = step.reason
            fused = fuse(None if step is None else integ.visual(step), wheel)
            assert fused is not None
            estimate = integ.add(fused)
        pose = Pose(robot_id=self.robot_id, seq=self._seq, time_ns=time_ns, mono_ns=mono_ns, x=estimate.x, y=estimate.y,
                    heading=estimate.heading, source="visual", quality=estimate.quality,
                    drift_sd_m=estimate.drift_sd_m, drift_way_m=estimate.drift_way_m,
                    covariance=tuple(min(v, POSE_VARIANCE_LIMIT) for v in estimate.variances))  # type: ignore[arg-type]
        self._seq += 1
        return pose, why

