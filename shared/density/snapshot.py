"""Bank snapshots: one bank + τ + settings + caller metadata in one file, replaced atomically.

Layout, little-endian::

    b"BIOMOWBK"  u32 format version  u64 header length  header (UTF-8 JSON)
    array bytes (offsets in the header)  SHA-256 of everything before it (32 bytes)

Written atomically (``fileformat.atomic_file``), so a reader sees the old file or the new one,
never a mix, and a torn or bit-flipped file fails its checksum with :class:`SnapshotError`. What
was accepted since the last snapshot lives in the embedding journal (``journal``).
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .bank import BankState, MemoryBank
from .errors import SnapshotError
from .fileformat import FileFormat, atomic_file, check_metadata
from .settings import DensitySettings

__all__ = ["FORMAT_VERSION", "SNAPSHOT_FORMAT", "Snapshot", "load", "save"]

SNAPSHOT_FORMAT = FileFormat("bank snapshot", b"BIOMOWBK", 1, struct.Struct("<8sIQ"))
FORMAT_VERSION = SNAPSHOT_FORMAT.version
_DIGEST = 32


@dataclass(frozen=True)
class Snapshot:
    """A loaded snapshot.

    Attributes:
        bank: The restored bank (same vectors, ids, order, τ, fitted index).
        metadata: The caller's metadata dict (e.g. stage, backbone hash, counters).
        created: Unix time the snapshot was written.
        path: Where it was read from.
    """

    bank: MemoryBank
    metadata: dict[str, Any] = field(default_factory=dict)
    created: float = 0.0
    path: Path | None = None

    @property
    def tau(self) -> float | None:
        """τ of the bank (None if it was saved before calibration)."""
        return self.bank.tau

    @property
    def settings(self) -> DensitySettings:
        """The bank's settings."""
        return self.bank.settings


def save(
    bank: MemoryBank, path: str | os.PathLike[str], *, metadata: Mapping[str, Any] | None = None
) -> Path:
    """Write ``bank`` (vectors, ids, τ, settings, fitted index) and ``metadata`` atomically.

    Args:
        bank: The bank; its τ and settings are part of it.
        path: Destination; replaced atomically if it exists.
        metadata: JSON-serialisable dict stored verbatim (stage, backbone hash, counters, ...).

    Returns:
        The path written.

    Raises:
        TypeError: metadata not JSON-serialisable.
        OSError: the file system refused (the old file, if any, is untouched).
    """
    path = Path(path)
    state = bank.state()
    arrays: dict[str, np.ndarray] = {
        "vectors": np.ascontiguousarray(state.vectors, dtype="<f4"),
        "ids": np.ascontiguousarray(state.ids, dtype="<i8"),
    }
    for name, value in state.index_state.items():
        arrays[f"index.{name}"] = np.ascontiguousarray(
            value, dtype=np.asarray(value).dtype.newbyteorder("<")
        )
    layout, offset = {}, 0
    for name, arr in arrays.items():
        layout[name] = {
            "dtype": arr.dtype.str,
            "shape": list(arr.shape),
            "offset": offset,
            "nbytes": arr.nbytes,
        }
        offset += arr.nbytes
    header = {
        "format": "biomow.density.snapshot",
        "version": FORMAT_VERSION,
        "created": time.time(),
        "dim": bank.dim,
        "settings": state.settings.model_dump(mode="json"),
        "tau": state.tau,
        "limit": state.limit,
        "next_id": state.next_id,
        "seen": state.seen,
        "same_distance": state.same_distance,
        "metadata": dict(metadata or {}),
        "arrays": layout,
    }
    try:
        header_bytes = json.dumps(header, allow_nan=False, sort_keys=True).encode()
    except (TypeError, ValueError) as exc:
        msg = f"snapshot metadata must be JSON-serialisable (str/int/float/bool/list/dict): {exc}"
        raise TypeError(msg) from exc

    digest = hashlib.sha256()

    def write(f: Any, chunk: bytes | memoryview) -> None:
        digest.update(chunk)
        f.write(chunk)

    with atomic_file(path) as f:
        write(f, SNAPSHOT_FORMAT.pack_prefix(len(header_bytes)))
        write(f, header_bytes)
        for arr in arrays.values():
            write(f, memoryview(arr).cast("B") if arr.size else b"")  # empty bank: no bytes
        f.write(digest.digest())
    return path


def load(
    path: str | os.PathLike[str],
    *,
    expect_dim: int | None = None,
    expect_metadata: Mapping[str, Any] | None = None,
) -> Snapshot:
    """Read a snapshot written by :func:`save` and rebuild its bank.

    Args:
        path: The snapshot file.
        expect_dim: Refuse a bank of another dimension (another backbone).
        expect_metadata: Refuse a file whose metadata differs on any of these keys
            (e.g. ``{"backbone_hash": "…"}``).

    Returns:
        The snapshot.

    Raises:
        FileNotFoundError: no such file.
        SnapshotError: not a snapshot, another format version, truncated or corrupt (checksum),
            or a mismatch with ``expect_dim`` / ``expect_metadata``. :func:`quarantine` the file.
    """
    path = Path(path)
    data = path.read_bytes()
    where = SNAPSHOT_FORMAT.where(path)
    if len(data) < SNAPSHOT_FORMAT.prefix.size + _DIGEST:
        msg = (
            f"{where} is truncated ({len(data)} bytes); quarantine it and re-patrol or use a backup"
        )
        raise SnapshotError(msg)
    header_len = SNAPSHOT_FORMAT.read_prefix(data, path)
    body = memoryview(data)[:-_DIGEST]
    if hashlib.sha256(body).digest() != data[-_DIGEST:]:
        msg = f"{where} fails its SHA-256 checksum: truncated or corrupt; quarantine it"
        raise SnapshotError(msg)
    try:
        start = SNAPSHOT_FORMAT.prefix.size
        header = json.loads(bytes(body[start : start + header_len]))
        payload = start + header_len
        arrays = {}
        for name, spec in header["arrays"].items():
            dtype = np.dtype(spec["dtype"])
            count = int(np.prod(spec["shape"], dtype=np.int64))
            arr = np.frombuffer(data, dtype=dtype, count=count, offset=payload + spec["offset"])
            arrays[name] = arr.reshape(spec["shape"])
        settings = DensitySettings.model_validate(header["settings"])
        dim = int(header["dim"])
        vectors = arrays["vectors"].reshape(-1, dim)
        state = BankState(
            settings=settings,
            vectors=vectors,
            ids=arrays["ids"],
            next_id=int(header["next_id"]),
            seen=int(header["seen"]),
            tau=header["tau"],
            limit=header["limit"],
            same_distance=header.get("same_distance"),  # absent in snapshots written before novelty existed
            index_state={
                n.removeprefix("index."): a.copy()
                for n, a in arrays.items()
                if n.startswith("index.")
            },
        )
    except (KeyError, TypeError, ValueError, ValidationError) as exc:
        msg = f"{where} has a valid checksum but an unreadable header or arrays: {exc}"
        raise SnapshotError(msg) from exc
    if expect_dim is not None and dim != expect_dim:
        msg = (
            f"{where} holds {dim}-d embeddings but the embedder produces {expect_dim}-d: it was "
            f"built with another backbone; quarantine it and patrol again"
        )
        raise SnapshotError(msg)
    check_metadata(where, header["metadata"], expect_metadata)
    try:
        bank = MemoryBank.from_state(state)
    except ValueError as exc:
        msg = f"{where} holds an inconsistent bank: {exc}"
        raise SnapshotError(msg) from exc
    return Snapshot(
        bank=bank, metadata=header["metadata"], created=float(header["created"]), path=path
    )
