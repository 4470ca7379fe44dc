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
        default=1, ge=1, le=10,
        description="frames the driver queues (OpenCV's V4L2 allows 1-10), each dropped before a read so that the read "
        "waits for a frame exposed after it began (at most a camera period) and is stamped at its capture; OpenCV's "
        "own 4, read as they came, handed each read the frame that filled its buffer three reads before (0.3 s at 10 "
        "reads a second, 9 cm of a mower's way at 0.3 m/s by which the pose and the spots lag; longer for a resting or "
        "striding camera); None: the driver's queue, read as it comes",
    )


class DeviceSource(CaptureSource):
    """A camera device; a missing or lost device is retried on each read, so unplugging it is not fatal."""

    def __init__(self, settings: DeviceSettings) -> None:
        super().__init__()
        self.settings = settings
        self._stale = 0  # frames the driver may hold from before a read: dropped first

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
        self._stale = 0
        if s.buffers is not None:
            if cap.set(cv2.CAP_PROP_BUFFERSIZE, s.buffers):
                self._stale = max(1, int(cap.get(cv2.CAP_PROP_BUFFERSIZE)) or s.buffers)  # a driver may raise it to its minimum
                if self._stale != s.buffers:
                    log.info("camera device %r queues %d frames (buffers = %d asked): each read drops them first",
                             s.device, self._stale, s.buffers)
            else:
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
        for _ in range(self._stale):  # filled since the last read (the driver refills a buffer as soon as it is handed
            self._cap.grab()          # back): dropped, so the read waits for the next frame exposed
        ok, frame = self._cap.read()
        if not ok:
            self._close()
            raise SourceError(f"camera device {self.settings.device!r} returned no frame; reconnecting")
        return frame
