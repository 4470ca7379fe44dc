"""Tests of bank snapshots and the embedding journal (shared.density): nothing lost."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shared.density import (
    DensitySettings,
    EmbeddingJournal,
    EmbeddingRejected,
    MemoryBank,
    SnapshotError,
    load,
    quarantine,
    save,
)
from shared.density.journal import JOURNAL_FORMAT
from shared.density.snapshot import FORMAT_VERSION

REPO = Path(__file__).resolve().parents[1]
META = {"stage": "mow", "backbone_hash": "abc123", "counters": {"mown": 3, "spared": 1}}


def calibrated_bank(index="flat", metric="l2", n=200, d=8, seed=0) -> MemoryBank:
    rng = np.random.default_rng(seed)
    bank = MemoryBank(d, DensitySettings(k=4, index=index, metric=metric, update="replace-oldest"))
    bank.add(rng.normal(size=(n, d)))
    bank.calibrate()
    for f in rng.normal(size=(20, d)):
        bank.step(f)
    return bank


# ------------------------------------------------------------------ snapshots


@pytest.mark.parametrize(
    ("index", "metric"),
    [
        ("flat", "l2"),
        ("flat", "cosine"),
        ({"type": "pca", "dim": 3}, "l2"),
        ({"type": "ivf", "nprobe": 2}, "l2"),
    ],
    ids=["flat", "cosine", "pca", "ivf"],
)
def test_snapshot_round_trip_restores_identical_bank(tmp_path, index, metric):
    bank = calibrated_bank(index, metric)
    path = save(bank, tmp_path / "bank.snap", metadata=META)
    snap = load(path)
    twin = snap.bank
    np.testing.assert_array_equal(twin.vectors, bank.vectors)
    np.testing.assert_array_equal(twin.ids, bank.ids)
    assert snap.tau == bank.tau
    assert snap.settings == bank.settings
    assert snap.metadata == META
    assert (twin.limit, twin.seen) == (bank.limit, bank.seen)
    for f in np.random.default_rng(1).normal(size=(30, 8)):
        assert twin.step(f) == bank.step(f)
    np.testing.assert_array_equal(twin.ids, bank.ids)


def test_snapshot_of_uncalibrated_bank(tmp_path):
    bank = MemoryBank(3)
    bank.add(np.ones((5, 3)))
    snap = load(save(bank, tmp_path / "b"))
    assert snap.tau is None
    assert len(snap.bank) == 5


def test_save_replaces_atomically_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "bank.snap"
    save(calibrated_bank(seed=1), path)
    bank = calibrated_bank(seed=2)
    save(bank, path)
    assert [p.name for p in tmp_path.iterdir()] == ["bank.snap"]
    np.testing.assert_array_equal(load(path).bank.vectors, bank.vectors)


def test_failed_save_keeps_old_file_and_cleans_up(tmp_path, monkeypatch):
    path = tmp_path / "bank.snap"
    old = calibrated_bank(seed=1)
    save(old, path)

    def crash(*_):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        save(calibrated_bank(seed=2), path)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["bank.snap"]
    np.testing.assert_array_equal(load(path).bank.vectors, old.vectors)


def test_unserialisable_metadata_is_refused(tmp_path):
    with pytest.raises(TypeError, match="JSON"):
        save(calibrated_bank(), tmp_path / "b", metadata={"when": object()})
    assert list(tmp_path.iterdir()) == []


def _corrupt(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "flipped-byte":
        data[len(data) // 2] ^= 0xFF
    elif how == "truncated":
        data = data[: len(data) - 100]
    elif how == "empty":
        data = bytearray()
    elif how == "not-a-snapshot":
        data[:8] = b"PK\x03\x04abc"
    elif how == "future-version":
        data[8:12] = (FORMAT_VERSION + 1).to_bytes(4, "little")
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("how", "message"),
    [
        ("flipped-byte", "checksum"),
        ("truncated", "checksum"),
        ("empty", "truncated"),
        ("not-a-snapshot", "not a biomow bank snapshot"),
        ("future-version", "format version"),
    ],
)
def test_corrupt_snapshot_raises_snapshot_error(tmp_path, how, message):
    path = save(calibrated_bank(), tmp_path / "bank.snap")
    _corrupt(path, how)
    with pytest.raises(SnapshotError, match=message):
        load(path)


def test_snapshot_of_other_dimension_is_refused(tmp_path):
    path = save(calibrated_bank(d=8), tmp_path / "bank.snap")
    with pytest.raises(SnapshotError, match="8-d embeddings but the embedder produces 1280-d"):
        load(path, expect_dim=1280)


def test_snapshot_of_other_backbone_is_refused(tmp_path):
    path = save(calibrated_bank(), tmp_path / "bank.snap", metadata=META)
    with pytest.raises(SnapshotError, match="backbone_hash='abc123', not 'def456'"):
        load(path, expect_metadata={"backbone_hash": "def456"})
    assert load(path, expect_dim=8, expect_metadata={"backbone_hash": "abc123"}).tau is not None


def test_quarantine_moves_file_aside_and_never_overwrites(tmp_path):
    path = tmp_path / "bank.snap"
    moved = []
    for content in (b"first", b"second"):
        path.write_bytes(content)
        moved.append(quarantine(path))
    assert not path.exists()
    assert moved[0] != moved[1]
    assert all(p.name.startswith("bank.snap.corrupt-") for p in moved)
    assert [p.read_bytes() for p in moved] == [b"first", b"second"]


def test_quarantine_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        quarantine(tmp_path / "nothing")


def test_corrupt_snapshot_report_then_quarantine_flow(tmp_path):
    path = save(calibrated_bank(), tmp_path / "bank.snap")
    _corrupt(path, "flipped-byte")
    with pytest.raises(SnapshotError):
        load(path)
    aside = quarantine(path)
    assert aside.exists() and not path.exists()
    save(calibrated_bank(), path)  # a fresh bank can now take the name
    assert load(path).tau is not None


# ------------------------------------------------------------------ embedding journal


def vectors(n, d=4, seed=0):
    return np.random.default_rng(seed).normal(size=(n, d)).astype(np.float32)


def test_journal_append_and_replay(tmp_path):
    x = vectors(5)
    with EmbeddingJournal(tmp_path / "j", 4, metadata={"backbone_hash": "abc"}) as j:
        assert [j.append(v) for v in x] == [0, 1, 2, 3, 4]
        np.testing.assert_array_equal(np.stack(list(j.replay())), x)
    with EmbeddingJournal(tmp_path / "j", 4, metadata={"backbone_hash": "abc"}) as j:
        assert len(j) == 5
        assert j.metadata == {"backbone_hash": "abc"}
        np.testing.assert_array_equal(j.vectors(), x)


def _record_size(d=4):
    return 8 + 4 * d + 8 * 3 + 4  # seq, vector, context (x, y, t as float64), CRC


def test_journal_keeps_each_records_context(tmp_path):
    x = vectors(3)
    with EmbeddingJournal(tmp_path / "j", 4) as j:
        j.append(x[0], (1.5, -2.0, 100.25))
        j.append(x[1])
        j.append(x[2], (0.0, 0.0, float("nan")))
    with EmbeddingJournal(tmp_path / "j", 4) as j:
        records = list(j.records())
    np.testing.assert_array_equal(np.stack([v for v, _ in records]), x)
    assert records[0][1] == (1.5, -2.0, 100.25)
    assert all(np.isnan(records[1][1]))
    assert records[2][1][:2] == (0.0, 0.0) and np.isnan(records[2][1][2])


def test_a_format_1_journal_is_still_read_and_its_records_have_no_context(tmp_path):
    """Journals written before the context existed: seq, vector, CRC; header without 'context'."""
    import json
    import struct
    import zlib

    x = vectors(2)
    header = json.dumps({"dim": 4, "dtype": "<f4", "metadata": {"epoch": 1}}).encode()
    head = struct.pack("<8sII", b"BIOMOWJR", 1, len(header)) + header
    body = b""
    for i, v in enumerate(x):
        payload = struct.pack("<Q", i) + v.astype("<f4").tobytes()
        body += payload + struct.pack("<I", zlib.crc32(payload))
    path = tmp_path / "old"
    path.write_bytes(head + struct.pack("<I", zlib.crc32(head)) + body)
    with EmbeddingJournal(path, 4) as j:
        assert not j.keeps_context
        records = list(j.records())
        j.append(x[0], (1.0, 2.0, 3.0))  # appended in format 1: the context is dropped
    assert len(records) == 2
    np.testing.assert_array_equal(records[1][0], x[1])
    assert all(np.isnan(records[0][1]))
    with EmbeddingJournal(path, 4) as j:
        assert len(j) == 3 and all(np.isnan(list(j.records())[2][1]))


def write_journal(path, x):
    """A closed journal at ``path`` holding the rows of ``x`` (n, 4)."""
    with EmbeddingJournal(path, 4) as j:
        for v in x:
            j.append(v)
    return path


def flip_byte(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    "cut", [1, 7, _record_size() - 1], ids=["one-byte", "mid-vector", "all-but-crc-byte"]
)
def test_journal_torn_last_record_is_cut_with_warning(tmp_path, caplog, cut):
    x = vectors(4)
    path = write_journal(tmp_path / "j", x)
    with path.open("r+b") as f:
        f.truncate(path.stat().st_size - cut)
    with caplog.at_level(logging.WARNING), EmbeddingJournal(path, 4) as j:
        assert len(j) == 3
        assert j.truncated_bytes == _record_size() - cut
        np.testing.assert_array_equal(j.vectors(), x[:3])
        assert j.append(x[3]) == 3  # carries on with the right sequence number
    assert "torn last record" in caplog.text
    with EmbeddingJournal(path, 4) as j:
        np.testing.assert_array_equal(j.vectors(), x)


def test_journal_garbled_full_length_last_record_is_cut(tmp_path):
    path = write_journal(tmp_path / "j", vectors(3))
    flip_byte(path, path.stat().st_size - 6)
    with EmbeddingJournal(path, 4) as j:
        assert len(j) == 2


def test_journal_corruption_before_the_end_is_an_error(tmp_path):
    path = write_journal(tmp_path / "j", vectors(5))
    header = path.stat().st_size - 5 * _record_size()
    flip_byte(path, header + _record_size() + 10)  # inside record 1
    with pytest.raises(SnapshotError, match="record 1 fails its CRC"):
        EmbeddingJournal(path, 4)


def test_journal_of_other_dimension_or_backbone_is_refused(tmp_path):
    path = tmp_path / "j"
    EmbeddingJournal(path, 4, metadata={"backbone_hash": "abc"}).close()
    with pytest.raises(SnapshotError, match="4-d"):
        EmbeddingJournal(path, 8)
    with pytest.raises(SnapshotError, match="backbone_hash"):
        EmbeddingJournal(path, 4, metadata={"backbone_hash": "xyz"})


def test_not_a_journal_is_refused(tmp_path):
    path = tmp_path / "j"
    path.write_bytes(b"hello world, not a journal at all")
    with pytest.raises(SnapshotError, match="not a biomow embedding journal"):
        EmbeddingJournal(path, 4)


@pytest.mark.parametrize(
    ("how", "message"), [("future-version", "format version"), ("cut", "truncated")]
)
def test_journal_of_another_version_or_cut_short_is_refused(tmp_path, how, message):
    path = tmp_path / "j"
    EmbeddingJournal(path, 4).close()
    data = bytearray(path.read_bytes())
    if how == "future-version":
        data[8:12] = (JOURNAL_FORMAT.version + 1).to_bytes(4, "little")
    else:
        data = data[:10]  # shorter than the magic, version and header length
    path.write_bytes(bytes(data))
    with pytest.raises(SnapshotError, match=message):
        EmbeddingJournal(path, 4)


def test_journal_is_exclusive(tmp_path):
    with EmbeddingJournal(tmp_path / "j", 4), pytest.raises(SnapshotError, match="in use"):
        EmbeddingJournal(tmp_path / "j", 4)


def test_closed_journal_refuses_use(tmp_path):
    j = EmbeddingJournal(tmp_path / "j", 4)
    j.close()
    j.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        j.append(vectors(1)[0])


def test_journal_rejects_bad_embedding_and_writes_nothing(tmp_path):
    with EmbeddingJournal(tmp_path / "j", 4) as j:
        size = j.path.stat().st_size
        with pytest.raises(EmbeddingRejected):
            j.append([np.nan, 0, 0, 0])
        with pytest.raises(EmbeddingRejected):
            j.append([0.0, 0.0])
        assert (len(j), j.path.stat().st_size) == (0, size)


def test_journal_reset_keeps_header(tmp_path):
    with EmbeddingJournal(tmp_path / "j", 4, metadata={"a": 1}) as j:
        for v in vectors(3):
            j.append(v)
        j.reset()
        assert len(j) == 0
        j.append(vectors(1)[0])
    with EmbeddingJournal(tmp_path / "j", 4, metadata={"a": 1}) as j:
        assert len(j) == 1


def test_journal_replay_rebuilds_the_same_bank(tmp_path):
    x = vectors(50, seed=3)
    settings = DensitySettings(k=3, capacity=20)
    direct = MemoryBank(4, settings)
    with EmbeddingJournal(tmp_path / "j", 4) as j:
        for v in x:
            j.append(v)
            direct.add(v)
        replayed = MemoryBank(4, settings)
        for v in j.replay():
            replayed.add(v)
    np.testing.assert_array_equal(replayed.vectors, direct.vectors)
    assert replayed.calibrate() == direct.calibrate()


_WRITER = textwrap.dedent(
    """
    import sys
    import numpy as np
    from shared.density import EmbeddingJournal

    rng = np.random.default_rng(0)
    with EmbeddingJournal(sys.argv[1], 64) as j:
        while True:
            seq = j.append(rng.normal(size=64))
            print(seq, flush=True)  # the acknowledgement
    """
)


def test_kill_9_mid_patrol_loses_no_acknowledged_embedding(tmp_path):
    path = tmp_path / "j"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    acked = -1
    try:
        for line in proc.stdout:
            acked = int(line)
            if acked >= 200:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert acked >= 200, "writer never got going"
    with EmbeddingJournal(path, 64) as j:
        assert len(j) >= acked + 1
        got = j.vectors()
    expected = np.random.default_rng(0).normal(size=(len(got), 64)).astype(np.float32)
    np.testing.assert_array_equal(got, expected)


def test_quarantine_without_hard_links(tmp_path, monkeypatch):
    path = tmp_path / "bank.snap"
    path.write_bytes(b"bad")

    def no_links(*_):
        raise PermissionError("operation not permitted")

    monkeypatch.setattr(os, "link", no_links)
    aside = quarantine(path)
    assert aside.read_bytes() == b"bad" and not path.exists()
