"""``biomow embed DIR_OR_VIDEO... --out FILE.npz``: the embedder's network, offline, with a progress bar."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.entrypoint import INTERRUPTED, UsageError, exit_now, output_file, progress_bar, tool_parser
from services.tools.embed.options import add_embedding_options, backbone_settings, cache_of


def parse_args(argv=None) -> argparse.Namespace:
    parser = tool_parser("embed", "Embed image folders and/or videos with the embedder's backbone (EfficientNet-Lite0 "
        "by default; --config takes an embedder settings file). One dataset per input. Results are "
        "cached by weights hash, so running it again reads the cache instead of loading the network (about 1 s); a run stopped with Ctrl-C goes on "
        "where it stopped.")
    parser.add_argument("inputs", nargs="+", type=Path, help="image folders or video files")
    parser.add_argument("--out", type=Path, required=True,
                        help="output .npz (vectors, items, datasets, backbone, weights_hash); .npz is added to a name without it")
    add_embedding_options(parser)
    return parser.parse_args(argv)


def cli(argv=None) -> int:
    args = parse_args(argv)  # before the heavy imports: --help and usage errors come at once
    from shared.config import ConfigError
    from shared.offline import DatasetError, skipped_line

    cache = cache_of(args)
    try:
        out = output_file(args.out, (".npz",))
        settings = backbone_settings(args, "embed")
        missing = [str(p) for p in args.inputs if not p.exists()]
        if missing:
            raise DatasetError(f"not found: {', '.join(missing)}")
        result = cached(args.inputs, settings.backbone, args.interval, cache)
        if result is None:
            result = embed(args, settings, cache)
        result.save(out)
    except (ConfigError, DatasetError, UsageError, ValueError, OSError) as exc:
        print(f"biomow embed: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        kept = "what was embedded is cached: run the same command again to go on" if cache else "nothing kept (--no-cache)"
        print(f"\nbiomow embed: interrupted; {kept}", file=sys.stderr)
        return INTERRUPTED
    per = ", ".join(f"{d}: {result.datasets.count(d)}" for d in dict.fromkeys(result.datasets))
    print(f"biomow embed: {len(result.items)} embeddings ({result.dim}-d, {result.backbone}@{result.weights_hash}) [{per}]; wrote {out}")
    if line := skipped_line("embed", result.skipped):
        print(line, file=sys.stderr)
    return 0


def cached(inputs: list[Path], backbone, interval_s: float, cache: Path | None):
    """Every input's embeddings from the cache, found by the weights file's hash: no torch, no network; None on a miss."""
    from shared.backbones.identity import weights_hash
    from shared.offline import cached_inputs

    if cache is None or (digest := weights_hash(backbone)) is None:
        return None
    return cached_inputs(inputs, digest, interval_s, cache)


def embed(args: argparse.Namespace, settings, cache: Path | None):
    """Build the network and embed the inputs (what the cache holds of them is read, not embedded again)."""
    from shared.backbones import load_backbone
    from shared.logs import setup_logging
    from shared.offline import count_frames, embed_inputs

    setup_logging("WARNING")
    total = sum(count_frames(p, args.interval) for p in args.inputs)
    backbone = load_backbone(settings.backbone)
    with progress_bar(total, f"embedding with {backbone.id}", "image", off=args.no_progress) as bar:
        return embed_inputs(args.inputs, backbone, args.interval, cache, progress=bar.update)


if __name__ == "__main__":
    exit_now(cli())
