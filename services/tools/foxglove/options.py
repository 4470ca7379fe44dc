"""Command-line options of ``biomow foxglove``, checked before anything opens."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from urllib.parse import urlsplit

from services.tools import observer
from shared.entrypoint import tool_parser

DEFAULT_PORT = 8765  # Foxglove's usual WebSocket port

FoxgloveArgumentError = observer.ObserverArgumentError  # the name foxglove's callers know


def parse_args(argv=None) -> argparse.Namespace:
    parser = tool_parser("foxglove", "Serve the robot's bus live to Foxglove (Open connection → Foxglove WebSocket → ws://HOST:PORT): "
        "camera frames as images, the pose as the transform lawn → robot, the rarity map's spared cells over the image "
        "and its spots on the lawn, decisions, rarity maps, blade state, heartbeats and stats as JSON with schemas. It only watches: Foxglove cannot publish, call or set anything through it. "
        "The Foxglove WebSocket has NO login and NO authentication: whoever reaches the port sees the camera and "
        "every message. Loopback only unless --expose; from a laptop, prefer an SSH tunnel (docs/foxglove.md).")
    observer.add_serve_arguments(
        parser, port=DEFAULT_PORT,
        host_help="address to serve on (default 127.0.0.1; another needs --expose, and there is no authentication)",
        port_help=f"WebSocket port (default {DEFAULT_PORT}; 0 picks a free one)",
        expose_help="allow a non-loopback --host (e.g. 0.0.0.0): the Foxglove WebSocket has no authentication, "
        "anyone on that network sees the camera and the bus",
    )
    observer.add_bus_arguments(parser)
    parser.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                        help="also accept WebSockets from browser pages of this origin (scheme://host[:port], e.g. "
                        "https://foxglove.example.org for a self-hosted Foxglove); allowed always: no Origin (not a "
                        "browser), Foxglove's app (https://app.foxglove.dev, desktop: file://) and pages of this "
                        "machine under the served address's names (repeatable)")
    parser.add_argument("--stats-hz", type=float, default=1.0,
                        help="how often every service's <service>/stats is asked and shown (default 1; 0: never)")
    return parser.parse_args(argv)


@dataclass(frozen=True)
class FoxgloveOptions(observer.ServeOptions):
    """Checked options: how to join the bus and where to serve Foxglove (and to which browser pages)."""

    stats_hz: float
    allow_origins: tuple[str, ...] = ()


def allowed_origin(text: str) -> str:
    """An ``--allow-origin`` value as the gate compares it (:func:`~services.tools.observer.normal_origin`)."""
    origin = observer.normal_origin(text)
    if origin not in (None, "null", "file://"):
        parts = urlsplit(text.strip())  # it parses: normal_origin took it
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            origin = None
    if origin is None:
        raise FoxgloveArgumentError(
            f"--allow-origin {text!r}: give the origin of the page Foxglove runs in, as a browser sends it: "
            "http(s)://host[:port] with no path (e.g. https://foxglove.example.org)"
        )
    return origin


def options_of(args: argparse.Namespace) -> FoxgloveOptions:
    observer.robot_keys(args.robot_id)
    observer.check_port(args.port)
    if not 0 <= args.stats_hz <= 10:
        raise FoxgloveArgumentError(f"--stats-hz must be in [0, 10], got {args.stats_hz}")
    observer.check_identity(args)
    observer.exposed(
        args.host, args.expose,
        f"--host {args.host} reaches beyond this machine, and the Foxglove WebSocket has no authentication: anyone "
        "there would see the camera and every message. Add --expose if that is what you want, or keep the default "
        "127.0.0.1 and use an SSH tunnel (docs/foxglove.md)",
    )
    identity = observer.identity(args)
    return FoxgloveOptions(
        bus=observer.bus_settings(args, identity), robot_id=args.robot_id, identity=identity, host=args.host, port=args.port,
        stats_hz=args.stats_hz, allow_origins=tuple(allowed_origin(o) for o in args.allow_origin),
    )
