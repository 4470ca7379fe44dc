"""Recorder: MCAP files byte-for-byte, chunking and rotation, drops recorded, SIGKILL and SIGTERM."""

from __future__ import annotations

import signal
from pathlib import Path

import msgpack
import pytest
import zenoh
from mcap.reader import make_reader

from shared.recording import (
    DROPS_SCHEMA,
    META_END,
    META_START,
    RecordingError,
    RecordingReader,
    RecordingStateError,
    RecordingWriter,
    Sample,
)
from shared.recording_summary import summarize
from services.recorder.series import RecorderError, RecordingSeries
from services.recorder.service import main as recorder_main
from services.recorder.settings import RecorderSettings, RotationSettings
from shared.codec import decode, encode
from shared.config import ConfigError, load_settings
from shared.keys import Keys
from shared.messages import Decision, Frame, FrameRef, Heartbeat, RecorderStats, Stats
from tests.harness import REPO, Collector, ServiceThread, service_process, wait_matched, wait_until, write_config

KEYS = Keys()


def frame(seq: int, size: int = 64) -> Frame:
    return Frame(robot_id="mower", camera_id="front", seq=seq, capture_ns=seq + 1, capture_mono_ns=seq + 1, width=4, height=2, data=bytes([seq % 256]) * size)


def decision(seq: int) -> Decision:
    ref = FrameRef(robot_id="mower", camera_id="front", seq=seq, capture_ns=1, capture_mono_ns=1)
    return Decision(frame=ref, stage="mow", density=0.5, tau=0.4, action="mow", reason="dense")


def recorded(path: Path) -> list:
    with RecordingReader(path) as reader:
        return list(reader.messages())


def recorded_per_key(session: zenoh.Session, robot: str = "mower") -> dict[str, int]:
    """Samples written per key, as the recorder's stats say ({} before it answers)."""
    for reply in session.get(Keys(robot).stats("recorder"), timeout=2.0):
        if reply.ok is not None:
            detail = decode(reply.ok.payload.to_bytes(), Stats).detail
            assert isinstance(detail, RecorderStats)
            return detail.per_key
    return {}


def wait_recorded(session: zenoh.Session, key: str, n: int, robot: str = "mower") -> None:
    wait_until(lambda: recorded_per_key(session, robot).get(key, 0) >= n, timeout=20, interval=0.05, what=f"{n} messages on {key} recorded")


# -- settings ----------------------------------------------------------------------
def test_shipped_config_validates():
    settings = load_settings(RecorderSettings, REPO / "configs" / "recorder.toml")
    assert settings.record_key() == "biomow/mower/**"


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ({"chunk_bytes": 10}, "chunk_bytes"),
        ({"overflow": "drop-all"}, "overflow"),
        ({"compression": "gzip"}, "compression"),
        ({"rotation": {"max_bytes": 5}}, "rotation.max_bytes"),
        ({"key": "camera//frame"}, "key"),
    ],
    ids=["chunk", "overflow", "compression", "rotation", "key"],
)
def test_bad_settings_name_the_field(override, field):
    with pytest.raises(ConfigError, match=field.split(".")[-1]):
        load_settings(RecorderSettings, overrides=override)


def test_relative_keys_are_under_the_robot():
    assert RecorderSettings(robot_id="r2", key="camera/**").record_key() == "biomow/r2/camera/**"


# -- the file format ---------------------------------------------------------------
def test_file_holds_each_payload_byte_for_byte_with_key_schema_and_both_times(tmp_path):
    samples = [
        Sample(KEYS.frame, encode(frame(0)), 1_000, 1_500),
        Sample(KEYS.decision, encode(decision(0)), 2_000, 2_500),
        Sample(KEYS.frame, encode(frame(1)), 3_000, 3_500),
        Sample(KEYS.root + "/junk", b"\xc1 not msgpack", 4_000, 4_500),
    ]
    path = tmp_path / "a.mcap"
    with RecordingWriter(path, "zstd", {"robot_id": "mower"}) as writer:
        for sample in samples:
            writer.write(sample)
    with open(path, "rb") as f:  # the stock mcap reader, through the summary
        reader = make_reader(f)
        assert reader.get_header().profile == "biomow"
        got = [(c.topic, c.message_encoding, s.name if s else None, m.data, m.publish_time, m.log_time, m.sequence) for s, c, m in reader.iter_messages(log_time_order=False)]
    assert got == [
        (KEYS.frame, "msgpack", "biomow.Frame", samples[0].payload, 1_000, 1_500, 0),
        (KEYS.decision, "msgpack", "biomow.Decision", samples[1].payload, 2_000, 2_500, 0),
        (KEYS.frame, "msgpack", "biomow.Frame", samples[2].payload, 3_000, 3_500, 1),
        (KEYS.root + "/junk", "msgpack", None, samples[3].payload, 4_000, 4_500, 0),
    ]


def test_every_prefix_of_a_file_reads_back_up_to_its_last_complete_chunk(tmp_path):
    """Wherever a kill cuts the file, the reader returns what was written, in order, and no less
    than the chunks that ended before the cut; it never raises."""
    path = tmp_path / "full.mcap"
    payloads = [encode(frame(i, size=40)) for i in range(12)]
    boundaries = []  # (bytes on disk after a flush, messages in complete chunks)
    with RecordingWriter(path, "lz4") as writer:
        boundaries.append((writer.size_bytes, 0))
        for i, payload in enumerate(payloads):
            writer.write(Sample(KEYS.frame, payload, i, i))
            if i % 3 == 2:
                writer.flush()
                boundaries.append((writer.size_bytes, i + 1))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    near_boundaries = {end + d for end, _ in boundaries for d in range(-3, 4)}
    for size in sorted((set(range(8, len(data), 5)) | near_boundaries | {len(data)}) & set(range(8, len(data) + 1))):
        cut.write_bytes(data[:size])
        with RecordingReader(cut) as reader:
            got = [m.payload for m in reader.messages()]
            assert got == payloads[: len(got)], size
            assert len(got) >= max((n for end, n in boundaries if end <= size), default=0), size
            assert reader.complete == (size == len(data))


def test_writer_refuses_reuse_and_never_overwrites(tmp_path):
    path = tmp_path / "a.mcap"
    writer = RecordingWriter(path)
    with pytest.raises(RecordingStateError, match="inside"):
        writer.write(Sample("k", b"x", 0, 0))
    with writer:
        with pytest.raises(RecordingStateError, match="is open"):
            writer.open()
    with pytest.raises(RecordingStateError, match="closed"):
        writer.write(Sample("k", b"x", 0, 0))
    with pytest.raises(FileExistsError):
        RecordingWriter(path).open()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p, "No such file"),
        (lambda p: (p.mkdir(), p)[1], "is a directory"),
        (lambda p: (p.write_bytes(b""), p)[1], "is empty"),
        (lambda p: (p.write_text("robot_id = 'mower'\n"), p)[1], "not an MCAP file"),
        (lambda p: (p.write_bytes(b"\x89MC"), p)[1], "not an MCAP file"),
    ],
    ids=["missing", "directory", "empty", "text", "short"],
)
def test_unreadable_files_give_one_clear_error(tmp_path, make, message):
    path = make(tmp_path / "x.mcap")
    with pytest.raises(RecordingError, match=message) as err:
        summarize(path)
    assert str(path) in str(err.value)


def test_a_damaged_chunk_is_reported_as_corrupt(tmp_path):
    path = tmp_path / "a.mcap"
    with RecordingWriter(path, "none") as writer:
        writer.write(Sample(KEYS.frame, encode(frame(0, size=500)), 0, 0))
    data = bytearray(path.read_bytes())
    at = data.find(b"\x00" * 100) + 50  # inside the frame's image bytes
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt"):
        recorded(path)


# -- chunking, rotation, drops (no bus; explicit clock) ----------------------------
class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def series_settings(tmp_path: Path, **kw) -> RecorderSettings:
    return RecorderSettings(directory=tmp_path / "rec", **kw)


def test_rotation_by_size_keeps_every_message_in_order(tmp_path):
    settings = series_settings(tmp_path, chunk_bytes=8 * 1024, compression="none", rotation=RotationSettings(max_bytes=64 * 1024, max_duration_s=None))
    payloads = [encode(frame(i, size=10_000)) for i in range(20)]
    with RecordingSeries(settings) as files:
        for i, payload in enumerate(payloads):
            files.write(Sample(KEYS.frame, payload, i, i))
    assert len(files.closed_files) >= 3
    got = []
    for path in files.closed_files:
        info = summarize(path)
        assert info.complete and path.stat().st_size < 64 * 1024 + 8 * 1024 + 10_100
        got += [m.payload for m in recorded(path)]
    assert got == payloads


def test_time_drives_flushing_and_rotation(tmp_path):
    clock = Clock()
    settings = series_settings(tmp_path, flush_interval_s=0.5, rotation=RotationSettings(max_bytes=None, max_duration_s=10))
    with RecordingSeries(settings, clock=clock) as files:
        files.write(Sample(KEYS.frame, encode(frame(0)), 0, 0))
        first = files.current_path
        files.tick(0)
        assert recorded(first) == []  # still in the open chunk
        clock.now = 0.6
        files.tick(0)
        assert [m.payload for m in recorded(first)] == [encode(frame(0))]  # on disk, file still open
        clock.now = 10.1
        files.tick(0)
        assert files.closed_files == [first] and summarize(first).complete
        files.write(Sample(KEYS.frame, encode(frame(1)), 1, 1))
        assert files.current_path not in (None, first)


def test_drops_are_written_into_the_file(tmp_path):
    with RecordingSeries(series_settings(tmp_path)) as files:
        files.write(Sample(KEYS.frame, encode(frame(0)), 0, 0))
        files.tick(dropped_total=3)
        files.tick(dropped_total=3)  # nothing new: no record
        files.write(Sample(KEYS.frame, encode(frame(1)), 1, 1))
        files.tick(dropped_total=5)
        path = files.current_path
    drops = [msgpack.unpackb(m.payload) for m in recorded(path) if m.schema == DROPS_SCHEMA]
    assert drops == [
        {"dropped": 3, "dropped_total": 3, "overflow": "drop-newest"},
        {"dropped": 2, "dropped_total": 5, "overflow": "drop-newest"},
    ]
    info = summarize(path)
    assert info.dropped == 5 and info.messages == 2 and set(info.keys) == {KEYS.frame}


def test_an_unusable_directory_fails_before_the_bus_opens(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    settings = RecorderSettings(directory=blocker / "rec")
    with pytest.raises(RecorderError, match="recording directory"):
        recorder_main(settings)


# -- on the bus ----------------------------------------------------------------------
def test_recorder_keeps_what_the_bus_carried(bus, client, tmp_path):
    settings = RecorderSettings(bus=bus, directory=tmp_path, flush_interval_s=0.1)
    recorder = ServiceThread(recorder_main, settings).start()
    try:
        frames = wait_matched(client.declare_publisher(KEYS.frame))
        decisions = client.declare_publisher(KEYS.decision)
        sent = []
        for i in range(5):
            sent.append((KEYS.frame, encode(frame(i))))
            frames.put(sent[-1][1])
            sent.append((KEYS.decision, encode(decision(i))))
            decisions.put(sent[-1][1])
        sent.append((KEYS.frame, b"\x00garbage"))
        frames.put(sent[-1][1])
        wait_recorded(client, KEYS.frame, 6)
        wait_recorded(client, KEYS.decision, 5)
    finally:
        written = recorder.shutdown()
    (path,) = tmp_path.glob("biomow_mower_*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == written
        messages = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    ours = [(c.topic, m.data) for _, c, m in messages if c.topic in (KEYS.frame, KEYS.decision)]
    assert ours == sent
    schemas = {(c.topic, s.name if s else None) for s, c, _ in messages}
    assert {(KEYS.frame, "biomow.Frame"), (KEYS.frame, None), (KEYS.decision, "biomow.Decision")} <= schemas
    for _, c, m in messages:  # publish time is the router's timestamp, not the receive time
        if c.topic in (KEYS.frame, KEYS.decision):
            assert m.publish_time != m.log_time and abs(m.publish_time - m.log_time) < 5e9
    assert metadata[META_START]["key"] == "biomow/mower/**" and metadata[META_END]["messages"] == str(written)


def test_overflow_drops_are_counted_and_recorded_never_blocking_the_bus(bus, client, tmp_path):
    """A one-slot queue under a flood: every published sample is either in the file or in a drop record."""
    settings = RecorderSettings(bus=bus, directory=tmp_path, key="flood/**", queue_size=1, flush_interval_s=0.05, heartbeat_hz=20)
    key = KEYS.resolve("flood/x")
    heartbeats = Collector(client, KEYS.heartbeat("recorder"), Heartbeat)
    recorder = ServiceThread(recorder_main, settings).start()
    try:
        pub = wait_matched(client.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))
        sent = 0
        while sent < 50_000 and not any(h.counters.get("dropped", 0) for h in heartbeats.messages):
            for _ in range(2000):
                pub.put(msgpack.packb(sent))
                sent += 1
            heartbeats.wait_for(len(heartbeats.messages) + 1)
        heartbeats.wait_where(lambda h: h.counters["received"] == sent, timeout=20)
    finally:
        written = recorder.shutdown()
    (path,) = tmp_path.glob("*.mcap")
    info = summarize(path)
    assert info.dropped > 0 and written == info.keys[key].messages
    assert written + info.dropped == sent
    seqs = [msgpack.unpackb(m.payload) for m in recorded(path) if m.key == key]
    assert seqs == sorted(seqs)  # drops leave gaps, never reorder


@pytest.mark.process
def test_sigkill_leaves_a_file_readable_up_to_its_last_chunk(router, client, tmp_path):
    settings = RecorderSettings(bus=router.client_settings(), directory=tmp_path, chunk_bytes=2048, flush_interval_s=0.05)
    config = write_config(tmp_path / "recorder.json", settings)
    with service_process("recorder", config) as proc:
        pub = wait_matched(client.declare_publisher(KEYS.frame), timeout=30)
        for seq in range(40):
            pub.put(encode(frame(seq, size=200)))

        def on_disk() -> int:
            files = list(tmp_path.glob("*.mcap"))
            try:
                return sum(1 for m in recorded(files[0]) if m.key == KEYS.frame) if files else 0
            except RecordingError:  # created, its header not yet written (seen under load): nothing on disk yet
                return 0

        wait_until(lambda: on_disk() == 40, timeout=20, what="40 frames on disk while recording")
        for seq in range(40, 80):  # some of these are in the open chunk when the kill lands
            pub.put(encode(frame(seq, size=200)))
        proc.signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    (path,) = tmp_path.glob("*.mcap")
    with RecordingReader(path) as reader:
        seqs = [decode(m.payload, Frame).seq for m in reader.messages() if m.key == KEYS.frame]
        assert not reader.complete
    assert seqs == list(range(len(seqs))) and len(seqs) >= 40
    info = summarize(path)
    assert not info.complete and info.keys[KEYS.frame].messages == len(seqs) and info.dropped == 0


@pytest.mark.process
def test_sigterm_closes_the_file_with_its_summary(router, client, tmp_path):
    settings = RecorderSettings(bus=router.client_settings(), directory=tmp_path, flush_interval_s=0.05)
    config = write_config(tmp_path / "recorder.json", settings)
    with service_process("recorder", config) as proc:
        pub = wait_matched(client.declare_publisher(KEYS.frame), timeout=30)
        for seq in range(10):
            pub.put(encode(frame(seq)))
        wait_recorded(client, KEYS.frame, 10)
        proc.signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert "closed" in proc.output()
    (path,) = tmp_path.glob("*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count >= 10
        assert META_END in {m.name for m in reader.iter_metadata()}
    info = summarize(path)
    assert info.complete and info.keys[KEYS.frame].messages == 10 and info.dropped == 0
