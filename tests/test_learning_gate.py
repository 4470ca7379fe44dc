"""The patch memory's learning gate in the grass's own unit, not a ratio of τ (issue 31 item 1).

``gate = "tau"`` (ρ > 1.5 · τ) put the gate 7 σ⁺ of the simulator's grass above τ once τ was 2 σ⁺
below the grass's median, so a mown lawn whose look drifted from the patrol's taught the memory
nothing; ``gate = "grass"`` reads the grass on the ground being mown and keeps clear of τ.
"""

from __future__ import annotations

import numpy as np
import pytest

from shared.density.core import DensityCore
from shared.density.patches import PatchMemory, RarityVerdict
from shared.density.rules import grass_spread, learnable
from shared.density.settings import (
    CappedDeviationRule, DensityCoreSettings, DensitySettings, PatchSettings, PatchUpdateSettings, PatrolSettings,
)
from shared.density.store import BankStore
from tests.test_rarity_share import view

RULE = CappedDeviationRule(z=2, share=0.15)


def mown(tmp_path, gate: str, shift: float, views: int = 60) -> tuple[int, list]:
    """A patrol of 20 grass views, then ``views`` mowing views ``shift`` off its look, a flower in every 4th: cells learned, maps."""
    patches = PatchSettings(memory=600, min_patrol_views=10, tau=RULE, share_window=10, update=PatchUpdateSettings(gate=gate))
    settings = DensityCoreSettings(patrol=PatrolSettings(switch_after_n=20), recalibrate="never", patches=patches,
                                   density=DensitySettings(k=5, update="none"))
    rng = np.random.default_rng(2)
    with BankStore(tmp_path) as store:
        core = DensityCore(settings, store)
        for i in range(20):
            core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=float(i), patches=view(rng))
        core.start_mowing()
        rarities = [core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=100.0 + i,
                                patches=view(rng, flower=i % 4 == 0) + shift).rarity for i in range(views)]
        return core.rarity.memory.learned, rarities


@pytest.mark.parametrize("gate", ["grass", "tau"])
def test_drifted_grass_is_learned_by_the_grass_gate_and_hardly_by_the_ratio(tmp_path, gate):
    learned, rarities = mown(tmp_path, gate, shift=0.6)
    if gate == "grass":
        assert learned >= 0.9 * 4 * (len(rarities) - 10)  # per_view 4 a view once the window is full
    else:
        assert learned < 0.1 * 4 * len(rarities)  # the old gate: 1.5 · τ lies above most of the drifted grass
    flower = np.zeros((14, 14), bool)
    flower[2:8, 3:10] = True
    assert all(r.spared[flower].all() for r in rarities[::4])  # either way the flower is spared in every view


def test_the_grass_gate_never_admits_a_cell_spared_or_within_the_guard_of_tau():
    settings = PatchSettings(memory=300, min_patrol_views=10, update=PatchUpdateSettings(per_view=196))
    memory = PatchMemory((14, 14), 8, settings)
    rng = np.random.default_rng(3)
    for _ in range(20):
        memory.add_patrol(view(rng))
    memory.calibrate()
    median, sigma = memory._grass
    for i in range(30):
        p = view(rng, flower=i % 2 == 0)
        judged = memory.judge(p)
        tau = float(np.quantile(judged.density, 0.2 + 0.02 * i))  # τ anywhere up to above the grass's median
        verdict = RarityVerdict(judged.density, judged.density <= tau, tau, judged.action)
        _, cells = memory.learn(p, verdict, centre=median - 3 * sigma)  # a centre far below: τ is the bound
        rho = verdict.density.ravel()[cells]
        assert not verdict.spared.ravel()[cells].any()
        assert (np.log(rho) > np.log(tau) + sigma).all()
        flower_cells = np.flatnonzero(np.pad(np.ones((6, 7), bool), ((2, 6), (3, 4))).ravel())
        if i % 2 == 0:
            assert not np.isin(cells, flower_cells).any()


def test_learnable_is_the_grass_unit_and_the_guard_above_tau():
    rho = np.exp(np.array([-1.0, -0.5, -0.2, 0.0, 0.3]))
    assert learnable(rho, tau=np.exp(-0.9), centre=0.0, sigma=0.25, below=1.0, guard=1.0).tolist() == [False, False, True, True, True]
    assert learnable(rho, tau=np.exp(-0.1), centre=0.0, sigma=0.25, below=1.0, guard=1.0).tolist() == [False, False, False, False, True]
    assert learnable(rho, tau=np.exp(0.3), centre=0.0, sigma=0.25, below=5.0, guard=0.0).tolist() == [False] * 5  # ρ = τ is spared
    grass = np.random.default_rng(0).normal(2.0, 0.1, 20_000)
    median, sigma = grass_spread(np.r_[grass, np.full(1_000, -9.0)])  # flowers far below: the grass's side is read
    assert median == pytest.approx(2.0, abs=0.01) and sigma == pytest.approx(0.1, rel=0.1)


def test_the_old_ratio_gate_stays_selectable(tmp_path):
    with pytest.raises(ValueError):
        PatchUpdateSettings(gate="nearest")
    assert PatchSettings().update.gate == "grass"
    learned, _ = mown(tmp_path, "tau", shift=0.0, views=20)
    assert learned > 0  # the ratio still learns grass like the patrol's


def test_a_restored_memory_reads_its_unit_again_and_learns_the_drifted_grass(tmp_path):
    learned, _ = mown(tmp_path, "grass", shift=0.6, views=12)
    patches = PatchSettings(memory=600, min_patrol_views=10, tau=RULE, share_window=10)
    settings = DensityCoreSettings(patrol=PatrolSettings(switch_after_n=20), recalibrate="never", patches=patches,
                                   density=DensitySettings(k=5, update="none"))
    rng = np.random.default_rng(9)
    with BankStore(tmp_path) as store:
        again = DensityCore(settings, store)
        assert not again.restore()
        assert again.rarity.memory._grass is None and again.rarity.memory.learned == learned
        for i in range(12):
            again.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=200.0 + i, patches=view(rng) + 0.6)
        assert again.rarity.memory._grass is not None and again.rarity.memory.learned >= learned + 4 * 2
