"""An idle service waits on events, not on polling turns, and still stops at once (issue #16).

Workers block for input for ``Runtime.idle_wait_s`` (stall_s / 4) instead of 0.1 s, the
queries thread blocks until a query or stop, and the actuator turns at tick rate only while
the blade is on or could turn on without a new decision; otherwise it turns when its BladeState
is due and gives its watchdog idle kicks, which the watchdog parent may wait longer for. What that
saves is measured in docs/bench-pipeline.md; here: that the long waits end when they must, and
that the relay is never on while the watchdog holds only an idle kick.
"""

from __future__ import annotations

import os
import threading
import time

import pytest

from services.actuator.relays import SimRelaySettings, make_relay
from services.actuator.service import SELF_ENDING_OFF, Blade, turn_wait_s
from services.actuator.service import main as actuator_main
from services.actuator.settings import ActuatorSettings
from services.actuator.watchdog import ARMED, IDLE, Kicker, deadline_after, idle_timeout_s
from shared.blade_rule import BladeVerdict, SafetySettings
from shared.inbox import Inbox
from shared.keys import Keys
from shared.messages import BladeState
from shared.runtime import Runtime, ServiceSettings
from shared.sdnotify import SystemdNotifier
from tests.harness import Collector, ServiceThread, Upstream, wait_until


def _blocked_get(box: Inbox) -> tuple[threading.Thread, list]:
    got: list = []
    thread = threading.Thread(target=lambda: got.append(box.get(timeout=None)), daemon=True)
    thread.start()
    return thread, got


def test_stop_waiting_wakes_a_get_that_would_wait_forever_and_keeps_what_is_queued():
    box = Inbox(4)
    thread, got = _blocked_get(box)
    box.stop_waiting()
    thread.join(timeout=10)
    assert not thread.is_alive() and got == [None]
    box.put("late")
    assert box.get(timeout=None) == "late"  # queued items are still handed out
    assert box.get(timeout=None) is None  # and no later get waits
    assert box.get_batch(8, timeout=None) == []


def test_setting_stop_wakes_a_worker_blocked_on_its_inbox(bus):
    stop = threading.Event()
    with Runtime("probe", ServiceSettings(bus=bus), stop) as rt:
        assert rt.idle_wait_s == ServiceSettings().stall_s / 4
        thread, got = _blocked_get(rt.inbox("test/idle"))
        stop.set()  # as SIGTERM does: the heartbeat thread sees it and wakes the inboxes
        thread.join(timeout=10)
        assert not thread.is_alive() and got == [None]
    assert not [t for t in rt._threads if t.is_alive()]  # heartbeat and queries threads ended


def test_an_inbox_made_after_stop_does_not_wait(bus):
    stop = threading.Event()
    with Runtime("probe", ServiceSettings(bus=bus), stop) as rt:
        stop.set()
        assert rt.inbox("test/idle/late").get(timeout=None) is None


# -- the actuator's turn rate ----------------------------------------------------------------------
@pytest.fixture
def blade():
    with make_relay(SimRelaySettings()) as relay:
        yield Blade(relay, None, state_hz=2.0)


SETTINGS = ActuatorSettings()  # tick 0.02 s, watchdog 0.5 s: a kick every 0.1 s
KICK_S = SETTINGS.watchdog.timeout_s / 5


def test_the_blade_on_is_re_evaluated_every_tick(blade):
    blade.apply(BladeVerdict(True, "decision"))
    blade.published(0)
    assert turn_wait_s(blade, SETTINGS, 0) == SETTINGS.tick_s


@pytest.mark.parametrize("reason", sorted(SELF_ENDING_OFF))
def test_an_off_that_can_end_by_itself_is_re_evaluated_every_tick(blade, reason):
    blade.apply(BladeVerdict(False, reason))
    blade.published(0)
    assert turn_wait_s(blade, SETTINGS, 0) == SETTINGS.tick_s


@pytest.mark.parametrize("reason", ["startup", "watchdog", "deadman", "stale", "patrol", "malformed", "decision"])
def test_an_off_only_a_decision_can_end_waits_until_the_blade_state_is_due(blade, reason):
    blade.apply(BladeVerdict(False, reason))
    blade.published(0)
    assert turn_wait_s(blade, SETTINGS, 0) == pytest.approx(1 / SETTINGS.state_hz)


def test_an_idle_wait_ends_when_the_periodic_blade_state_is_due(blade):
    blade.apply(BladeVerdict(False, "deadman"))
    blade.published(0)
    due_in_s = 0.05
    now_ns = blade.next_due_ns() - int(due_in_s * 1e9)
    assert turn_wait_s(blade, SETTINGS, now_ns) == pytest.approx(due_in_s)
    assert turn_wait_s(blade, SETTINGS, blade.next_due_ns()) == SETTINGS.tick_s  # never below a tick


def test_an_idle_wait_keeps_systemds_ping_interval(blade):
    blade.apply(BladeVerdict(False, "deadman"))
    blade.published(0)
    assert turn_wait_s(blade, SETTINGS, 0, longest_s=0.2) == pytest.approx(0.2)


def test_a_tick_longer_than_the_idle_wait_keeps_the_tick():
    settings = ActuatorSettings(tick_s=0.2, state_hz=10.0)  # BladeState due every 0.1 s < tick
    with make_relay(SimRelaySettings()) as relay:
        blade = Blade(relay, None, settings.state_hz)
        blade.apply(BladeVerdict(False, "deadman"))
        blade.published(0)
        assert turn_wait_s(blade, settings, 0) == settings.tick_s


# -- the watchdog's kicks ---------------------------------------------------------------------------
@pytest.fixture
def pipe():
    read_fd, write_fd = os.pipe()
    os.set_blocking(read_fd, False)
    yield read_fd, write_fd
    for fd in (read_fd, write_fd):
        try:
            os.close(fd)
        except OSError:
            pass


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 4096)
    except BlockingIOError:
        return b""


def test_a_change_of_promise_is_kicked_at_once_and_repeats_are_rate_limited(pipe):
    read_fd, write_fd = pipe
    kick = Kicker(write_fd, timeout_s=60.0, notifier=SystemdNotifier(None))  # a kick every 12 s at most
    assert kick(armed=False) and kick(armed=False)
    assert _read(read_fd) == IDLE
    assert kick(armed=True)  # arming never waits for the rate limit: the relay goes on right after
    assert kick(armed=True)
    assert _read(read_fd) == ARMED
    assert kick(armed=False)
    assert _read(read_fd) == IDLE


def test_a_kick_says_when_the_parent_is_gone(pipe):
    read_fd, write_fd = pipe
    kick = Kicker(write_fd, timeout_s=0.5, notifier=SystemdNotifier(None))
    os.close(read_fd)
    assert kick(armed=True) is False


def test_the_parent_reads_the_last_kick_as_the_loops_word():
    settings = ActuatorSettings()
    idle_s = idle_timeout_s(settings)
    assert idle_s == pytest.approx(5 / settings.state_hz) and idle_s > settings.watchdog.timeout_s
    assert deadline_after(IDLE + ARMED, 100.0, 0.5, idle_s) == pytest.approx(100.5)
    assert deadline_after(ARMED + IDLE, 100.0, 0.5, idle_s) == pytest.approx(100.0 + idle_s)


class RecordingKicker(Kicker):
    """A kicker on a real pipe that also notes when it was told what (CLOCK_MONOTONIC ns)."""

    def __init__(self, fd: int) -> None:
        super().__init__(fd, timeout_s=0.5, notifier=SystemdNotifier(None))
        self.told: list[tuple[int, bool]] = []

    def __call__(self, armed: bool = True) -> bool:
        self.told.append((time.monotonic_ns(), armed))
        return super().__call__(armed)


def test_the_relay_goes_on_only_after_an_armed_kick_and_idles_only_once_off(bus, client, tmp_path, pipe):
    read_fd, write_fd = pipe
    log = tmp_path / "relay.log"
    settings = ActuatorSettings(bus=bus, relay=SimRelaySettings(log_file=log),
                                safety=SafetySettings(deadman_s=0.3, max_age_s=0.3, heartbeat_timeout_s=1.0, min_off_s=0.0))
    kick = RecordingKicker(write_fd)
    states = Collector(client, Keys().blade_state, BladeState)
    upstream = Upstream(client)
    actuator = ServiceThread(lambda s, stop: actuator_main(s, stop, kick=kick), settings).start()
    try:
        for _ in range(2):  # on, then off by the deadman, twice
            def on() -> bool:
                upstream.decide("mow")
                _read(read_fd)
                return bool(states.messages) and states.messages[-1].on
            wait_until(on, timeout=10, interval=0.05, what="blades on")
            since_ns = time.time_ns()
            states.wait_where(lambda s: not s.on and s.reason == "deadman" and s.time_ns > since_ns, timeout=10)
    finally:
        actuator.shutdown()
        upstream.close()
    switches = [(int(t), state == "on") for t, state in (line.split() for line in log.read_text().splitlines() if line)]
    changes = [(t, on) for (t, on), (_, was) in zip(switches[1:], switches) if on != was]  # after opening OFF
    assert [on for _, on in changes] == [True, False, True, False]
    for t, on in changes:
        before = [armed for told_ns, armed in kick.told if told_ns < t]
        after = [armed for told_ns, armed in kick.told if told_ns > t]
        if on:
            assert before[-1] is True  # armed, then switched on
        else:
            assert before[-1] is True and after[0] is False  # switched off while armed, idle only after
