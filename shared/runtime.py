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
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from shared.bus import BusSettings, open_session
from shared.codec import DecodeError, decode, encode
from shared.inbox import Inbox, Overflow, Received
from shared.keys import IDENT, Keys, check_ident
from shared.lifecycle import Lifecycle
from shared.messages import Command, Frame, FrameRef, Heartbeat, Message, Reply, ServiceStats, Stats
from shared.metrics import Counters, LatencyWindow, SeqGaps

M = TypeVar("M", bound=Message)


MiB = 1024 * 1024


class PayloadLimits(BaseModel):
    """The largest payload a service takes per kind of key, checked before anything is decoded.

    Decoding is the one step whose cost the sender controls; a bound per key keeps every loop
    turn short (the actuator's deadman must not wait behind a 15 MB heartbeat). Larger samples
    are dropped in the subscriber callback and counted as ``rejected_oversized``.
    """

    model_config = ConfigDict(extra="forbid")
    frame: int = Field(default=8 * MiB, ge=1024, le=64 * MiB, description="camera/frame (a 4K JPEG fits)")
    embedding: int = Field(default=1 * MiB, ge=1024, le=64 * MiB, description="embedder/embedding")
    decision: int = Field(default=16 * 1024, ge=1024, le=64 * MiB, description="density/decision")
    heartbeat: int = Field(default=64 * 1024, ge=1024, le=64 * MiB, description="<service>/heartbeat")
    pose: int = Field(default=4096, ge=1024, le=64 * MiB, description="localisation/pose (a Pose is ~150 bytes)")
    other: int = Field(default=16 * MiB, ge=1024, le=64 * MiB, description="every other key (blade/state, stats, recorder's **)")

    def for_key(self, key: str) -> int:
        """The limit for a subscribed key expression (matched on its last two chunks)."""
        tail = key.rstrip("/").split("/")[-2:]
        if tail == ["camera", "frame"]:
            return self.frame
        if tail == ["embedder", "embedding"]:
            return self.embedding
        if tail == ["density", "decision"]:
            return self.decision
        if tail[-1:] == ["heartbeat"]:
            return self.heartbeat
        if tail == ["localisation", "pose"]:
            return self.pose
        return self.other


def next_beat_due(due: float, now: float, period: float) -> float:
    """When the beat after the one due at ``due`` is due, given it was sent at ``now``.

    On schedule (start + k periods), so waiting ``period`` after each send does not slow the
    rate by the send's own time; a beat that went out more than a period late starts the
    schedule again from ``now`` instead of sending the missed ones back to back.
    """
    following = due + period
    return following if following > now else now + period


class ServiceSettings(BaseModel):
    """Settings every service shares; each service's settings extend this."""

    model_config = ConfigDict(extra="forbid")
    robot_id: str = Field(default="mower", pattern=IDENT)
    bus: BusSettings = Field(default_factory=BusSettings)
    heartbeat_hz: float = Field(
        default=2.0, ge=2.0, le=100.0,
        description="heartbeat rate (≥ 2 Hz, the contract's floor: every beat is sent, routed and "
        "recorded, so each extra one costs every process CPU; docs/bench-pipeline.md)",
    )
    stall_s: float = Field(default=2.0, gt=0, le=60, description="heartbeat says 'stalled' if the worker loop made no turn for this long")
    log_level: str = Field(default="INFO", pattern=r"^(DEBUG|INFO|WARNING|ERROR)$")
    max_payload_bytes: PayloadLimits = Field(default_factory=PayloadLimits)


class RuntimeStateError(RuntimeError):
    """A runtime was used outside its ``with`` block, or entered twice."""


class Runtime(Lifecycle):
    """Session, liveliness, heartbeat and stats for one service.

    Args:
        detail: what the service adds to its ``<service>/stats`` answer (its own model of
            :data:`~shared.messages.ServiceStats`), called on the queries thread.
    """

    def __init__(
        self,
        service: str,
        settings: ServiceSettings,
        stop: threading.Event | None = None,
        detail: Callable[[], ServiceStats] | None = None,
    ) -> None:
        self.service = check_ident(service, "service")
        self.settings = settings
        self.keys = Keys(settings.robot_id)
        self.stop = stop or threading.Event()
        self.counters = Counters()
        self.latency = LatencyWindow()
        self.state = "starting"
        self.log = logging.getLogger(f"biomow.{service}")
        self._detail = detail
        self._inboxes: list[Inbox] = []
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._handlers: dict[str, Callable[[Command | None], Message]] = {}
        self._queries: queue.Queue = queue.Queue(maxsize=64)
        self._session: zenoh.Session | None = None
        self.what = f"{self.service} runtime"
        self._started = time.monotonic()
        self._last_reject_log = 0.0
        self._callback_rejects: deque[str] = deque(maxlen=8)
        self._seq_gaps = SeqGaps(self.counters)
        self._last_beat = time.monotonic()
        self._token: Any = None

    # -- lifecycle -------------------------------------------------------------------
    state_error = RuntimeStateError

    def _open(self) -> None:
        self._session = open_session(self.settings.bus, self.stop)
        self._heartbeat_pub = self._session.declare_publisher(self.keys.heartbeat(self.service))
        self.serve(self.keys.stats(self.service), lambda _cmd: self.stats())
        self._start_thread("heartbeat", self._heartbeat_loop)
        self._start_thread("queries", self._query_loop)
        self.state = "running"
        self.log.info("started (robot=%s, bus=%s %s)", self.settings.robot_id, self.settings.bus.mode, self.settings.bus.connect)

    def _close(self) -> None:
        """Stop background threads, undeclare everything and close the session."""
        self.state = "stopping"
        self.stop.set()
        self._wake_waiters()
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
        max_bytes: int | None = None,
        oversized: object | None = None,
    ) -> Inbox:
        """Subscribe ``key`` into a bounded inbox.

        Args:
            item: turns a zenoh sample into what is queued (must not block; None skips the
                sample); by default a :class:`Received` with the monotonic receive time.
            max_bytes: larger samples are dropped before they are copied or queued and
                counted as ``rejected_oversized``; by default the settings' limit for ``key``.
            oversized: queued in place of each such sample, so the worker sees, in order with
                everything else, that something too large arrived (None: nothing is queued).
        """
        box = Inbox(maxsize, overflow, self.counters)
        if self.stop.is_set():
            box.stop_waiting()
        on_oversized = None if oversized is None else (lambda: box.put(oversized))
        on_sample = self.sample_handler(key, box.put, item, max_bytes, on_oversized)

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        self._inboxes.append(box)
        return box

    def sample_handler(
        self,
        key: str,
        put: Callable[[object], None],
        item: Callable[[zenoh.Sample], object | None] | None = None,
        max_bytes: int | None = None,
        on_oversized: Callable[[], None] | None = None,
    ) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback that refuses oversized samples, then hands ``item(sample)`` to ``put``.

        ``put`` must not block (an :meth:`Inbox.put`). Refusals are counted here and logged
        later by the heartbeat thread, so the callback never waits on a log handler.
        """
        limit = self.settings.max_payload_bytes.for_key(key) if max_bytes is None else max_bytes
        make = item or _received

        def on_sample(sample: zenoh.Sample) -> None:
            size = len(sample.payload)
            if size > limit:
                self.counters.inc("rejected")
                self.counters.inc("rejected_oversized")
                self._callback_rejects.append(f"{sample.key_expr}: payload of {size} bytes exceeds the limit of {limit}")
                if on_oversized is not None:
                    on_oversized()
                return
            queued = make(sample)
            if queued is not None:
                put(queued)

        return on_sample

    def decode(self, item: Received, expected: type[M] | tuple[type[Message], ...]) -> M | None:
        """Decode a sample; a bad one is logged, counted (``rejected``, ``rejected_<why>``) and None.

        Messages about a frame also feed the per-stream sequence check, so samples that never
        arrived (lost in transit, or dropped upstream) are counted as ``missing``.
        """
        try:
            message = decode(item.payload, expected)
        except DecodeError as exc:
            self.reject(exc.reason, f"{item.key}: {exc}")
            return None
        ref = message.ref if isinstance(message, Frame) else getattr(message, "frame", None)
        if isinstance(ref, FrameRef):
            self._seq_gaps.observe(item.key, ref)
        return message

    def reject(self, reason: str, message: str) -> None:
        """Count and (rate-limited) log an input that was refused."""
        self.counters.inc("rejected")
        self.counters.inc(f"rejected_{reason}")
        self.reject_logged(message)

    def reject_logged(self, message: str) -> None:
        """Log a refusal at most once a second (the counters say how many there were)."""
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
            item = self._queries.get()  # blocks until a query or the stop sentinel: no idle turns
            if item is None:
                return
            key, query = item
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
    def idle_wait_s(self) -> float:
        """How long a worker may block waiting for input: a quarter of ``stall_s`` (0.5 s by default).

        Long enough that an idle service wakes a few times a second at most, short enough that
        its heartbeat never reads 'stalled'; the stop event ends the wait at once (its inboxes
        stop waiting), so shutdown does not wait for it.
        """
        return self.settings.stall_s / 4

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
        """The ``<service>/stats`` answer: the heartbeat and, if the service gave one, its typed detail."""
        return Stats(heartbeat=self.heartbeat(), detail=self._detail() if self._detail is not None else None)

    def _heartbeat_loop(self) -> None:
        period = 1.0 / self.settings.heartbeat_hz
        try:
            self._beat_until_stopped(period)
        finally:
            self._wake_waiters()

    def _wake_waiters(self) -> None:
        """Once stopped: every inbox stops waiting and the queries thread ends, without a polling turn."""
        for box in self._inboxes:
            box.stop_waiting()
        try:
            self._queries.put_nowait(None)
        except queue.Full:
            pass  # the queries thread is busy and sees the stop event after this query

    def _beat_until_stopped(self, period: float) -> None:
        """Beats on a fixed schedule (see :func:`next_beat_due`), so the rate is the setting's."""
        due = time.monotonic() + period
        while not self.stop.wait(max(0.0, due - time.monotonic())):
            if self._callback_rejects:
                self.reject_logged(self._callback_rejects.pop())
                self._callback_rejects.clear()
            try:
                self._heartbeat_pub.put(encode(self.heartbeat()))
            except zenoh.ZError:
                if self.stop.is_set():
                    return
            except Exception:
                self.log.exception("heartbeat failed")
            due = next_beat_due(due, time.monotonic(), period)


def _received(sample: zenoh.Sample) -> Received:
    return Received(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())


def _fmt_counts(counts: dict[str, int]) -> str:
    return " ".join(f"{k}={v}" for k, v in counts.items())
