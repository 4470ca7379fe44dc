"""Decoding camera JPEGs strictly, so a bad frame is refused instead of embedded.

The embedder counts an :class:`ImageDecodeError` and keeps running (issue 7, item 4).
"""

from __future__ import annotations

import cv2
import numpy as np

MAX_SIDE = 8192
MAX_PIXELS = 40_000_000

_SOI = b"\xff\xd8"
# Pixels as the sensor wrote them: an EXIF rotation would also break the header size check.
_IMREAD = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
# Start-of-frame markers carry the dimensions; C4 (DHT), C8 (JPG) and CC (DAC) are not frames.
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers without a length field.
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})


class ImageDecodeError(ValueError):
    """A frame's bytes are not a usable JPEG: empty, not JPEG, truncated, corrupt or too big."""


def check_jpeg(
    data: bytes, max_side: int = MAX_SIDE, max_pixels: int = MAX_PIXELS
) -> tuple[int, int]:
    """Walks a JPEG's marker structure without decoding pixels and returns (width, height).

    libjpeg conceals much corruption (it fills missing data and only warns, which OpenCV
    prints but does not report), so the structure is checked here: SOI first, segment
    lengths in bounds, a frame header with sane dimensions *before* anything is allocated,
    entropy-coded data holding only stuffed bytes and restart markers, and an EOI at the end.

    Raises:
        ImageDecodeError: naming what is wrong.
    """
    n = len(data)
    if n == 0:
        raise ImageDecodeError("empty image payload (0 bytes)")
    if data[:2] != _SOI:
        raise ImageDecodeError(
            f"not a JPEG: starts with {data[:4].hex()} instead of the SOI marker ffd8 "
            "(is the camera sending another encoding?)"
        )
    size: tuple[int, int] | None = None
    i = 2
    while True:
        if i + 2 > n:
            raise ImageDecodeError(
                f"truncated JPEG: ends at byte {n} without an end-of-image marker"
            )
        if data[i] != 0xFF:
            raise ImageDecodeError(
                f"corrupt JPEG: expected a marker at byte {i}, found {data[i]:02x}"
            )
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker == 0xD9:
            if size is None:
                raise ImageDecodeError("corrupt JPEG: end-of-image before any frame header")
            return size
        if marker in _STANDALONE:
            i += 2
            continue
        if marker < 0xC0:
            raise ImageDecodeError(f"corrupt JPEG: invalid marker ff{marker:02x} at byte {i}")
        if i + 4 > n:
            raise ImageDecodeError(f"truncated JPEG: segment header cut at byte {i}")
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if length < 2 or i + 2 + length > n:
            raise ImageDecodeError(
                f"truncated JPEG: segment ff{marker:02x} at byte {i} claims {length} bytes, "
                f"{n - i - 2} left"
            )
        if marker in _SOF_MARKERS:
            if length < 8:
                raise ImageDecodeError(f"corrupt JPEG: frame header of {length} bytes")
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            _check_size(width, height, max_side, max_pixels)
            size = (width, height)
        i += 2 + length
        if marker == 0xDA:  # start of scan: entropy-coded data follows, up to the next marker
            if size is None:
                raise ImageDecodeError("corrupt JPEG: scan data before a frame header")
            i = _skip_entropy_data(data, i)


def _skip_entropy_data(data: bytes, i: int) -> int:
    """Index of the first real marker after entropy-coded data starting at ``i``."""
    while True:
        j = data.find(b"\xff", i)
        if j < 0 or j + 1 >= len(data):
            raise ImageDecodeError(
                f"truncated JPEG: scan data runs to the end ({len(data)} bytes) without an "
                "end-of-image marker"
            )
        follower = data[j + 1]
        if follower == 0x00 or 0xD0 <= follower <= 0xD7:  # stuffed 0xFF or restart marker
            i = j + 2
        elif follower == 0xFF:
            i = j + 1
        else:
            return j


def _check_size(width: int, height: int, max_side: int, max_pixels: int) -> None:
    if width == 0 or height == 0:
        raise ImageDecodeError(f"JPEG header gives a zero dimension: {width}x{height}")
    if width > max_side or height > max_side or width * height > max_pixels:
        raise ImageDecodeError(
            f"JPEG is {width}x{height}, above the limit of {max_side} px per side and "
            f"{max_pixels} px in all; lower the camera resolution"
        )


def decode_jpeg(data: bytes, max_side: int = MAX_SIDE, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Decodes one JPEG frame to BGR, refusing anything the network should not see.

    Args:
        data: the encoded frame.
        max_side: largest width or height accepted, in pixels.
        max_pixels: largest width x height accepted.

    Returns:
        H x W x 3 uint8 BGR array (grey JPEGs are expanded to three channels; EXIF
        orientation is ignored).

    Raises:
        ImageDecodeError: empty, not a JPEG, zero or absurd dimensions, truncated or corrupt.
    """
    data = bytes(data)
    width, height = check_jpeg(data, max_side, max_pixels)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), _IMREAD)
    if image is None:
        raise ImageDecodeError(f"corrupt JPEG: OpenCV could not decode {len(data)} bytes")
    if image.shape[:2] != (height, width):
        raise ImageDecodeError(
            f"corrupt JPEG: header says {width}x{height}, decoded {image.shape[1]}x{image.shape[0]}"
        )
    return image
