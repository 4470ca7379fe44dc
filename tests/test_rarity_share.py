"""The rarity map's share of the ground spared, per session, beside the share it aims at (issue 33 item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.density.core import DensityCore
from shared.density.settings import DensityCoreSettings, DensitySettings, PatchSettings, PatrolSettings, SpareShareRule
from shared.density.store import BankStore

GRID, C = (14, 14), 8
HOUR = 3600.0


def view(rng: np.random.Generator, flower: bool = False) -> np.ndarray:
    p = rng.normal(0, 1, (*GRID, C)).astype(np.float32)
    if flower:
        p[2:8, 3:10, 0] += 8.0  # 42 of the 196 cells
    return p


def patrolled(store: BankStore, tau=None) -> tuple[DensityCore, np.random.Generator]:
    patches = PatchSettings(memory=600, min_patrol_views=10, **({} if tau is None else {"tau": tau}))
    settings = DensityCoreSettings(patrol=PatrolSettings(switch_after_n=20), recalibrate="never", patches=patches,
                                   density=DensitySettings(k=5, update="none"))
    core = DensityCore(settings, store)
    rng = np.random.default_rng(0)
    for i in range(20):
        core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=float(i), patches=view(rng))
    core.start_mowing()
    return core, rng


def mow(core: DensityCore, rng: np.random.Generator, t: float, flower: bool) -> None:
    core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=t, patches=view(rng, flower))


def test_the_share_spared_is_counted_per_session_beside_the_aim(tmp_path):
    with BankStore(tmp_path) as store:
        core, rng = patrolled(store, SpareShareRule(share=0.05))
        before = core.stats().rarity
        assert before.session_share is None and before.session_cells == 0 and before.aim_share == 0.05
        for i in range(4):
            mow(core, rng, 100.0 + i, flower=True)
        first = core.stats().rarity
        assert first.session_cells == 4 * 196 and first.session_share >= 42 / 196  # the flower at least, in every view
        for i in range(4):  # next session, an hour later: grass only
            mow(core, rng, 100.0 + 2 * HOUR + i, flower=False)
        second = core.stats().rarity
        assert second.session_cells == 4 * 196 and second.session_share < first.session_share - 0.15
        assert second.spared_cell_share == pytest.approx((first.session_share + second.session_share) / 2)  # since the start


def test_an_operators_share_is_the_aim_and_starts_the_count_again_and_a_restart_keeps_it(tmp_path):
    with BankStore(tmp_path) as store:
        core, rng = patrolled(store)
        assert core.stats().rarity.aim_share is None  # grass-deviation aims at no share
        mow(core, rng, 100.0, flower=True)
        core.set_spare_share(0.3)
        after = core.stats().rarity
        assert (after.aim_share, after.session_cells, after.tau_rule) == (0.3, 0, "spare-share")
        mow(core, rng, 101.0, flower=False)
        core.snapshot_if_due(force=True)
        said = core.stats().rarity
    with BankStore(tmp_path) as store:
        again = DensityCore(core.settings, store)
        assert not again.restore()
        assert again.stats().rarity == said  # the session's count and its aim survive a restart of the service


def test_the_page_shows_the_sessions_share_beside_the_aim(tmp_path):
    from services.tools.web.rows import ground_row

    with BankStore(tmp_path) as store:
        core, rng = patrolled(store, SpareShareRule(share=0.05))
        assert ground_row(core.stats().rarity)["session_share"] is None
        for i in range(3):
            mow(core, rng, 100.0 + i, flower=True)
        r = core.stats().rarity
    row = ground_row(r)
    assert (row["session_share"], row["aim_share"], row["session_cells"]) == (r.session_share, 0.05, 3 * 196)
    assert row["off_by"] == pytest.approx(r.session_share - 0.05)
    assert ground_row(r.model_copy(update={"aim_share": None, "tau_rule": "grass-deviation"}))["off_by"] is None
    assert ground_row(None) is None  # no rarity map (patches off)


def mowing_shares(tmp_path, rule, window: int, shift: float, seed: int = 1) -> list[float]:
    """Share of each of 40 mowing views' cells spared, every cell ``shift`` off the patrol's look (cut grass looks rarer)."""
    patches = PatchSettings(memory=600, min_patrol_views=10, tau=rule, share_window=window)
    settings = DensityCoreSettings(patrol=PatrolSettings(switch_after_n=20), recalibrate="never", patches=patches,
                                   density=DensitySettings(k=5, update="none"))
    rng = np.random.default_rng(seed)
    with BankStore(tmp_path) as store:
        core = DensityCore(settings, store)
        for i in range(20):
            core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=float(i), patches=view(rng))
        core.start_mowing()
        return [core.accept(rng.normal(5, 1, 4).astype(np.float32), "bb", "h", 4, t=100.0 + i,
                            patches=view(rng) + shift).rarity.spared.mean() for i in range(40)]


@pytest.mark.parametrize("window", [0, 10], ids=["tau-of-the-patrol", "tau-follows-the-ground"])
def test_a_spare_share_holds_on_ground_that_looks_rarer_than_the_patrols_once_tau_follows_it(tmp_path, window):
    """Cut grass looks rarer than the patrol's: τ set on the patrol spares far more than the aim, τ read on the ground mown spares the aim."""
    after = float(np.mean(mowing_shares(tmp_path, SpareShareRule(share=0.1), window, 0.6)[10:]))  # once the window is full
    if window:
        assert after == pytest.approx(0.1, abs=0.03)
    else:
        assert after > 0.3  # the patrol's τ: the whole drifted lawn looks rare
