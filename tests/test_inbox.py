import threading

import numpy as np
import pytest

from shared.inbox import Inbox
from shared.metrics import Counters, LatencyWindow


def test_drop_oldest_keeps_the_newest_items():
    box = Inbox(3, "drop-oldest")
    for i in range(5):
        box.put(i)
    assert [box.get(0) for _ in range(3)] == [2, 3, 4]
    assert box.counters.get("dropped") == 2 and box.counters.get("received") == 5


def test_drop_newest_keeps_order_and_the_oldest_items():
    box = Inbox(3, "drop-newest")
    for i in range(5):
        box.put(i)
    assert box.get_batch(10, 0) == [0, 1, 2]
    assert box.counters.get("dropped") == 2


def test_get_times_out_empty_and_wakes_on_put():
    box = Inbox(2)
    assert box.get(0.01) is None
    threading.Timer(0.05, box.put, args=("x",)).start()
    assert box.get(5) == "x"


def test_wake_ends_a_wait_once_and_counts_nothing():
    box = Inbox(2)
    threading.Timer(0.05, box.wake).start()
    waiter = threading.Thread(target=lambda: results.append(box.get_batch(4, timeout=30)))
    results: list = []
    waiter.start()
    waiter.join(10)
    assert not waiter.is_alive() and results == [[]]
    assert box.counters.get("received") == 0 and len(box) == 0
    assert box.get(0.01) is None  # the wake was used up: this wait runs to its timeout
    box.wake()
    box.put("x")
    assert box.get(0) == "x" and box.get(0.01) is None  # a wake with an item queued hands out the item


def test_put_never_blocks_when_full():
    box = Inbox(1)
    done = threading.Event()

    def flood():
        for i in range(10_000):
            box.put(i)
        done.set()

    threading.Thread(target=flood).start()
    assert done.wait(5)
    assert len(box) == 1 and box.get(0) == 9999


def test_batch_takes_up_to_max_items():
    box = Inbox(10)
    for i in range(6):
        box.put(i)
    assert box.get_batch(4, 0) == [0, 1, 2, 3]
    assert box.get_batch(4, 0) == [4, 5]


def test_inbox_size_must_be_positive():
    with pytest.raises(ValueError, match="≥ 1"):
        Inbox(0)


def test_latency_percentiles_and_counters():
    window = LatencyWindow(size=100)
    assert window.percentiles() == {}
    for ms in range(1, 101):
        window.observe(ms)
    p = window.percentiles()
    assert p["p50"] == pytest.approx(50.5) and p["p99"] == pytest.approx(99.01)
    rng = np.random.default_rng(0)
    for size in (1, 2, 7, 1000):  # the same numbers as numpy's linear interpolation
        window = LatencyWindow(size=size)
        values = rng.exponential(20.0, size)
        for v in values:
            window.observe(float(v))
        expected = np.percentile(values, (50, 90, 99))
        assert list(window.percentiles().values()) == pytest.approx(list(expected), rel=1e-12)
    c = Counters()
    c.inc("x", 3)
    assert c.snapshot()["x"] == 3 and set(Counters.BASE) <= set(c.snapshot())
