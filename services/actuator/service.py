"""The actuator service: decisions in, relay out, BladeState published, failing safe.

The relay is opened (and driven OFF) before the bus is joined and closed (OFF) after it is
left, so start-up, a missing router and shutdown are all blades-off.
"""

from __future__ import annotations

import threading
import time
from contextlib import ExitStack

import zenoh

from services.actuator.relays import Relay, make_relay
from services.actuator.safety import BladeRule, Verdict
from services.actuator.settings import ActuatorSettings
from shared.codec import DecodeError, decode
from shared.inbox import Inbox
from shared.messages import BladeState, Decision, FrameRef, Heartbeat
from shared.runtime import Runtime


class Blade:
    """Applies verdicts to the relay (and indicator) and says when BladeState is due."""

    def __init__(self, relay: Relay, indicator: Relay | None, state_hz: float) -> None:
        self.relay, self.indicator = relay, indicator
        self.period_ns = int(1e9 / state_hz)
        self.reason = "startup"
        self._published_ns = 0
        self._published: tuple[bool, str] | None = None
        self.frame: FrameRef | None = None
        self.latency_ms: float | None = None

    def apply(self, verdict: Verdict) -> None:
        if verdict.on != self.relay.on:
            self.relay.set(verdict.on)
            if self.indicator is not None:
                self.indicator.set(verdict.on)
        self.reason = verdict.reason

    def force_off(self, reason: str) -> None:
        try:
            self.relay.set(False)
        finally:
            self.reason = reason
            if self.indicator is not None:
                self.indicator.set(False)

    def due(self, now_ns: int) -> bool:
        return self._published != (self.relay.on, self.reason) or now_ns - self._published_ns >= self.period_ns

    def published(self, now_ns: int) -> None:
        self._published_ns, self._published = now_ns, (self.relay.on, self.reason)


def main(settings: ActuatorSettings, stop: threading.Event | None = None) -> None:
    """Drive the blade until ``stop`` is set."""
    stop = stop or threading.Event()
    with ExitStack() as stack:
        relay = stack.enter_context(make_relay(settings.relay))
        indicator = stack.enter_context(make_relay(settings.indicator)) if settings.indicator else None
        blade = Blade(relay, indicator, settings.state_hz)
        rule = BladeRule(settings.safety, started_ns=time.monotonic_ns())
        detail = lambda: {"on": relay.on, "reason": blade.reason, "relay": settings.relay.type}  # noqa: E731
        rt = stack.enter_context(Runtime("actuator", settings, stop, detail=detail))
        publish = rt.publisher(rt.keys.blade_state, express=True)
        decisions = rt.inbox(rt.keys.decision, maxsize=32, overflow="drop-oldest")
        heartbeats = Inbox(64, "drop-oldest")
        for service in settings.safety.watch:
            rt.own(rt.session.declare_subscriber(rt.keys.heartbeat(service), _enqueue(heartbeats, service)))
            rt.own(rt.session.liveliness().declare_subscriber(rt.keys.alive(service), _liveliness(rule, service), history=True))

        def send() -> None:
            """Publish the relay's actual state, with the last decision's frame and latency."""
            now = time.monotonic_ns()
            publish(
                BladeState(
                    robot_id=settings.robot_id, on=relay.on, reason=blade.reason, time_ns=time.time_ns(),
                    frame=blade.frame, latency_ms=blade.latency_ms,
                )
            )
            blade.published(now)

        try:
            while not stop.is_set():
                rt.beat()
                try:
                    _turn(rt, rule, blade, decisions, heartbeats, settings, send)
                except Exception:
                    rt.counters.inc("faults")
                    rt.log.exception("actuator loop failed; blades off")
                    blade.force_off("fault")
                    send()
                    stop.wait(settings.tick_s)
        finally:
            blade.force_off("shutdown")
            try:
                send()
            except zenoh.ZError:
                pass


def _turn(rt: Runtime, rule: BladeRule, blade: Blade, decisions: Inbox, heartbeats: Inbox, settings: ActuatorSettings, send) -> None:
    """One loop turn: take every queued input in order, apply the rule, publish if due."""
    batch = decisions.get_batch(32, timeout=settings.tick_s)
    for service, payload, rx_ns in heartbeats.get_batch(64, timeout=0):
        try:
            beat = decode(payload, Heartbeat)
        except DecodeError as exc:
            rt.reject(exc.reason, f"{service} heartbeat: {exc}")
            continue
        if beat.state == "running":
            rule.heartbeat(service, rx_ns)
    for item in batch:
        decision = rt.decode(item, Decision)
        if decision is None:
            rule.malformed()
            blade.apply(rule.verdict(time.monotonic_ns()))
            send()
            continue
        rule.decision(decision, item.recv_mono_ns)
        blade.apply(rule.verdict(time.monotonic_ns()))
        blade.frame = decision.frame
        blade.latency_ms = (time.monotonic_ns() - decision.frame.capture_mono_ns) / 1e6
        rt.observe_latency(blade.latency_ms)
        rt.counters.inc("processed")
        send()  # every decision is answered: closed-loop users (the sim) wait for it
    blade.apply(rule.verdict(time.monotonic_ns()))
    if blade.due(time.monotonic_ns()):
        send()


def _enqueue(box: Inbox, service: str):
    def on_sample(sample: zenoh.Sample) -> None:
        box.put((service, sample.payload.to_bytes(), time.monotonic_ns()))

    return on_sample


def _liveliness(rule: BladeRule, service: str):
    def on_token(sample: zenoh.Sample) -> None:
        rule.liveliness(service, sample.kind == zenoh.SampleKind.PUT)

    return on_token
