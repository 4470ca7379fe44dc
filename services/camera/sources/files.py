"""Sources that replay files: the images of a folder, or the frames of a video."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from services.camera.sources.base import CaptureSource, Source, SourceError, SourceExhausted, SourceSettingsBase
from shared.imagefiles import IMAGE_SUFFIXES, count_images


class FolderSettings(SourceSettingsBase):
    type: Literal["folder"] = "folder"
    path: Path
    loop: bool = False

    def preflight(self) -> None:
        """The folder exists and holds images (:func:`shared.entrypoint.preflight`: before the router is awaited)."""
        folder = self.path
        if not folder.is_dir():
            what = "is a file, not a folder" if folder.exists() else "does not exist"
            looked = "" if folder.is_absolute() else f" (looked at {folder.resolve()})"
            raise ValueError(f"path: camera folder {folder} {what}{looked}; "
                             f"give a folder of images, e.g. --set source.path=DIR")
        if not count_images(folder):
            raise ValueError(f"path: camera folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")


class VideoSettings(SourceSettingsBase):
    type: Literal["video"] = "video"
    path: Path
    loop: bool = False

    def preflight(self) -> None:
        """The video file exists (:func:`shared.entrypoint.preflight`)."""
        if not self.path.is_file():
            raise ValueError(f"path: camera video {self.path} does not exist (looked at {self.path.resolve()}); "
                             f"give a video file, e.g. --set source.path=FILE.mp4")


class FolderSource(Source):
    """Images of a folder in sorted name order; unreadable ones are reported and skipped."""

    def __init__(self, settings: FolderSettings) -> None:
        super().__init__()
        self.settings = settings
        self._files: list[Path] = []
        self._index = 0

    def _open(self) -> None:
        folder = self.settings.path
        if not folder.is_dir():
            raise FileNotFoundError(f"camera folder {folder} does not exist (looked at {folder.resolve()})")
        self._files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise FileNotFoundError(f"camera folder {folder} holds no images ({', '.join(IMAGE_SUFFIXES)})")

    def _read(self) -> np.ndarray:
        if self._index >= len(self._files):
            if not self.settings.loop:
                raise SourceExhausted(f"all {len(self._files)} images of {self.settings.path} published")
            self._index = 0
        path = self._files[self._index]
        self._index += 1
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"cannot decode image {path}; skipped")
        return image


class VideoSource(CaptureSource):
    """Frames of a video file in order; optionally starting over at the end."""

    def __init__(self, settings: VideoSettings) -> None:
        super().__init__()
        self.settings = settings

    def _open(self) -> None:
        path = self.settings.path
        if not path.is_file():
            raise FileNotFoundError(f"camera video {path} does not exist (looked at {path.resolve()})")
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            raise SourceError(f"OpenCV cannot open video {path}")

    def _read(self) -> np.ndarray:
        assert self._cap is not None
        ok, frame = self._cap.read()
        if ok:
            return frame
        if not self.settings.loop:
            raise SourceExhausted(f"end of video {self.settings.path}")
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        ok, frame = self._cap.read()
        if not ok:
            raise SourceError(f"video {self.settings.path} yields no frames")
        return frame
