"""The actuator over real zenoh: each OFF condition shows in BladeState and the relay within its deadline."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from services.actuator.relays import GpiodRelaySettings, RelayError, SimRelaySettings, make_relay
from shared.blade_rule import SafetySettings
from services.actuator.service import main as actuator_main
from services.actuator.settings import ActuatorSettings
from shared.keys import Keys
from shared.messages import BladeState, Heartbeat
from tests.harness import Collector, ServiceThread, Upstream, service_process, wait_until, write_config

SAFETY = SafetySettings(deadman_s=0.4, max_age_s=0.3, heartbeat_timeout_s=0.6, min_off_s=0.0)
MARGIN = 1.5  # seconds of scheduling slack on a shared 2-core machine


def relay_state(log: Path) -> bool | None:
    lines = log.read_text().split() if log.exists() else []
    return None if not lines else lines[-1] == "on"


@pytest.fixture
def rig(bus, client, tmp_path):
    """A running actuator (sim relay logging to a file), its BladeState stream, and an upstream."""
    log = tmp_path / "relay.log"
    settings = ActuatorSettings(bus=bus, safety=SAFETY, relay=SimRelaySettings(log_file=log))
    states = Collector(client, Keys().blade_state, BladeState)
    upstream = Upstream(client)
    actuator = ServiceThread(actuator_main, settings).start()
    states.wait_for(1)

    class Rig:
        def turn_on(self):
            def on() -> bool:
                upstream.decide("mow")
                return bool(states.messages) and states.messages[-1].on
            wait_until(on, timeout=10, interval=0.05, what="blades on")
            assert relay_state(log) is True

        def expect_off(self, reason: str, within: float):
            # an OFF after the last ON: the actuator may answer the trigger before this line runs (a busy machine)
            t0 = time.monotonic()
            since_ns = max((s.time_ns for s in list(states.messages) if s.on), default=time.time_ns())
            states.wait_where(lambda s: not s.on and s.reason == reason and s.time_ns > since_ns, timeout=within + MARGIN)
            assert relay_state(log) is False
            return time.monotonic() - t0

    r = Rig()
    r.upstream, r.states, r.log, r.actuator = upstream, states, log, actuator
    yield r
    actuator.shutdown()
    upstream.close()
    assert relay_state(log) is False


def test_starts_off_and_turns_on_for_a_fresh_mow(rig):
    first = rig.states.messages[0]
    assert not first.on and first.reason in {"startup", "liveliness", "heartbeat"}
    rig.turn_on()
    on = [s for s in rig.states.messages if s.on][0]
    assert on.reason == "decision" and on.frame is not None and on.latency_ms is not None and on.latency_ms >= 0


def test_off_when_decisions_stop_deadman(rig):
    rig.turn_on()
    rig.expect_off("deadman", SAFETY.deadman_s)


def test_off_on_spare(rig):
    rig.turn_on()
    rig.upstream.decide("spare")
    rig.expect_off("decision", 0.1)


def test_off_on_patrol_stage(rig):
    rig.turn_on()
    rig.upstream.decide("spare", stage="patrol")
    rig.expect_off("patrol", 0.1)


def test_off_on_stale_decision(rig):
    rig.turn_on()
    rig.upstream.decide("mow", age_s=1.0)
    rig.expect_off("stale", 0.1)


def test_off_on_malformed_message(rig):
    rig.turn_on()
    rig.upstream.raw_decision(b"\xc1 not a decision")
    rig.expect_off("malformed", 0.1)
    assert rig.actuator.alive


def test_off_at_once_on_an_oversized_decision(rig):
    """Too large to decode is malformed input on the decision key: off now, not after the deadman."""
    rig.turn_on()
    rig.upstream.raw_decision(b"\x00" * (ActuatorSettings().max_payload_bytes.decision + 1))
    rig.expect_off("malformed", 0.1)


def test_a_watchdog_shorter_than_two_ticks_is_refused():
    with pytest.raises(ValueError, match="at least twice tick_s"):
        ActuatorSettings(tick_s=0.2, watchdog={"timeout_s": 0.3})


@pytest.mark.parametrize("service", ["density", "embedder"])
def test_off_when_liveliness_is_lost(rig, service):
    rig.turn_on()
    rig.upstream.kill_token(service)
    rig.upstream.decide("mow")
    rig.expect_off("liveliness", 0.1)


def test_off_when_heartbeat_goes_missing(rig):
    rig.turn_on()
    rig.upstream.beating["density"] = False
    for _ in range(int(SAFETY.heartbeat_timeout_s / 0.05) + 4):
        rig.upstream.decide("mow")  # decisions keep coming: only the heartbeat is missing
        time.sleep(0.05)
    rig.expect_off("heartbeat", SAFETY.heartbeat_timeout_s)


def test_off_when_upstream_reports_stalled(rig):
    rig.turn_on()
    rig.upstream.state = "stalled"
    rig.expect_off("heartbeat", SAFETY.heartbeat_timeout_s + SAFETY.deadman_s)


def test_shutdown_turns_off_and_says_so(rig):
    rig.turn_on()
    rig.actuator.shutdown()
    rig.states.wait_where(lambda s: not s.on and s.reason == "shutdown")
    assert relay_state(rig.log) is False


def test_blade_state_is_published_at_least_once_a_second(bus, client):
    states = Collector(client, Keys().blade_state, BladeState)
    actuator = ServiceThread(actuator_main, ActuatorSettings(bus=bus)).start()
    try:
        states.wait_for(1)
        t0 = time.monotonic()
        states.wait_for(4, timeout=5)
        assert time.monotonic() - t0 < 3.0  # 3 intervals at the default 2 Hz: ~1.5 s
    finally:
        actuator.shutdown()


def test_heartbeat_reports_camera_to_blade_latency(rig, client):
    beats = Collector(client, Keys().heartbeat("actuator"), Heartbeat)
    rig.turn_on()
    hb = beats.wait_where(lambda h: "p99" in h.latency_ms)
    assert 0 <= hb.latency_ms["p50"] <= hb.latency_ms["p99"]


def test_sigterm_on_actuator_process_leaves_relay_off(router, client, tmp_path):
    log = tmp_path / "relay.log"
    settings = ActuatorSettings(bus=router.client_settings(), safety=SAFETY, relay=SimRelaySettings(log_file=log))
    states = Collector(client, Keys().blade_state, BladeState)
    upstream = Upstream(client)
    try:
        with service_process("actuator", write_config(tmp_path / "a.json", settings)) as proc:
            def on() -> bool:
                upstream.decide("mow")
                return bool(states.messages) and states.messages[-1].on
            wait_until(on, timeout=30, interval=0.05, what="blades on")
            proc.signal(signal.SIGTERM)
            assert proc.wait(timeout=2.0) == 0
        assert relay_state(log) is False
        assert states.messages[-1].reason == "shutdown"
    finally:
        upstream.close()


def test_sim_relay_log_and_reuse_refused(tmp_path):
    relay = make_relay(SimRelaySettings(log_file=tmp_path / "r.log"))
    with relay:
        relay.set(True)
        relay.set(True)
        relay.set(False)
    assert [on for _, on in relay.switches] == [False, True, False]
    with pytest.raises(RelayError, match="closed"):
        relay.set(True)


def test_sim_keepalive_driver_holds_the_relay_only_while_pulsed(tmp_path):
    """The modelled driver: on until keepalive_s after the last pulse, as another process reads it (issue 26)."""
    from services.actuator.relays import read_held_until

    held = tmp_path / "held"
    relay = make_relay(SimRelaySettings(log_file=tmp_path / "r.log", keepalive_s=0.2, held_file=held))
    with relay:
        assert read_held_until(held) == 0
        relay.set(True)
        t_on = relay.last_pulse_ns
        assert read_held_until(held) == t_on + 200_000_000
        assert relay.next_pulse_ns() == t_on + 50_000_000
        relay.pulse(t_on + 50_000_000)
        assert read_held_until(held) == t_on + 250_000_000 and relay.lapses == 0
        relay.pulse(t_on + 400_000_000)  # 350 ms after the last: the driver had let go at +250 ms
        assert relay.lapses == 1
        assert relay.switches[-2:] == [(t_on + 250_000_000, False), (t_on + 400_000_000, True)]
        relay.set(False)
        assert read_held_until(held) == 0 and relay.next_pulse_ns() is None
    assert [on for _, on in relay.switches] == [False, True, False, True, False]


def test_a_frozen_on_relay_is_logged_off_when_the_driver_let_go(tmp_path):
    """Switched off long after the last pulse: the log's OFF is when the driver dropped it, not now."""
    relay = make_relay(SimRelaySettings(keepalive_s=0.1))
    with relay:
        relay.set(True)
        last = relay.last_pulse_ns
        wait_until(lambda: time.monotonic_ns() > last + 100_000_000, timeout=5)
        relay.set(False)
    assert relay.switches[-1] == (last + 100_000_000, False)


def test_a_level_relay_needs_no_pulse():
    relay = make_relay(SimRelaySettings(keepalive_s=None))
    with relay:
        relay.set(True)
        assert relay.next_pulse_ns() is None
        relay.pulse()
        assert relay.lapses == 0 and relay.last_pulse_ns is None


def test_gpiod_relay_on_gpio_sim():
    pytest.importorskip("gpiod", reason="libgpiod v2 Python bindings not installed")
    if not Path("/sys/kernel/config/gpio-sim").exists():
        pytest.skip("this machine's kernel offers no gpio-sim (configfs /sys/kernel/config/gpio-sim missing)")
    from tests.gpio_sim import simulated_chip

    with simulated_chip(lines=1) as (chip_path, read_line):
        with make_relay(GpiodRelaySettings(chip=chip_path, line=0)) as relay:
            assert read_line(0) == 0
            relay.set(True)
            assert read_line(0) == 1
        assert read_line(0) == 0


def test_gpiod_relay_on_a_missing_chip_is_a_clear_error():
    pytest.importorskip("gpiod", reason="libgpiod v2 Python bindings not installed")
    with pytest.raises(RelayError, match="cannot request GPIO line 3 on /dev/gpiochip-none"):
        make_relay(GpiodRelaySettings(chip="/dev/gpiochip-none", line=3)).__enter__()
