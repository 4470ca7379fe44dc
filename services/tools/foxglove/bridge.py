"""The live bridge: an observer session on the bus, a Foxglove WebSocket server, and a worker between.

Subscriber callbacks only copy the payload and its receive time into bounded inboxes
(ARCHITECTURE §2): frames into a two-slot drop-oldest one (a viewer wants the newest frame, and
a slow Foxglove must never hold up the bus), everything else into a larger drop-oldest one. One
worker thread decodes, converts (:class:`~services.tools.foxglove.convert.Converter`: a rarity
map also becomes annotations over the camera image and spots on the lawn) and logs to the
Foxglove channels; a second thread asks ``<service>/stats`` at ``stats_hz``, so a service that
is slow to answer never delays frames. The server offers no capability: Foxglove can watch, but
cannot publish, call services or set parameters through it — nothing here can turn a blade on.
Its published port is an :class:`~services.tools.foxglove.gate.OriginGate`: a browser page of
another origin gets no handshake, so no camera frame (issue 26.5).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

import foxglove
import zenoh

from services.tools.foxglove.convert import Converter, SchemaSpec
from services.tools.foxglove.gate import OriginGate, OriginPolicy, loopback_certificate
from services.tools.foxglove.options import FoxgloveOptions
from services.tools.observer import LOOPBACK, serve_url
from shared.bus import BusError, open_session
from shared.codec import DecodeError, decode
from shared.inbox import Inbox
from shared.keys import SERVICES, Keys
from shared.lifecycle import Lifecycle
from shared.messages import BladeState, Decision, Frame, Heartbeat, Message, Pose, RarityMap, Stats
from shared.metrics import Counters
from shared.runtime import PayloadLimits

log = logging.getLogger("biomow.foxglove")


class FoxgloveBridge(Lifecycle):
    """``with FoxgloveBridge(options) as bridge:`` serves ``bridge.url`` until the block ends.

    The server is up at once, with the robot's channels advertised, and the bus is joined in the
    background, so Foxglove connects (and shows empty channels) while the router is still away.

    Raises:
        OSError: on entry, when the WebSocket cannot be served (port taken, not this machine's address).
    """

    what = "the Foxglove bridge"

    def __init__(self, options: FoxgloveOptions) -> None:
        self.options = options
        self.keys = Keys(options.robot_id)
        self.counters = Counters()
        self.limits = PayloadLimits()
        self.bus_error: str | None = None
        self._frames = Inbox(2, "drop-oldest", self.counters)
        self._inbox = Inbox(512, "drop-oldest", self.counters)
        self._context = foxglove.Context()
        self._convert = Converter()  # used by the worker thread only
        self._channels: dict[str, tuple[foxglove.Channel, str]] = {}
        self._server: Any = None
        self._gate: OriginGate | None = None
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        """The SDK's server on a loopback port of its own (TLS), the gate on the published one."""
        cert, key = loopback_certificate()
        try:
            self._server = foxglove.start_server(
                name=f"biomow {self.options.robot_id}", host=LOOPBACK, port=0,
                context=self._context, capabilities=[], tls_cert=cert, tls_key=key,
            )
        except RuntimeError as exc:  # FoxgloveError: the bind failed
            reason = str(exc).removeprefix("FoxgloveError: ")
            raise OSError(f"cannot serve Foxglove on {LOOPBACK}: {reason}") from None
        policy = OriginPolicy(self.options.host, self.options.allow_origins)
        self._gate = OriginGate(self.options.host, self.options.port, self._server.port, cert, policy, self.counters)
        try:
            self._gate.start()
        except OSError as exc:
            self._server.stop()
            reason = os.strerror(exc.errno) if exc.errno else str(exc)
            raise OSError(f"cannot serve Foxglove on {self.options.host}:{self.options.port}: {reason}") from None
        self._declare_known_channels()
        self._start_thread(self._run, "foxglove-bus")

    def _close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5)
        if self._gate is not None:
            self._gate.close()
        self._server.stop()

    @property
    def port(self) -> int:
        """The published port (the gate's)."""
        return self._gate.port

    @property
    def url(self) -> str:
        return serve_url("ws", self.options.host, self.port)

    def wait_connected(self, timeout: float) -> bool:
        """Whether the bus session is open and subscribed within ``timeout`` seconds."""
        return self._connected.wait(timeout)

    def _start_thread(self, target, name: str, *args: object) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    # -- channels ------------------------------------------------------------------------------
    def _declare_known_channels(self) -> None:
        """The robot's topics, advertised before their first message so layouts find them."""
        known: list[tuple[str, type[Message]]] = [
            (self.keys.frame, Frame), (self.keys.pose, Pose), (self.keys.decision, Decision), (self.keys.rarity, RarityMap),
            (self.keys.blade_state, BladeState),
        ]
        known += [(self.keys.heartbeat(s), Heartbeat) for s in SERVICES]
        if self.options.stats_hz > 0:
            known += [(self.keys.stats(s), Stats) for s in SERVICES]
        for key, cls in known:
            for topic, spec in Converter.topics(key, cls):
                self._channel(topic, spec)

    def _channel(self, topic: str, spec: SchemaSpec) -> foxglove.Channel | None:
        """The channel of ``topic``; None when it already carries another schema (one schema per topic)."""
        found = self._channels.get(topic)
        if found is not None:
            channel, name = found
            if name != spec.name:
                self.counters.inc("rejected_schema")
                log.debug("%s carries %s; a %s on it is not shown", topic, name, spec.name)
                return None
            return channel
        schema = foxglove.Schema(name=spec.name, encoding=spec.encoding, data=spec.data)
        channel = foxglove.Channel(topic, schema=schema, message_encoding=spec.message_encoding, context=self._context)
        self._channels[topic] = (channel, spec.name)
        return channel

    # -- bus side ------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            session = open_session(self.options.bus, self._stop)
        except BusError as exc:
            if not self._stop.is_set():
                self.bus_error = str(exc)
                log.error("%s", exc)
            return
        declared: list[Any] = []
        try:
            declared = self._declare(session)
            self._connected.set()
            log.info("watching %s as %s", self.keys.everything, self.options.identity or "a plain loopback client")
            if self.options.stats_hz > 0:
                self._start_thread(self._poll_stats, "foxglove-stats", session)
            while not self._stop.is_set():
                frame = self._frames.get(timeout=0.0)
                if frame is not None:
                    self._show(*frame)
                for item in self._inbox.get_batch(64, timeout=0.02):
                    self._show(*item)
        finally:
            self._connected.clear()
            for entity in reversed(declared):
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            session.close()

    def _declare(self, session: zenoh.Session) -> list[Any]:
        def subscribe(key: str, inbox: Inbox, expected: type[Message]):
            limit = self.limits.for_key(key)

            def on_sample(sample: zenoh.Sample) -> None:
                if len(sample.payload) > limit:
                    self.counters.inc("rejected_oversized")
                    return
                inbox.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns(), expected))

            return session.declare_subscriber(key, on_sample)

        return [
            subscribe(self.keys.frame, self._frames, Frame),
            subscribe(self.keys.pose, self._inbox, Pose),
            subscribe(self.keys.decision, self._inbox, Decision),
            subscribe(self.keys.rarity, self._inbox, RarityMap),
            subscribe(self.keys.blade_state, self._inbox, BladeState),
            subscribe(f"{self.keys.root}/*/heartbeat", self._inbox, Heartbeat),
        ]

    def _poll_stats(self, session: zenoh.Session) -> None:
        period = 1.0 / self.options.stats_hz
        key = f"{self.keys.root}/*/stats"
        while not self._stop.wait(period):
            try:
                replies = list(session.get(key, timeout=min(1.0, period)))
            except zenoh.ZError:
                continue
            for reply in replies:
                if reply.ok is not None:
                    self._inbox.put((str(reply.ok.key_expr), reply.ok.payload.to_bytes(), time.time_ns(), Stats))

    def _show(self, key: str, payload: bytes, log_ns: int, expected: type[Message]) -> None:
        """Decode, check it belongs on ``key``, convert and log one sample."""
        try:
            message = decode(payload, expected)
        except DecodeError as exc:
            self.counters.inc("rejected")
            log.debug("%s rejected: %s", key, exc)
            return
        if not self._belongs(key, message):
            self.counters.inc("rejected")
            log.debug("%s: a %s of another robot or service is not shown", key, message.SCHEMA)
            return
        for n, (topic, converted) in enumerate(self._convert(key, message)):
            channel = self._channel(topic, converted.schema)
            if channel is None:
                continue
            channel.log(converted.data, log_time=log_ns)
            if n == 0:  # the message itself; what else it became is not counted again
                self.counters.inc("processed")

    def _belongs(self, key: str, message: Message) -> bool:
        if isinstance(message, Heartbeat):
            return message.robot_id == self.options.robot_id and key == self.keys.heartbeat(message.service)
        if isinstance(message, Stats):
            return message.heartbeat.robot_id == self.options.robot_id and key == self.keys.stats(message.heartbeat.service)
        robot = getattr(message, "robot_id", None) or getattr(getattr(message, "frame", None), "robot_id", None)
        return robot in (None, self.options.robot_id)
