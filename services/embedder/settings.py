"""Embedder settings."""

from __future__ import annotations

from pydantic import Field

from shared.backbones.settings import BackboneSettings, EfficientNetLite0Settings
from shared.runtime import ServiceSettings


class EmbedderSettings(ServiceSettings):
    backbone: BackboneSettings = Field(default_factory=EfficientNetLite0Settings)
    queue_size: int = Field(default=8, ge=1, le=1024, description="frames waiting at most; older ones are dropped")
