"""What the bank snapshot and the embedding journal files share.

Both start with 8 magic bytes, a u32 format version and the length of a JSON header, little-endian;
both check the caller's metadata against the stored one (another backbone must never be mixed in);
both are created atomically; a bad one is moved aside, never deleted or overwritten.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
import tempfile
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import SnapshotError

__all__ = ["FileFormat", "atomic_file", "check_metadata", "fsync_dir", "quarantine"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FileFormat:
    """The prefix of one kind of file: magic, format version, header length.

    Attributes:
        name: What the file is called in messages (``bank snapshot``).
        magic: 8 bytes that open every such file.
        version: The format version this build reads and writes.
        prefix: Layout of (magic, version, header length), e.g. ``struct.Struct("<8sIQ")``.
        older: Earlier versions this build still reads (it writes only ``version``).
    """

    name: str
    magic: bytes
    version: int
    prefix: struct.Struct
    older: tuple[int, ...] = ()

    def where(self, path: Path) -> str:
        """How messages name the file at ``path``."""
        return f"{self.name} {path}"

    def pack_prefix(self, header_length: int) -> bytes:
        """The prefix of a new file whose header is ``header_length`` bytes."""
        return self.prefix.pack(self.magic, self.version, header_length)

    def read_prefix(self, data: bytes, path: Path) -> int:
        """Check the magic and version at the start of ``data``; return the header length.

        Raises:
            SnapshotError: too short for a prefix, another kind of file, or another version.
        """
        where = self.where(path)
        if len(data) < self.prefix.size:
            msg = f"{where} is truncated ({len(data)} bytes); quarantine it"
            raise SnapshotError(msg)
        return self.read_versioned_prefix(data, path)[1]

    def read_versioned_prefix(self, data: bytes, path: Path) -> tuple[int, int]:
        """Like :meth:`read_prefix`, also accepting the ``older`` versions; returns (version, header length)."""
        where = self.where(path)
        if len(data) < self.prefix.size:
            msg = f"{where} is truncated ({len(data)} bytes); quarantine it"
            raise SnapshotError(msg)
        magic, version, header_length = self.prefix.unpack_from(data)
        if magic != self.magic:
            msg = f"{where} is not a biomow {self.name} (magic {magic!r})"
            raise SnapshotError(msg)
        if version != self.version and version not in self.older:
            readable = ", ".join(str(v) for v in (*self.older, self.version))
            msg = f"{where} has format version {version}; this build reads version {readable}"
            raise SnapshotError(msg)
        return version, header_length


def check_metadata(where: str, stored: Mapping[str, Any], expected: Mapping[str, Any] | None) -> None:
    """Refuse a file whose stored metadata differs from ``expected`` on any key it gives.

    Raises:
        SnapshotError: the first key that differs, both values named.
    """
    for key, value in (expected or {}).items():
        if stored.get(key) != value:
            msg = (
                f"{where} was written with {key}={stored.get(key)!r}, not {value!r} (e.g. another "
                f"backbone); quarantine it and patrol again"
            )
            raise SnapshotError(msg)


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[Any]:
    """Yield a binary file that replaces ``path`` atomically and durably on success.

    A temp file in the same directory, fsync, ``os.replace``, fsync of the directory: a reader
    sees the old file or the new one, never a mix, even across a power cut.
    """
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def fsync_dir(directory: Path) -> None:
    """Make a rename or creation in ``directory`` survive a crash."""
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def quarantine(path: str | os.PathLike[str]) -> Path:
    """Move a bad file aside to ``<name>.corrupt-<UTC time>`` (``-1``, ``-2``… if taken).

    Never overwrites anything; the directory is fsynced so the move survives a crash.

    Returns:
        The new path.

    Raises:
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    if not path.exists():
        msg = f"cannot quarantine {path}: no such file"
        raise FileNotFoundError(msg)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    base = path.with_name(f"{path.name}.corrupt-{stamp}")
    target, n = base, 0
    while True:
        try:
            os.link(path, target)  # fails if target exists: no silent overwrite
        except FileExistsError:
            n += 1
            target = base.with_name(f"{base.name}-{n}")
            continue
        except OSError:  # no hard links on this file system (e.g. FAT): check, then rename
            if target.exists():
                n += 1
                target = base.with_name(f"{base.name}-{n}")
                continue
            os.rename(path, target)
            break
        os.unlink(path)
        break
    fsync_dir(path.parent)
    log.warning("moved bad file %s aside to %s", path, target)
    return target
