"""biomow messages → payloads Foxglove decodes, with the schemas it needs (pure; no I/O).

- :class:`~shared.messages.Frame` → ``foxglove.CompressedImage`` (protobuf, the schema the
  foxglove-sdk ships), the JPEG bytes untouched, stamped with the capture time;
- :class:`~shared.messages.Pose` → ``foxglove.FrameTransform`` from ``lawn`` to ``robot``:
  translation (x, y, 0) m, rotation the heading about +z as a unit quaternion;
- every other message → JSON, its schema the model's JSON Schema (``model_json_schema``) with
  ``$ref`` inlined, since Foxglove reads a schema's fields to offer them in plots and tables.
  Arrays (an Embedding's vector) become ``{dtype, shape, values}``; a non-finite float becomes
  null, since JSON has no such number.

The live bridge and ``biomow record export`` both call :func:`convert`, so a live view and an
exported recording show the same channels the same way.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from foxglove.messages import CompressedImage, FrameTransform, Quaternion, Timestamp, Vector3

from shared.messages import Frame, Message, Pose

#: the frames a pose joins in Foxglove's 3D panel (set "lawn" as its display frame).
LAWN_FRAME = "lawn"
ROBOT_FRAME = "robot"

#: the recorder's drop records (shared.recording.DROPS_SCHEMA), a msgpack map it writes itself.
DROPS_JSON_SCHEMA: dict[str, Any] = {
    "title": "biomow.recorder.Drops",
    "description": "samples the recorder lost in its queue since its previous drop record",
    "type": "object",
    "properties": {
        "dropped": {"type": "integer", "minimum": 0, "description": "lost since the previous drop record"},
        "dropped_total": {"type": "integer", "minimum": 0, "description": "lost since the recorder started"},
        "overflow": {"type": "string", "description": "which end of the queue gave way (drop-oldest, drop-newest)"},
    },
    "required": ["dropped", "dropped_total", "overflow"],
}


@dataclass(frozen=True, slots=True)
class SchemaSpec:
    """An MCAP / Foxglove schema: name, schema encoding and its bytes, plus the messages' encoding."""

    name: str
    encoding: str  # "protobuf" (a FileDescriptorSet) or "jsonschema"
    data: bytes
    message_encoding: str  # "protobuf" or "json"


@dataclass(frozen=True, slots=True)
class Converted:
    """One message ready for Foxglove: its schema and its encoded bytes."""

    schema: SchemaSpec
    data: bytes


def heading_quaternion(heading: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``heading`` radians about +z (counter-clockwise from +x)."""
    return (0.0, 0.0, math.sin(heading / 2.0), math.cos(heading / 2.0))


def timestamp(ns: int) -> Timestamp:
    sec, nsec = divmod(ns, 1_000_000_000)
    return Timestamp(sec, nsec)


def frame_image(frame: Frame) -> CompressedImage:
    """The frame as Foxglove's CompressedImage (format ``jpeg``, frame id the camera's id)."""
    return CompressedImage(timestamp=timestamp(frame.capture_ns), frame_id=frame.camera_id, data=frame.data, format=frame.encoding)


def pose_transform(pose: Pose) -> FrameTransform:
    """The pose as the transform lawn → robot at the pose's wall-clock time."""
    qx, qy, qz, qw = heading_quaternion(pose.heading)
    return FrameTransform(
        timestamp=timestamp(pose.time_ns),
        parent_frame_id=LAWN_FRAME,
        child_frame_id=ROBOT_FRAME,
        translation=Vector3(x=pose.x, y=pose.y, z=0.0),
        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
    )


@cache
def _protobuf_spec(kind: type) -> SchemaSpec:
    schema = kind.get_schema()
    return SchemaSpec(schema.name, schema.encoding, bytes(schema.data), "protobuf")


def image_schema() -> SchemaSpec:
    return _protobuf_spec(CompressedImage)


def transform_schema() -> SchemaSpec:
    return _protobuf_spec(FrameTransform)


def _array_fields(cls: type[Message]) -> tuple[str, ...]:
    return tuple(name for name, field in cls.model_fields.items() if field.annotation is np.ndarray)


_ARRAY_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "an array: numpy dtype, shape, and its values flattened in C order",
    "properties": {
        "dtype": {"type": "string"},
        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}},
        "values": {"type": "array", "items": {"type": ["number", "boolean"]}},
    },
    "required": ["dtype", "shape", "values"],
}


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with every ``{"$ref": "#/$defs/X"}`` replaced by X (biomow's models are not recursive)."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            rest = {k: v for k, v in node.items() if k != "$ref"}
            return _inline({**defs[ref.removeprefix("#/$defs/")], **rest}, defs)
        # ``discriminator`` is OpenAPI's, not JSON Schema's, and its mapping points into $defs.
        return {k: _inline(v, defs) for k, v in node.items() if k not in ("$defs", "discriminator")}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


@cache
def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of ``cls``'s JSON form (:func:`json_body`), self-contained, titled with its schema name."""
    schema = cls.model_json_schema(mode="serialization")
    schema = _inline(schema, schema.get("$defs", {}))
    for name in _array_fields(cls):
        described = schema["properties"][name].get("description")
        schema["properties"][name] = {**_ARRAY_SCHEMA, **({"description": described} if described else {})}
    return {**schema, "title": cls.SCHEMA, "description": f"{cls.SCHEMA} v{cls.VERSION}: {schema.get('description', '')}".strip()}


@cache
def json_spec(cls: type[Message]) -> SchemaSpec:
    return SchemaSpec(cls.SCHEMA, "jsonschema", json.dumps(json_schema(cls)).encode(), "json")


def drops_spec() -> SchemaSpec:
    return SchemaSpec(DROPS_JSON_SCHEMA["title"], "jsonschema", json.dumps(DROPS_JSON_SCHEMA).encode(), "json")


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return {"dtype": value.dtype.str, "shape": list(value.shape), "values": _jsonable(value.ravel().tolist())}
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    return value


def json_body(message: Message) -> bytes:
    """``message`` as JSON bytes matching :func:`json_schema` of its class."""
    body = {name: getattr(message, name) if name in _array_fields(type(message)) else value
            for name, value in message.model_dump(mode="python").items()}
    return json.dumps(_jsonable(body), allow_nan=False, separators=(",", ":")).encode()


def drops_body(record: dict[str, Any]) -> bytes:
    """A recorder drop record (its msgpack map) as JSON."""
    return json.dumps(_jsonable(record), allow_nan=False, separators=(",", ":")).encode()


def convert(message: Message) -> Converted:
    """``message`` as Foxglove decodes it (see the module docstring for which becomes what)."""
    if isinstance(message, Frame):
        return Converted(image_schema(), frame_image(message).encode())
    if isinstance(message, Pose):
        return Converted(transform_schema(), pose_transform(message).encode())
    return Converted(json_spec(type(message)), json_body(message))


def spec_for(cls: type[Message]) -> SchemaSpec:
    """The schema :func:`convert` gives messages of ``cls`` (to declare a channel before its first message)."""
    if cls is Frame:
        return image_schema()
    if cls is Pose:
        return transform_schema()
    return json_spec(cls)


__all__ = [
    "Converted", "DROPS_JSON_SCHEMA", "LAWN_FRAME", "ROBOT_FRAME", "SchemaSpec", "convert", "drops_body",
    "drops_spec", "frame_image", "heading_quaternion", "json_body", "json_schema", "pose_transform", "spec_for",
]
