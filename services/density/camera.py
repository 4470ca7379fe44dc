"""Which camera model puts the rarity map's cells on the ground: the density's own setting, or the camera's (``camera/model``).

The camera describes itself (ARCHITECTURE §4c): its frame size and its model, the simulator's
view rectangle or a real camera's calibration (``biomow calibrate --save``), on ``camera/model``.
With no ``camera`` block in its settings the density takes that one; with one, the block wins and
is checked against the frames the camera says it sends. A model made for another frame size, or
none at all, places no spot: the view is spared whole (the blade stays off) and counted
(``rejected_camera_model``).
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.ground import HomographyModel, ViewModel
from shared.messages import CameraInfo

__all__ = ["CameraChoice"]


@dataclass
class CameraChoice:
    """The model in use and why, from the settings' ``configured`` model and the latest :class:`CameraInfo` heard.

    Pure: the service decodes ``camera/model`` and hands each message to :meth:`hear`.
    """

    configured: ViewModel | HomographyModel | None
    info: CameraInfo | None = None

    def hear(self, info: CameraInfo) -> str | None:
        """Take the camera's description; a line to log when what it changes (first heard, another model or size), else None."""
        before, self.info = self.describe(), info
        after = self.describe()
        return None if after == before else after

    def current(self) -> tuple[ViewModel | HomographyModel | None, str]:
        """(the model to place cells with, what it is); (None, why not) when no spot can be placed."""
        info = self.info
        if self.configured is not None:
            model, origin = self.configured, "the density's [camera] setting"
        elif info is None:
            return None, "none yet: the camera has not described itself on camera/model (or give the density a [camera] block)"
        elif info.model is None:
            return None, (f"none: camera {info.camera_id!r} is not calibrated ({info.origin}); run `biomow calibrate "
                          "--photo ... --save FILE` and set model_file = FILE in the camera's settings")
        else:
            model, origin = info.model, f"camera {info.camera_id!r} on camera/model ({info.origin})"
        if info is None:
            return model, f"{origin}, not checked: the camera has not described itself yet"
        problem = model.size_problem(info.width, info.height)
        if problem is not None:
            return None, (f"refused: {problem} (from {origin}); calibrate at the size the camera sends "
                          "or set the camera's width and height to the model's")
        overrides = self.configured is not None and info.model is not None and info.model != self.configured
        return model, f"{origin}, {info.width}x{info.height} frames" + (
            f"; it overrides the camera's own {info.model.type} model ({info.origin})" if overrides else "")

    def describe(self) -> str:
        """One line for the log and ``density/stats``: which model, or why none."""
        model, what = self.current()
        line = f"camera model {what}" if model is None else f"camera model {model.type} from {what}"
        return line[:600]  # DensityStats.camera_model's bound: a camera's long origin must not break the stats
