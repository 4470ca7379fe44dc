"""A USB/V4L2 camera through OpenCV."""

from __future__ import annotations

import logging
from typing import Literal

import cv2
import numpy as np
from pydantic import Field

from services.camera.sources.base import CaptureSource, SourceError, SourceSettingsBase

log = logging.getLogger("biomow.camera")


class DeviceSettings(SourceSettingsBase):
    type: Literal["device"] = "device"
    device: int | str = Field(default=0, description="V4L2 index (0 → /dev/video0) or device path")
    width: int | None = None
    height: int | None = None
    buffers: int | None = Field(
        default=1, ge=1, le=32,
        description="frames the driver queues: 1 (the default) hands each read a frame exposed after the read began, so "
        "the time it is stamped with is its capture's; with OpenCV's own 4 a full queue hands each read the frame that "
        "filled it three reads before (0.3 s at 10 reads a second: 9 cm of a mower's way at 0.3 m/s by which the pose "
        "and the spots would lag; a resting or striding camera reads less often, so longer); None: the driver's default",
    )


class DeviceSource(CaptureSource):
    """A camera device; a missing or lost device is retried on each read, so unplugging it is not fatal."""

    def __init__(self, settings: DeviceSettings) -> None:
        super().__init__()
        self.settings = settings

    def _connect(self) -> None:
        s = self.settings
        cap = cv2.VideoCapture(s.device, cv2.CAP_V4L2) if isinstance(s.device, int) else cv2.VideoCapture(s.device)
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"camera device {s.device!r} is not available (is it plugged in? see `v4l2-ctl --list-devices`)")
        if s.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
        if s.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.buffers is not None and not cap.set(cv2.CAP_PROP_BUFFERSIZE, s.buffers):
            log.warning("camera device %r keeps its own frame queue (buffers = %d refused): a frame read may have been "
                        "captured up to that queue's length earlier than it is stamped", s.device, s.buffers)
        self._cap = cap

    def _open(self) -> None:
        try:
            self._connect()
        except SourceError as exc:
            log.warning("%s; will keep retrying", exc)

    def _read(self) -> np.ndarray:
        if self._cap is None:
            self._connect()
        assert self._cap is not None
        ok, frame = self._cap.read()
        if not ok:
            self._close()
            raise SourceError(f"camera device {self.settings.device!r} returned no frame; reconnecting")
        return frame
