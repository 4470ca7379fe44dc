"""biomow messages → payloads Foxglove decodes, with the schemas it needs (pure; no I/O).

- :class:`~shared.messages.Frame` → ``foxglove.CompressedImage`` (protobuf, the schema the
  foxglove-sdk ships), the JPEG bytes untouched, stamped with the capture time;
- :class:`~shared.messages.Pose` → ``foxglove.FrameTransform`` from ``lawn`` to ``robot``:
  translation (x, y, 0) m, rotation the heading about +z as a unit quaternion;
- every other message → JSON, its schema the model's JSON Schema (``model_json_schema``) with
  ``$ref`` inlined, since Foxglove reads a schema's fields to offer them in plots and tables.
  Arrays (an Embedding's vector, a rarity map's grids and spots) become ``{dtype, shape,
  values}``; a non-finite float becomes null, since JSON has no such number. An Embedding's
  patches alone stay ``{dtype, shape, data}`` (base64): as values they would be ~450 kB of
  JSON per frame;
- a :class:`~shared.messages.RarityMap` becomes, beside its JSON, ``foxglove.ImageAnnotations``
  on ``<key>/annotations`` (its spared cells drawn over the camera image, stamped with the
  frame's capture time, so the Image panel lays them on that frame) and, when it carries lawn
  spots, ``foxglove.SceneUpdate`` on ``<key>/lawn_spots`` (a flat disc per spot in the
  ``lawn`` frame).

The live bridge and ``biomow record export`` both call a :class:`Converter`, so a live view and
an exported recording show the same channels the same way.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any, get_args

import numpy as np
from foxglove.messages import (
    Color,
    CompressedImage,
    CylinderPrimitive,
    FrameTransform,
    ImageAnnotations,
    KeyValuePair,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextAnnotation,
    Timestamp,
    Vector3,
)
from foxglove.messages import Pose as ScenePose

from shared.messages import Frame, Message, Pose, RarityMap
from shared.palette import SPARE, rgba

#: the frames a pose joins in Foxglove's 3D panel (set "lawn" as its display frame).
LAWN_FRAME = "lawn"
ROBOT_FRAME = "robot"
#: the topics a rarity map adds under its own key: its cells over the image, its spots on the lawn.
ANNOTATIONS_TOPIC = "annotations"
LAWN_SPOTS_TOPIC = "lawn_spots"
#: a lawn spot's disc: how thick it is drawn (m), and the alpha of the spared green over an image and on the lawn.
DISC_M = 0.02
CELL_FILL_ALPHA, CELL_EDGE_ALPHA, DISC_ALPHA = 0.35, 0.9, 0.6
#: fields kept as {dtype, shape, data} (base64) in JSON: too large to be useful as numbers.
BULK_ARRAYS: dict[str, tuple[str, ...]] = {"biomow.Embedding": ("patches",)}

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


def annotations_schema() -> SchemaSpec:
    return _protobuf_spec(ImageAnnotations)


def scene_schema() -> SchemaSpec:
    return _protobuf_spec(SceneUpdate)


def _color(hex_colour: str, alpha: float) -> Color:
    r, g, b, a = rgba(hex_colour, alpha)
    return Color(r=r, g=g, b=b, a=a)


def cell_boxes(grid: tuple[int, int], width: int, height: int) -> np.ndarray:
    """Where each cell of a rarity grid lies in the camera image it spans whole (the embedder's ``whole`` view).

    Args:
        grid: (gh, gw) cells; row 0 is the image's top (the view's far edge), columns run left to right.
        width, height: the image's size in pixels.

    Returns:
        (gh, gw, 4) float64: left, top, right, bottom in pixels, origin the top-left corner of the
        top-left pixel (Foxglove's image coordinates).
    """
    gh, gw = grid
    xs, ys = np.linspace(0.0, width, gw + 1), np.linspace(0.0, height, gh + 1)
    boxes = np.empty((gh, gw, 4))
    boxes[..., 0], boxes[..., 2] = xs[None, :-1], xs[None, 1:]
    boxes[..., 1], boxes[..., 3] = ys[:-1, None], ys[1:, None]
    return boxes


def rarity_annotations(rarity: RarityMap, width: int, height: int) -> ImageAnnotations:
    """The spared cells as filled boxes over the ``width`` x ``height`` frame, and a line saying what was judged.

    Stamped with the frame's capture time, the Image panel's image time, so it overlays that frame.
    A map with no spared cell still gives the line (and clears the previous boxes).
    """
    stamp = timestamp(rarity.frame.capture_ns)
    fill, edge = _color(SPARE, CELL_FILL_ALPHA), _color(SPARE, CELL_EDGE_ALPHA)
    boxes = [
        PointsAnnotation(
            timestamp=stamp, type=PointsAnnotationType.LineLoop, outline_color=edge, fill_color=fill, thickness=1.0,
            points=[Point2(x=left, y=top), Point2(x=right, y=top), Point2(x=right, y=bottom), Point2(x=left, y=bottom)],
        )
        for left, top, right, bottom in cell_boxes(rarity.spared.shape, width, height)[rarity.spared].tolist()
    ]
    n, cells = int(rarity.spared.sum()), rarity.spared.size
    label = TextAnnotation(
        timestamp=stamp, position=Point2(x=4.0, y=16.0), font_size=12.0,
        text=f"#{rarity.frame.seq} {rarity.action}: {n}/{cells} cells spared, tau {rarity.tau:.4g}",
        text_color=Color(r=1.0, g=1.0, b=1.0, a=1.0), background_color=Color(r=0.0, g=0.0, b=0.0, a=0.5),
    )
    return ImageAnnotations(timestamp=stamp, points=boxes, texts=[label])


def lawn_spot_scene(rarity: RarityMap) -> SceneUpdate:
    """The lawn spots (x, y, radius m) as flat discs in the ``lawn`` frame: one entity per view (id camera/seq), kept.

    Each view adds its own entity, so the 3D panel builds up the map of what was spared.
    """
    spots = np.empty((0, 3), np.float32) if rarity.lawn_spots is None else rarity.lawn_spots
    colour, upright = _color(SPARE, DISC_ALPHA), Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    discs = [
        CylinderPrimitive(
            pose=ScenePose(position=Vector3(x=x, y=y, z=DISC_M / 2), orientation=upright),
            size=Vector3(x=2 * r, y=2 * r, z=DISC_M), bottom_scale=1.0, top_scale=1.0, color=colour,
        )
        for x, y, r in spots.tolist()
    ]
    ref = rarity.frame
    entity = SceneEntity(
        timestamp=timestamp(ref.capture_ns), frame_id=LAWN_FRAME, id=f"{ref.camera_id}/{ref.seq}", cylinders=discs,
        metadata=[KeyValuePair(key="seq", value=str(ref.seq)), KeyValuePair(key="action", value=rarity.action),
                  KeyValuePair(key="tau", value=f"{rarity.tau:.6g}")],
    )
    return SceneUpdate(entities=[entity])


def _is_array(annotation: Any) -> bool:
    """``np.ndarray`` or ``np.ndarray | None`` (pydantic keeps the latter's Annotated NdArray inside)."""
    if annotation is np.ndarray:
        return True
    args = [getattr(a, "__origin__", a) for a in get_args(annotation) if a is not type(None)]
    return len(args) == 1 and args[0] is np.ndarray and type(None) in get_args(annotation)


def _array_fields(cls: type[Message]) -> tuple[str, ...]:
    bulk = BULK_ARRAYS.get(cls.SCHEMA, ())
    return tuple(name for name, field in cls.model_fields.items() if _is_array(field.annotation) and name not in bulk)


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
        optional = cls.model_fields[name].annotation is not np.ndarray  # the array or null
        array = {"anyOf": [_ARRAY_SCHEMA, {"type": "null"}]} if optional else dict(_ARRAY_SCHEMA)
        schema["properties"][name] = {**array, **({"description": described} if described else {})}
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


class Converter:
    """Each bus message → every Foxglove message it becomes, by topic: what both paths log.

    A message becomes :func:`convert` on its own key; a rarity map on ``K`` also becomes
    :func:`rarity_annotations` on ``K/annotations`` and, with lawn spots, :func:`lawn_spot_scene`
    on ``K/lawn_spots``. Its cells are drawn in pixels, and a rarity map does not say how large
    its image is: the converter keeps each camera's latest frame size, and a rarity map whose
    camera showed no frame yet gets no annotations (counted in :attr:`unplaced`).
    """

    def __init__(self) -> None:
        self._sizes: dict[tuple[str, str], tuple[int, int]] = {}
        self.unplaced = 0

    def __call__(self, key: str, message: Message) -> list[tuple[str, Converted]]:
        out = [(key, convert(message))]
        if isinstance(message, Frame):
            self._sizes[(message.robot_id, message.camera_id)] = (message.width, message.height)
        elif isinstance(message, RarityMap):
            size = self._sizes.get((message.frame.robot_id, message.frame.camera_id))
            if size is None:
                self.unplaced += 1
            else:
                out.append((f"{key}/{ANNOTATIONS_TOPIC}", Converted(annotations_schema(), rarity_annotations(message, *size).encode())))
            if message.lawn_spots is not None and len(message.lawn_spots):
                out.append((f"{key}/{LAWN_SPOTS_TOPIC}", Converted(scene_schema(), lawn_spot_scene(message).encode())))
        return out

    @staticmethod
    def topics(key: str, cls: type[Message]) -> list[tuple[str, SchemaSpec]]:
        """The topics and schemas messages of ``cls`` on ``key`` become (to declare channels before the first)."""
        out = [(key, spec_for(cls))]
        if cls is RarityMap:
            out += [(f"{key}/{ANNOTATIONS_TOPIC}", annotations_schema()), (f"{key}/{LAWN_SPOTS_TOPIC}", scene_schema())]
        return out


__all__ = [
    "ANNOTATIONS_TOPIC", "Converted", "Converter", "DROPS_JSON_SCHEMA", "LAWN_FRAME", "LAWN_SPOTS_TOPIC", "ROBOT_FRAME",
    "SchemaSpec", "cell_boxes", "convert", "drops_body", "drops_spec", "frame_image", "heading_quaternion", "json_body",
    "json_schema", "lawn_spot_scene", "pose_transform", "rarity_annotations", "spec_for",
]
