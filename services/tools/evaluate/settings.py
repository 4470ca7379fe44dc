"""The rarity map's settings ``biomow evaluate`` reads: the ``[patches]`` table of the density service's file.

The density service builds its rarity map from ``patches`` (``DensityCoreSettings.patches``; absent:
no map). Evaluate draws the map whether or not the file has the table (the defaults of
:class:`~shared.density.settings.PatchSettings` without it), and takes ``--set patches.KEY=VALUE``
for it. It is read apart from the ``[density]`` section (:class:`~shared.density.settings.DensitySection`)
so the frame's settings and their hints stay exactly those of the frame's bank.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

from shared.density.settings import DensitySection, PatchSettings

__all__ = ["PatchSection", "split_overrides"]


class PatchSection(BaseModel):
    """The ``[patches]`` table of a density service settings file; the file's other keys are not checked here."""

    model_config = ConfigDict(extra="forbid")
    service: ClassVar[str] = "the density service"
    service_keys: ClassVar[frozenset[str]] = (DensitySection.service_keys - {"patches"}) | set(DensitySection.model_fields)
    patches: PatchSettings = Field(default_factory=PatchSettings)


def split_overrides(pairs: list[str]) -> tuple[list[str], list[str]]:
    """``--set`` pairs as (the frame's: everything else, the map's: ``patches.*``)."""
    is_patch = [pair.partition("=")[0].strip().split(".")[0] == "patches" for pair in pairs]
    return [p for p, m in zip(pairs, is_patch) if not m], [p for p, m in zip(pairs, is_patch) if m]
