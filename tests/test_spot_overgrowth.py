"""No grass trapped for ever (issue 33 item 4): ground the spots spared for weeks, no flower on it now, is cut once."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shared.spot_overgrowth import DAY_S, SpotOvergrowth, SpotOvergrowthSettings

GRASS, FLOWER = False, True  # whether a spared spot looks like a flower now (SpotOvergrowth.flowers)


def ledger(**settings) -> SpotOvergrowth:
    return SpotOvergrowth(SpotOvergrowthSettings(max_spared_days=21, pass_s=3600, **settings))


def test_off_by_default_every_spot_stays():
    rule = SpotOvergrowth(SpotOvergrowthSettings())
    assert not rule.on
    assert rule.keep(np.zeros((3, 2)), np.full(3, GRASS), 100 * DAY_S).all() and not rule.since


def test_ground_spared_for_longer_than_the_days_is_cut_for_the_pass_unless_a_flower_is_on_it():
    rule = ledger()
    xy = np.array([[1.02, 1.03], [2.05, 1.0]])
    assert rule.keep(xy, [GRASS, FLOWER], 0.0).all()  # the clocks start
    assert rule.keep(xy, [GRASS, FLOWER], 20 * DAY_S).all()
    due = 22 * DAY_S
    np.testing.assert_array_equal(rule.keep(xy, [GRASS, FLOWER], due), [False, True])  # the flower is kept
    assert not rule.keep(xy[:1], [GRASS], due + 3000)[0]  # the rest of the pass
    assert rule.keep(xy[:1] + 0.05, [FLOWER], due + 100)[0]  # the same cell, a flower on it now: kept
    assert rule.dropped == 2


def test_a_cut_stops_the_clock_and_the_ledger_survives_a_restart():
    rule = ledger()
    xy = np.array([[1.0, 1.0], [3.0, 3.0]])
    rule.keep(xy, [GRASS, GRASS], 0.0)
    assert rule.cut(lambda centres: centres[:, 0] < 2) == 1  # the disc cut the first cell
    again = ledger()
    again.load(json.loads(json.dumps(rule.to_json())))
    np.testing.assert_array_equal(again.keep(xy, [GRASS, GRASS], 22 * DAY_S), [True, False])  # a new clock for the cut one
    other = SpotOvergrowth(SpotOvergrowthSettings(max_spared_days=21, cell_m=0.2))
    other.load(rule.to_json())
    assert not other.since  # another cell size is other ground: not read


@pytest.mark.parametrize("bad", [{"max_spared_days": 0}, {"cell_m": 0}, {"flower_ratio": 1.5}], ids=["days", "cell", "ratio"])
def test_the_settings_validate(bad):
    with pytest.raises(ValueError):
        SpotOvergrowthSettings(**bad)


def test_a_flower_is_told_by_the_patrol_tail_or_by_the_ratio():
    tail = ledger()  # flower = patrol-tail, the default
    np.testing.assert_array_equal(tail.flowers(np.array([0.1, 0.9]), np.array([False, True])), [False, True])
    # a memory without a rare tail (leave_out 0, an old snapshot): the ratio decides
    np.testing.assert_array_equal(tail.flowers(np.array([0.1, 0.9]), None), [True, False])
    ratio = ledger(flower="ratio", flower_ratio=0.5)
    np.testing.assert_array_equal(ratio.flowers(np.array([0.1, 0.9]), np.array([False, True])), [True, False])
    with pytest.raises(ValueError):
        SpotOvergrowthSettings(flower="colour")


def test_the_due_spots_are_marked_and_tallied_against_the_truth():
    rule = ledger()
    xy = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    rule.keep(xy, [GRASS, FLOWER, GRASS], 0.0)
    assert not rule.last_due.any()  # nothing due yet
    rule.keep(xy[1:], [FLOWER, GRASS], 22 * DAY_S)
    np.testing.assert_array_equal(rule.last_due, [True, True])  # the flower kept is due too
    rule.tally(np.array([FLOWER, GRASS]), np.array([True, True]))  # a plant in flower on both
    assert rule.judged == {"flower_kept": 1, "flower_cut": 1, "other_kept": 0, "other_cut": 0}
    again = ledger()
    again.load(json.loads(json.dumps(rule.to_json())))
    assert again.judged == rule.judged
    off = SpotOvergrowth(SpotOvergrowthSettings())
    off.keep(xy, [GRASS] * 3, 100 * DAY_S)
    np.testing.assert_array_equal(off.last_due, [False] * 3)  # the rule off: nothing due
