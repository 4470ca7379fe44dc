"""msgpack codec: ``{"schema", "version", "body"}`` envelopes (ARCHITECTURE §3).

Whatever arrives — garbage, truncated or oversized bytes, an unknown schema or version, wrong
field types — decoding raises exactly one exception type, :class:`DecodeError`, whose message
says what was wrong, so a service can log, count and carry on.
"""

from __future__ import annotations

from typing import TypeVar

import msgpack
from pydantic import ValidationError

from shared.messages import ALL_MESSAGES, BladeState, Decision, Embedding, Message, Pose

M = TypeVar("M", bound=Message)

#: the largest payload a service accepts; a 4K JPEG frame fits comfortably.
MAX_PAYLOAD_BYTES = 16 * 1024 * 1024

#: older versions whose bodies the current model still reads, its new fields taking their
#: defaults: a v1 Embedding (no view, no patches) is a centre-crop embedding without patches, a v1
#: Decision one about the whole frame, a v1 BladeState one judged at no pose, a v1 Pose one without covariance or quality — so recordings and
#: services from before issue 21 keep working; a v2 Decision has no view, a v2 BladeState was not judged by ground (issue 34).
#: Encoding writes the current one.
OLDER_VERSIONS: dict[tuple[str, int], type[Message]] = {
    (Embedding.SCHEMA, 1): Embedding, (Decision.SCHEMA, 1): Decision, (BladeState.SCHEMA, 1): BladeState,
    (Pose.SCHEMA, 1): Pose, (Decision.SCHEMA, 2): Decision, (BladeState.SCHEMA, 2): BladeState,
}

REGISTRY: dict[tuple[str, int], type[Message]] = {(m.SCHEMA, m.VERSION): m for m in ALL_MESSAGES} | OLDER_VERSIONS
KNOWN_VERSIONS: dict[str, list[int]] = {}
for _schema, _version in sorted(REGISTRY):
    KNOWN_VERSIONS.setdefault(_schema, []).append(_version)


class DecodeError(ValueError):
    """A payload could not be turned into a message; ``reason`` is a short counter label."""

    def __init__(self, message: str, reason: str = "malformed") -> None:
        super().__init__(message)
        self.reason = reason


def encode(message: Message) -> bytes:
    """Message → msgpack bytes carrying its schema and version."""
    body = message.model_dump(mode="python")
    return msgpack.packb(
        {"schema": message.SCHEMA, "version": message.VERSION, "body": body}, use_bin_type=True
    )


def peek_schema(data: bytes) -> str | None:
    """The schema name of a payload, or None if it is not a readable envelope (for tap/recorder)."""
    try:
        envelope = _unpack(data, MAX_PAYLOAD_BYTES)
    except DecodeError:
        return None
    schema = envelope.get("schema")
    return schema if isinstance(schema, str) else None


def decode(
    data: bytes | bytearray | memoryview,
    expected: type[M] | tuple[type[Message], ...] | None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> M:
    """Bytes → validated message.

    Args:
        data: the payload as received.
        expected: the message class (or classes) the caller accepts; others are refused.
        max_bytes: payloads larger than this are refused before parsing.

    Raises:
        DecodeError: for every kind of bad input, with ``reason`` one of ``oversized``,
            ``malformed``, ``schema``, ``version``, ``unexpected``, ``invalid``.
    """
    envelope = _unpack(data, max_bytes)
    schema, version = envelope.get("schema"), envelope.get("version")
    if not isinstance(schema, str) or schema not in KNOWN_VERSIONS:
        raise DecodeError(f"unknown schema {schema!r}; known: {sorted(KNOWN_VERSIONS)}", "schema")
    if not isinstance(version, int) or (schema, version) not in REGISTRY:
        raise DecodeError(
            f"{schema} version {version!r} is not supported; supported: {KNOWN_VERSIONS[schema]}", "version"
        )
    cls = REGISTRY[(schema, version)]
    if expected is not None:
        allowed = expected if isinstance(expected, tuple) else (expected,)
        if cls not in allowed:
            names = ", ".join(c.SCHEMA for c in allowed)
            raise DecodeError(f"expected {names}, got {schema}", "unexpected")
    body = envelope.get("body")
    if not isinstance(body, dict):
        raise DecodeError(f"{schema} body must be a map, got {type(body).__name__}", "malformed")
    try:
        return cls.model_validate(body)  # type: ignore[return-value]
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or '<body>'}: {err['msg']}" for err in exc.errors()[:5]
        )
        raise DecodeError(f"invalid {schema} v{version}: {problems}", "invalid") from None
    except (ValueError, TypeError) as exc:
        raise DecodeError(f"invalid {schema} v{version}: {exc}", "invalid") from None


def _unpack(data: bytes | bytearray | memoryview, max_bytes: int) -> dict:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"payload must be bytes, got {type(data).__name__}", "malformed")
    size = len(data)
    if size > max_bytes:
        raise DecodeError(f"payload of {size} bytes exceeds the limit of {max_bytes}", "oversized")
    if size == 0:
        raise DecodeError("empty payload", "malformed")
    try:
        envelope = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            use_list=True,
        )
    except msgpack.ExtraData:
        raise DecodeError("trailing bytes after the message", "malformed") from None
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        detail = str(exc) or "invalid msgpack bytes"
        raise DecodeError(f"not a msgpack message ({type(exc).__name__}: {detail})", "malformed") from None
    if not isinstance(envelope, dict):
        raise DecodeError(f"payload must be a msgpack map envelope, got {type(envelope).__name__}", "malformed")
    return envelope
