"""The blade rule with an explicit clock: ON only for a fresh mow decision, OFF for everything else."""

from __future__ import annotations

import copy
import random

import pytest

from shared.blade_rule import NS, BladeRule, BladeVerdict, RelayHold, SafetySettings
from shared.messages import Decision, FrameRef

S = SafetySettings(deadman_s=0.5, max_age_s=0.4, heartbeat_timeout_s=1.0, min_off_s=0.3)
T0 = 100 * NS


def decision(action="mow", stage="mow", captured_ns=T0):
    ref = FrameRef(robot_id="r", camera_id="c", seq=1, capture_ns=0, capture_mono_ns=captured_ns)
    return Decision(frame=ref, stage=stage, density=1.0, tau=0.5, action=action, reason="t")


def healthy_rule(now=T0) -> BladeRule:
    rule = BladeRule(S)
    for service in S.watch:
        rule.liveliness(service, True)
        rule.heartbeat(service, now)
    return rule


def test_startup_is_off():
    v = healthy_rule().verdict(T0)
    assert not v.on and v.reason == "startup"


def test_fresh_mow_decision_turns_on():
    rule = healthy_rule()
    rule.decision(decision(), T0)
    v = rule.verdict(T0 + NS // 10)
    assert v.on and v.reason == "decision"


@pytest.mark.parametrize(
    "setup, at, reason",
    [
        pytest.param(lambda r: r.decision(decision(action="spare"), T0), T0, "decision", id="spare"),
        pytest.param(lambda r: r.decision(decision(stage="patrol"), T0), T0, "patrol", id="patrol-stage"),
        pytest.param(lambda r: r.decision(decision(), T0), T0 + int(0.6 * NS), "deadman", id="deadman"),
        pytest.param(lambda r: r.decision(decision(captured_ns=T0 - int(0.5 * NS)), T0), T0, "stale", id="stale"),
        pytest.param(lambda r: r.decision(decision(captured_ns=T0 + NS), T0), T0, "stale", id="capture-in-the-future"),
        pytest.param(lambda r: (r.decision(decision(), T0), r.malformed()), T0, "malformed", id="malformed"),
        pytest.param(lambda r: (r.decision(decision(), T0), r.liveliness("density", False)), T0, "liveliness", id="density-lost"),
        pytest.param(lambda r: (r.decision(decision(), T0), r.liveliness("embedder", False)), T0, "liveliness", id="embedder-lost"),
        pytest.param(lambda r: (r.decision(decision(), T0 + int(1.2 * NS)), r.heartbeat("embedder", T0 + int(1.2 * NS))), T0 + int(1.2 * NS), "heartbeat", id="heartbeat-missing"),
    ],
)
def test_every_off_condition(setup, at, reason):
    rule = healthy_rule()
    setup(rule)
    v = rule.verdict(at)
    assert not v.on and v.reason == reason


def test_on_to_off_is_immediate_but_off_to_on_waits_min_off_time():
    hold = RelayHold(min_off_s=0.3, max_on_per_min=60)
    on = BladeVerdict(True, "decision")
    assert hold.admit(on, relay_on=False, now_ns=T0) == on  # never switched: nothing to wait for
    hold.switched(True, T0)
    off = BladeVerdict(False, "spot")
    assert hold.admit(off, relay_on=True, now_ns=T0 + NS // 10) == off  # ON→OFF at once
    hold.switched(False, T0 + NS // 10)
    held = hold.admit(on, relay_on=False, now_ns=T0 + NS // 5)
    assert not held.on and held.reason == "holdoff"
    assert hold.next_change_ns(T0 + NS // 5) == T0 + NS // 10 + int(0.3 * NS)
    assert hold.admit(on, relay_on=False, now_ns=T0 + NS // 10 + int(0.3 * NS)).on


def test_the_relay_switches_on_at_most_max_on_per_min_times_a_minute():
    hold = RelayHold(min_off_s=0.0, max_on_per_min=3)
    on = BladeVerdict(True, "decision")
    for i in range(3):
        assert hold.admit(on, relay_on=False, now_ns=T0 + i * NS).on
        hold.switched(True, T0 + i * NS)
        hold.switched(False, T0 + i * NS + NS // 2)
    held = hold.admit(on, relay_on=False, now_ns=T0 + 10 * NS)
    assert not held.on and held.reason == "chatter"
    assert hold.next_change_ns(T0 + 10 * NS) == T0 + 60 * NS
    assert hold.admit(on, relay_on=False, now_ns=T0 + 60 * NS).on


def test_a_valid_decision_clears_malformed():
    rule = healthy_rule()
    rule.malformed()
    assert rule.verdict(T0).reason == "malformed"
    rule.decision(decision(), T0)
    assert rule.verdict(T0 + int(0.31 * NS)).on


def test_service_never_seen_is_off():
    rule = BladeRule(S)
    rule.decision(decision(), T0)
    assert rule.verdict(T0).reason == "liveliness"


def test_spare_hold_keeps_blades_off_until_the_spared_patch_has_passed():
    s = SafetySettings(deadman_s=5, max_age_s=5, heartbeat_timeout_s=5, min_off_s=0.0, spare_hold_s=1.0)
    rule = BladeRule(s)
    for service in s.watch:
        rule.liveliness(service, True)
        rule.heartbeat(service, T0)
    rule.decision(decision(action="spare"), T0)
    assert not rule.verdict(T0).on
    rule.decision(decision(captured_ns=T0 + NS // 2), T0 + NS // 2)
    held = rule.verdict(T0 + NS // 2)
    assert not held.on and held.reason == "spare"
    rule.decision(decision(captured_ns=T0 + int(1.1 * NS)), T0 + int(1.1 * NS))
    assert rule.verdict(T0 + int(1.1 * NS)).on


def test_every_reason_the_actuator_can_give_is_in_the_blade_state_contract():
    """Each reason literal in the rule and the loop must validate as BladeState.reason."""
    import ast
    import typing
    from pathlib import Path

    import shared.blade_rule as rule_module
    import services.actuator.service as service
    import services.actuator.spots as spots
    from shared.messages import BladeReason

    contract = set(typing.get_args(BladeReason))
    given: set[str] = set()
    for module in (rule_module, service, spots):
        tree = ast.parse(Path(module.__file__).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) in {"BladeVerdict", "force_off"}:
                given |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
            if isinstance(node, ast.keyword) and node.arg == "startup_reason":
                given |= {c.value for c in ast.walk(node.value) if isinstance(c, ast.Constant) and isinstance(c.value, str)}
    assert {"holdoff", "spare", "deadman", "watchdog", "fault", "shutdown"} <= given
    assert given <= contract, f"reasons missing from BladeReason: {sorted(given - contract)}"


def _probe(rule: BladeRule, at_ns: int):
    """The verdict at ``at_ns`` without recording it (verdict() keeps the off-time hold's state)."""
    v = copy.deepcopy(rule).verdict(at_ns)
    return v.on, v.reason


def _random_rule(rng: random.Random) -> tuple[BladeRule, int]:
    s = SafetySettings(deadman_s=rng.choice([0.1, 0.3, 0.5]), max_age_s=rng.choice([0.1, 0.3, 0.4]),
                       heartbeat_timeout_s=rng.choice([0.3, 1.0, 1.5]), min_off_s=rng.choice([0.0, 0.2, 0.3]),
                       spare_hold_s=rng.choice([0.0, 0.25, 1.0]))
    rule, now = BladeRule(s), T0
    for service in s.watch:
        rule.liveliness(service, rng.random() > 0.05)
    for _ in range(rng.randrange(1, 12)):  # inputs spread over a few seconds, the rule applied between them
        now += rng.randrange(0, NS // 2)
        kind = rng.random()
        if kind < 0.4:
            rule.heartbeat(rng.choice(s.watch), now)
        elif kind < 0.9:
            captured = now - rng.randrange(-NS // 10, NS // 2)  # sometimes in the future
            rule.decision(decision(action=rng.choice(["mow", "mow", "spare"]), stage=rng.choice(["mow", "mow", "patrol"]),
                                   captured_ns=captured), now)
        else:
            rule.malformed()
        rule.verdict(now)
    return rule, now


def test_the_verdict_holds_until_the_rules_next_change_and_no_later():
    """next_change_ns is exact: no time limit passes before it (the actuator sleeps until then)."""
    rng = random.Random(0)
    changed_at_limit = 0
    for _ in range(400):
        rule, now = _random_rule(rng)
        before = _probe(rule, now)
        limit = rule.next_change_ns(now)
        end = now + 5 * NS if limit is None else limit
        assert limit is None or limit > now
        for t in [now + 1, end - 1, *(rng.randrange(now, end) for _ in range(20))]:
            assert _probe(rule, t) == before, f"verdict changed at {t - now} ns, before the limit at {end - now} ns"
        changed_at_limit += limit is not None and _probe(rule, limit) != before
    assert changed_at_limit > 50  # the instants it gives are the ones the verdict turns at


def test_the_stalest_heartbeat_says_when_the_heartbeats_expire():
    rule = healthy_rule()
    rule.heartbeat("density", T0 + NS)
    assert rule.heartbeat_expiry_ns() == T0 + int(S.heartbeat_timeout_s * NS) + 1  # the embedder's, seen at T0
    assert BladeRule(S).heartbeat_expiry_ns() is None


def test_a_faults_off_holds_the_next_on_for_min_off_s():
    """Red team: after a fault-OFF the relay went ON again 20-48 ms later, skipping min_off_s (the rule never saw the OFF)."""
    import time

    from services.actuator.relays import SimRelaySettings, make_relay
    from services.actuator.service import Blade

    with make_relay(SimRelaySettings(keepalive_s=None)) as relay:
        blade = Blade(relay, None, state_hz=1.0, hold=RelayHold(min_off_s=30.0, max_on_per_min=60))
        on = BladeVerdict(True, "decision")
        blade.apply(blade.admit(on, time.monotonic_ns()))
        assert relay.on
        blade.force_off("fault")  # the loop failed: not a verdict of the rule's
        held = blade.admit(on, time.monotonic_ns())
        assert not held.on and held.reason == "holdoff"
        blade.apply(held)
        assert not relay.on and blade.reason == "holdoff"
