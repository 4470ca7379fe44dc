"""Per-place figures from where they are kept: the density's state directory, or a recording of the bus.

* a **state directory** (``state_dir`` of the density service, or a season strategy's
  ``OUT/state/<name>``): the place table and bank of its last snapshot — exactly what the service
  reports in ``density/stats``; views journalled since that snapshot (at most ``snapshot_every_s``,
  and none after a clean stop) are not in it, and the map says how many;
* a **recording** (``.mcap``): decisions joined to poses by capture time, as the service does,
  and the latest embedding per place for the local σ_D — so a map can be drawn for any session
  that was recorded, whatever the density's settings were.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.codec import DecodeError, decode
from shared.density import SnapshotError, load
from shared.density.place_figures import place_figures_of
from shared.density.journal import count_records
from shared.density.places import PlaceSettings, PlaceTable, view_point
from shared.density.store import JOURNAL, SNAPSHOT
from shared.messages import Decision, Embedding, PlaceFigure, Pose
from shared.pose import PoseTrack, TimedPose
from shared.recording import META_EXPORT, RecordingReader

__all__ = ["RECORDING_COUNTS", "STATE_COUNTS", "MapSourceError", "PlaceMap", "from_recording", "from_state_dir", "poses_in"]


class MapSourceError(ValueError):
    """Nothing to draw a map from: no snapshot, no place table, no poses in the recording."""


@dataclass
class PlaceMap:
    """What a map is drawn from.

    Attributes:
        counts: which decisions the places' mow and spare counts are, in words (the map's caption
            says it: a state directory and a recording of one run count different ones).
        path: (N, 2) robot positions in metres, in time order, where known (a recording's poses).
        lawn_m: the lawn's width and height in metres, where known (its outline is drawn).
    """

    cell_m: float
    places: list[PlaceFigure]
    source: str
    counts: str
    notes: list[str] = field(default_factory=list)
    path: np.ndarray | None = None
    lawn_m: tuple[float, float] | None = None

    def decisions(self) -> tuple[int, int]:
        """(mow, spare) decisions placed on the map, patrol views not counted."""
        return sum(p.mown for p in self.places), sum(p.spared for p in self.places)

    def caption(self) -> str:
        """The line under the title: how many places, and which decisions they count."""
        mown, spared = self.decisions()
        return f"{len(self.places)} places of {self.cell_m:g} m; {mown} mow / {spared} spare {self.counts}"


#: What a state directory's place table counts: the frame decision, before the rarity map's spots.
STATE_COUNTS = "frame decisions (ρ vs τ; a frame spared only for its spots counts as mown)"
#: What a recording's decisions count: each frame's published decision, the one the blade followed.
RECORDING_COUNTS = "decisions as published (a frame with spare spots is a spare, as the demo's summary counts)"


def poses_in(recording: Path) -> np.ndarray:
    """(N, 2) x, y of the recorded poses, in file order; empty when there are none.

    Raises:
        RecordingError: unreadable or corrupt file.
    """
    xy = []
    with RecordingReader(recording) as reader:
        for m in reader.messages():
            if m.schema == "biomow.Pose" and not m.is_drop_record:
                try:
                    pose = decode(m.payload, Pose)
                except DecodeError:
                    continue
                xy.append((pose.x, pose.y))
    return np.asarray(xy, np.float64).reshape(-1, 2)


def from_state_dir(directory: Path) -> PlaceMap:
    """The place map of a density state directory's last snapshot (read-only; a running service may hold it).

    Raises:
        MapSourceError: no snapshot there, a damaged one, or one without a place table.
    """
    snap_path = directory / SNAPSHOT
    if not snap_path.exists():
        raise MapSourceError(f"{directory} holds no {SNAPSHOT}: not a density state directory, or nothing was learnt yet")
    try:
        snap = load(snap_path)
    except SnapshotError as exc:
        raise MapSourceError(str(exc)) from None
    saved = snap.metadata.get("places")
    if not saved or not saved.get("cells"):
        raise MapSourceError(
            f"{snap_path} has no places: the density never had a pose (publish localisation/pose, "
            "e.g. the sim camera source does) or the snapshot predates place maps"
        )
    try:
        table = PlaceTable.from_json(saved)
    except ValueError as exc:
        raise MapSourceError(f"{snap_path}: {exc}") from None
    tau = "none yet" if snap.tau is None else f"{snap.tau:.4g}"
    notes = [f"stage {snap.metadata.get('stage', '?')}, bank {len(snap.bank)} points, τ {tau}"]
    journal = directory / JOURNAL
    if journal.exists():
        try:  # read-only: opening an EmbeddingJournal would lock it and repair a torn record
            pending = count_records(journal, snap.bank.dim)
        except (SnapshotError, OSError):
            pending = 0  # damaged or unreadable: the snapshot is still the map
        if pending:
            notes.append(f"{pending} views journalled since the snapshot are not drawn")
    return PlaceMap(table.cell_m, place_figures_of(table, snap.bank), str(directory), STATE_COUNTS, notes)


def from_recording(path: Path, places: PlaceSettings | None = None) -> PlaceMap:
    """The place map of a recorded session: decisions and embeddings joined to poses by capture time.

    Raises:
        RecordingError: unreadable or corrupt file.
        MapSourceError: no poses or no decisions in it.
    """
    places = places or PlaceSettings()
    table = PlaceTable(places.cell_m)
    track = PoseTrack(size=100_000)
    gap = round(places.max_pose_gap_s * 1e9)
    pending_decisions: list[Decision] = []
    pending_embeddings: list[Embedding] = []
    path_xy: list[tuple[float, float]] = []
    bad = 0
    with RecordingReader(path) as reader:
        for m in reader.messages():
            if m.is_drop_record or m.schema not in ("biomow.Pose", "biomow.Decision", "biomow.Embedding"):
                continue
            try:
                message = decode(m.payload)
            except DecodeError:
                bad += 1
                continue
            if isinstance(message, Pose):
                track.add(TimedPose(message.mono_ns, message.x, message.y, message.heading))
                path_xy.append((message.x, message.y))
            elif isinstance(message, Decision):
                pending_decisions.append(message)
            elif isinstance(message, Embedding):
                pending_embeddings.append(message)
        export = reader.metadata.get(META_EXPORT)
    if export is not None:
        raise MapSourceError(
            f"{path} is a Foxglove export (biomow record export) of {export.get('source', 'a recording')}: its messages are "
            "JSON for Foxglove; draw the map from the original recording"
        )
    if not len(track):
        raise MapSourceError(f"{path} holds no poses (localisation/pose): a map needs to know where each frame was")
    if not pending_decisions:
        raise MapSourceError(f"{path} holds no decisions (density/decision)")
    vectors: list[np.ndarray] = []
    latest: dict[tuple[int, int], int] = {}

    def cell_of(ref) -> tuple[int, int] | None:
        joined = track.at(ref.capture_mono_ns, gap)
        if joined.pose is None:
            return None
        p = joined.pose
        return table.cell(*view_point(p.x, p.y, p.heading, places.view_ahead_m))

    for e in pending_embeddings:
        cell = cell_of(e.frame)
        if cell is not None:
            latest[cell] = len(vectors)
            vectors.append(e.vector)
    unplaced = 0
    for d in sorted(pending_decisions, key=lambda d: d.frame.capture_mono_ns):
        cell = cell_of(d.frame)
        if cell is None:
            unplaced += 1
            continue
        rec = table.at(cell)
        if rec is None:  # more places than max_places: as the service, decided without one
            unplaced += 1
            continue
        action = None if d.stage == "patrol" else d.action
        table.visit(rec, d.frame.capture_ns / 1e9, action, d.density, latest.get(cell))
    bank = _Views(np.stack(vectors) if vectors else np.zeros((0, 1), np.float32))
    notes = [f"{len(pending_decisions)} decisions, {len(track)} poses"]
    if unplaced:
        notes.append(f"{unplaced} decisions without a pose near their capture time are not drawn")
    if bad:
        notes.append(f"{bad} messages could not be decoded and were skipped")
    figures = place_figures_of(table, bank)  # type: ignore[arg-type]
    return PlaceMap(table.cell_m, figures, str(path), RECORDING_COUNTS, notes, path=np.asarray(path_xy, np.float64))


class _Views:
    """The recorded embeddings as a bank for :func:`place_figures_of`: view i has id i."""

    def __init__(self, vectors: np.ndarray) -> None:
        self.vectors = vectors
        self.ids = np.arange(len(vectors), dtype=np.int64)
