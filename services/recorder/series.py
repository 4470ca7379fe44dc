"""A series of recording files in one directory: chunking by size and time, rotation, drop records.

No bus here: the service hands in :class:`~services.recorder.mcapfile.Sample` s and the running
drop count, and calls :meth:`RecordingSeries.tick` regularly; everything time-driven (flushing
the open chunk, time rotation, drop records) happens there, against an explicit clock.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from services.recorder.mcapfile import RecordingWriter, Sample
from services.recorder.settings import RecorderSettings

log = logging.getLogger("biomow.recorder")


class RecorderError(RuntimeError):
    """The recorder cannot write: its directory is unusable, or the disk refused a write."""


class RecordingSeries:
    """Rotating MCAP files; a context manager. A file is opened on the first sample after a rotation.

    Args:
        settings: directory, prefix, chunk size, flush interval, rotation limits.
        clock: monotonic seconds (tests pass their own).
    """

    def __init__(self, settings: RecorderSettings, clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self.directory = Path(settings.directory)
        self.closed_files: list[Path] = []
        self.messages = 0
        self.per_key: dict[str, int] = {}
        self._clock = clock
        self._file: RecordingWriter | None = None
        self._opened_at = 0.0
        self._last_flush = clock()
        self._dropped_recorded = 0
        self._index = 0
        self._phase = "new"

    # -- lifecycle -------------------------------------------------------------------
    def __enter__(self) -> RecordingSeries:
        if self._phase != "new":
            raise RecorderError(f"recording series in {self.directory} is {self._phase}; create a new one")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecorderError(f"cannot create the recording directory {self.directory}: {exc.strerror or exc}; set `directory`") from None
        if not os.access(self.directory, os.W_OK | os.X_OK):
            raise RecorderError(f"recording directory {self.directory} is not writable; set `directory` or fix its permissions")
        self._phase = "open"
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # already failing (disk full?): save what can be saved, keep the first error
            self.close()
        except (OSError, RecorderError) as second:
            log.error("could not close %s cleanly: %s", self.current_path, second)

    def close(self) -> None:
        """Close the open file (summary written); idempotent."""
        self._phase = "closed"
        self._close_file("stop")

    # -- input -----------------------------------------------------------------------
    def write(self, sample: Sample) -> None:
        """Add a sample; cuts the chunk at ``chunk_bytes`` and rotates at ``rotation.max_bytes``."""
        self._guard(self._open_file)
        file = self._file
        assert file is not None
        self._guard(lambda: file.write(sample))
        self.messages += 1
        self.per_key[sample.key] = self.per_key.get(sample.key, 0) + 1
        if file.pending_bytes >= self.settings.chunk_bytes:
            self._flush()
        limit = self.settings.rotation.max_bytes
        if limit is not None and file.size_bytes >= limit:
            self._close_file("size")

    def tick(self, dropped_total: int) -> None:
        """Time-driven work: drop records, flushing the open chunk, rotation by age."""
        now = self._clock()
        if dropped_total > self._dropped_recorded:
            self._guard(self._open_file)
            file = self._file
            assert file is not None
            new = dropped_total - self._dropped_recorded
            self._guard(lambda: file.write_drops(new, dropped_total, self.settings.overflow, self.settings.robot_id))
            self._dropped_recorded = dropped_total
            log.warning("%d samples dropped (%d in all): the disk is not keeping up with the bus", new, dropped_total)
        if self._file is None:
            return
        if now - self._last_flush >= self.settings.flush_interval_s:
            self._flush()
        limit = self.settings.rotation.max_duration_s
        if limit is not None and now - self._opened_at >= limit:
            self._close_file("time")

    def seconds_to_next_tick(self) -> float:
        if self._file is None:
            return self.settings.flush_interval_s
        return max(0.0, self._last_flush + self.settings.flush_interval_s - self._clock())

    # -- state -----------------------------------------------------------------------
    @property
    def current_path(self) -> Path | None:
        return self._file.path if self._file is not None else None

    def detail(self) -> dict[str, Any]:
        """For the stats queryable: where it writes, and how much per key."""
        return {
            "directory": str(self.directory),
            "file": str(self.current_path) if self.current_path else None,
            "files_closed": len(self.closed_files),
            "messages": self.messages,
            "per_key": dict(self.per_key),
            "dropped_recorded": self._dropped_recorded,
        }

    # -- files -----------------------------------------------------------------------
    def _open_file(self) -> None:
        if self._file is not None:
            return
        if self._phase != "open":
            raise RecorderError(f"recording series in {self.directory} is {self._phase}; use it inside `with`")
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        meta = {"robot_id": self.settings.robot_id, "key": self.settings.record_key(), "overflow": self.settings.overflow}
        while True:
            path = self.directory / f"{self.settings.prefix}_{self.settings.robot_id}_{stamp}_{self._index:04d}.mcap"
            self._index += 1
            writer = RecordingWriter(path, self.settings.compression, {**meta, "index": str(self._index - 1)}, self.settings.fsync)
            try:
                self._file = writer.open()
                break
            except FileExistsError:
                continue
        self._opened_at = self._last_flush = self._clock()
        log.info("recording into %s", path)

    def _flush(self) -> None:
        file = self._file
        if file is not None:
            self._guard(file.flush)
        self._last_flush = self._clock()

    def _close_file(self, why: str) -> None:
        file, self._file = self._file, None
        if file is None:
            return
        self._guard(file.close)
        self.closed_files.append(file.path)
        log.info("closed %s (%s): %d messages, %d dropped", file.path, why, file.messages, file.dropped)

    def _guard(self, action: Callable[[], object]) -> None:
        try:
            action()
        except OSError as exc:
            where = self.current_path or self.directory
            raise RecorderError(f"writing {where} failed: {exc.strerror or exc} (disk full? directory removed?)") from None
