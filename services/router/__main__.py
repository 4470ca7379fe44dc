"""``biomow router``: run a zenoh router (loopback tcp/127.0.0.1:7447 by default).

With ``--credentials DIR`` it is the secure router: mutual TLS on tls/127.0.0.1:7447 (plain TCP
off) and zenoh's access control built from DIR's identity registry (docs/security.md). It beats
and answers ``router/stats`` like every service; a secure one counts what it refused there
(:mod:`services.router.refusals`), since a refused client only sees silence.

zenoh's shared-memory transport is off by default: once a client connects, it makes the router
and every client wake 20 times a second (its buffer watchdog), about 0.15 % of a core per process
with no traffic at all, and each process that exchanges large messages maps a 16 MiB pool. The
board's messages (a 23 kB frame at most) cross loopback TCP for the same CPU per frame.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from pathlib import Path

import zenoh
from pydantic import Field, model_validator

from services.router.refusals import RefusalTap
from shared.bus import DEFAULT_ROUTER, BusSettings
from shared.config import deep_merge
from shared.entrypoint import exit_now, run_service
from shared.messages import RouterRefusal, RouterStats
from shared.runtime import Runtime, ServiceSettings

log = logging.getLogger("biomow.router")
#: refusal kinds ``router/stats`` lists (the most frequent).
STATS_KINDS = 20


class RouterSettings(ServiceSettings):
    bus: BusSettings = Field(default_factory=lambda: BusSettings(mode="router", listen=[DEFAULT_ROUTER], connect=[]))
    credentials: Path | None = Field(default=None, description="credentials directory (biomow certs init): TLS + access control")
    identity: str | None = Field(default=None, description="this router's identity in the credentials; default <robot_id>.router")
    log_refusals: bool = Field(default=False, description="log every refusal, not a summary every 10 s")
    count_refusals: bool = Field(
        default=True,
        description="count what the secure router refuses (heartbeat, router/stats, a log summary) by reading zenoh's log "
        "back from stdout; for a router in its own process (biomow router), as zenoh's log is process-wide",
    )
    shared_memory: bool = Field(
        default=False,
        description="zenoh's shared-memory transport between the processes on this board; off: no 20 Hz watchdog "
        "in the router and every client, no 16 MiB pool per process (loopback TCP carries a frame for the same CPU)",
    )

    def preflight(self) -> None:
        """The credentials hold this router's identity and the access control (:func:`shared.entrypoint.preflight`)."""
        if self.credentials is not None:
            try:
                resolve_bus(self)  # reads the registry and the certificates
            except ValueError as exc:  # CredentialsError: names what is missing and how to make it
                raise ValueError(f"credentials: {exc}") from None

    @model_validator(mode="after")
    def _identity_needs_credentials(self) -> RouterSettings:
        if self.identity is not None and self.credentials is None:
            raise ValueError("identity is set but credentials is not; give credentials = DIR")
        return self


class RouterBus(BusSettings):
    """The router's bus settings plus zenoh's shared-memory switch (BusSettings leaves it to zenoh)."""

    shared_memory: bool = False

    def to_zenoh(self) -> zenoh.Config:
        conf = super().to_zenoh()
        conf.insert_json5("transport/shared_memory/enabled", json.dumps(self.shared_memory))
        return conf


def resolve_bus(settings: RouterSettings) -> RouterBus:
    """The router's bus: joins other routers only when ``connect`` was given explicitly.

    The client default (connect to tcp/127.0.0.1:7447) would make a demo's private router
    join the machine's real one. With credentials, TLS and the ACL come from them, and
    explicitly given ``listen``/``connect`` endpoints are kept.
    """
    explicit = settings.bus.model_fields_set
    connect = settings.bus.connect if "connect" in explicit else []
    if settings.credentials is None:
        bus = settings.bus.model_copy(update={"mode": "router", "connect": connect})
    else:
        from shared.security import router_bus as secure_router_bus  # the credentials' router identity + ACL

        name = settings.identity or f"{settings.robot_id}.router"
        listen = settings.bus.listen if "listen" in explicit and settings.bus.listen != [DEFAULT_ROUTER] else None
        secure = secure_router_bus(settings.credentials, name, listen=listen, connect=connect)
        base = settings.bus.model_dump(exclude_unset=True, exclude={"listen", "connect", "tls", "access_control", "mode"})
        bus = BusSettings.model_validate(deep_merge(base, secure))
    return RouterBus.model_validate({**dict(bus), "shared_memory": settings.shared_memory})


def main(settings: RouterSettings, stop: threading.Event) -> None:
    """Serve as the router until ``stop`` is set."""
    bus = resolve_bus(settings)
    tap = RefusalTap.install() if bus.secure and settings.count_refusals else None

    def detail() -> RouterStats:
        kinds, tls = tap.snapshot() if tap is not None else ({}, [])
        refused = [RouterRefusal(identity=r.identity, action=r.action, key=r.key, count=n)
                   for r, n in sorted(kinds.items(), key=lambda item: -item[1])[:STATS_KINDS]]
        return RouterStats(secure=bus.secure, counting=tap is not None, refused=refused, tls_refusals=tls)

    with Runtime("router", settings.model_copy(update={"bus": bus}), stop, detail=detail) as rt:
        if tap is not None:
            tap.attach(rt.counters, each=settings.log_refusals)
        if bus.secure:
            rules = len((bus.access_control or {}).get("subjects", []))
            counting = "counting refusals" if tap is not None else "refusals NOT counted (count_refusals = false)"
            log.info("secure router up (TLS, access control for %d identities; %s), listening on %s", rules, counting, bus.listen_endpoints())
        else:
            log.warning("INSECURE router up (plain TCP, no authentication, loopback only), listening on %s", bus.listen_endpoints())
        rt.beat()
        while not stop.wait(rt.idle_wait_s):
            rt.beat()
    log.info("router stopped")


def _options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help=f"endpoint to listen on (default {DEFAULT_ROUTER}, tls/127.0.0.1:7447 with --credentials); repeatable")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", default=[], help="another router to join (fleet depot), e.g. tls/depot.local:7447")
    parser.add_argument("--credentials", type=Path, metavar="DIR", help="credentials directory (biomow certs init): mutual TLS and access control")
    parser.add_argument("--identity", metavar="NAME", help="router identity in DIR (default <robot_id>.router)")
    parser.add_argument("--log-refusals", action="store_true", help="log each refusal (default: a summary every 10 s; all are counted "
                        "in router/heartbeat and router/stats)")


def _overrides(args: argparse.Namespace) -> dict:
    out: dict = {}
    bus = {}
    if args.listen:
        bus["listen"] = args.listen
    if args.connect:
        bus["connect"] = args.connect
    if bus:
        out["bus"] = bus
    if args.credentials:
        out["credentials"] = str(args.credentials)
    if args.identity:
        out["identity"] = args.identity
    if args.log_refusals:
        out["log_refusals"] = True
    return out


def cli(argv=None) -> int:
    return run_service(
        "router",
        "Run the zenoh router that the biomow services connect to. "
        "Loopback only unless --listen names another endpoint; beyond loopback it needs --credentials (TLS).",
        RouterSettings,
        main,
        argv,
        options=_options,
        option_overrides=_overrides,
        example=("log_refusals=true", "robot_id=mower2"),
    )


if __name__ == "__main__":
    exit_now(cli())
