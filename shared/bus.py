"""Typed bus settings → zenoh config, and sessions that wait for their router (ARCHITECTURE §2).

Defaults: every service is a zenoh *client* of the board's router on tcp/127.0.0.1:7447,
multicast scouting off, nothing listening beyond loopback. A client that starts before its
router keeps retrying (interruptibly) until the router is up; once connected, zenoh itself
reconnects after a router restart.

Secure bus (docs/security.md): ``tls`` makes every link mutual TLS with the given CA and
certificate (zenoh's ``transport.link.tls``, plain TCP switched off), ``usrpwd`` adds zenoh's
user/password authentication, and ``access_control`` is the router's ACL (built from a
credentials directory by :mod:`shared.security`). An endpoint beyond loopback without TLS or
user/password is refused: whoever can put a ``mow`` decision can start the blades.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

log = logging.getLogger("biomow.bus")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
DEFAULT_SECURE_ROUTER = "tls/127.0.0.1:7447"
#: link protocols that carry neither encryption nor peer authentication of their own.
PLAIN = {"tcp", "udp", "ws", "unixsock-stream"}


#: top-level zenoh config sections that bus.extra must not touch: the checked settings own them.
GUARDED_PATHS = {"listen", "connect", "scouting", "transport", "access_control", "mode"}


class BusError(RuntimeError):
    """The bus could not be opened: an endpoint is taken, malformed, or never came up."""


def check_private(path: Path, what: str) -> None:
    """Refuse a secret (private key, password) that others on the board can read, as ssh does.

    Raises:
        ValueError: the file's mode grants group or others any access.
    """
    mode = Path(path).stat().st_mode & 0o777
    if mode & 0o077:
        raise ValueError(f"{what}: {path} is open to other users (mode {mode:o}); make it private: chmod 600 {path}")


class TlsSettings(BaseModel):
    """Mutual TLS on every link: trust ``root_ca``, present ``certificate`` (its common name is the identity)."""

    model_config = ConfigDict(extra="forbid")
    root_ca: Path = Field(description="CA certificate (PEM) that signs every biomow identity")
    certificate: Path = Field(description="this process's certificate (PEM)")
    private_key: Path = Field(description="its private key (PEM, mode 0600)")
    verify_name: bool = Field(default=True, description="check that a router's certificate names the host connected to")

    @model_validator(mode="after")
    def _files_exist(self) -> TlsSettings:
        for name in ("root_ca", "certificate", "private_key"):
            path = getattr(self, name)
            if not Path(path).is_file():
                raise ValueError(f"tls.{name}: {path} does not exist; create credentials with `biomow certs init DIR`")
        check_private(self.private_key, "tls.private_key")
        return self


class UserPasswordSettings(BaseModel):
    """zenoh's user/password authentication (``transport.auth.usrpwd``) where certificates are not wanted.

    It authenticates but does not encrypt: use it on loopback or together with ``tls``.
    """

    model_config = ConfigDict(extra="forbid")
    user: str = Field(min_length=1, description="user name (the ACL subject)")
    password_file: Path = Field(description="file holding the password (mode 0600)")
    dictionary_file: Path | None = Field(default=None, description="router: `user:password` lines it accepts")

    @model_validator(mode="after")
    def _secrets_private(self) -> UserPasswordSettings:
        for name in ("password_file", "dictionary_file"):
            path = getattr(self, name)
            if path is not None and Path(path).is_file():  # a missing file is reported when it is read
                check_private(path, f"usrpwd.{name}")
        return self

    def password(self) -> str:
        try:
            return Path(self.password_file).read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise BusError(f"usrpwd.password_file {self.password_file}: {exc.strerror}") from None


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
    tls: TlsSettings | None = Field(default=None, description="mutual TLS on every link (tls/ endpoints only)")
    usrpwd: UserPasswordSettings | None = Field(default=None, description="zenoh user/password authentication")
    access_control: dict[str, Any] | None = Field(
        default=None, description="a router's zenoh access_control object (see shared.security.acl)"
    )
    extra: dict[str, Any] = Field(default_factory=dict, description="raw zenoh config paths → JSON values")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, value: list[str] | None) -> list[str] | None:
        for ep in value or []:
            proto, sep, addr = ep.partition("/")
            if not sep or not addr or proto not in {"tcp", "udp", "tls", "quic", "unixsock-stream", "ws"}:
                raise ValueError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        return value

    @model_validator(mode="after")
    def _secure_beyond_loopback(self) -> BusSettings:
        guarded = [path for path in self.extra if path.strip("/").split("/")[0] in GUARDED_PATHS]
        if guarded:
            raise ValueError(
                f"bus.extra may not set {guarded}: endpoints, scouting, transport security and access control "
                "go through bus.listen/connect/multicast/tls/usrpwd/access_control, which are checked"
            )
        endpoints = [*self.connect, *self.listen_endpoints()]
        if self.tls is not None:
            plain = [ep for ep in endpoints if ep.partition("/")[0] in PLAIN]
            if plain:
                raise ValueError(f"bus.tls is set but {plain} are not TLS; use e.g. {DEFAULT_SECURE_ROUTER}")
        else:
            # user/password authenticates but does not encrypt: beyond loopback a link needs TLS.
            remote = [ep for ep in endpoints if not _loopback(ep)]
            if remote:
                raise ValueError(
                    f"{remote} reach beyond loopback without TLS; anyone there could start the blades or read and "
                    "alter the bus. Set bus.tls (biomow certs init DIR), see docs/security.md"
                )
        return self

    @property
    def secure(self) -> bool:
        """Whether links are authenticated (TLS certificates or user/password)."""
        return self.tls is not None or self.usrpwd is not None

    def listen_endpoints(self) -> list[str]:
        if self.listen is not None:
            return self.listen
        if self.mode == "router":
            return list(self.connect[:1]) or [DEFAULT_SECURE_ROUTER if self.tls else DEFAULT_ROUTER]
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
        if self.tls is not None:
            tls = {
                "root_ca_certificate": str(self.tls.root_ca),
                "connect_certificate": str(self.tls.certificate),
                "connect_private_key": str(self.tls.private_key),
                "enable_mtls": True,
                "verify_name_on_connect": self.tls.verify_name,
            }
            if self.listen_endpoints():
                tls |= {"listen_certificate": str(self.tls.certificate), "listen_private_key": str(self.tls.private_key)}
            conf.insert_json5("transport/link/tls", json.dumps(tls))
            conf.insert_json5("transport/link/protocols", json.dumps(["tls", "quic"]))
        if self.usrpwd is not None:
            auth = {"user": self.usrpwd.user, "password": self.usrpwd.password()}
            if self.usrpwd.dictionary_file is not None:
                auth["dictionary_file"] = str(self.usrpwd.dictionary_file)
            conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        if self.access_control is not None:
            try:
                conf.insert_json5("access_control", json.dumps(self.access_control))
            except zenoh.ZError as exc:
                raise BusError(f"bus.access_control is not a valid zenoh access_control object: {exc}") from None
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


def _loopback(endpoint: str) -> bool:
    """Whether an endpoint stays on this machine (loopback address, localhost, or a unix socket)."""
    proto, _, addr = endpoint.partition("/")
    if proto == "unixsock-stream":
        return True
    return is_loopback_host(addr.split("#")[0].rsplit(":", 1)[0].strip("[]"))


def is_loopback_host(host: str) -> bool:
    """Whether a host name or address stays on this machine (``localhost``, 127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """An unused TCP port on ``host`` (for tests and for routers started on demand)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
