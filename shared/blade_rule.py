"""The blade rule, as a pure state machine with an explicit clock (ARCHITECTURE §6).

Blades off is the safe state. :class:`BladeRule` says ON only for a fresh ``mow`` decision in
the mow stage while every watched upstream service is alive and heartbeating; everything else
— silence past the deadman interval, a stale or malformed decision, a lost liveliness token, a
missing heartbeat, patrol, start-up — says OFF, with the reason. :class:`RelayHold` sits between
the verdicts and the relay: OFF→ON waits a minimum off time after every OFF, whatever switched the
relay off (the rule, a spot, a fault, the watchdog), and the ONs a minute are bounded; ON→OFF is
never held back.

With ``ground`` (issue 34) and the caller's word that the ground rule is in force (a trusted
pose, the latest decision's view on the lawn: :mod:`shared.ground_cover`), the deadman is
``ground.deadman_s`` and a decision may keep the blade on until its frame is
``max_age_s + ground.deadman_s`` old; it must still have been no older than ``max_age_s`` when it
arrived. Without that word, the limits are today's.

All times are CLOCK_MONOTONIC nanoseconds, passed in by the caller, so the rule can be tested
without waiting.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.ground_cover import GroundSettings
from shared.keys import check_ident
from shared.messages import BladeReason, Decision, MowerState

NS = 1_000_000_000


class SafetySettings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    deadman_s: float = Field(default=0.5, gt=0, le=10, description="blades off if no valid decision arrived for this long")
    max_age_s: float = Field(default=0.5, gt=0, le=10, description="a decision whose frame is older than this is stale")
    heartbeat_timeout_s: float = Field(default=1.5, gt=0, le=30, description="a watched service silent this long is lost")
    min_off_s: float = Field(default=0.2, ge=0, le=60, description="minimum off time after every OFF, whatever caused it, before blades may turn on again")
    max_on_per_min: int = Field(
        default=60, ge=1, le=10_000,
        description="the relay switches ON at most this often in any 60 s (reason chatter beyond): a stream that "
        "flips the verdict (a jumping pose, a flood of spots) cannot wear the relay out",
    )
    spare_hold_s: float = Field(
        default=0.0, ge=0, le=60,
        description="keep blades off this long after the last spare decision: the camera looks ahead of the "
        "blades, so a spared patch reaches them (look-ahead + blade radius) / speed seconds later",
    )
    watch: list[str] = Field(default_factory=lambda: ["density", "embedder"], description="services whose health the blades depend on")
    mower_state: Literal["ignore", "require"] = Field(
        default="ignore",
        description="require: the blade may run only while a bridge's fresh `mower/state` says the mower's own stack "
        "allows it (mowing, not docked, charging or in an emergency); ignore: no mower stack (the default)",
    )
    mower_timeout_s: float = Field(default=1.5, gt=0, le=30, description="with mower_state = require: a mower state older than this is lost")
    allow_unwatched: bool = Field(
        default=False,
        description="allow an empty `watch` list: the blade then ignores every upstream service's health "
        "(logged as a warning at every start); for bench rigs only",
    )

    @model_validator(mode="after")
    def _watch_is_deliberate(self) -> SafetySettings:
        for service in self.watch:
            check_ident(service, "safety.watch entry")
        if not self.watch and not self.allow_unwatched:
            raise ValueError(
                "safety.watch is empty, which removes the health interlock (blades would run on with density "
                "or embedder dead); list the services, e.g. watch = [\"density\", \"embedder\"], or set "
                "safety.allow_unwatched = true to mean it"
            )
        return self


@dataclass(frozen=True)
class BladeVerdict:
    """What the relay must be now, and why (the reason goes out in ``BladeState``)."""

    on: bool
    reason: BladeReason


#: the verdict while the ground rule is in force and the disc is not on ground a fresh view covered (issue 34): the
#: actuator's (services/actuator/spots.py) and the season's model of it.
OFF_THE_COVER = BladeVerdict(False, "ground")


@dataclass
class BladeRule:
    """Tracks inputs and says what the relay must be now."""

    settings: SafetySettings
    startup_reason: BladeReason = "startup"
    ground: GroundSettings | None = None  # the ground rule's limits (the actuator's spots.ground); None: never in force
    _decision: Decision | None = None
    _decision_rx_ns: int | None = None
    _malformed: bool = False
    _last_spare_ns: int | None = None
    _alive: dict[str, bool] = field(default_factory=dict)
    _heartbeat_ns: dict[str, int] = field(default_factory=dict)
    _mower: MowerState | None = None
    _mower_rx_ns: int | None = None
    _spotted: bool = False

    # -- inputs ------------------------------------------------------------------------
    def decision(self, decision: Decision, now_ns: int, spotted: bool = False) -> None:
        """A valid decision arrived.

        ``spotted``: its rarity map's spots are in the caller's planner, which lifts the blade over
        them; a spare then holds nothing off beyond them (no spare hold, the rest is mown).
        """
        self._decision, self._decision_rx_ns, self._malformed = decision, now_ns, False
        self._spotted = spotted
        if decision.action == "spare" and decision.stage == "mow" and not spotted:
            self._last_spare_ns = now_ns

    def malformed(self) -> None:
        """Something undecodable arrived on the decision key: off until the next valid decision."""
        self._malformed = True

    def liveliness(self, service: str, alive: bool) -> None:
        self._alive[service] = alive

    def heartbeat(self, service: str, now_ns: int) -> None:
        self._heartbeat_ns[service] = now_ns

    def mower(self, state: MowerState, now_ns: int) -> None:
        """The mower stack's word on its blade arrived (used with ``mower_state = "require"``)."""
        self._mower, self._mower_rx_ns = state, now_ns

    # -- output ------------------------------------------------------------------------
    def verdict(self, now_ns: int, on_ground: bool = False) -> BladeVerdict:
        """What the relay must be at ``now_ns`` (before :class:`RelayHold`).

        ``on_ground``: the ground rule is in force (see the module doc); the caller also checks the
        disc is on covered ground. Ignored without ``ground``.
        """
        wanted = self._evaluate(now_ns, on_ground and self.ground is not None)
        if wanted.on and self._last_spare_ns is not None and now_ns - self._last_spare_ns < self.settings.spare_hold_s * NS:
            wanted = BladeVerdict(False, "spare")
        return wanted

    def next_change_ns(self, now_ns: int) -> int | None:
        """The first instant after ``now_ns`` at which :meth:`verdict` may change without a new input; None: never.

        Every time limit the rule keeps (heartbeats, deadman, the frame's age, spare hold, off
        hold), whether or not it decides the verdict now: a caller may sleep until then and
        still switch at the very nanosecond a limit passes. A few such instants change nothing.
        """
        s = self.settings
        limits = [_first_past(seen, s.heartbeat_timeout_s) for seen in self._heartbeat_ns.values()]
        if self._decision is not None and self._decision_rx_ns is not None:
            captured = self._decision.frame.capture_mono_ns
            limits += [_first_past(self._decision_rx_ns, s.deadman_s), captured, _first_past(captured, s.max_age_s)]
            if self.ground is not None:
                limits += [_first_past(self._decision_rx_ns, self.ground.deadman_s),
                           _first_past(captured, s.max_age_s + self.ground.deadman_s)]
        if self._last_spare_ns is not None:
            limits.append(_first_not_within(self._last_spare_ns, s.spare_hold_s))
        if s.mower_state == "require" and self._mower_rx_ns is not None:
            limits.append(_first_past(self._mower_rx_ns, s.mower_timeout_s))
        return min((t for t in limits if t > now_ns), default=None)

    def heartbeat_expiry_ns(self) -> int | None:
        """When the stalest watched heartbeat seen so far stops counting (its first instant past the timeout)."""
        seen = [self._heartbeat_ns[service] for service in self.settings.watch if service in self._heartbeat_ns]
        return _first_past(min(seen), self.settings.heartbeat_timeout_s) if seen else None

    def _evaluate(self, now_ns: int, on_ground: bool = False) -> BladeVerdict:
        s = self.settings
        deadman_s, max_age_s = (self.ground.deadman_s, s.max_age_s + self.ground.deadman_s) if on_ground else (s.deadman_s, s.max_age_s)
        for service in s.watch:
            if not self._alive.get(service, False):
                return BladeVerdict(False, "liveliness")
            seen = self._heartbeat_ns.get(service)
            if seen is None or now_ns - seen > s.heartbeat_timeout_s * NS:
                return BladeVerdict(False, "heartbeat")
        if self._malformed:
            return BladeVerdict(False, "malformed")
        d = self._decision
        if d is None or self._decision_rx_ns is None:
            return BladeVerdict(False, self.startup_reason)
        if now_ns - self._decision_rx_ns > deadman_s * NS:
            return BladeVerdict(False, "deadman")
        age_ns = now_ns - d.frame.capture_mono_ns
        # A capture time in the future cannot come from this board's clock (e.g. a replayed
        # recording from a longer-running boot): as untrustworthy as an old one.
        if age_ns > max_age_s * NS or age_ns < 0 or self._decision_rx_ns - d.frame.capture_mono_ns > s.max_age_s * NS:
            return BladeVerdict(False, "stale")
        if s.mower_state == "require" and not self._mower_allows(now_ns):
            return BladeVerdict(False, "mower")
        if d.stage != "mow":
            return BladeVerdict(False, "patrol")
        return BladeVerdict(d.action == "mow" or self._spotted, "decision")

    def _mower_allows(self, now_ns: int) -> bool:
        """A fresh mower state that allows the blade (after the health checks, so it never hides a fault)."""
        m, rx = self._mower, self._mower_rx_ns
        return m is not None and rx is not None and now_ns - rx <= self.settings.mower_timeout_s * NS and m.blade_allowed


@dataclass
class RelayHold:
    """What the relay itself allows: ``min_off_s`` after every OFF, and at most ``max_on_per_min`` ONs in any 60 s.

    Kept by whoever switches the relay and told of every switch (:meth:`switched`), so an OFF the
    rule never saw (a spot, a loop fault, a frozen watchdog parent) holds the next ON back too.
    """

    min_off_s: float
    max_on_per_min: int
    _off_since_ns: int | None = None
    _ons: deque = field(default_factory=deque)  # the last max_on_per_min ON times

    def admit(self, verdict: BladeVerdict, relay_on: bool, now_ns: int) -> BladeVerdict:
        """The verdict the relay may follow at ``now_ns``: an ON it may not take yet becomes OFF ``holdoff`` or ``chatter``."""
        if not verdict.on or relay_on:
            return verdict
        if self._off_since_ns is not None and now_ns - self._off_since_ns < self.min_off_s * NS:
            return BladeVerdict(False, "holdoff")
        if len(self._ons) >= self.max_on_per_min and now_ns - self._ons[0] < 60 * NS:
            return BladeVerdict(False, "chatter")
        return verdict

    def switched(self, on: bool, now_ns: int) -> None:
        """The relay switched ON or OFF at ``now_ns``."""
        if on:
            self._ons.append(now_ns)
            while len(self._ons) > self.max_on_per_min:
                self._ons.popleft()
        else:
            self._off_since_ns = now_ns

    def next_change_ns(self, now_ns: int) -> int | None:
        """When an ON held back now may be admitted (the off time over, the oldest ON a minute old); None: never held."""
        limits = []
        if self._off_since_ns is not None:
            limits.append(_first_not_within(self._off_since_ns, self.min_off_s))
        if len(self._ons) >= self.max_on_per_min:
            limits.append(_first_not_within(self._ons[0], 60.0))
        return min((t for t in limits if t > now_ns), default=None)


def _first_past(since_ns: int, limit_s: float) -> int:
    """The first ns ``t`` with ``t - since_ns > limit_s * NS`` (the rule's "older than" test)."""
    return since_ns + math.floor(limit_s * NS) + 1


def _first_not_within(since_ns: int, limit_s: float) -> int:
    """The first ns ``t`` with ``not t - since_ns < limit_s * NS`` (the rule's "still within" test)."""
    return since_ns + math.ceil(limit_s * NS)
