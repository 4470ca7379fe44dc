"""Command-line options every offline embedding tool shares (embed, analyze), and the settings they load."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_embedding_options(parser: argparse.ArgumentParser) -> None:
    """--config/--set for the embedder's backbone, --interval for videos, --cache/--no-cache, --no-progress."""
    parser.add_argument("--config", type=Path, help="embedder settings file (its [backbone] section); default EfficientNet-Lite0")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="embedder override, e.g. --set backbone.type=plantnet-resnet50 "
                        "--set backbone.weights=/opt/biomow/weights/resnet50_weights_best_acc.tar (the file you downloaded)")
    parser.add_argument("--interval", type=float, default=1.0, help="seconds between sampled video frames (default 1)")
    parser.add_argument("--cache", type=Path, default=None, help="embedding cache folder (default ~/.cache/biomow/embeddings)")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none either when stderr is not a terminal)")


def cache_of(args: argparse.Namespace) -> Path | None:
    """The cache folder the options name; None with --no-cache."""
    from shared.offline import DEFAULT_CACHE

    return None if getattr(args, "no_cache", False) else args.cache or DEFAULT_CACHE


def backbone_settings(args: argparse.Namespace, tool: str, flags: dict[str, str] | None = None):
    """The ``[backbone]`` settings from ``--config`` and ``--set``: unknown keys and the density's file refused.

    Args:
        flags: settings people look for in the embedder's file that are this tool's flags (``{"k": "--k"}``).

    Raises:
        ConfigError: naming the key or file and the fix.
    """
    from shared.backbones.settings import BackboneSection
    from shared.config import load_settings, set_overrides
    from shared.density.settings import DensitySection
    from shared.entrypoint import preflight

    hints = {key: f"biomow {tool} takes it as {flag}" for key, flag in (flags or {}).items()}
    also = "".join(f", and {key} as {flag}" for key, flag in (flags or {}).items())
    hints["density"] = f"a density setting; biomow {tool} reads only the embedder's settings (configs/embedder.toml){also}"
    section = load_settings(
        BackboneSection, args.config, overrides=set_overrides(args.set), hints=hints,
        looks_like={DensitySection: f"biomow {tool} --config takes the embedder's settings (configs/embedder.toml){also}"},
    )
    preflight(section)  # a weights file that is not there, before any input is counted or the network built
    return section
