"""The camera describing itself on ``camera/model`` (ARCHITECTURE §4c): its frame size and camera model.

The simulated sources know their model (the view rectangle they render); a real camera's comes
from the file ``biomow calibrate --save`` wrote once (``model_file``). Published after the first
frame, again whenever the frame size changes, and about once a second, so that a density started
later hears it within a second and never relies on a hand-copied block.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from services.camera.settings import CameraSettings
from services.camera.sources import Source
from shared.ground import HomographyModel, ViewModel, read_camera_file
from shared.messages import CameraInfo, Message

__all__ = ["CameraDescription"]

PERIOD_S = 1.0


class CameraDescription:
    """Publishes the camera's :class:`CameraInfo`; reads ``model_file`` at once, so a bad file fails at start-up.

    Raises:
        shared.config.ConfigError: ``model_file`` is missing or holds no valid ``[camera]`` table.
    """

    def __init__(self, settings: CameraSettings, source: Source, publish: Callable[[Message], None], log) -> None:
        self.settings, self._publish, self._log = settings, publish, log
        self.model: ViewModel | HomographyModel | None
        if settings.model_file is not None:
            self.model, self.origin = read_camera_file(settings.model_file), f"calibration file {settings.model_file}"
        else:
            self.model = source.camera_model()
            self.origin = (f"the {settings.source.type} source's own view" if self.model is not None else
                           "not calibrated: run `biomow calibrate --photo ... --save FILE`, then set model_file = FILE")
        self._size: tuple[int, int] | None = None
        self._next_s = 0.0

    def frame(self, width: int, height: int, now_s: float | None = None) -> None:
        """A frame of ``width`` × ``height`` was published: describe the camera if it is due."""
        now_s = time.monotonic() if now_s is None else now_s
        if (width, height) == self._size and now_s < self._next_s:
            return
        if (width, height) != self._size:
            problem = None if self.model is None else self.model.size_problem(width, height)
            if problem is not None:
                self._log.error("%s (%s): the density will place no spots and spare every view while mowing", problem, self.origin)
            elif self.model is None:
                self._log.warning("no camera model (%s): the density cannot place spots", self.origin)
        self._size, self._next_s = (width, height), now_s + PERIOD_S
        self._publish(CameraInfo(robot_id=self.settings.robot_id, camera_id=self.settings.camera_id, time_ns=time.time_ns(),
                                 width=width, height=height, model=self.model, origin=self.origin[:300]))
