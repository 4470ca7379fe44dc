"""τ by capped-deviation: unlike the grass by z deviations *and* among the rarest share of the ground (issue 31 item 1)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.density.rules import tau_from_rule
from shared.density.settings import CappedDeviationRule, GrassDeviationRule, SpareShareRule
from tests.test_rarity_share import mowing_shares


def test_the_lower_of_the_floor_and_the_share_is_tau():
    rng = np.random.default_rng(0)
    grass = np.exp(rng.normal(0.0, 0.1, 10_000))
    few_rare = np.r_[grass, np.exp(rng.normal(-3.0, 0.1, 100))]  # 1 % far off: the floor is the lower
    many_rare = np.r_[grass, np.exp(rng.normal(-3.0, 0.1, 5_000))]  # a third far off: the share is the lower
    for rho in (few_rare, many_rare):
        floor = tau_from_rule(GrassDeviationRule(z=2), rho)
        share = tau_from_rule(SpareShareRule(share=0.2), rho)
        assert tau_from_rule(CappedDeviationRule(z=2, share=0.2), rho) == min(floor, share)
    assert tau_from_rule(CappedDeviationRule(z=2, share=0.2), few_rare) == tau_from_rule(GrassDeviationRule(z=2), few_rare)
    assert tau_from_rule(CappedDeviationRule(z=2, share=0.2), many_rare) == tau_from_rule(SpareShareRule(share=0.2), many_rare)


@pytest.mark.parametrize("rule", [GrassDeviationRule(z=2), CappedDeviationRule(z=2, share=0.1)], ids=["floor-alone", "capped"])
def test_ground_that_drifts_from_the_patrols_look_is_spared_at_most_the_share_once_capped(tmp_path, rule):
    spared = float(np.mean(mowing_shares(tmp_path, rule, 10, 0.6, seed=2)[10:]))
    if isinstance(rule, CappedDeviationRule):
        assert spared == pytest.approx(0.1, abs=0.03)
    else:
        assert spared > 0.2  # the floor alone: the drifted lawn looks unlike the patrol's grass (the memory learning it brings 0.46 down to 0.26)


def test_a_lawn_like_its_patrol_spares_by_the_floor_not_the_share(tmp_path):
    """No plant, no drift: the ceiling is no quota, the floor keeps the commonest grass mown."""
    spared = float(np.mean(mowing_shares(tmp_path, CappedDeviationRule(z=2, share=0.3), 10, 0.0, seed=2)[10:]))
    assert spared < 0.1
