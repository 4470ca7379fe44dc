"""``biomow router``: run a zenoh router (loopback tcp/127.0.0.1:7447 by default)."""

from __future__ import annotations

import argparse
import logging
import threading

from pydantic import Field

from shared.bus import DEFAULT_ROUTER, BusSettings, open_session
from shared.entrypoint import exit_now, run_service
from shared.runtime import ServiceSettings

log = logging.getLogger("biomow.router")


class RouterSettings(ServiceSettings):
    bus: BusSettings = Field(default_factory=lambda: BusSettings(mode="router", listen=[DEFAULT_ROUTER], connect=[]))


def router_bus(settings: RouterSettings) -> BusSettings:
    """The router's bus: joins other routers only when ``connect`` was given explicitly.

    The client default (connect to tcp/127.0.0.1:7447) would make a demo's private router
    join the machine's real one.
    """
    connect = settings.bus.connect if "connect" in settings.bus.model_fields_set else []
    return settings.bus.model_copy(update={"mode": "router", "connect": connect})


def main(settings: RouterSettings, stop: threading.Event) -> None:
    """Serve as the router until ``stop`` is set."""
    bus = router_bus(settings)
    session = open_session(bus, stop)
    log.info("router up, listening on %s", bus.listen_endpoints())
    try:
        stop.wait()
    finally:
        session.close()
        log.info("router stopped")


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"endpoint to listen on (default {DEFAULT_ROUTER}); repeatable")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", default=[], help="another router to join (fleet / base station)")


def _overrides(args: argparse.Namespace) -> dict:
    bus = {}
    if args.listen:
        bus["listen"] = args.listen
    if args.connect:
        bus["connect"] = args.connect
    return {"bus": bus} if bus else {}


def cli(argv=None) -> int:
    return run_service(
        "router",
        "Run the zenoh router that the biomow services connect to. "
        "Loopback only unless --listen names another endpoint (e.g. to join a base station).",
        RouterSettings,
        main,
        argv,
        options=_options,
        option_overrides=_overrides,
    )


if __name__ == "__main__":
    exit_now(cli())
