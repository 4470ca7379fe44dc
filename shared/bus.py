"""Typed bus settings → zenoh config, and sessions that wait for their router (ARCHITECTURE §2).

Defaults: every service is a zenoh *client* of the board's router on tcp/127.0.0.1:7447,
multicast scouting off, nothing listening beyond loopback. A client that starts before its
router keeps retrying (interruptibly) until the router is up; once connected, zenoh itself
reconnects after a router restart.
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

log = logging.getLogger("biomow.bus")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


class BusError(RuntimeError):
    """The bus could not be opened: an endpoint is taken, malformed, or never came up."""


class BusSettings(BaseModel):
    """How a process joins the bus."""

    model_config = ConfigDict(extra="forbid")
    mode: Literal["client", "peer", "router"] = "client"
    connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER], description="endpoints to connect to")
    listen: list[str] | None = Field(
        default=None,
        description="endpoints to listen on; default: the router endpoint for a router, loopback:0 for a peer, none for a client",
    )
    multicast: bool = Field(default=False, description="multicast scouting (off on the robot and in tests)")
    open_timeout_s: float | None = Field(
        default=None, ge=0, description="give up if the router is not reachable in this time; None waits forever"
    )
    retry_period_s: float = Field(default=0.2, gt=0, le=10)
    extra: dict[str, Any] = Field(default_factory=dict, description="raw zenoh config paths → JSON values")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: list[str] | None) -> list[str] | None:
        for ep in value or []:
            proto, sep, addr = ep.partition("/")
            if not sep or not addr or proto not in {"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"}:
                raise ValueError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        return value

    def listen_endpoints(self) -> list[str]:
        if self.listen is not None:
            return self.listen
        if self.mode == "router":
            return list(self.connect[:1]) or [DEFAULT_ROUTER]
        return ["tcp/127.0.0.1:0"] if self.mode == "peer" else []

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config these settings describe."""
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        connect = [] if self.mode == "router" and self.listen is None else self.connect
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("listen/endpoints", json.dumps(self.listen_endpoints()))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        conf.insert_json5("connect/timeout_ms", "0")
        conf.insert_json5("connect/exit_on_failure", "false")
        conf.insert_json5(
            "connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2})
        )
        for path, value in self.extra.items():
            try:
                conf.insert_json5(path, json.dumps(value))
            except zenoh.ZError as exc:
                raise BusError(f"bus.extra[{path!r}] = {value!r} is not a valid zenoh setting: {exc}") from None
        return conf


def open_session(settings: BusSettings, stop: threading.Event | None = None) -> zenoh.Session:
    """Open a zenoh session, retrying while the router is not up yet.

    Raises:
        BusError: a listen endpoint is taken or invalid (fails at once), the wait exceeded
            ``open_timeout_s``, or ``stop`` was set while waiting.
    """
    conf = settings.to_zenoh()
    started = time.monotonic()
    attempts = 0
    while True:
        attempts += 1
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            text = str(exc)
            if "Address already in use" in text or "listener" in text.lower():
                raise BusError(
                    f"cannot listen on {settings.listen_endpoints()}: the endpoint is taken "
                    f"(is another biomow router running?). zenoh said: {text.split(' at /')[0]}"
                ) from None
            if "Unable to connect" not in text:
                raise BusError(f"cannot open the bus ({settings.mode} → {settings.connect}): {text}") from None
            waited = time.monotonic() - started
            if settings.open_timeout_s is not None and waited >= settings.open_timeout_s:
                raise BusError(
                    f"no router reachable at {settings.connect} after {waited:.1f} s; start one with `biomow router`"
                ) from None
            if attempts == 1 or attempts % 25 == 0:
                log.warning("waiting for router at %s (attempt %d)", settings.connect, attempts)
            if stop is not None and stop.wait(settings.retry_period_s):
                raise BusError("stopped while waiting for the router") from None
            if stop is None:
                time.sleep(settings.retry_period_s)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on ``host`` (for tests and for routers started on demand)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
