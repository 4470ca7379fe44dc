"""``biomow router``: run a zenoh router (loopback tcp/127.0.0.1:7447 by default)."""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from pydantic import Field

from shared.bus import DEFAULT_ROUTER, BusError, BusSettings, open_session
from shared.config import ConfigError, load_settings, set_overrides
from shared.entrypoint import exit_now, install_stop_signals
from shared.logs import setup_logging
from shared.runtime import ServiceSettings

log = logging.getLogger("biomow.router")


class RouterSettings(ServiceSettings):
    bus: BusSettings = Field(default_factory=lambda: BusSettings(mode="router", listen=[DEFAULT_ROUTER], connect=[]))


def main(settings: RouterSettings, stop: threading.Event) -> None:
    """Serve as the router until ``stop`` is set."""
    bus = settings.bus.model_copy(update={"mode": "router"})
    session = open_session(bus, stop)
    log.info("router up, listening on %s", bus.listen_endpoints())
    try:
        stop.wait()
    finally:
        session.close()
        log.info("router stopped")


def cli(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="biomow router",
        description="Run the zenoh router that the biomow services connect to. "
        "Loopback only unless --listen names another endpoint (e.g. to join a base station).",
    )
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"endpoint to listen on (default {DEFAULT_ROUTER}); repeatable")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", default=[], help="another router to join (fleet / base station)")
    parser.add_argument("--config", help="settings file (.toml or .json)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    overrides = set_overrides(args.set)
    if args.listen:
        overrides.setdefault("bus", {})["listen"] = args.listen
    if args.connect:
        overrides.setdefault("bus", {})["connect"] = args.connect
    try:
        settings = load_settings(RouterSettings, args.config, env_prefix="BIOMOW_ROUTER", overrides=overrides)
    except ConfigError as exc:
        print(f"biomow router: {exc}", file=sys.stderr)
        return 2
    setup_logging(settings.log_level)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        main(settings, stop)
    except BusError as exc:
        print(f"biomow router: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    exit_now(cli())
