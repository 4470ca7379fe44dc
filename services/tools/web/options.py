"""Command-line options of ``biomow web``, checked before anything opens."""

from __future__ import annotations

import argparse
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from shared.bus import DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER, BusSettings, is_loopback_host
from shared.density.settings import PatrolSettings
from shared.keys import Keys


class WebArgumentError(ValueError):
    """A command-line value that cannot work (exit code 2): the message names the flag and the fix."""


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="biomow web",
        description="A live page for the person at the lawn: camera frame with its decision, blade state, stage, "
        "the place map (when poses are on the bus), every service's health, and the controls end patrol, reset bank "
        "and the share of the lawn τ spares. Loopback only unless --expose.",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1; another needs --expose and --password-file)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 picks a free one)")
    parser.add_argument("--expose", action="store_true", help="allow a non-loopback --host (e.g. 0.0.0.0 for a phone on the robot's Wi-Fi)")
    parser.add_argument("--password-file", type=Path, metavar="FILE", help="the login's password (one line, mode 0600); required with --expose")
    parser.add_argument("--user", default="biomow", help="the login's user name (default biomow)")
    parser.add_argument("--certfile", type=Path, help="serve HTTPS with this certificate (PEM), e.g. with --expose")
    parser.add_argument("--keyfile", type=Path, help="its private key (PEM)")
    parser.add_argument("--robot-id", default="mower", help="robot to watch (default mower)")
    parser.add_argument("--connect", help=f"router endpoint (default {DEFAULT_ROUTER}; {DEFAULT_SECURE_ROUTER} with --credentials)")
    parser.add_argument("--credentials", type=Path, metavar="DIR", help="join a secure bus with an identity from DIR (biomow certs)")
    parser.add_argument(
        "--identity", metavar="NAME",
        help="identity in DIR (default <robot-id>.operator if DIR holds its key, else <robot-id>.observer, "
        "which may watch but not use the controls)",
    )
    parser.add_argument("--update-hz", type=float, default=5.0, help="page updates (and so frames) per second at most (default 5)")
    parser.add_argument("--stale-s", type=float, default=1.5, help="a heartbeat or frame older than this is stale, shown red (default 1.5, the actuator's heartbeat timeout)")
    parser.add_argument("--patrol-n", type=int, default=PatrolSettings().switch_after_n,
                        help="patrol length the density switches after, for the progress n/N (default: the density's default, %(default)s)")
    return parser.parse_args(argv)


@dataclass(frozen=True)
class WebOptions:
    """Checked options: how to join the bus, as whom, and how to serve."""

    bus: BusSettings
    robot_id: str
    role: str | None
    identity: str | None
    host: str
    port: int
    login: tuple[str, str] | None
    certfile: Path | None
    keyfile: Path | None
    update_hz: float
    stale_s: float
    patrol_n: int | None


def read_password(path: Path) -> str:
    """The password in ``path``; a file others may read is refused (so is an empty one)."""
    try:
        mode = path.stat().st_mode
        text = path.read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise WebArgumentError(f"--password-file {path}: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise WebArgumentError(f"--password-file {path} is readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 {path}")
    if len(text) < 8:
        raise WebArgumentError(f"--password-file {path}: the password must have at least 8 characters")
    return text


def identity_of(args: argparse.Namespace) -> tuple[str, str]:
    """The identity name and its role (operator or observer) for ``--credentials``."""
    from shared.security import Credentials, CredentialsError

    creds = Credentials(args.credentials)
    name = args.identity
    if name is None:
        operator = f"{args.robot_id}.operator"
        name = operator if creds.key(operator).is_file() and os.access(creds.key(operator), os.R_OK) else f"{args.robot_id}.observer"
    try:
        role = creds.identity(name).role
    except CredentialsError as exc:
        raise WebArgumentError(f"--credentials {args.credentials}: {exc}") from None
    if role not in ("operator", "observer"):
        raise WebArgumentError(f"--identity {name} is the {role}'s identity; the page runs as an operator or an observer")
    return name, role


def options_of(args: argparse.Namespace) -> WebOptions:
    try:
        Keys(args.robot_id)
    except ValueError as exc:
        raise WebArgumentError(f"--robot-id: {exc}") from None
    if not 0 <= args.port <= 65535:
        raise WebArgumentError(f"--port must be 0–65535, got {args.port}")
    if not 0 < args.update_hz <= 30:
        raise WebArgumentError(f"--update-hz must be in (0, 30], got {args.update_hz}")
    if args.stale_s <= 0:
        raise WebArgumentError(f"--stale-s must be more than 0, got {args.stale_s}")
    if args.patrol_n is not None and args.patrol_n < 1:
        raise WebArgumentError(f"--patrol-n must be 1 or more, got {args.patrol_n}")
    if args.identity and not args.credentials:
        raise WebArgumentError("--identity needs --credentials DIR")
    if (args.certfile is None) != (args.keyfile is None):
        raise WebArgumentError("--certfile and --keyfile go together")
    login = None
    if not is_loopback_host(args.host):
        if not args.expose:
            raise WebArgumentError(
                f"--host {args.host} reaches beyond this machine: anyone there could watch the robot and end its patrol. "
                "Add --expose and --password-file FILE (a login), see docs/web.md"
            )
        if args.password_file is None:
            raise WebArgumentError(f"--host {args.host} with --expose needs a login: --password-file FILE (mode 0600)")
    if args.password_file is not None:
        login = (args.user, read_password(args.password_file))
    role = identity = None
    try:
        if args.credentials:
            from shared.security import CredentialsError, service_bus

            identity, role = identity_of(args)
            try:
                secure = service_bus(args.credentials, identity, [args.connect or DEFAULT_SECURE_ROUTER])
            except CredentialsError as exc:
                raise WebArgumentError(f"--credentials {args.credentials}: {exc}") from None
            bus = BusSettings.model_validate(secure)
        else:
            bus = BusSettings(connect=[args.connect or DEFAULT_ROUTER])
    except ValidationError as exc:
        reason = exc.errors()[0]["msg"].removeprefix("Value error, ")
        raise WebArgumentError(f"--connect {args.connect!r}: {reason}") from None
    return WebOptions(
        bus=bus, robot_id=args.robot_id, role=role, identity=identity, host=args.host, port=args.port, login=login,
        certfile=args.certfile, keyfile=args.keyfile, update_hz=args.update_hz, stale_s=args.stale_s, patrol_n=args.patrol_n,
    )
