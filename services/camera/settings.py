"""Camera publisher settings."""

from __future__ import annotations

from pydantic import Field

from services.camera.sources import SourceSettings, SyntheticSettings
from shared.keys import IDENT
from shared.runtime import ServiceSettings


class CameraSettings(ServiceSettings):
    camera_id: str = Field(default="front", pattern=IDENT)
    source: SourceSettings = Field(default_factory=SyntheticSettings)
    fps: float = Field(default=10.0, ge=0, le=240, description="publish rate; 0 = as fast as the source gives")
    jpeg_quality: int = Field(default=90, ge=1, le=100)
    max_frames: int | None = Field(default=None, ge=1, description="stop after this many frames (None: run on)")
    retry_s: float = Field(default=0.5, gt=0, le=60, description="pause after a source error before retrying")
    threads: int = Field(
        default=1, ge=1, le=64,
        description="OpenCV's worker threads (the sim render, resizing): at 455x256 a second thread saves nothing "
        "and wakes 6 times a frame; the frames are the same bytes either way",
    )
