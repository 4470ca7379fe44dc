"""Embedder settings."""

from __future__ import annotations

from pydantic import Field

from shared.backbones.settings import BackboneSettings, EfficientNetLite0Settings
from shared.runtime import ServiceSettings


class EmbedderSettings(ServiceSettings):
    backbone: BackboneSettings = Field(default_factory=EfficientNetLite0Settings)
    queue_size: int = Field(default=8, ge=1, le=1024, description="frames waiting at most; older ones are dropped")
    jpeg_draft: bool = Field(
        default=False,
        description="decode frames of at least four times the network's resize (e.g. 1920x1080) with libjpeg's "
        "DCT scaling (1/2): about 40 % less preprocessing CPU, but the input is then up to 8 grey levels off the "
        "reference pipeline and the embedding's cosine to it 0.9989-0.9999 (below the 0.999 bar on some lawn "
        "views), so it is off by default; docs/bench-pipeline.md",
    )
