"""Recorder settings: what to record, where, and how files are chunked, flushed and rotated."""

from __future__ import annotations

from pathlib import Path

import zenoh
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.config import folder_problem
from shared.inbox import Overflow
from shared.keys import IDENT, Keys
from shared.recording import Compression
from shared.runtime import ServiceSettings



class RotationSettings(BaseModel):
    """Start a new file when the current one reaches either limit (None: no such limit)."""

    model_config = ConfigDict(extra="forbid")
    max_bytes: int | None = Field(default=256 * 1024**2, ge=64 * 1024, description="file size limit in bytes")
    max_duration_s: float | None = Field(default=600.0, gt=0, description="file duration limit in seconds")


class RetentionSettings(BaseModel):
    """How much of the disk recordings may take; the oldest files of this recorder go first.

    Only this recorder's own files (``<prefix>_<robot_id>_*.mcap`` in ``directory``) are ever
    deleted, never the open one. Defaults fit a small SD card beside the OS and density's bank.
    """

    model_config = ConfigDict(extra="forbid")
    max_total_bytes: int | None = Field(default=2 * 1024**3, ge=64 * 1024, description="all recordings together, open file included")
    max_files: int | None = Field(default=500, ge=1, description="number of recording files, open file included")
    min_free_bytes: int = Field(
        default=128 * 1024**2, ge=0,
        description="stop writing (and delete oldest) before the filesystem has less than this free; 0: write until "
        "the disk refuses, then (with delete_oldest_when_full) delete the oldest recordings until two chunks fit",
    )
    delete_oldest_when_full: bool = Field(default=True, description="on a full disk, delete the oldest recordings to keep recording the newest")


class RecorderSettings(ServiceSettings):
    key: str | None = Field(
        default=None,
        description="key expression to record; relative keys are under biomow/<robot_id>/; default: biomow/<robot_id>/**",
    )
    directory: Path = Field(default=Path("recordings"), description="where the .mcap files go (created if missing)")

    def preflight(self) -> None:
        """The folder can be made and written (:func:`shared.entrypoint.preflight`: before the router is awaited)."""
        if problem := folder_problem(self.directory):
            raise ValueError(f"directory: {problem}; give a folder this user may write, e.g. --set directory=/var/lib/biomow/recordings")

    prefix: str = Field(default="biomow", pattern=IDENT, description="file name prefix")
    compression: Compression = Field(default="lz4", description="per-chunk compression; JPEG frames gain little from zstd")
    chunk_bytes: int = Field(default=1024 * 1024, ge=1024, le=256 * 1024**2, description="a chunk is written once it holds this much")
    flush_interval_s: float = Field(
        default=1.0, gt=0, le=60, description="the open chunk is written at least this often: the most a SIGKILL can lose"
    )
    fsync: bool = Field(default=False, description="fsync after every written chunk (survives power loss; costs I/O)")
    write_batch_s: float = Field(
        default=0.5, ge=0, le=10,
        description="after writing, let samples gather this long before the next write (never past the next "
        "flush): one wake-up per batch instead of one per sample; 0 writes each sample as it comes. A chunk reaches "
        "the disk only at a flush anyway; queue_size must hold this long of the bus's traffic (4096: 8000 samples/s)",
    )
    queue_size: int = Field(default=4096, ge=1, le=1_000_000, description="samples buffered between the bus and the disk")
    overflow: Overflow = Field(default="drop-newest", description="which sample to drop when the disk falls behind")
    rotation: RotationSettings = Field(default_factory=RotationSettings)
    retention: RetentionSettings = Field(default_factory=RetentionSettings)
    disk_retry_s: float = Field(default=1.0, gt=0, le=60, description="first retry after the disk refused a write (then doubling)")
    disk_retry_max_s: float = Field(default=30.0, gt=0, le=600, description="longest wait between retries on a full disk")

    @model_validator(mode="after")
    def _key_is_a_key_expression(self) -> RecorderSettings:
        if self.key is not None:
            try:
                zenoh.KeyExpr(self.record_key())
            except (zenoh.ZError, ValueError) as exc:
                reason = str(exc).split(" at /")[0]
                raise ValueError(f"key {self.key!r} is not a key expression such as '**' or 'camera/frame': {reason}") from None
        return self

    @model_validator(mode="after")
    def _a_file_fits_the_retention_budget(self) -> RecorderSettings:
        total, file = self.retention.max_total_bytes, self.rotation.max_bytes
        if total is not None and file is not None and file > total:
            raise ValueError(f"rotation.max_bytes ({file}) exceeds retention.max_total_bytes ({total}); one file must fit the budget")
        if self.disk_retry_max_s < self.disk_retry_s:
            raise ValueError(f"disk_retry_max_s ({self.disk_retry_max_s}) is below disk_retry_s ({self.disk_retry_s})")
        return self

    def record_key(self) -> str:
        """The absolute key expression this recorder subscribes."""
        keys = Keys(self.robot_id)
        return keys.everything if self.key is None else keys.resolve(self.key)
