"""Codec: every message round-trips; every kind of bad input raises DecodeError, never crashes."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.codec import MAX_PAYLOAD_BYTES, DecodeError, decode, encode, peek_schema
from shared.ground import HomographyModel, ViewModel
from shared.ndarray import array_to_wire
from shared.runtime import PayloadLimits
from shared.messages import (
    ActuatorStats, BladeState, CameraInfo, CameraStats, Command, Decision, DensityStats, EmbedderStats, Embedding, Frame, FrameRef,
    Heartbeat, RecorderStats, Reply, Stats,
)

idents = st.from_regex(r"\A[A-Za-z0-9_\-]{1,16}\Z")
u63 = st.integers(min_value=0, max_value=2**63 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False, width=32)

refs = st.builds(FrameRef, robot_id=idents, camera_id=idents, seq=u63, capture_ns=u63, capture_mono_ns=u63)
frames = st.builds(
    Frame,
    robot_id=idents,
    camera_id=idents,
    seq=u63,
    capture_ns=u63,
    capture_mono_ns=u63,
    width=st.integers(1, 16384),
    height=st.integers(1, 16384),
    data=st.binary(min_size=1, max_size=2048),
)


@st.composite
def embeddings(draw):
    dim = draw(st.integers(1, 64))
    vector = np.asarray(draw(st.lists(finite, min_size=dim, max_size=dim)), dtype=np.float32)
    patches = draw(st.none() | st.integers(0, 2**32 - 1).map(
        lambda seed: np.random.default_rng(seed).standard_normal((14, 15, 3)).astype(np.float16)))
    return Embedding(
        frame=draw(refs), backbone="efficientnet-lite0", weights_hash=draw(st.text("0123456789abcdef", min_size=1, max_size=16)),
        dim=dim, vector=vector, inference_ms=draw(st.floats(0, 1e4)), view=draw(st.sampled_from(["centre-crop", "whole"])),
        patches=patches,
    )


decisions = st.builds(
    Decision, frame=refs, stage=st.sampled_from(["patrol", "mow"]), density=st.none() | finite, tau=st.none() | finite,
    action=st.sampled_from(["mow", "spare"]), reason=st.text(max_size=50),
)
blades = st.builds(BladeState, robot_id=idents, on=st.booleans(), reason=st.sampled_from(["decision", "deadman", "stale"]), time_ns=u63, frame=st.none() | refs)
heartbeats = st.builds(
    Heartbeat, service=idents, robot_id=idents, time_ns=u63, uptime_s=st.floats(0, 1e6), state=st.just("running"),
    counters=st.dictionaries(st.text(min_size=1, max_size=10), st.integers(0, 2**40), max_size=5), queue_depth=st.integers(0, 1000),
    latency_ms=st.dictionaries(st.sampled_from(["p50", "p90", "p99"]), st.floats(0, 1e3)),
)

camera_infos = st.builds(
    CameraInfo, robot_id=idents, camera_id=idents, time_ns=u63, width=st.integers(1, 16384), height=st.integers(1, 16384),
    model=st.sampled_from([None, ViewModel(frame_size=(455, 256)), HomographyModel(
        image_points=[(0, 0), (1, 0), (1, 1), (0, 1)], ground_points=[(0.6, -0.2), (0.6, 0.2), (0.25, 0.15), (0.25, -0.15)])]),
    origin=st.text(max_size=50),
)


@given(st.one_of(frames, embeddings(), decisions, blades, heartbeats, camera_infos))
@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
def test_every_message_round_trips(message):
    data = encode(message)
    back = decode(data)
    assert type(back) is type(message)
    assert back == message
    assert peek_schema(data) == message.SCHEMA


def test_embedding_vector_round_trips_bit_exact():
    vector = np.random.default_rng(0).standard_normal(1280).astype(np.float32)
    ref = FrameRef(robot_id="r", camera_id="c", seq=7, capture_ns=1, capture_mono_ns=2)
    back = decode(encode(Embedding(frame=ref, backbone="b", weights_hash="h", dim=1280, vector=vector, inference_ms=3.0)))
    assert back.vector.dtype == np.float32 and back.vector.shape == (1280,)
    assert back.vector.tobytes() == vector.tobytes()


_REF = FrameRef(robot_id="r", camera_id="c", seq=7, capture_ns=1, capture_mono_ns=2)


def _embedding(**kw) -> Embedding:
    return Embedding(**{"frame": _REF, "backbone": "b", "weights_hash": "h", "dim": 4, "vector": np.arange(4, dtype=np.float32),
                        "inference_ms": 1.0, **kw})


@pytest.mark.parametrize("channels", [152, 192], ids=["lite0", "resnet50"])
def test_embedding_patches_round_trip_bit_exact_and_fit_the_payload_limit(channels):
    patches = np.random.default_rng(0).standard_normal((14, 14, channels)).astype(np.float16)
    data = encode(Embedding(frame=_REF, backbone="b", weights_hash="h", dim=2048, vector=np.zeros(2048, np.float32),
                            inference_ms=1.0, view="whole", patches=patches))
    back = decode(data, Embedding)
    assert back.view == "whole" and back.patches.dtype == np.float16 and back.patches.tobytes() == patches.tobytes()
    assert msgpack.unpackb(data)["version"] == 2
    assert len(data) < 14 * 14 * channels * 2 + 10_000 < PayloadLimits().embedding


def test_a_version_1_embedding_decodes_as_a_centre_crop_without_patches():
    """What an embedder (or a recording) from before issue 21 sends: no view, no patches, version 1."""
    body = msgpack.unpackb(encode(_embedding()))["body"]
    del body["view"], body["patches"]
    back = decode(msgpack.packb({"schema": "biomow.Embedding", "version": 1, "body": body}, use_bin_type=True), Embedding)
    assert back.view == "centre-crop" and back.patches is None
    assert back.vector.tolist() == [0, 1, 2, 3]


def test_an_unknown_embedding_version_names_both_known_ones():
    payload = msgpack.packb({"schema": "biomow.Embedding", "version": 3, "body": {}}, use_bin_type=True)
    with pytest.raises(DecodeError, match=r"supported: \[1, 2\]"):
        decode(payload)


@pytest.mark.parametrize(
    ("patches", "words"),
    [
        pytest.param(np.zeros((14, 14, 8), np.float32), "float16", id="float32"),
        pytest.param(np.zeros((196, 8), np.float16), "float16 of shape", id="flat"),
        pytest.param(np.zeros((13, 14, 8), np.float16), "at least 14 x 14", id="13-rows"),
        pytest.param(np.zeros((14, 14, 0), np.float16), "at least 14 x 14", id="no-channels"),
        pytest.param(np.full((14, 14, 8), np.nan, np.float16), "NaN or inf", id="nan"),
        pytest.param(np.full((14, 14, 8), np.inf, np.float16), "NaN or inf", id="inf"),
    ],
)
def test_bad_patches_are_refused(patches, words):
    env = msgpack.unpackb(encode(_embedding()))
    env["body"]["patches"] = array_to_wire(patches)
    with pytest.raises(DecodeError, match=words) as info:
        decode(msgpack.packb(env, use_bin_type=True))
    assert info.value.reason == "invalid"


def test_an_unknown_view_is_refused():
    env = msgpack.unpackb(encode(_embedding()))
    env["body"]["view"] = "left-half"
    with pytest.raises(DecodeError, match="view"):
        decode(msgpack.packb(env, use_bin_type=True))


def test_big_endian_vector_travels_as_little_endian():
    vector = np.arange(4, dtype=">f4")
    ref = FrameRef(robot_id="r", camera_id="c", seq=0, capture_ns=0, capture_mono_ns=0)
    msg = Embedding(frame=ref, backbone="b", weights_hash="h", dim=4, vector=vector.astype(np.float32), inference_ms=0)
    body = msgpack.unpackb(encode(msg))["body"]
    assert body["vector"]["dtype"] == "<f4"
    np.testing.assert_array_equal(decode(encode(msg)).vector, [0, 1, 2, 3])


@given(st.binary(max_size=512))
@settings(max_examples=500)
def test_random_bytes_never_crash_the_decoder(data):
    try:
        decode(data)
    except DecodeError as exc:
        assert str(exc)
        assert exc.reason in {"malformed", "schema", "version", "invalid", "unexpected", "oversized"}


@given(frames, st.data())
@settings(max_examples=100)
def test_truncated_payloads_raise_decode_error(frame, data):
    payload = encode(frame)
    cut = data.draw(st.integers(0, len(payload) - 1))
    with pytest.raises(DecodeError):
        decode(payload[:cut])


def _frame() -> Frame:
    return Frame(robot_id="r", camera_id="c", seq=1, capture_ns=1, capture_mono_ns=1, width=2, height=2, data=b"\xff\xd8")


def _envelope(**changes) -> bytes:
    env = msgpack.unpackb(encode(_frame()))
    env.update(changes)
    return msgpack.packb(env, use_bin_type=True)


def _body(**changes) -> bytes:
    env = msgpack.unpackb(encode(_frame()))
    env["body"].update(changes)
    return msgpack.packb(env, use_bin_type=True)


@pytest.mark.parametrize(
    "payload, reason, words",
    [
        pytest.param(b"", "malformed", "empty", id="empty"),
        pytest.param(b"\xc1garbage", "malformed", "msgpack", id="garbage"),
        pytest.param(msgpack.packb([1, 2, 3]), "malformed", "map", id="not-a-map"),
        pytest.param(encode(_frame()) + b"\x00", "malformed", "trailing", id="trailing-bytes"),
        pytest.param(_envelope(schema="biomow.Nope"), "schema", "unknown schema", id="unknown-schema"),
        pytest.param(_envelope(schema=None), "schema", "unknown schema", id="missing-schema"),
        pytest.param(_envelope(version=99), "version", "version 99", id="unknown-version"),
        pytest.param(_envelope(body=[1]), "malformed", "body must be a map", id="body-not-map"),
        pytest.param(_body(seq="seven"), "invalid", "seq", id="wrong-type"),
        pytest.param(_body(seq=-1), "invalid", "seq", id="negative-seq"),
        pytest.param(_body(extra_field=1), "invalid", "extra_field", id="unknown-field"),
        pytest.param(_body(robot_id="a/b"), "invalid", "robot_id", id="slash-in-id"),
    ],
)
def test_bad_payloads_say_what_is_wrong(payload, reason, words):
    with pytest.raises(DecodeError) as info:
        decode(payload)
    assert info.value.reason == reason
    assert words in str(info.value)


def test_oversized_payload_is_refused_before_parsing():
    with pytest.raises(DecodeError, match="exceeds the limit") as info:
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    assert info.value.reason == "oversized"
    with pytest.raises(DecodeError, match="exceeds"):
        decode(encode(_frame()), max_bytes=10)


def test_unexpected_message_type_is_refused():
    with pytest.raises(DecodeError, match="expected biomow.Embedding, got biomow.Frame") as info:
        decode(encode(_frame()), Embedding)
    assert info.value.reason == "unexpected"


@pytest.mark.parametrize(
    "vector, words",
    [
        pytest.param({"dtype": "<f4", "shape": [4], "data": b"\x00" * 15}, "15 bytes", id="short-data"),
        pytest.param({"dtype": "|O", "shape": [1], "data": b"\x00" * 8}, "not allowed", id="object-dtype"),
        pytest.param({"dtype": "<f4", "shape": [-1], "data": b""}, "shape", id="negative-shape"),
        pytest.param({"dtype": "<f4", "shape": [2]}, "exactly the keys", id="missing-data"),
        pytest.param({"dtype": "<f8", "shape": [4], "data": b"\x00" * 32}, "float32", id="float64-vector"),
        pytest.param({"dtype": "<f4", "shape": [5], "data": b"\x00" * 20}, r"shape \(4,\)", id="dim-mismatch"),
    ],
)
def test_bad_arrays_are_refused(vector, words):
    ref = FrameRef(robot_id="r", camera_id="c", seq=0, capture_ns=0, capture_mono_ns=0)
    good = Embedding(frame=ref, backbone="b", weights_hash="h", dim=4, vector=np.zeros(4, np.float32), inference_ms=0)
    env = msgpack.unpackb(encode(good))
    env["body"]["vector"] = vector
    with pytest.raises(DecodeError, match=words):
        decode(msgpack.packb(env, use_bin_type=True))


def test_deeply_nested_payload_is_a_decode_error():
    payload = b"\x91" * 100_000 + b"\x00"
    with pytest.raises(DecodeError):
        decode(payload)


_BEAT = Heartbeat(service="density", robot_id="r", time_ns=1, uptime_s=1.0, state="running", counters={}, queue_depth=0)
_DENSITY = DensityStats(
    stage="mow", n=23, dim=8, tau=0.5, sigma_d=1.25, k=5, metric="l2", tau_rule="patrol-mean", policy="replace-oldest",
    index="flat", backbone="bb", weights_hash="h1", quarantined=0, patrol=23, mown=4, spared=1,
)
DETAILS = [
    pytest.param(CameraStats(seq=3, source="synthetic", fps=10.0), id="camera"),
    pytest.param(EmbedderStats(backbone="efficientnet-lite0", weights_hash="57934424", dim=1280), id="embedder"),
    pytest.param(_DENSITY, id="density"),
    pytest.param(ActuatorStats(on=False, reason="deadman", relay="sim"), id="actuator"),
    pytest.param(
        RecorderStats(directory="/rec", file=None, state="disk-full", problem="ENOSPC", files_closed=2, files_kept=2,
                      messages=10, per_key={"biomow/r/camera/frame": 10}, dropped_recorded=1, lost_to_disk=3, free_bytes=None),
        id="recorder",
    ),
]


@pytest.mark.parametrize("detail", DETAILS)
def test_stats_detail_comes_back_as_its_service_model(detail):
    back = decode(encode(Stats(heartbeat=_BEAT, detail=detail)), Stats)
    assert type(back.detail) is type(detail) and back.detail == detail


@pytest.mark.parametrize(
    "message",
    [
        pytest.param(Stats(heartbeat=_BEAT), id="stats-without-detail"),
        pytest.param(Command(op="snapshot"), id="command"),
        pytest.param(Reply(ok=True, message="mowing", detail=_DENSITY), id="reply-with-stats"),
        pytest.param(Reply(ok=False, message="no"), id="reply-without-stats"),
    ],
)
def test_control_messages_round_trip(message):
    assert decode(encode(message)) == message


def test_a_detail_with_an_unknown_service_tag_is_refused_with_the_known_ones():
    env = msgpack.unpackb(encode(Stats(heartbeat=_BEAT, detail=_DENSITY)))
    env["body"]["detail"]["service"] = "lawnmower"
    with pytest.raises(DecodeError, match="'camera', 'embedder', 'density', 'actuator', 'recorder'") as info:
        decode(msgpack.packb(env, use_bin_type=True))
    assert info.value.reason == "invalid"


@pytest.mark.parametrize("cls", [Stats, Command, Reply])
def test_the_first_version_of_a_changed_message_is_refused_by_name(cls):
    payload = msgpack.packb({"schema": cls.SCHEMA, "version": 1, "body": {}}, use_bin_type=True)
    with pytest.raises(DecodeError, match=f"{cls.SCHEMA} version 1 is not supported; supported: \\[{cls.VERSION}\\]") as info:
        decode(payload)
    assert info.value.reason == "version"


def test_summary_shows_a_typed_detail_field_by_field():
    line = Stats(heartbeat=_BEAT, detail=ActuatorStats(on=True, reason="decision", relay="gpiod")).summary()
    assert "detail={service:actuator,on:True,reason:decision,relay:gpiod}" in line
