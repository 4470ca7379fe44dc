"""The life of a service: start → run → stop, with heartbeat, liveliness and stats.

A service's ``main(settings, stop)`` opens a :class:`Runtime` as a context manager and loops
until ``stop`` is set (SIGTERM/SIGINT set it via :mod:`shared.entrypoint`). The runtime owns
the zenoh session, the liveliness token ``<service>/alive``, a heartbeat at ≥ 2 Hz on
``<service>/heartbeat`` and a ``<service>/stats`` queryable. Subscriptions hand samples to
bounded :class:`~shared.inbox.Inbox` es; zenoh callbacks never block and never call zenoh.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from shared.bus import BusSettings, open_session
from shared.codec import DecodeError, decode, encode
from shared.inbox import Inbox, Overflow, Received
from shared.keys import Keys, check_ident
from shared.messages import Command, Heartbeat, Message, Reply, Stats
from shared.metrics import Counters, LatencyWindow

M = TypeVar("M", bound=Message)


class ServiceSettings(BaseModel):
    """Settings every service shares; each service's settings extend this."""

    model_config = ConfigDict(extra="forbid")
    robot_id: str = Field(default="mower", pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    bus: BusSettings = Field(default_factory=BusSettings)
    heartbeat_hz: float = Field(default=4.0, ge=2.0, le=100.0, description="heartbeat rate (≥ 2 Hz)")
    stall_s: float = Field(default=2.0, gt=0, le=60, description="heartbeat says 'stalled' if the worker loop made no turn for this long")
    log_level: str = Field(default="INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")


class RuntimeStateError(RuntimeError):
    """A runtime was used outside its ``with`` block, or entered twice."""


class Runtime:
    """Session, liveliness, heartbeat and stats for one service."""

    def __init__(
        self,
        service: str,
        settings: ServiceSettings,
        stop: threading.Event | None = None,
        detail: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.service = check_ident(service, "service")
        self.settings = settings
        self.keys = Keys(settings.robot_id)
        self.stop = stop or threading.Event()
        self.counters = Counters()
        self.latency = LatencyWindow()
        self.state = "starting"
        self.log = logging.getLogger(f"biomow.{service}")
        self._detail = detail or (lambda: {})
        self._inboxes: list[Inbox] = []
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._handlers: dict[str, Callable[[Command | None], Message]] = {}
        self._queries: queue.Queue = queue.Queue(maxsize=64)
        self._session: zenoh.Session | None = None
        self._phase = "new"
        self._started = time.monotonic()
        self._last_reject_log = 0.0
        self._last_beat = time.monotonic()
        self._token: Any = None

    # -- lifecycle -------------------------------------------------------------------
    def __enter__(self) -> Runtime:
        if self._phase != "new":
            raise RuntimeStateError(f"{self.service} runtime is {self._phase}; create a new one")
        self._phase = "open"
        self._session = open_session(self.settings.bus, self.stop)
        self._heartbeat_pub = self._session.declare_publisher(self.keys.heartbeat(self.service))
        self.serve(self.keys.stats(self.service), lambda _cmd: self.stats())
        self._start_thread("heartbeat", self._heartbeat_loop)
        self._start_thread("queries", self._query_loop)
        self.state = "running"
        self.log.info("started (robot=%s, bus=%s %s)", self.settings.robot_id, self.settings.bus.mode, self.settings.bus.connect)
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop background threads, undeclare everything and close the session."""
        if self._phase != "open":
            return
        self._phase = "closed"
        self.state = "stopping"
        self.stop.set()
        for thread in self._threads:
            thread.join(timeout=1.0)
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
        if self._session is not None:
            self._session.close()
        self.log.info("stopped (%s)", _fmt_counts(self.counters.snapshot()))

    @property
    def session(self) -> zenoh.Session:
        if self._phase != "open" or self._session is None:
            raise RuntimeStateError(f"{self.service} runtime is {self._phase}; use it inside `with Runtime(...)`")
        return self._session

    def _start_thread(self, name: str, target: Callable[[], None]) -> None:
        thread = threading.Thread(target=target, name=f"{self.service}-{name}", daemon=True)
        thread.start()
        self._threads.append(thread)

    # -- input ---------------------------------------------------------------------
    def inbox(
        self,
        key: str,
        maxsize: int = 8,
        overflow: Overflow = "drop-oldest",
        item: Callable[[zenoh.Sample], object | None] | None = None,
    ) -> Inbox:
        """Subscribe ``key`` into a bounded inbox.

        Args:
            item: turns a zenoh sample into what is queued (must not block; None skips the
                sample); by default a :class:`Received` with the monotonic receive time.
        """
        box = Inbox(maxsize, overflow, self.counters)
        make = item or _received

        def on_sample(sample: zenoh.Sample) -> None:
            queued = make(sample)
            if queued is not None:
                box.put(queued)

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        self._inboxes.append(box)
        return box

    def decode(self, item: Received, expected: type[M] | tuple[type[Message], ...]) -> M | None:
        """Decode a sample; a bad one is logged, counted (``rejected``, ``rejected_<why>``) and None."""
        try:
            return decode(item.payload, expected)
        except DecodeError as exc:
            self.reject(exc.reason, f"{item.key}: {exc}")
            return None

    def reject(self, reason: str, message: str) -> None:
        """Count and (rate-limited) log an input that was refused."""
        self.counters.inc("rejected")
        self.counters.inc(f"rejected_{reason}")
        now = time.monotonic()
        if now - self._last_reject_log >= 1.0:
            self._last_reject_log = now
            self.log.warning("rejected %s (%d so far)", message, self.counters.get("rejected"))

    # -- output --------------------------------------------------------------------
    def publisher(self, key: str, express: bool = False) -> Callable[[Message], None]:
        """A function that encodes and publishes a message on ``key``."""
        pub = self.session.declare_publisher(key, express=express)
        self._declared.append(pub)

        def put(message: Message) -> None:
            pub.put(encode(message))
            self.counters.inc("published")

        return put

    def serve(self, key: str, handler: Callable[[Command | None], Message]) -> None:
        """Answer queries on ``key`` from a worker thread; the query payload, if any, is a Command."""
        self._handlers[key] = handler

        def on_query(query: zenoh.Query) -> None:
            try:
                self._queries.put_nowait((key, query))
            except queue.Full:
                self.counters.inc("queries_dropped")

        self._declared.append(self.session.declare_queryable(key, on_query))

    def _query_loop(self) -> None:
        while not self.stop.is_set():
            try:
                key, query = self._queries.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                command = None
                if query.payload is not None and len(query.payload.to_bytes()):
                    command = decode(query.payload.to_bytes(), Command)
                answer = self._handlers[key](command)
            except DecodeError as exc:
                self.reject(exc.reason, f"query on {key}: {exc}")
                answer = Reply(ok=False, message=str(exc))
            except Exception as exc:  # a bad command must not kill the service
                self.log.exception("query handler on %s failed", key)
                answer = Reply(ok=False, message=f"{type(exc).__name__}: {exc}")
            try:
                query.reply(key, encode(answer))
            except zenoh.ZError as exc:
                self.log.warning("could not reply on %s: %s", key, exc)
            finally:
                query.drop()

    def own(self, entity: Any) -> Any:
        """Undeclare ``entity`` (a zenoh subscriber, token, ...) when the runtime closes."""
        self._declared.append(entity)
        return entity

    # -- health --------------------------------------------------------------------
    def beat(self) -> None:
        """Called by the worker loop on every turn; a wedged worker turns the heartbeat 'stalled'.

        The first call declares the ``<service>/alive`` liveliness token, so a peer that waits for
        the token knows this service's subscriptions are in place.
        """
        self._last_beat = time.monotonic()
        if self._token is None:
            self._token = self.own(self.session.liveliness().declare_token(self.keys.alive(self.service)))

    @property
    def health(self) -> str:
        if self.state == "running" and time.monotonic() - self._last_beat > self.settings.stall_s:
            return "stalled"
        return self.state

    def observe_latency(self, ms: float) -> None:
        self.latency.observe(ms)

    def heartbeat(self) -> Heartbeat:
        return Heartbeat(
            service=self.service,
            robot_id=self.settings.robot_id,
            time_ns=time.time_ns(),
            uptime_s=time.monotonic() - self._started,
            state=self.health,
            counters=self.counters.snapshot(),
            queue_depth=sum(len(b) for b in self._inboxes),
            latency_ms=self.latency.percentiles(),
        )

    def stats(self) -> Stats:
        return Stats(heartbeat=self.heartbeat(), detail=self._detail())

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.settings.heartbeat_hz
        while not self.stop.wait(period):
            try:
                self._heartbeat_pub.put(encode(self.heartbeat()))
            except zenoh.ZError:
                if self.stop.is_set():
                    return
            except Exception:
                self.log.exception("heartbeat failed")


def _received(sample: zenoh.Sample) -> Received:
    return Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())


def _fmt_counts(counts: dict[str, int]) -> str:
    return " ".join(f"{k}={v}" for k, v in counts.items())
