"""``biomow record export IN.mcap OUT.mcap``: a copy of a recording that Foxglove decodes.

A biomow recording keeps every payload byte for byte as msgpack (shared/recording.py), which
Foxglove lists but cannot decode. The export keeps every topic, log time, publish time and
sequence number and converts each payload as the live bridge does
(:mod:`services.tools.foxglove.convert`): frames → ``foxglove.CompressedImage`` and poses →
``foxglove.FrameTransform`` with the foxglove-sdk's own protobuf schemas, everything else → JSON
with its JSON Schema, the recorder's drop records included; a rarity map also adds its spared
cells as ``foxglove.ImageAnnotations`` on ``<key>/annotations`` and its lawn spots as
``foxglove.SceneUpdate`` on ``<key>/lawn_spots``. The file is written with the ``mcap``
package's writer rather than the SDK's, since the SDK's sets each message's publish time to its
log time and numbers sequences itself; the schemas are the SDK's, byte for byte.

Payloads that are no readable biomow message (the recorder keeps evidence, it does not judge)
cannot be converted: they are left out and counted by reason. The recording's metadata records
are copied, and a ``biomow.export`` record says what was converted and what was left out.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from tqdm import tqdm

from services.tools.foxglove.convert import Converted, Converter, drops_body, drops_spec
from shared.codec import DecodeError, decode
from shared.recording import META_EXPORT as EXPORT_METADATA
from shared.recording import RecordedMessage, RecordingError, RecordingReader


class ExportError(ValueError):
    """The export cannot start as asked (output is the input, exists, or has no folder)."""


@dataclass
class ExportReport:
    """What an export wrote and what it left out."""

    source: Path
    output: Path
    messages: int = 0
    channels: int = 0
    per_schema: Counter = field(default_factory=Counter)
    skipped: Counter = field(default_factory=Counter)
    source_complete: bool = True
    trailing_bytes: int = 0
    unplaced: int = 0  # rarity maps before any frame of their camera: not drawn over an image

    def lines(self) -> list[str]:
        out = [f"{self.output}: {self.messages} messages on {self.channels} channels"]
        out += [f"  {name:<26} {n:>9}" for name, n in sorted(self.per_schema.items())]
        if self.skipped:
            reasons = ", ".join(f"{reason} {n}" for reason, n in sorted(self.skipped.items()))
            out.append(f"  left out {sum(self.skipped.values())} payloads that are no readable biomow message ({reasons})")
        if self.unplaced:
            out.append(f"  {self.unplaced} rarity maps came before any frame of their camera: kept as JSON, not drawn over an image")
        if not self.source_complete:
            tail = f"; {self.trailing_bytes} bytes of an unfinished chunk ignored" if self.trailing_bytes else ""
            out.append(f"  {self.source} is incomplete (no summary: recorder killed or still writing): "
                       f"exported up to its last complete chunk{tail}")
        return out


def check_paths(source: Path, output: Path, force: bool) -> None:
    """Refuse an output that is the input (even with ``force``), exists (without it), or is a folder.

    Raises:
        ExportError: naming the path and what to do instead.
    """
    if output.exists():
        if source.exists() and os.path.samefile(source, output):
            raise ExportError(f"OUT {output} is the input recording; name another file (the input is never overwritten)")
        if output.is_dir():
            raise ExportError(f"OUT {output} is a directory; name a file such as {output / (source.stem + '.foxglove.mcap')}")
        if not force:
            raise ExportError(f"OUT {output} exists; name another file, or give --force to replace it")
    if output.parent.exists() and not output.parent.is_dir():
        raise ExportError(f"OUT {output}: {output.parent} is a file, not a folder")


def _message_count(reader: RecordingReader) -> int | None:
    """Messages in a cleanly closed recording, from its summary (for the progress bar); None: unknown."""
    if not reader.has_footer_magic:
        return None
    try:
        with open(reader.path, "rb") as file:
            summary = SeekingReader(file).get_summary()
    except (McapError, ValueError, struct.error, EOFError, OSError):
        return None
    return None if summary is None or summary.statistics is None else summary.statistics.message_count


def _converted(msg: RecordedMessage, converter: Converter) -> list[tuple[str, Converted]] | str:
    """What the message becomes, by topic (its own key first), or the reason it cannot be converted."""
    if msg.is_drop_record:
        try:
            record = msgpack.unpackb(msg.payload)
        except (ValueError, TypeError, msgpack.UnpackException):
            return "malformed"
        if not isinstance(record, dict):
            return "malformed"
        return [(msg.key, Converted(drops_spec(), drops_body(record)))]
    try:
        return converter(msg.key, decode(msg.payload))
    except DecodeError as exc:
        return exc.reason


class _Channels:
    """Schemas and channels of the output, registered on first use."""

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}

    def __len__(self) -> int:
        return len(self._channels)

    def id_for(self, topic: str, converted: Converted) -> int:
        spec = converted.schema
        channel = self._channels.get((topic, spec.name))
        if channel is None:
            schema = self._schemas.get(spec.name)
            if schema is None:
                schema = self._schemas[spec.name] = self._writer.register_schema(spec.name, spec.encoding, spec.data)
            channel = self._channels[(topic, spec.name)] = self._writer.register_channel(topic, spec.message_encoding, schema)
        return channel


def export(source: str | Path, output: str | Path, force: bool = False, progress: bool | None = None) -> ExportReport:
    """Write the Foxglove-decodable copy of ``source`` to ``output``.

    The copy is written beside ``output`` under a temporary name and renamed when complete, so a
    failed export leaves no half file (and an existing ``output`` untouched).

    Args:
        progress: show a progress bar on stderr; None: when stderr is a terminal.

    Raises:
        RecordingError: ``source`` is missing, unreadable, not MCAP, or corrupt.
        ExportError: see :func:`check_paths`.
        OSError: the output could not be written (disk full, permissions).
    """
    source, output = Path(source), Path(output)
    check_paths(source, output, force)
    report = ExportReport(source, output)
    partial = output.with_name(f".{output.name}.partial-{os.getpid()}")
    with RecordingReader(source) as reader:
        total = _message_count(reader)
        output.parent.mkdir(parents=True, exist_ok=True)  # as every tool's --out: its folder is created
        try:
            with open(partial, "xb") as file:
                writer = Writer(file, compression=CompressionType.ZSTD)
                writer.start(profile="", library=f"biomow record export ({LIBRARY_IDENTIFIER})")
                channels, converter = _Channels(writer), Converter()
                show = sys.stderr.isatty() if progress is None else progress
                with tqdm(total=total, unit="msg", desc=f"export {source.name}", disable=not show, file=sys.stderr) as bar:
                    for msg in reader.messages():
                        bar.update()
                        outputs = _converted(msg, converter)
                        if isinstance(outputs, str):
                            report.skipped[outputs] += 1
                            continue
                        for topic, converted in outputs:  # what a rarity map adds: the same times and sequence
                            writer.add_message(
                                channels.id_for(topic, converted), log_time=msg.log_ns, data=converted.data,
                                publish_time=msg.publish_ns, sequence=msg.sequence,
                            )
                            report.messages += 1
                            report.per_schema[converted.schema.name] += 1
                report.channels, report.unplaced = len(channels), converter.unplaced
                report.source_complete, report.trailing_bytes = reader.complete, reader.trailing_bytes
                for name, values in reader.metadata.items():
                    writer.add_metadata(name, values)
                writer.add_metadata(EXPORT_METADATA, {
                    "source": str(source), "source_complete": str(reader.complete).lower(), "messages": str(report.messages),
                    "left_out": str(sum(report.skipped.values())),
                    **{f"left_out_{reason}": str(n) for reason, n in report.skipped.items()},
                    "rarity_not_drawn": str(report.unplaced),
                })
                writer.finish()
            os.replace(partial, output)
        finally:
            partial.unlink(missing_ok=True)
    return report


def add_parser(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "export",
        help="write a copy Foxglove decodes: frames as images, pose as a transform, rarity maps over the image, the rest as JSON",
        description="Write a copy of a recording that Foxglove decodes: the same topics and time stamps, frames as "
        "foxglove.CompressedImage, poses as foxglove.FrameTransform (lawn → robot), every other message as JSON "
        "with its JSON Schema; a rarity map adds its spared cells as foxglove.ImageAnnotations over the camera image "
        "and its lawn spots as a foxglove.SceneUpdate. The input is never changed. See docs/foxglove.md.",
    )
    parser.add_argument("source", type=Path, metavar="IN", help="a recording of biomow recorder (.mcap)")
    parser.add_argument("output", type=Path, metavar="OUT", help="the copy to write (.mcap; its folder is created); never the input")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists (never the input)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (default: one when stderr is a terminal)")


def run(args: argparse.Namespace, out=None) -> int:
    out = out or sys.stdout
    try:
        report = export(args.source, args.output, force=args.force, progress=False if args.no_progress else None)
    except (RecordingError, ExportError) as exc:
        print(f"biomow record export: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"biomow record export: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print("\n".join(report.lines()), file=out)
    return 0
