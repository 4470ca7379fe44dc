"""The lifecycle every camera source shares, and the two ways a read can fail.

A source is a context manager: ``with source:`` opens it, ``attach(runtime)`` hands it the
camera's bus once it is open, ``read()`` gives one BGR image, leaving the ``with`` closes it. A
source is used once: opening it again or reading after close is refused (STYLE 3).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    from shared.ground import HomographyModel, ViewModel
    from shared.runtime import Runtime


class SourceError(RuntimeError):
    """A frame could not be read this time; the source may recover (the caller logs, counts, retries)."""


class SourceExhausted(Exception):
    """A finite source (video, folder without loop) has no more frames."""


class SourceSettingsBase(BaseModel):
    """Base of every source's settings: an unknown field is a typo, refused at start-up."""

    model_config = ConfigDict(extra="forbid")


class Source:
    """Base of the camera sources: subclasses fill in ``_open``, ``_read`` and, if they need them, ``_close`` and ``_attach``."""

    def __init__(self) -> None:
        self._state = "new"

    def __enter__(self) -> Source:
        if self._state != "new":
            raise RuntimeError(f"{type(self).__name__} is {self._state}; create a new one")
        self._open()
        self._state = "open"
        return self

    def __exit__(self, *exc: object) -> None:
        if self._state == "open":
            self._close()
        self._state = "closed"

    def attach(self, runtime: Runtime) -> None:
        """Give the open source the camera's runtime; a closed-loop source subscribes to what it needs there."""
        self._check_open()
        self._attach(runtime)

    def read(self) -> np.ndarray:
        """The next frame, H×W×3 uint8 BGR; raises :class:`SourceError` or :class:`SourceExhausted`."""
        self._check_open()
        return self._read()

    def pose(self) -> tuple[float, float, float, str] | None:
        """Where the robot was at the last :meth:`read`: (x, y, heading, source), lawn frame; None if unknown.

        A source that knows the robot's pose (the simulated lawn) returns it, and the camera
        publishes it with the frame's capture time; a real robot's localiser publishes its own.
        """
        return None

    @property
    def frame_paced(self) -> bool:
        """Whether the source's own time is its frames (a lock-step simulated drive): every frame is one step, taken by the clock."""
        return False

    def view_depth_m(self) -> float | None:
        """Depth of the viewed ground along the heading (metres), if the source knows it (the simulated lawn)."""
        return None

    def camera_model(self) -> ViewModel | HomographyModel | None:
        """Where the source's image lies on the ground, if it knows (the simulated lawn's view); a real camera's is calibrated."""
        return None

    def drive_pose(self) -> tuple[float, float, float] | None:
        """Drive the source's own robot on to now without rendering, and say where it is: (x, y, heading).

        What lets the camera take frames by travel at the cost of a pose, not a render. None: the
        source has no drive of its own (a device, files: the pose comes from the bus) or its drive
        is lock-step (:attr:`frame_paced`).
        """
        self._check_open()
        return self._drive_pose()

    def _drive_pose(self) -> tuple[float, float, float] | None:
        return None

    def _check_open(self) -> None:
        if self._state != "open":
            raise RuntimeError(f"{type(self).__name__} is {self._state}; use it inside `with`")

    def _open(self) -> None: ...
    def _close(self) -> None: ...
    def _attach(self, runtime: Runtime) -> None:
        """Most sources need nothing from the bus."""

    def _read(self) -> np.ndarray:
        raise NotImplementedError


class CaptureSource(Source):
    """A source that reads through an OpenCV ``VideoCapture`` (a file or a device), released on close."""

    def __init__(self) -> None:
        super().__init__()
        self._cap: cv2.VideoCapture | None = None

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
