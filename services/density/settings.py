"""Density service settings."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from shared.config import folder_problem
from shared.density.settings import DensityCoreSettings
from shared.ground import CameraModel, LawnAxes
from shared.pose import PoseChecks
from shared.runtime import ServiceSettings


class CaptureTimeSettings(BaseModel):
    """How far an embedding's frame may have been captured from now, by this board's clocks, to be decided.

    The camera stamps each frame with the board's wall clock and CLOCK_MONOTONIC; the density
    service reads the same clocks moments later. A capture time ahead of them cannot come from
    this board's camera (a recording replayed without ``--restamp``, another board's clock, a
    forged message), and one far behind is not a frame of this drive: either would be judged,
    learned into the bank and journalled, and its time would become the session clock and the
    places' last-seen times. Both are refused and counted (``rejected_future``,
    ``rejected_stale``), before the bank sees them. The actuator's own ``safety.max_age_s`` (0.5 s)
    still decides whether a decision may move the blade; these bounds only keep the bank clean.
    """

    model_config = ConfigDict(extra="forbid")
    max_future_s: float = Field(
        default=1.0, ge=0, le=60,
        description="refuse a frame captured more than this many seconds ahead of this board's clocks (allows for an NTP step)",
    )
    max_age_s: float = Field(
        default=60.0, gt=0, le=86_400,
        description="refuse a frame captured more than this many seconds ago: far beyond any queue, a replay or a wedged stage",
    )


class DensityServiceSettings(ServiceSettings, DensityCoreSettings):
    """The density core's settings (shared with the season simulation) plus the service's own."""

    state_dir: Path = Field(default=Path("state/density"), description="bank snapshot + journal live here")

    def preflight(self) -> None:
        """The bank's folder can be made and written (:func:`shared.entrypoint.preflight`: before the router is awaited)."""
        if problem := folder_problem(self.state_dir):
            raise ValueError(f"state_dir: {problem}; give a folder this user may write, e.g. --set state_dir=/var/lib/biomow/density")

    queue_size: int = Field(default=64, ge=1, le=100_000)
    threads: int = Field(default=1, ge=1, le=64, description="BLAS/OpenMP threads (1 avoids oversubscribing a small board)")
    capture: CaptureTimeSettings = Field(default_factory=CaptureTimeSettings)
    camera: CameraModel | None = Field(
        default=None,
        description="where the camera's image lies on the ground (the rarity map's cells → spots); None: the camera's own, "
        "from camera/model (the sim's view, or the calibration file the camera reads); a block here (the sim's view, or "
        "a homography from four measured points: biomow calibrate) wins, checked against the camera's frame size (docs/spots.md)",
    )
    lawn_axes: LawnAxes = Field(default="y-down", description="the pose's lawn frame: y down (the sim's) or y up (east-north-up)")
    pose: PoseChecks = Field(
        default_factory=PoseChecks,
        description="what a pose must be to place a frame (a refused one: the frame is decided without a place); "
        "the lawn's bounds are places.bounds_m",
    )
