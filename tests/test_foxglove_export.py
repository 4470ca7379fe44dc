"""``biomow record export`` read back with the official ``mcap`` reader, as Foxglove reads it.

Schema names and encodings (the foxglove-sdk's own protobuf schemas for images and transforms),
every frame a JPEG that OpenCV decodes, every pose a transform with the right translation and
heading, every JSON message valid against its channel's JSON Schema, and the same topics and time
stamps as the recording; a rarity map's spared cells over its frame and its spots on the lawn;
and the export's refusals.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from pathlib import Path

import cv2
import jsonschema
import msgpack
import numpy as np
import pytest
from foxglove.messages import CompressedImage, FrameTransform, ImageAnnotations, PointsAnnotationType, SceneUpdate
from mcap.reader import make_reader

from services.tools.foxglove.convert import Converter, cell_boxes, heading_quaternion
from services.tools.record.export import EXPORT_METADATA, export
from shared.messages import (
    Frame,
)
from shared.recording import DROPS_SCHEMA

from tests.foxglove_rig import KEYS, biomow, HEADINGS, ref, frame, pose, decision, heartbeat, write_recording, recording, exported, read_all, decoded  # noqa: F401, F811 (fixtures: recording, exported)
from tests.foxglove_rig import ANNOTATIONS, GRID, LAWN_SPOTS, RARITY_STEPS, added, rarity_map

#: the topics the export adds for rarity maps (not in the recording)
ADDED = (ANNOTATIONS, LAWN_SPOTS)


# -- export: read back with the official mcap reader -------------------------------------------------
def test_export_keeps_topics_and_time_stamps(recording, exported):
    _, samples = recording
    got = [(c.topic, m.log_time, m.publish_time) for s, c, m in read_all(exported) if s.name != DROPS_SCHEMA and c.topic not in ADDED]
    assert got == [(s.key, s.log_ns, s.publish_ns) for s in samples]


def test_what_a_rarity_map_adds_keeps_its_time_stamps(recording, exported):
    """The annotations and lawn spots are logged at the rarity map's own log and publish time, right after it."""
    messages = read_all(exported)
    rarity = [(m.log_time, m.publish_time, m.sequence) for s, c, m in messages if c.topic == KEYS.rarity]
    for topic in ADDED:
        for _, _, m in (x for x in messages if x[1].topic == topic):
            assert (m.log_time, m.publish_time, m.sequence) in rarity


@pytest.mark.parametrize(
    ("key", "schema", "schema_encoding", "message_encoding"),
    [
        pytest.param(KEYS.frame, "foxglove.CompressedImage", "protobuf", "protobuf", id="frame"),
        pytest.param(KEYS.pose, "foxglove.FrameTransform", "protobuf", "protobuf", id="pose"),
        pytest.param(KEYS.decision, "biomow.Decision", "jsonschema", "json", id="decision"),
        pytest.param(KEYS.blade_state, "biomow.BladeState", "jsonschema", "json", id="blade"),
        pytest.param(KEYS.heartbeat("density"), "biomow.Heartbeat", "jsonschema", "json", id="heartbeat"),
        pytest.param(KEYS.embedding, "biomow.Embedding", "jsonschema", "json", id="embedding"),
        pytest.param(KEYS.rarity, "biomow.RarityMap", "jsonschema", "json", id="rarity"),
        pytest.param(ANNOTATIONS, "foxglove.ImageAnnotations", "protobuf", "protobuf", id="rarity-annotations"),
        pytest.param(LAWN_SPOTS, "foxglove.SceneUpdate", "protobuf", "protobuf", id="rarity-lawn-spots"),
        pytest.param("biomow/mower/recorder/drops", DROPS_SCHEMA, "jsonschema", "json", id="drops"),
    ],
)
def test_export_channel_schemas(exported, key, schema, schema_encoding, message_encoding):
    with open(exported, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = [c for c in summary.channels.values() if c.topic == key]
    assert len(channels) == 1, f"one channel for {key}"
    found = summary.schemas[channels[0].schema_id]
    assert (found.name, found.encoding, channels[0].message_encoding) == (schema, schema_encoding, message_encoding)
    official = {"foxglove.CompressedImage": CompressedImage, "foxglove.FrameTransform": FrameTransform,
                "foxglove.ImageAnnotations": ImageAnnotations, "foxglove.SceneUpdate": SceneUpdate}.get(schema)
    if official is not None:
        assert found.data == official.get_schema().data, "the foxglove-sdk's schema, byte for byte"


def test_every_exported_frame_is_a_jpeg_opencv_decodes(recording, exported):
    frames = [Frame.model_validate(msgpack.unpackb(s.payload)["body"]) for s in recording[1] if s.key == KEYS.frame]
    images = decoded(exported, KEYS.frame)
    assert len(images) == len(frames) == len(HEADINGS)
    for sent, got in zip(frames, images):
        assert got.format == "jpeg" and got.frame_id == "front"
        assert got.data == sent.data, "the JPEG bytes as the camera sent them"
        assert got.timestamp.seconds * 10**9 + got.timestamp.nanos == sent.capture_ns
        pixels = cv2.imdecode(np.frombuffer(got.data, np.uint8), cv2.IMREAD_COLOR)
        assert pixels is not None and pixels.shape == (sent.height, sent.width, 3)


def yaw(q) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2))


def test_every_exported_pose_is_the_transform_lawn_to_robot(exported):
    transforms = decoded(exported, KEYS.pose)
    assert len(transforms) == len(HEADINGS)
    for i, tf in enumerate(transforms):
        sent = pose(i, HEADINGS[i])
        assert (tf.parent_frame_id, tf.child_frame_id) == ("lawn", "robot")
        assert (tf.translation.x, tf.translation.y, tf.translation.z) == pytest.approx((sent.x, sent.y, 0.0))
        q = tf.rotation
        assert q.x**2 + q.y**2 + q.z**2 + q.w**2 == pytest.approx(1.0)
        assert q.x == q.y == 0.0, "a rotation about the lawn's vertical only"
        # the same rotation as the heading (angles compared on the circle: π and -π are one heading)
        assert math.cos(yaw(q) - sent.heading) == pytest.approx(1.0)
        assert tf.timestamp.seconds * 10**9 + tf.timestamp.nanos == sent.time_ns


def test_heading_quaternion_turns_the_x_axis_by_the_heading():
    for heading in HEADINGS:
        _, _, z, w = heading_quaternion(heading)
        # rotate (1, 0, 0) by q = (0, 0, z, w): (w² - z², 2wz, 0)
        assert (w * w - z * z, 2 * w * z) == pytest.approx((math.cos(heading), math.sin(heading)))


def test_every_exported_json_message_validates_against_its_schema(recording, exported):
    json_messages = [(s, c, m) for s, c, m in read_all(exported) if c.message_encoding == "json"]
    by_schema: dict[str, int] = {}
    for schema, _, message in json_messages:
        assert schema.encoding == "jsonschema"
        spec = json.loads(schema.data)
        jsonschema.Draft202012Validator.check_schema(spec)
        assert "$ref" not in schema.data.decode(), "self-contained: Foxglove reads the fields from the schema"
        jsonschema.validate(json.loads(message.data), spec)
        by_schema[schema.name] = by_schema.get(schema.name, 0) + 1
    n = len(HEADINGS)
    assert by_schema == {"biomow.Decision": n, "biomow.BladeState": n, "biomow.Heartbeat": n, "biomow.Embedding": n,
                         "biomow.RarityMap": len(RARITY_STEPS), DROPS_SCHEMA: 1}


def test_exported_json_carries_the_values(exported):
    decisions = [json.loads(m.data) for s, c, m in read_all(exported) if c.topic == KEYS.decision]
    assert [(d["frame"]["seq"], d["stage"], d["density"], d["action"]) for d in decisions] == [
        (i, decision(i).stage, decision(i).density, decision(i).action) for i in range(len(HEADINGS))
    ]
    embedding = [json.loads(m.data) for s, c, m in read_all(exported) if c.topic == KEYS.embedding][-1]
    assert embedding["vector"]["shape"] == [8]
    assert embedding["vector"]["values"] == pytest.approx((np.linspace(0, 1, 8, dtype=np.float32) * (len(HEADINGS) - 1)).tolist())
    drops = [json.loads(m.data) for s, c, m in read_all(exported) if s.name == DROPS_SCHEMA]
    assert drops == [{"dropped": 3, "dropped_total": 3, "overflow": "drop-oldest"}]


def test_a_json_schema_refuses_a_wrong_message(exported):
    schema = next(s for s, c, m in read_all(exported) if c.topic == KEYS.decision)
    body = json.loads(next(m for s, c, m in read_all(exported) if c.topic == KEYS.decision).data)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**body, "action": "lift"}, json.loads(schema.data))


def test_export_copies_metadata_and_counts_what_it_left_out(exported):
    with open(exported, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        header = reader.get_header()
    assert metadata["biomow.recording"]["robot_id"] == "mower"
    assert "biomow.recording.end" in metadata
    left_out = {k: v for k, v in metadata[EXPORT_METADATA].items() if k.startswith("left_out")}
    assert left_out == {"left_out": "2", "left_out_malformed": "1", "left_out_invalid": "1"}, "the junk frame, the bad rarity map"
    assert metadata[EXPORT_METADATA]["rarity_not_drawn"] == "0"
    assert metadata[EXPORT_METADATA]["source_complete"] == "true"
    assert header.profile == "", "not the biomow profile: the payloads are no longer msgpack"


def test_a_killed_recorders_file_exports_up_to_its_last_chunk(tmp_path):
    source = tmp_path / "killed.mcap"
    samples = write_recording(source, n=3, close=False)
    with open(source, "ab") as f:
        f.write(b"\x06" + struct.pack("<Q", 10_000) + b"half a chunk")
    out = tmp_path / "out.mcap"
    report = export(source, out, progress=False)
    assert not report.source_complete and report.trailing_bytes > 0
    assert "incomplete" in "\n".join(report.lines())
    assert [(c.topic, m.log_time) for s, c, m in read_all(out) if s.name != DROPS_SCHEMA and c.topic not in ADDED] == [
        (s.key, s.log_ns) for s in samples]


def test_progress_bar_counts_messages(recording, tmp_path, capsys):
    export(recording[0], tmp_path / "out.mcap", progress=True)
    err = capsys.readouterr().err
    total = len(recording[1]) + 3  # the junk payload, the bad rarity map and the drop record are messages too
    assert f"{total}/{total}" in err and "msg" in err


# -- export: the rarity map over its frame and on the lawn ------------------------------------------
def test_exported_rarity_annotations_lie_over_their_frame(exported):
    """The spared cells are squares in the frame's pixels (the grid spans the whole image), at its capture time."""
    overlays = decoded(exported, ANNOTATIONS)
    assert len(overlays) == len(RARITY_STEPS)
    gh, gw = GRID
    for i, overlay in zip(RARITY_STEPS, overlays):
        sent, width, height = rarity_map(i), 48 + 16 * i, 32 + 8 * i  # frame i's size in write_recording
        assert overlay.timestamp.seconds * 10**9 + overlay.timestamp.nanos == ref(i).capture_ns, "the frame's capture time"
        squares = [[(p.x, p.y) for p in a.points] for a in overlay.points]
        assert len(squares) == int(sent.spared.sum())
        assert all(a.type == PointsAnnotationType.LineLoop.value and a.fill_color.a > 0 for a in overlay.points), "filled polygons"
        assert f"#{i} {sent.action}" in overlay.texts[0].text
        if not squares:
            continue
        top_left, bottom_right = np.array(squares)
        cell_w, cell_h = width / gw, height / gh
        assert np.allclose(top_left, [(0, 0), (cell_w, 0), (cell_w, cell_h), (0, cell_h)]), "row 0 col 0: the image's top-left"
        assert np.allclose(bottom_right[[0, 2]], [(width - cell_w, height - cell_h), (width, height)]), "the last cell: its bottom-right"


def test_exported_lawn_spots_are_discs_in_the_lawn_frame(exported):
    scenes = decoded(exported, LAWN_SPOTS)
    steps = [i for i in RARITY_STEPS if rarity_map(i).lawn_spots is not None]
    assert len(scenes) == len(steps) == 2
    for i, scene in zip(steps, scenes):
        (entity,) = scene.entities
        assert (entity.frame_id, entity.id) == ("lawn", f"front/{i}")
        assert entity.timestamp.seconds * 10**9 + entity.timestamp.nanos == ref(i).capture_ns
        got = [(c.pose.position.x, c.pose.position.y, c.size.x / 2, c.size.y / 2, c.top_scale, c.bottom_scale) for c in entity.cylinders]
        assert np.allclose(got, [(x, y, r, r, 1.0, 1.0) for x, y, r in rarity_map(i).lawn_spots.tolist()]), "x, y, radius in metres"


def test_exported_rarity_json_carries_the_grids_and_spots(exported):
    maps = [json.loads(m.data) for s, c, m in read_all(exported) if c.topic == KEYS.rarity]
    assert [m["frame"]["seq"] for m in maps] == list(RARITY_STEPS)
    first = maps[0]
    assert first["spared"]["shape"] == list(GRID) and first["spared"]["values"] == rarity_map(2).spared.ravel().tolist()
    assert first["lawn_spots"]["values"] == pytest.approx(rarity_map(2).lawn_spots.ravel().tolist()), "numbers, not base64"
    assert maps[1]["lawn_spots"] is None


def test_cell_boxes_tile_the_whole_image():
    boxes = cell_boxes((2, 3), 60, 40)
    assert boxes[0, 0].tolist() == [0, 0, 20, 20] and boxes[1, 2].tolist() == [40, 20, 60, 40]
    assert boxes[..., 2].max() == 60 and boxes[..., 3].max() == 40


def test_a_rarity_map_before_any_frame_of_its_camera_is_not_drawn():
    converter = Converter()
    assert [t for t, _ in converter(KEYS.rarity, rarity_map(2))] == [KEYS.rarity, LAWN_SPOTS]
    assert converter.unplaced == 1
    converter(KEYS.frame, frame(2, width=60, height=40))
    assert [t for t, _ in converter(KEYS.rarity, rarity_map(3))] == [KEYS.rarity, ANNOTATIONS]
    (topic, converted), = converter(KEYS.rarity, rarity_map(4))[1:2]
    assert topic == ANNOTATIONS and converted.schema.name == "foxglove.ImageAnnotations"


# -- export: refusals ------------------------------------------------------------------------
def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()




def test_cli_export_writes_and_reports(recording, tmp_path):
    out = tmp_path / "cli.mcap"
    done = biomow("record", "export", str(recording[0]), str(out))
    assert done.returncode == 0, done.stderr
    assert f"{out}: {len(recording[1]) + 1 + added()} messages" in done.stdout
    assert "left out 2 payloads" in done.stdout and "invalid 1, malformed 1" in done.stdout
    assert len(read_all(out)) == len(recording[1]) + 1 + added()


def test_cli_export_refuses_to_overwrite_the_input(recording, tmp_path):
    source = tmp_path / "in.mcap"
    source.write_bytes(recording[0].read_bytes())
    before = sha(source)
    link = tmp_path / "link.mcap"
    link.symlink_to(source)
    for out in (source, tmp_path / "." / "in.mcap", link):
        done = biomow("record", "export", str(source), str(out), "--force")
        assert done.returncode == 2 and "is the input recording" in done.stderr, done.stderr
    assert sha(source) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap", "link.mcap"], "no partial file left behind"


def test_export_refuses_an_existing_output_without_force(recording, tmp_path):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    done = biomow("record", "export", str(recording[0]), str(out))
    assert done.returncode == 2 and "--force" in done.stderr
    assert out.read_bytes() == b"keep me"
    export(recording[0], out, force=True, progress=False)
    assert len(read_all(out)) == len(recording[1]) + 1 + added()


def corrupt(recording: Path, tmp_path: Path) -> Path:
    data = bytearray(recording.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = bytes(b ^ 0xFF for b in data[middle : middle + 16])
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        pytest.param(lambda rec, tmp: tmp / "missing.mcap", "cannot read", id="missing"),
        pytest.param(lambda rec, tmp: (tmp / "notes.mcap").write_text("hello") and tmp / "notes.mcap", "not an MCAP file", id="not-mcap"),
        pytest.param(lambda rec, tmp: (tmp / "empty.mcap").write_bytes(b"") or tmp / "empty.mcap", "is empty", id="empty"),
        pytest.param(corrupt, "corrupt", id="corrupt"),
    ],
)
def test_export_refuses_a_bad_input_clearly(recording, tmp_path, make, expected):
    source = make(recording[0], tmp_path)
    out = tmp_path / "out.mcap"
    done = biomow("record", "export", str(source), str(out))
    assert done.returncode == 2, done.stderr
    assert expected in done.stderr and str(source) in done.stderr
    assert not out.exists() and not [p for p in tmp_path.iterdir() if "partial" in p.name]
