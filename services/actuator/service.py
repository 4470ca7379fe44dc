"""The actuator service: decisions in, relay out, BladeState published, failing safe.

The relay is opened (and driven OFF) before the bus is joined and closed (OFF) after it is
left, so start-up, a missing router and shutdown are all blades-off.

The loop turns when an input arrives (a decision, or a watched service's liveliness changing)
and otherwise exactly when the rule's next time limit passes, the periodic BladeState is due or
the watchdog wants its next kick (see :func:`turn_wait_s`): a mowing actuator turns about twice
per decision, not 50 times a second, and still switches OFF the moment a limit passes. While the
blade is off the watchdog's kicks are idle ones (:mod:`services.actuator.watchdog`), so an idle
mower's actuator wakes twice a second.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import ExitStack

import zenoh

from services.actuator.relays import Relay, make_relay
from shared.blade_rule import BladeRule, BladeVerdict, RelayHold
from services.actuator.settings import ActuatorSettings
from services.actuator.spots import PoseFeed, SpotGuard, judge
from services.actuator.watchdog import Kicker
from shared.codec import DecodeError, decode
from shared.inbox import Inbox, put_then_wake
from shared.messages import ActuatorStats, BladeState, Decision, FrameRef, Heartbeat, MowerState
from shared.runtime import Runtime
from shared.sdnotify import SystemdNotifier


#: what the decision inbox holds in place of a payload too large to decode (already counted).
OVERSIZED = object()
#: OFF reasons whose end the loop is not woken for: a heartbeat coming back is taken in at the
#: next turn (heartbeats wake nothing; they arrive 4 times a second), so while this holds the loop
#: turns every ``tick_s``. Every other OFF ends at one of the rule's time limits or with an input.
TICK_WHILE_OFF = frozenset({"heartbeat"})
#: the shortest wait between turns (a limit that has just passed never makes the loop spin).
MIN_WAIT_S = 0.001
#: the verdict while the watchdog parent reads no kicks: nobody outside the loop could stop a frozen one.
FROZEN_PARENT = BladeVerdict(False, "watchdog")


class Blade:
    """Applies verdicts to the relay (and indicator) and says when BladeState is due.

    Every switch, whatever made it, goes through here and is told to the :class:`RelayHold`, so
    the minimum off time follows a fault's OFF as it follows the rule's.
    """

    def __init__(self, relay: Relay, indicator: Relay | None, state_hz: float, hold: RelayHold, counters=None) -> None:
        self.relay, self.indicator, self.hold, self.counters = relay, indicator, hold, counters
        self.period_ns = int(1e9 / state_hz)
        self.reason = "startup"
        self._published_ns = 0
        self._published: tuple[bool, str, bool] | None = None
        self.ground = False  # the latest verdict was judged by the ground rule (BladeState.ground)
        self.frame: FrameRef | None = None
        self.latency_ms: float | None = None

    def admit(self, verdict: BladeVerdict, now_ns: int) -> BladeVerdict:
        """The verdict as the relay may follow it now (an ON held back by the off time or the switch bound is OFF)."""
        return self.hold.admit(verdict, self.relay.on, now_ns)

    def apply(self, verdict: BladeVerdict) -> None:
        """Switch to an admitted verdict (see :meth:`admit`)."""
        if verdict.on != self.relay.on:
            try:
                self.relay.set(verdict.on)
            finally:
                self._switched()
            if self.indicator is not None:
                self.indicator.set(verdict.on)
        elif verdict.reason == "chatter" and self.reason != "chatter" and self.counters is not None:
            self.counters.inc("relay_chatter")  # an episode of ONs held back by safety.max_on_per_min
        self.reason = verdict.reason

    def _switched(self) -> None:
        self.hold.switched(self.relay.on, time.monotonic_ns())
        if self.counters is not None:
            self.counters.inc("relay_switches")

    def keep_alive(self, now_ns: int) -> int:
        """Pulse the relay's keep-alive driver (and the indicator's) when due; nothing while off.

        Returns how many of the blade relay's pulses came too late (its driver had dropped it).
        """
        lapses = self.relay.lapses
        for relay in (self.relay, self.indicator):
            due = None if relay is None else relay.next_pulse_ns()
            if due is not None and now_ns >= due:
                relay.pulse(now_ns)
        return self.relay.lapses - lapses

    def next_pulse_ns(self) -> int | None:
        """When the next keep-alive pulse is due; None: none needed."""
        due = [t for t in (self.relay.next_pulse_ns(), self.indicator and self.indicator.next_pulse_ns()) if t]
        return min(due, default=None)

    def force_off(self, reason: str) -> None:
        was_on = self.relay.on
        try:
            self.relay.set(False)
        finally:
            if was_on:
                self._switched()
            self.reason = reason
            if self.indicator is not None:
                self.indicator.set(False)

    def due(self, now_ns: int) -> bool:
        return self._published != (self.relay.on, self.reason, self.ground) or now_ns - self._published_ns >= self.period_ns

    def next_due_ns(self) -> int:
        """When the next periodic BladeState falls due (a change is due at once, via :meth:`due`)."""
        return self._published_ns + self.period_ns

    def published(self, now_ns: int) -> None:
        self._published_ns, self._published = now_ns, (self.relay.on, self.reason, self.ground)


class ParentReport:
    """Says once per episode that the watchdog parent stopped reading kicks, and when it reads again."""

    def __init__(self, rt: Runtime, timeout_s: float) -> None:
        self.rt, self.timeout_s = rt, timeout_s
        self.frozen = False

    def report(self, frozen: bool) -> None:
        if frozen and not self.frozen:
            self.rt.counters.inc("watchdog_parent_frozen")
            self.rt.log.error("the watchdog parent has read no kick for %.2f s (stopped or wedged): the loop is "
                              "unsupervised, blades off until it reads again", self.timeout_s)
        elif self.frozen and not frozen:
            self.rt.log.warning("the watchdog parent reads kicks again; blades may go on")
        self.frozen = frozen


def main(
    settings: ActuatorSettings,
    stop: threading.Event | None = None,
    kick: Kicker | None = None,
    watchdog_fired: int = 0,
) -> None:
    """Drive the blade until ``stop`` is set.

    Args:
        kick: called on every loop turn to tell the watchdog parent the loop is alive (armed
            before the relay goes on, idle once it is off); when it returns False (the parent is
            gone) the blade goes off and the loop stops. None: no parent, no systemd.
        watchdog_fired: how often the watchdog has killed earlier loops (0 for the first one);
            reported as the counter ``watchdog_fired`` and as the start-up reason ``watchdog``.
    """
    stop = stop or threading.Event()
    kick = kick or Kicker(None, settings.watchdog.timeout_s, SystemdNotifier(None))
    with ExitStack() as stack:
        relay = stack.enter_context(make_relay(settings.relay))
        indicator = stack.enter_context(make_relay(settings.indicator)) if settings.indicator else None
        hold = RelayHold(settings.safety.min_off_s, settings.safety.max_on_per_min)
        rule = BladeRule(settings.safety, startup_reason="watchdog" if watchdog_fired else "startup",
                         ground=settings.spots.ground if settings.spots is not None else None)
        blade: Blade | None = None
        detail = lambda: ActuatorStats(on=relay.on, reason=blade.reason if blade else "startup", relay=settings.relay.type)  # noqa: E731
        rt = stack.enter_context(Runtime("actuator", settings, stop, detail=detail))
        blade = Blade(relay, indicator, settings.state_hz, hold, rt.counters)
        if watchdog_fired:
            rt.counters.inc("watchdog_fired", watchdog_fired)
        if not settings.watchdog.enabled:
            rt.log.warning("the external watchdog is off (watchdog.enabled = false): a frozen actuator can hold the relay on")
        if settings.relay.keepalive_s is None:
            rt.log.warning("relay.keepalive_s is unset: a level-driven relay holds whatever a frozen actuator last wrote; "
                           "only systemd's WatchdogSec covers parent and loop frozen together (docs/robot-guide.md §3)")
        if not settings.safety.watch:
            rt.log.warning("safety.watch is empty (allow_unwatched): the blade does not depend on any upstream service's health")
        parent = ParentReport(rt, settings.watchdog.timeout_s)
        publish = rt.publisher(rt.keys.blade_state, express=True)
        # An oversized payload on the decision key is malformed input: blades off at once, in
        # order with the decisions around it (a later valid decision clears it, as for any bad one).
        decisions = rt.inbox(rt.keys.decision, maxsize=32, overflow="drop-oldest", oversized=OVERSIZED)
        heartbeats = Inbox(64, "drop-oldest", rt.counters)
        # The rarity map's spots and the robot's pose (spots on): either wakes the loop.
        spots = SpotGuard(settings.spots) if settings.spots is not None else None
        pose_feed = PoseFeed(rt, spots, decisions) if spots is not None else None
        # A bridge's word on the mower's own state (safety.mower_state = "require"): a change wakes the loop.
        mower = Inbox(8, "drop-oldest", rt.counters) if settings.safety.mower_state == "require" else None
        if mower is not None:
            rt.own(rt.session.declare_subscriber(rt.keys.mower_state, rt.sample_handler(rt.keys.mower_state, put_then_wake(mower, decisions))))
        for service in settings.safety.watch:
            key = rt.keys.heartbeat(service)
            rt.own(rt.session.declare_subscriber(key, rt.sample_handler(key, heartbeats.put, _heartbeat_item(service))))
            rt.own(rt.session.liveliness().declare_subscriber(
                rt.keys.alive(service), _liveliness(rule, service, decisions.wake), history=True))

        def send() -> None:
            """Publish the relay's actual state, with the last decision's frame and latency."""
            now = time.monotonic_ns()
            publish(
                BladeState(
                    robot_id=settings.robot_id, on=relay.on, reason=blade.reason, time_ns=time.time_ns(),
                    frame=blade.frame, latency_ms=blade.latency_ms,
                    pose_seq=spots.pose_seq if spots is not None else None, ground=blade.ground,
                )
            )
            blade.published(now)
            if spots is not None:
                spots.answered_pose = True

        def guard() -> None:
            """Re-apply the rule and tell the watchdog: done before every input, whatever its key, and after each.

            The watchdog is armed before the relay may go on and told "idle" only once it is off;
            a frozen watchdog parent keeps it off. While on, the relay's keep-alive is pulsed.
            """
            now = time.monotonic_ns()
            verdict, blade.ground = judge(rule, spots, now)
            verdict = blade.admit(verdict, now)
            alive = True
            if verdict.on:
                alive = kick(armed=True)
                if alive and kick.parent_frozen:
                    verdict = FROZEN_PARENT
                elif alive:
                    blade.apply(verdict)
            if not verdict.on:
                blade.apply(verdict)
                alive = kick(armed=False)
            parent.report(kick.parent_frozen)
            if not alive:
                rt.log.error("the watchdog parent is gone; blades off and stopping")
                blade.force_off("shutdown")
                stop.set()
            lapses = blade.keep_alive(now)
            if lapses:
                rt.counters.inc("keepalive_lapses", lapses)
                rt.log.warning("the loop pulsed the relay's keep-alive late: its driver had dropped the relay (%d time%s)",
                               relay.lapses, "" if relay.lapses == 1 else "s")


        try:
            while not stop.is_set():
                rt.beat()
                try:
                    _turn(rt, rule, blade, decisions, heartbeats, settings, send, guard, kick, mower, spots, pose_feed)
                except Exception:
                    rt.counters.inc("faults")
                    rt.log.exception("actuator loop failed; blades off")
                    blade.force_off("fault")
                    if not kick(armed=False):  # the relay is off: the parent need not hold an armed deadline
                        stop.set()
                    send()
                    stop.wait(settings.tick_s)
        finally:
            blade.force_off("shutdown")
            try:
                send()
            except zenoh.ZError:
                pass


def _turn(rt: Runtime, rule: BladeRule, blade: Blade, decisions: Inbox, heartbeats: Inbox, settings: ActuatorSettings,
          send, guard, kick: Kicker, mower: Inbox | None = None, spots: SpotGuard | None = None,
          pose_feed: PoseFeed | None = None) -> None:
    """One loop turn: take every queued input in order, apply the rule, publish if due.

    The rule is re-applied before each input is decoded, so the deadman and every other OFF
    condition hold at the latest one decode after they fall due; payload limits per key keep
    each decode short, and the watchdog covers a decode that hangs.
    """
    batch = decisions.get_batch(32, timeout=turn_wait_s(blade, rule, kick, settings, time.monotonic_ns(), spots))
    if pose_feed is not None:
        guard()
        pose_feed.take(rt, settings.robot_id, blade.relay.on)
    for service, payload, rx_ns in heartbeats.get_batch(64, timeout=0):
        guard()
        try:
            beat = decode(payload, Heartbeat)
        except DecodeError as exc:
            rt.reject(exc.reason, f"{service} heartbeat: {exc}")
            continue
        if beat.service != service or beat.robot_id != settings.robot_id:
            rt.reject("identity", f"{service} heartbeat claims to be {beat.robot_id}/{beat.service}")
            continue
        if beat.state == "running":
            rule.heartbeat(service, rx_ns)
    for item in mower.get_batch(8, timeout=0) if mower is not None else ():
        guard()
        state = rt.decode(item, MowerState)  # a bad one is counted and lost: the last good one times out
        if state is not None and state.robot_id != settings.robot_id:
            rt.reject("identity", f"mower state about {state.robot_id}, not {settings.robot_id}")
        elif state is not None:
            rule.mower(state, item.recv_mono_ns)
    for item in batch:
        guard()
        decision = None if item is OVERSIZED else rt.decode(item, Decision)
        if decision is None:
            rule.malformed()
            guard()
            send()
            continue
        if (decision.frame.robot_id, decision.frame.camera_id) != (settings.robot_id, settings.camera_id):
            rt.reject("identity", f"decision about {decision.frame.robot_id}/{decision.frame.camera_id}, "
                                  f"not this blade's {settings.robot_id}/{settings.camera_id}")
            continue
        refused = spots.refusal(decision) if spots is not None else None
        if refused is not None:
            rt.reject("spots", f"decision for frame {decision.frame.seq} refused: {refused}")
            rule.malformed()
            guard()
            send()
            continue
        rule.decision(decision, item.recv_mono_ns, spotted=spots is not None and spots.spotted(decision, time.monotonic_ns()))
        if spots is not None:
            age_ns = item.recv_mono_ns - decision.frame.capture_mono_ns
            spots.take_view(decision, 0 <= age_ns <= settings.safety.max_age_s * 1e9, time.monotonic_ns())
        guard()
        blade.frame = decision.frame
        blade.latency_ms = (time.monotonic_ns() - decision.frame.capture_mono_ns) / 1e6
        rt.observe_latency(blade.latency_ms)
        rt.counters.inc("processed")
        send()  # every decision is answered: closed-loop users (the sim) wait for it
    guard()
    if blade.due(time.monotonic_ns()) or (spots is not None and spots.settings.answer_poses and not spots.answered_pose):
        send()  # each pose answered where asked: the sim's lock-step cuts each stretch with the blade it gets


def turn_wait_s(blade: Blade, rule: BladeRule, kick: Kicker, settings: ActuatorSettings, now_ns: int,
                spots: SpotGuard | None = None) -> float:
    """How long the loop may wait for an input (a decision, a liveliness change) before it must turn again.

    Until the first of: the rule's next time limit (:meth:`BladeRule.next_change_ns`: deadman,
    stale frame, lost heartbeat, the end of a spare hold) and the relay hold's (off time, switch
    bound), so the relay switches at the limit plus a
    wake-up; one ``tick_s`` before the stalest watched heartbeat expires, so heartbeats that
    arrived meanwhile are taken in first, as at tick rate; the periodic BladeState; while the
    parent holds an armed kick (the relay on, or just switched off), the watchdog's next kick
    (5 per timeout); systemd's next ping; while the relay is on, its next keep-alive pulse. Every
    ``tick_s`` while off for a reason in :data:`TICK_WHILE_OFF`. Never less than
    :data:`MIN_WAIT_S`.
    """
    if not blade.relay.on and blade.reason in TICK_WHILE_OFF:
        return settings.tick_s
    limits = [blade.next_due_ns()]
    for change in (rule.next_change_ns(now_ns), blade.hold.next_change_ns(now_ns)):
        if change is not None:
            limits.append(change)
    expiry = rule.heartbeat_expiry_ns()
    tick_ns = round(settings.tick_s * 1e9)
    if expiry is not None and expiry - tick_ns > now_ns:
        limits.append(expiry - tick_ns)
    kick_ns = kick.next_kick_ns()
    if kick.armed and kick_ns is not None:  # always so while the relay is on (guard arms first)
        limits.append(kick_ns)
    ping_ns = kick.next_ping_ns()
    if ping_ns is not None:
        limits.append(ping_ns)
    pulse_ns = blade.next_pulse_ns()
    if pulse_ns is not None:
        limits.append(pulse_ns)
    spot_ns = None if spots is None else spots.next_change_ns(now_ns)
    if spot_ns is not None:
        limits.append(spot_ns)
    wait_s = (min(limits) - now_ns) / 1e9
    return max(MIN_WAIT_S, wait_s)


def _heartbeat_item(service: str):
    def item(sample: zenoh.Sample) -> tuple[str, bytes, int]:
        return (service, sample.payload.to_bytes(), time.monotonic_ns())

    return item


def _liveliness(rule: BladeRule, service: str, wake: Callable[[], None]):
    def on_token(sample: zenoh.Sample) -> None:
        rule.liveliness(service, sample.kind == zenoh.SampleKind.PUT)
        wake()  # the loop turns at once: a lost token switches the blade off now, not at a tick

    return on_token
