"""Nothing of the patch memory lost: its snapshot plus a journal of every patch it took since.

Layout of ``state_dir/patches``::

    memory.npz     atomic snapshot of the PatchMemory (shared.density.patches.PatchState) and its
                   metadata {epoch, backbone, weights_hash, view, settings}
    journal.bin    fsync'd journal (shared.density.journal, one patch a record) of what the memory
                   took since that snapshot: each patrol view's patches (context: kind 0, view,
                   cell) and each patch learned while mowing (kind 1, the memory slot it replaced)

As for the bank (``shared.density.store``), each snapshot bumps the epoch and starts a new
journal, which is replayed only under the snapshot of its epoch; a patrol view is journalled with
one write and one fsync, and one cut short by a crash (fewer than a view's cells) is left out.
Anything unreadable is moved aside, never overwritten, and the memory starts over.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SnapshotError
from .fileformat import atomic_file, fsync_dir, quarantine
from .journal import EmbeddingJournal
from .patches import PatchMemory, PatchState
from .settings import PatchSettings

log = logging.getLogger("biomow.density")

SNAPSHOT = "memory.npz"
JOURNAL = "journal.bin"
PATROL, LEARNED = 0.0, 1.0


@dataclass
class RestoredPatches:
    memory: PatchMemory | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


class PatchStore:
    """The patch memory's snapshot and journal in ``directory`` (the density core holds the directory's lock)."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.epoch = 0
        self._journal: EmbeddingJournal | None = None
        self._dim: int | None = None

    @property
    def snapshot_path(self) -> Path:
        return self.directory / SNAPSHOT

    @property
    def journal_path(self) -> Path:
        return self.directory / JOURNAL

    def restore(self, settings: PatchSettings) -> RestoredPatches:
        """The memory as the last run left it: its snapshot with its journal replayed."""
        found = RestoredPatches()
        if not self.snapshot_path.exists():
            if self.journal_path.exists():
                found.problems.append(f"patch journal {self.journal_path} has no snapshot; moved aside to {quarantine(self.journal_path).name}")
            return found
        try:
            with np.load(self.snapshot_path, allow_pickle=False) as z:
                meta = json.loads(str(z["metadata"]))
                if meta.get("settings") != settings.model_dump(mode="json"):
                    raise SnapshotError(f"patch memory {self.snapshot_path} was built with other patch settings than the config's")
                state = PatchState(
                    grid=tuple(int(g) for g in z["grid"]), memory=z["memory"], memory_view=z["memory_view"],
                    patrol=z["patrol"], patrol_view=z["patrol_view"], calibration=z["calibration"],
                    calibration_view=z["calibration_view"], tau=None if np.isnan(z["tau"]) else float(z["tau"]),
                    views=int(z["views"]), learned=int(z["learned"]), offset=z["offset"] if "offset" in z.files else None,
                    centre=z["centre"] if "centre" in z.files else None, basis=z["basis"] if "basis" in z.files else None,
                    rare=z["rare"] if "rare" in z.files else None,
                )
            memory = PatchMemory.from_state(state, settings)
        except (SnapshotError, OSError, KeyError, ValueError) as exc:
            moved = quarantine(self.snapshot_path)
            if self.journal_path.exists():
                quarantine(self.journal_path)
            found.problems.append(f"{exc}; patch memory moved aside to {moved.name}, it starts over at the next patrol")
            return found
        self.epoch = int(meta.get("epoch", 0))
        found.memory, found.metadata = memory, meta
        if self.journal_path.exists():
            try:
                with EmbeddingJournal(self.journal_path, memory.dim) as journal:
                    if journal.metadata.get("epoch") == self.epoch:
                        _replay(memory, journal)
            except SnapshotError as exc:
                found.problems.append(f"{exc}; patch journal moved aside to {quarantine(self.journal_path).name}")
        return found

    def snapshot(self, memory: PatchMemory, metadata: dict[str, Any]) -> Path:
        """Write the memory atomically, then start a new journal under the next epoch."""
        self.close()
        self.epoch += 1
        self.directory.mkdir(parents=True, exist_ok=True)
        s = memory.state()
        meta = {**metadata, "epoch": self.epoch, "settings": memory.settings.model_dump(mode="json")}
        arrays = {k: v for k, v in asdict(s).items() if isinstance(v, np.ndarray)}
        with atomic_file(self.snapshot_path) as f:
            np.savez(f, grid=np.asarray(s.grid), tau=np.float64(np.nan if s.tau is None else s.tau), views=s.views,
                     learned=s.learned, metadata=np.asarray(json.dumps(meta)), **arrays)
        self.journal_path.unlink(missing_ok=True)
        fsync_dir(self.directory)
        self._open(memory.dim)
        return self.snapshot_path

    def patrol_view(self, patches: np.ndarray, view: int) -> None:
        """Journal one patrol view's (cells, c) patches (before the memory takes them)."""
        n = len(patches)
        ctx = np.column_stack([np.full(n, PATROL), np.full(n, float(view)), np.arange(n, dtype=np.float64)])
        self._require(patches.shape[1]).append_many(patches, ctx)

    def learned(self, slots: np.ndarray, patches: np.ndarray) -> None:
        """Journal patches (j, c) learned into memory ``slots`` (j,)."""
        if len(slots):
            ctx = np.column_stack([np.full(len(slots), LEARNED), slots.astype(np.float64), np.zeros(len(slots))])
            self._require(patches.shape[1]).append_many(patches, ctx)

    def discard(self) -> list[Path]:
        """Move the snapshot and journal aside (a reset)."""
        self.close()
        moved = [quarantine(p) for p in (self.snapshot_path, self.journal_path) if p.exists()]
        self.epoch = 0
        return moved

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None

    def _open(self, dim: int) -> None:
        self._journal, self._dim = EmbeddingJournal(self.journal_path, dim, {"epoch": self.epoch, "kind": "patches"}), dim

    def _require(self, dim: int) -> EmbeddingJournal:
        if self._journal is None:
            raise RuntimeError("the patch memory has no journal open; snapshot it first (PatchStore.snapshot)")
        if dim != self._dim:
            raise ValueError(f"patches of {dim} channels for a journal of {self._dim}")
        return self._journal


def _replay(memory: PatchMemory, journal: EmbeddingJournal) -> None:
    """Apply a journal's records to the memory restored from its snapshot, in order."""
    block: list[np.ndarray] = []
    for vector, (kind, a, cell) in journal.records():
        if kind == PATROL:
            block = [] if int(cell) == 0 else block
            block.append(vector)
            if len(block) == memory.cells:
                memory.add_patrol(np.stack(block).reshape(*memory.grid, memory.dim))
                block = []
        elif kind == LEARNED:
            memory.put(np.asarray([int(a)]), vector[None, :])
    if block:
        log.warning("patch journal: the last patrol view has %d of %d cells (cut short); left out", len(block), memory.cells)
