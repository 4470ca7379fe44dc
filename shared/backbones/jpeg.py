"""Decoding camera JPEGs strictly, so a bad frame is refused instead of embedded.

libjpeg conceals corruption: a damaged scan is decoded anyway (missing data filled with zeros,
surplus data skipped) and only a warning is printed, which neither OpenCV nor Pillow reports.
Here the structure is walked first (markers, segment lengths, frame size against limits and
against the size the Frame message claims), then the pixels are decoded with Pillow in a way
that shows where the entropy-coded data really ended (see :func:`_decode_checked`).

Every error is an :class:`ImageDecodeError` whose ``reason`` is the counter label the embedder
uses, so a corrupt frame, a frame of the wrong size and a frame that is not a JPEG at all are
told apart in its heartbeat.

EXIF orientation is ignored, here and in the offline tools: the pixels are used as the sensor
wrote them, as the authors' torchvision loader (``PIL.Image.open(...).convert("RGB")``) did, and
the frame header's size stays the size that is checked.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

MAX_SIDE = 8192
MAX_PIXELS = 40_000_000

_SOI = b"\xff\xd8"
# Start-of-frame markers carry the dimensions; C4 (DHT), C8 (JPG) and CC (DAC) are not frames.
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Sequential Huffman frames (baseline, extended): the ones whose scan end is checked.
_SEQUENTIAL_HUFFMAN = frozenset({0xC0, 0xC1})
# Markers without a length field.
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
# Zero bytes put between the scan and its EOI marker while decoding: more than libjpeg's
# read-ahead (its bit buffer refills to 57 bits), and what libjpeg itself feeds the entropy
# decoder once it meets a marker, so a sound image decodes to the same pixels.
_PAD = 64
# How far past the last bit it needs libjpeg may read: 57 bits rounded up to bytes.
_READ_AHEAD = 8


class ImageDecodeError(ValueError):
    """A frame's bytes are not a usable image; ``reason`` is the counter label (``rejected_<reason>``)."""

    reason = "image"


class ImageFormatError(ImageDecodeError):
    """Empty, or not a JPEG (another encoding, or garbage from the first byte)."""

    reason = "image_format"


class ImageCorruptError(ImageDecodeError):
    """A JPEG whose structure or entropy-coded data is damaged or cut short."""

    reason = "image_corrupt"


class ImageSizeError(ImageDecodeError):
    """Dimensions that are zero, above the limits, or not the size the Frame message states."""

    reason = "image_size"


@dataclass(frozen=True)
class JpegLayout:
    """What the marker walk found.

    Attributes:
        width, height: from the frame header, in pixels.
        sof: the start-of-frame marker's second byte (0xC0 baseline, 0xC2 progressive, ...).
        components: colour components in the frame (1 grey, 3 YCbCr).
        scans: number of start-of-scan segments.
        scan_components: components in the last scan (all of them when interleaved).
        eoi: byte offset of the end-of-image marker.
    """

    width: int
    height: int
    sof: int
    components: int
    scans: int
    scan_components: int
    eoi: int

    @property
    def single_scan(self) -> bool:
        """One interleaved sequential Huffman scan: the scan's end is the image's end."""
        return (
            self.sof in _SEQUENTIAL_HUFFMAN and self.scans == 1
            and self.scan_components == self.components
        )


def parse_jpeg(data: bytes, max_side: int = MAX_SIDE, max_pixels: int = MAX_PIXELS) -> JpegLayout:
    """Walks a JPEG's marker structure without decoding pixels.

    Checks SOI first, segment lengths in bounds, a frame header with sane dimensions *before*
    anything is allocated, entropy-coded data holding only stuffed bytes and restart markers,
    and an EOI at the end (bytes after it are ignored).

    Raises:
        ImageDecodeError: naming what is wrong.
    """
    n = len(data)
    if n == 0:
        raise ImageFormatError("empty image payload (0 bytes)")
    if data[:2] != _SOI:
        raise ImageFormatError(
            f"not a JPEG: starts with {data[:4].hex()} instead of the SOI marker ffd8 "
            "(is the camera sending another encoding?)"
        )
    frame: tuple[int, int, int, int] | None = None  # width, height, sof, components
    scans = scan_components = 0
    i = 2
    while True:
        if i + 2 > n:
            raise ImageCorruptError(
                f"truncated JPEG: ends at byte {n} without an end-of-image marker"
            )
        if data[i] != 0xFF:
            raise ImageCorruptError(
                f"corrupt JPEG: expected a marker at byte {i}, found {data[i]:02x}"
            )
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker == 0xD9:
            if frame is None or scans == 0:
                raise ImageCorruptError("corrupt JPEG: end-of-image before any frame or scan")
            return JpegLayout(*frame, scans=scans, scan_components=scan_components, eoi=i)
        if marker in _STANDALONE:
            i += 2
            continue
        if marker < 0xC0:
            raise ImageCorruptError(f"corrupt JPEG: invalid marker ff{marker:02x} at byte {i}")
        if i + 4 > n:
            raise ImageCorruptError(f"truncated JPEG: segment header cut at byte {i}")
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if length < 2 or i + 2 + length > n:
            raise ImageCorruptError(
                f"truncated JPEG: segment ff{marker:02x} at byte {i} claims {length} bytes, "
                f"{n - i - 2} left"
            )
        if marker in _SOF_MARKERS:
            if length < 8:
                raise ImageCorruptError(f"corrupt JPEG: frame header of {length} bytes")
            height = int.from_bytes(data[i + 5 : i + 7], "big")
            width = int.from_bytes(data[i + 7 : i + 9], "big")
            _check_size(width, height, max_side, max_pixels)
            frame = (width, height, marker, data[i + 9])
        if marker == 0xDA:  # start of scan: entropy-coded data follows, up to the next marker
            if frame is None:
                raise ImageCorruptError("corrupt JPEG: scan data before a frame header")
            scans += 1
            scan_components = data[i + 4] if length >= 3 else 0
            i = _skip_entropy_data(data, i + 2 + length)
        else:
            i += 2 + length


def check_jpeg(
    data: bytes, max_side: int = MAX_SIDE, max_pixels: int = MAX_PIXELS
) -> tuple[int, int]:
    """(width, height) of a structurally sound JPEG; see :func:`parse_jpeg`."""
    layout = parse_jpeg(data, max_side, max_pixels)
    return layout.width, layout.height


def _skip_entropy_data(data: bytes, i: int) -> int:
    """Index of the first real marker after entropy-coded data starting at ``i``."""
    while True:
        j = data.find(b"\xff", i)
        if j < 0 or j + 1 >= len(data):
            raise ImageCorruptError(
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
        raise ImageSizeError(f"JPEG header gives a zero dimension: {width}x{height}")
    if width > max_side or height > max_side or width * height > max_pixels:
        raise ImageSizeError(
            f"JPEG is {width}x{height}, above the limit of {max_side} px per side and "
            f"{max_pixels} px in all; lower the camera resolution"
        )


class _TailReader(io.BytesIO):
    """Serves bytes one at a time from ``slow_from`` on, so ``tell()`` shows how far the decoder read.

    Pillow asks for more data only when libjpeg has suspended for want of it, so after a
    successful load the position is where libjpeg stopped needing input (plus its read-ahead).
    """

    def __init__(self, data: bytes, slow_from: int):
        super().__init__(data)
        self.slow_from = slow_from

    def read(self, size: int | None = -1) -> bytes:
        pos = self.tell()
        if pos >= self.slow_from:
            size = 1
        elif size is None or size < 0 or pos + size > self.slow_from:
            size = self.slow_from - pos
        return super().read(size)


def _decode_checked(data: bytes, layout: JpegLayout, draft: tuple[int, int] | None = None) -> Image.Image:
    """Decodes with Pillow and refuses a scan whose entropy-coded data does not end where it should.

    A damaged Huffman stream loses step, so the decoder finishes the last block either early
    (libjpeg's "N extraneous bytes before marker") or late ("premature end of data segment",
    the rest filled with zeros); both decode "successfully". To see which, the scan is followed
    by ``_PAD`` zero bytes before its EOI and fed to the decoder byte by byte near its end: a
    sound scan stops reading within ``_READ_AHEAD`` bytes past its end; one that stops before
    its end or eats into the padding is corrupt. Progressive and other multi-scan images are
    only decoded (libjpeg needs their EOI before it yields any pixel), not end-checked.

    ``draft`` asks libjpeg for its DCT-domain reduced decode (1/2, 1/4, 1/8), the smallest
    whose size is still at least ``draft``; the entropy-coded data is read in full either way,
    so the end check holds the same.
    """
    eoi = layout.eoi
    if layout.single_scan:
        stream = data[:eoi] + bytes(_PAD) + b"\xff\xd9"
        fp: io.BytesIO = _TailReader(stream, slow_from=max(0, eoi - _PAD))
    else:
        fp = io.BytesIO(data[: eoi + 2])
    try:
        image = Image.open(fp, formats=["JPEG"])
        if draft is not None:
            image.draft("RGB", draft)
        image.load()
    except (OSError, SyntaxError, ValueError) as exc:
        raise ImageCorruptError(f"corrupt JPEG: the decoder failed: {exc}") from None
    if layout.single_scan:
        over = fp.tell() - eoi
        if over < 0:
            raise ImageCorruptError(
                f"corrupt JPEG: the image was complete {-over} bytes before the end of its "
                "scan data (damaged entropy-coded data)"
            )
        if over > _READ_AHEAD:
            raise ImageCorruptError(
                "corrupt JPEG: the scan data ran out before the last block was decoded "
                "(damaged entropy-coded data, or a frame header claiming more rows than sent)"
            )
    return image


def _to_bgr(image: Image.Image) -> np.ndarray:
    """PIL image of any mode → H x W x 3 uint8 BGR, converted as ``.convert("RGB")`` does."""
    if image.mode != "RGB":
        image = image.convert("RGB")
    w, h = image.size
    return np.frombuffer(image.tobytes("raw", "BGR"), np.uint8).reshape(h, w, 3)


def decode_jpeg(
    data: bytes,
    width: int | None = None,
    height: int | None = None,
    max_side: int = MAX_SIDE,
    max_pixels: int = MAX_PIXELS,
) -> np.ndarray:
    """Decodes one JPEG frame to BGR, refusing anything the network should not see.

    :func:`decode_image` does the checks; this only converts its result to a BGR array.

    Args:
        data: the encoded frame.
        width, height: the size the sender states (Frame.width/height); when given, the JPEG's
            own header must agree, so a mislabelled or swapped frame is not judged.
        max_side: largest width or height accepted, in pixels.
        max_pixels: largest width x height accepted.

    Returns:
        H x W x 3 uint8 BGR array, read-only (grey JPEGs are expanded to three channels;
        EXIF orientation is ignored).

    Raises:
        ImageFormatError: empty or not a JPEG.
        ImageSizeError: zero or absurd dimensions, or not ``width`` x ``height``.
        ImageCorruptError: truncated or corrupt structure or entropy-coded data.
    """
    return _to_bgr(decode_image(data, width, height, max_side, max_pixels))


def decode_image(
    data: bytes,
    width: int | None = None,
    height: int | None = None,
    max_side: int = MAX_SIDE,
    max_pixels: int = MAX_PIXELS,
    draft: tuple[int, int] | None = None,
) -> Image.Image:
    """The checks of :func:`decode_jpeg`, returning Pillow's image without a copy to BGR.

    The embedder's fast path resizes and crops this image itself (see
    :class:`~shared.backbones.batch.InputBatch`), which saves the BGR copy and the channel
    swap back to RGB.

    Args:
        draft: ask for libjpeg's DCT-scaled decode, at least this (width, height); the image
            is then smaller than the header's size by a power of two (checked), and its pixels
            are no longer the full decode's. None decodes at full size.

    Returns:
        the loaded image, mode "RGB" or "L" (grey), EXIF orientation ignored.
    """
    data = bytes(data)
    layout = parse_jpeg(data, max_side, max_pixels)
    if (width is not None and width != layout.width) or (
        height is not None and height != layout.height
    ):
        raise ImageSizeError(
            f"the frame says {width}x{height} but its JPEG header says "
            f"{layout.width}x{layout.height}; the sender's size fields or image bytes are wrong"
        )
    image = _decode_checked(data, layout, draft)
    if draft is None:
        expected = {(layout.width, layout.height)}
    else:  # libjpeg rounds each side up when it scales by 1/s
        expected = {(-(-layout.width // s), -(-layout.height // s)) for s in (1, 2, 4, 8)}
    if image.size not in expected:
        raise ImageSizeError(
            f"JPEG header says {layout.width}x{layout.height}, decoded "
            f"{image.size[0]}x{image.size[1]}"
        )
    return image


def load_image(path: Path) -> np.ndarray:
    """Reads an image file (any format Pillow knows) to BGR, as the authors' loader did.

    ``PIL.Image.open(path).convert("RGB")``, EXIF orientation ignored like :func:`decode_jpeg`,
    so a photo embedded offline gives the same network input as the same bytes sent live.

    Raises:
        OSError: missing, unreadable or truncated file (Pillow's message).
    """
    with Image.open(path) as image:
        image.load()
        return _to_bgr(image)
