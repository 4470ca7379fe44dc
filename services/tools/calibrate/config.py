"""The ``[camera]`` block of a density service settings file, read as the density service reads it.

Imported only for ``--config`` (it loads the density settings, and with them faiss).
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

from shared.config import load_settings
from shared.density.settings import DensitySection
from shared.ground import CameraModel, HomographyModel, ViewModel

__all__ = ["CameraSection", "load_camera"]


class CameraSection(BaseModel):
    """The ``camera`` table of a density settings file; the service's other settings may be there beside it."""

    model_config = ConfigDict(extra="forbid")
    service: ClassVar[str] = "the density service"
    service_keys: ClassVar[frozenset[str]] = (DensitySection.service_keys - {"camera"}) | {"density", "threads"}
    camera: CameraModel = Field(default_factory=ViewModel)


def load_camera(path: Path) -> tuple[ViewModel | HomographyModel, bool]:
    """The camera model in ``path`` and whether the file names one (without, the density uses the sim's view).

    Raises:
        shared.config.ConfigError: unreadable file, unknown key, or a camera block that is not valid.
    """
    from shared.config import read_file

    section = load_settings(CameraSection, path, hints={
        "backbone": "an embedder setting: --config takes the density service's file (configs/density.toml), where [camera] goes",
    })
    return section.camera, "camera" in read_file(path)
