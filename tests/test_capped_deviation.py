"""τ by capped-deviation: unlike the grass by z deviations *and* among the rarest share of the ground (issue 31 item 1)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.density.core import DensityCore
from shared.density.rules import tau_from_rule
from shared.density.settings import (
    CappedDeviationRule, DensityCoreSettings, DensitySettings, GrassDeviationRule, PatchSettings, PatrolSettings, SpareShareRule,
)
from shared.density.store import BankStore
from tests.test_rarity_share import view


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


def _mowing(tmp_path, shift: float, rule) -> list[float]:
    """Share of each mowing view's cells spared, the mowing views' cells all ``shift`` off the patrol's look."""
    patches = PatchSettings(memory=600, min_patrol_views=10, tau=rule, share_window=10)
    settings = DensityCoreSettings(patrol=PatrolSettings(switch_after_n=20), recalibrate="never", patches=patches,
                                   density=DensitySettings(k=5, update="none"))
    rng = np.random.default_rng(2)
    with BankStore(tmp_path) as store:
        core = DensityCore(settings, store)
        for i in range(20):
            core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=float(i), patches=view(rng))
        core.start_mowing()
        return [core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=100.0 + i,
                            patches=view(rng) + shift).rarity.spared.mean() for i in range(40)]


@pytest.mark.parametrize("rule", [GrassDeviationRule(z=2), CappedDeviationRule(z=2, share=0.1)], ids=["floor-alone", "capped"])
def test_ground_that_drifts_from_the_patrols_look_is_spared_at_most_the_share_once_capped(tmp_path, rule):
    spared = float(np.mean(_mowing(tmp_path, 0.6, rule)[10:]))
    if isinstance(rule, CappedDeviationRule):
        assert spared == pytest.approx(0.1, abs=0.03)
    else:
        assert spared > 0.3  # the floor alone: the whole drifted lawn looks unlike the patrol's grass


def test_a_lawn_like_its_patrol_spares_by_the_floor_not_the_share(tmp_path):
    """No plant, no drift: the ceiling is no quota, the floor keeps the commonest grass mown."""
    spared = float(np.mean(_mowing(tmp_path, 0.0, CappedDeviationRule(z=2, share=0.3))[10:]))
    assert spared < 0.1
