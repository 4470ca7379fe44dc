"""Recorder settings: what to record, where, and how files are chunked, flushed and rotated."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.inbox import Overflow
from shared.keys import Keys
from shared.runtime import ServiceSettings

Compression = Literal["none", "lz4", "zstd"]


class RotationSettings(BaseModel):
    """Start a new file when the current one reaches either limit (None: no such limit)."""

    model_config = ConfigDict(extra="forbid")
    max_bytes: int | None = Field(default=1024**3, ge=64 * 1024, description="file size limit in bytes")
    max_duration_s: float | None = Field(default=600.0, gt=0, description="file duration limit in seconds")


class RecorderSettings(ServiceSettings):
    key: str | None = Field(
        default=None,
        description="key expression to record; relative keys are under biomow/<robot_id>/; default: biomow/<robot_id>/**",
    )
    directory: Path = Field(default=Path("recordings"), description="where the .mcap files go (created if missing)")
    prefix: str = Field(default="biomow", pattern=r"^[A-Za-z0-9_\-]{1,64}$", description="file name prefix")
    compression: Compression = Field(default="lz4", description="per-chunk compression; JPEG frames gain little from zstd")
    chunk_bytes: int = Field(default=1024 * 1024, ge=1024, le=256 * 1024**2, description="a chunk is written once it holds this much")
    flush_interval_s: float = Field(
        default=1.0, gt=0, le=60, description="the open chunk is written at least this often: the most a SIGKILL can lose"
    )
    fsync: bool = Field(default=False, description="fsync after every written chunk (survives power loss; costs I/O)")
    queue_size: int = Field(default=4096, ge=1, le=1_000_000, description="samples buffered between the bus and the disk")
    overflow: Overflow = Field(default="drop-newest", description="which sample to drop when the disk falls behind")
    rotation: RotationSettings = Field(default_factory=RotationSettings)

    @model_validator(mode="after")
    def _key_is_a_key_expression(self) -> RecorderSettings:
        if self.key is not None:
            try:
                zenoh.KeyExpr(self.record_key())
            except (zenoh.ZError, ValueError) as exc:
                reason = str(exc).split(" at /")[0]
                raise ValueError(f"key {self.key!r} is not a key expression such as '**' or 'camera/frame': {reason}") from None
        return self

    def record_key(self) -> str:
        """The absolute key expression this recorder subscribes."""
        keys = Keys(self.robot_id)
        return keys.everything if self.key is None else keys.resolve(self.key)
