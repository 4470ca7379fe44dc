"""Command-line options of ``biomow foxglove``, checked before anything opens."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from shared.bus import DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER, BusSettings, is_loopback_host
from shared.keys import Keys

DEFAULT_PORT = 8765  # Foxglove's usual WebSocket port


class FoxgloveArgumentError(ValueError):
    """A command-line value that cannot work (exit code 2): the message names the flag and the fix."""


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="biomow foxglove",
        description="Serve the robot's bus live to Foxglove (Open connection → Foxglove WebSocket → ws://HOST:PORT): "
        "camera frames as images, the pose as the transform lawn → robot, decisions, blade state, heartbeats and "
        "stats as JSON with schemas. It only watches: Foxglove cannot publish, call or set anything through it. "
        "The Foxglove WebSocket has NO login and NO authentication: whoever reaches the port sees the camera and "
        "every message. Loopback only unless --expose; from a laptop, prefer an SSH tunnel (docs/foxglove.md).",
    )
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1; another needs --expose, and there is no authentication)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"WebSocket port (default {DEFAULT_PORT}; 0 picks a free one)")
    parser.add_argument("--expose", action="store_true",
                        help="allow a non-loopback --host (e.g. 0.0.0.0): the Foxglove WebSocket has no authentication, "
                        "anyone on that network sees the camera and the bus")
    parser.add_argument("--robot-id", default="mower", help="robot to watch (default mower)")
    parser.add_argument("--connect", help=f"router endpoint (default {DEFAULT_ROUTER}; {DEFAULT_SECURE_ROUTER} with --credentials)")
    parser.add_argument("--credentials", type=Path, metavar="DIR", help="join a secure bus with an identity from DIR (biomow certs)")
    parser.add_argument("--identity", metavar="NAME", help="identity in DIR (default <robot-id>.observer: may subscribe and query stats only)")
    parser.add_argument("--stats-hz", type=float, default=1.0,
                        help="how often every service's <service>/stats is asked and shown (default 1; 0: never)")
    return parser.parse_args(argv)


@dataclass(frozen=True)
class FoxgloveOptions:
    """Checked options: how to join the bus and where to serve Foxglove."""

    bus: BusSettings
    robot_id: str
    identity: str | None
    host: str
    port: int
    stats_hz: float


def options_of(args: argparse.Namespace) -> FoxgloveOptions:
    try:
        Keys(args.robot_id)
    except ValueError as exc:
        raise FoxgloveArgumentError(f"--robot-id: {exc}") from None
    if not 0 <= args.port <= 65535:
        raise FoxgloveArgumentError(f"--port must be 0–65535, got {args.port}")
    if not 0 <= args.stats_hz <= 10:
        raise FoxgloveArgumentError(f"--stats-hz must be in [0, 10], got {args.stats_hz}")
    if args.identity and not args.credentials:
        raise FoxgloveArgumentError("--identity needs --credentials DIR")
    if not is_loopback_host(args.host) and not args.expose:
        raise FoxgloveArgumentError(
            f"--host {args.host} reaches beyond this machine, and the Foxglove WebSocket has no authentication: anyone "
            "there would see the camera and every message. Add --expose if that is what you want, or keep the default "
            "127.0.0.1 and use an SSH tunnel (docs/foxglove.md)"
        )
    identity = None
    try:
        if args.credentials:
            from shared.security import CredentialsError, service_bus

            identity = args.identity or f"{args.robot_id}.observer"
            try:
                secure = service_bus(args.credentials, identity, [args.connect or DEFAULT_SECURE_ROUTER])
            except CredentialsError as exc:
                raise FoxgloveArgumentError(f"--credentials {args.credentials}: {exc}") from None
            bus = BusSettings.model_validate(secure)
        else:
            bus = BusSettings(connect=[args.connect or DEFAULT_ROUTER])
    except ValidationError as exc:
        reason = exc.errors()[0]["msg"].removeprefix("Value error, ")
        raise FoxgloveArgumentError(f"--connect {args.connect!r}: {reason}") from None
    return FoxgloveOptions(bus=bus, robot_id=args.robot_id, identity=identity, host=args.host, port=args.port, stats_hz=args.stats_hz)
