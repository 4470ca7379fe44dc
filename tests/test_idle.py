"""An idle service waits on events, not on polling turns, and still stops at once (issue #16).

Workers block for input for ``Runtime.idle_wait_s`` (stall_s / 4) instead of 0.1 s, the
queries thread blocks until a query or stop, and the actuator turns at tick rate only while
the blade is on or could turn on without a new decision. What that saves is measured in
docs/bench-pipeline.md; here: that the long waits end when they must.
"""

from __future__ import annotations

import threading

import pytest

from services.actuator.relays import SimRelaySettings, make_relay
from services.actuator.service import SELF_ENDING_OFF, Blade, turn_wait_s
from services.actuator.settings import ActuatorSettings
from shared.blade_rule import BladeVerdict
from shared.inbox import Inbox
from shared.runtime import Runtime, ServiceSettings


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
def test_an_off_only_a_decision_can_end_waits_a_kick_interval(blade, reason):
    blade.apply(BladeVerdict(False, reason))
    blade.published(0)
    assert turn_wait_s(blade, SETTINGS, 0) == pytest.approx(KICK_S)


def test_an_idle_wait_ends_when_the_periodic_blade_state_is_due(blade):
    blade.apply(BladeVerdict(False, "deadman"))
    blade.published(0)
    due_in_s = 0.05
    now_ns = blade.next_due_ns() - int(due_in_s * 1e9)
    assert turn_wait_s(blade, SETTINGS, now_ns) == pytest.approx(due_in_s)
    assert turn_wait_s(blade, SETTINGS, blade.next_due_ns()) == SETTINGS.tick_s  # never below a tick


def test_a_watchdog_shorter_than_the_kick_interval_keeps_the_tick(blade):
    settings = ActuatorSettings(tick_s=0.2, watchdog={"timeout_s": 0.5})  # kick interval 0.1 < tick
    blade.apply(BladeVerdict(False, "deadman"))
    blade.published(0)
    assert turn_wait_s(blade, settings, 0) == settings.tick_s
