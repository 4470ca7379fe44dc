"""The rarity map's patch memory (shared.density.patches) and its store: grass only, bounded, nothing lost."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from shared.density import BankTooSmall, EmbeddingRejected, NotCalibrated
from shared.density.patch_store import PatchStore
from shared.density.patches import PatchMemory, kcenter_greedy, knn_matmul
from shared.density.settings import FixedRule, PatchSettings, PatchUpdateSettings, SpareShareRule

GRID, C = (14, 14), 8


def grass(rng: np.random.Generator) -> np.ndarray:
    """A view of plain grass: (14, 14, 8) patches around one look."""
    return rng.normal(0.0, 1.0, (*GRID, C)).astype(np.float32)


def with_flower(rng: np.random.Generator, at: tuple[int, int] = (5, 5), look: float = 8.0) -> np.ndarray:
    """Grass with a 3 × 3-cell flower of another look at ``at``."""
    p = grass(rng)
    r, c = at
    p[r : r + 3, c : c + 3, 0] += look
    return p


def patrolled(settings: PatchSettings, views: int = 40, flowers_every: int | None = None, seed: int = 0) -> PatchMemory:
    rng = np.random.default_rng(seed)
    memory = PatchMemory(GRID, C, settings)
    for v in range(views):
        memory.add_patrol(with_flower(rng) if flowers_every and v % flowers_every == 0 else grass(rng))
    memory.calibrate()
    return memory


def test_a_flower_on_grass_is_spared_where_it_lies():
    memory = patrolled(PatchSettings(memory=800, tau=SpareShareRule(share=0.05)))
    verdict = memory.judge(with_flower(np.random.default_rng(9), at=(8, 2)))
    assert verdict.action == "spare"
    assert verdict.spared[8:11, 2:5].all()
    assert verdict.spared.sum() < 40  # the flower and a rim of smoothing, not the view
    assert memory.judge(grass(np.random.default_rng(10))).spared.sum() < 20


def test_the_patrols_own_flowers_stay_out_of_the_memory():
    """A flower like the patrol's own is still rare: the patrol's rarest patches never become grass."""
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    with_leave_out = patrolled(settings, flowers_every=8)
    without = patrolled(settings.model_copy(update={"leave_out": 0.0}), flowers_every=8)
    flower = with_flower(np.random.default_rng(11), at=(8, 2))
    kept = with_leave_out.judge(flower).density[8:11, 2:5].mean()
    absorbed = without.judge(flower).density[8:11, 2:5].mean()
    assert kept < absorbed


def test_the_memory_is_bounded_and_learns_only_grass_with_a_margin_by_the_old_ratio_gate():
    settings = PatchSettings(memory=300, update=PatchUpdateSettings(gate="tau", margin=1.2, per_view=4))
    memory = patrolled(settings)
    assert memory.size <= 300
    rng = np.random.default_rng(5)
    for _ in range(50):
        p = with_flower(rng)
        verdict = memory.judge(p)
        slots, cells = memory.learn(p, verdict)
        assert len(slots) == len(cells) <= 4
        assert (verdict.density.ravel()[cells] > 1.2 * verdict.tau).all()
        assert not verdict.spared.ravel()[cells].any()
    assert memory.size <= 300 and memory.learned <= 200


def test_calibration_needs_enough_patrol_views_and_judging_needs_calibration():
    memory = PatchMemory(GRID, C, PatchSettings(min_patrol_views=10))
    with pytest.raises(NotCalibrated):
        memory.judge(grass(np.random.default_rng(0)))
    for _ in range(5):
        memory.add_patrol(grass(np.random.default_rng(1)))
    with pytest.raises(BankTooSmall, match="at least 10 patrol views"):
        memory.calibrate()


@pytest.mark.parametrize("bad, why", [
    (np.zeros((7, 7, C), np.float32), "dim"),
    (np.full((*GRID, C), np.nan, np.float32), "nonfinite"),
], ids=["wrong-grid", "nan"])
def test_bad_patches_are_refused_with_the_reason(bad, why):
    memory = PatchMemory(GRID, C)
    with pytest.raises(EmbeddingRejected) as info:
        memory.add_patrol(bad)
    assert info.value.reason == why


def test_a_fixed_tau_is_kept_as_given():
    assert patrolled(PatchSettings(memory=200, tau=FixedRule(value=0.5))).tau == 0.5


def test_state_round_trip_judges_alike():
    memory = patrolled(PatchSettings(memory=400))
    again = PatchMemory.from_state(memory.state(), memory.settings)
    view = with_flower(np.random.default_rng(3))
    np.testing.assert_array_equal(memory.judge(view).density, again.judge(view).density)


def test_the_coreset_covers_what_a_random_sample_misses():
    """k-center greedy keeps one of each look (PatchCore's coverage), which is why it is not the default."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.1, (990, 4)), rng.normal(50, 0.1, (10, 4))]).astype(np.float32)
    picked = kcenter_greedy(x, 20)
    assert len(set(picked.tolist())) == 20 and (picked >= 990).any()


def test_store_snapshot_and_journal_rebuild_the_memory_after_a_kill(tmp_path):
    """Patrol views and learned patches journalled as they come: a memory rebuilt from disk judges alike."""
    settings = PatchSettings(memory=300, min_patrol_views=10)
    rng = np.random.default_rng(0)
    store = PatchStore(tmp_path)
    memory = PatchMemory(GRID, C, settings)
    store.snapshot(memory, {})
    for _ in range(20):
        view = grass(rng)
        store.patrol_view(memory.check(view).reshape(-1, C), memory.views)
        memory.add_patrol(view)
    memory.calibrate()
    store.snapshot(memory, {})
    for _ in range(10):
        view = with_flower(rng)
        slots, cells = memory.learn(view, memory.judge(view))
        store.learned(slots, view.reshape(-1, C)[cells])
    store.close()  # what a SIGKILL leaves: the snapshot and a journal with every record fsync'd
    restored = PatchStore(tmp_path).restore(settings)
    assert restored.problems == [] and restored.memory is not None
    probe = with_flower(np.random.default_rng(99))
    np.testing.assert_array_equal(restored.memory.judge(probe).density, memory.judge(probe).density)
    assert restored.memory.learned == memory.learned


def test_a_patrol_view_cut_short_by_a_crash_is_left_out(tmp_path):
    settings = PatchSettings(memory=300, min_patrol_views=2)
    store = PatchStore(tmp_path)
    memory = PatchMemory(GRID, C, settings)
    store.snapshot(memory, {})
    view = grass(np.random.default_rng(0))
    store.patrol_view(view.reshape(-1, C), 0)
    store.patrol_view(view.reshape(-1, C)[:50], 1)  # the crash cut the second view's write short
    store.close()
    restored = PatchStore(tmp_path).restore(settings)
    assert restored.memory.patrol_views == 1


def test_a_snapshot_of_other_settings_is_moved_aside(tmp_path):
    store = PatchStore(tmp_path)
    store.snapshot(PatchMemory(GRID, C, PatchSettings(k=3)), {})
    store.close()
    found = PatchStore(tmp_path).restore(PatchSettings(k=5))
    assert found.memory is None and "other patch settings" in found.problems[0]


def framed_grass(rng: np.random.Generator, border: float = 0.25) -> np.ndarray:
    """Grass as a CNN sees it through padding: the view's outer cells alike (a tight look), the middle varied."""
    p = grass(rng)
    edge = np.ones(GRID, bool)
    edge[2:-2, 2:-2] = False
    p[edge] *= border
    return p


def test_by_position_finds_a_flower_on_the_border_that_a_pooled_memory_takes_for_grass():
    flower = framed_grass(np.random.default_rng(21))
    flower[0:2, 5:8, 0] += 2.0  # on the far border: unlike the border's grass, like the middle's
    rule = {"rule": "grass-deviation", "z": 3.0}
    found = {}
    for by_position in (False, True):
        rng = np.random.default_rng(0)
        memory = PatchMemory(GRID, C, PatchSettings(memory=1500, tau=rule, by_position=by_position, smooth=0.0))
        for _ in range(40):
            memory.add_patrol(framed_grass(rng))
        memory.calibrate()
        verdict = memory.judge(flower)
        found[by_position] = verdict.spared[0:2, 5:8].mean()
        assert memory.judge(framed_grass(np.random.default_rng(22))).spared.mean() < 0.05
    assert found[True] > 0.8 and found[False] < 0.2


def test_the_cells_offsets_survive_a_snapshot(tmp_path):
    settings = PatchSettings(memory=400, by_position=True)
    rng = np.random.default_rng(3)
    store = PatchStore(tmp_path)
    memory = PatchMemory(GRID, C, settings)
    for _ in range(20):
        memory.add_patrol(framed_grass(rng))
    memory.calibrate()
    store.snapshot(memory, {})
    store.close()
    restored = PatchStore(tmp_path).restore(settings).memory
    assert restored is not None
    view = framed_grass(np.random.default_rng(4))
    np.testing.assert_array_equal(restored.judge(view).density, memory.judge(view).density)
    assert np.ptp(memory.state().offset) > 0.1  # the border's grass is more common than the middle's


def test_a_plant_seen_in_consecutive_patrol_views_is_still_left_out_of_the_memory():
    """Consecutive views overlap: a flower met in views 10 and 11 (and nowhere else) looks common to itself
    unless the patrol judges each view without its neighbours too."""
    rng = np.random.default_rng(3)
    views = [grass(rng) for _ in range(40)]
    flower_look = np.full((3, 3, C), 0.0, np.float32)
    flower_look[..., 0] = 8.0  # one look over the plant's cells
    for v, at in ((10, (5, 5)), (11, (9, 5))):  # the same plant, further down the next view
        r, c = at
        views[v][r : r + 3, c : c + 3] = flower_look + rng.normal(0.0, 0.1, (3, 3, C)).astype(np.float32)

    def memory(neighbours: int) -> PatchMemory:
        m = PatchMemory(GRID, C, PatchSettings(memory=8000, leave_out=0.02, neighbours=neighbours, smooth=0.0,
                                               tau=SpareShareRule(share=0.05)))
        for v in views:
            m.add_patrol(v)
        m.calibrate()
        return m

    probe = grass(np.random.default_rng(12))
    probe[2:5, 2:5] = flower_look
    alone, with_neighbours = memory(0).judge(probe), memory(1).judge(probe)
    assert with_neighbours.spared[2:5, 2:5].all()
    assert with_neighbours.density[2:5, 2:5].mean() < alone.density[2:5, 2:5].mean() / 2


# -- the kNN's engine and projection (issue 34) --------------------------------------------
WIDE = 32  # channels of a low-rank lawn: the projection has something to keep and something to drop


def low_rank(rng: np.random.Generator, mixing: np.ndarray, flower: bool = False) -> np.ndarray:
    """(14, 14, 32) patches from 6 latent looks mixed into 32 channels, plus a little noise; a flower lies far out along the first.

    (A flower along a look the patrol never had would be lost: PCA fitted on grass drops it.)
    """
    z = rng.normal(0.0, 1.0, (*GRID, mixing.shape[0]))
    if flower:
        z[5:8, 5:8, 0] += 8.0
    return (z @ mixing + rng.normal(0.0, 0.05, (*GRID, WIDE))).astype(np.float32)


def low_rank_memory(settings: PatchSettings, seed: int = 0) -> tuple[PatchMemory, np.ndarray]:
    rng = np.random.default_rng(seed)
    mixing = rng.normal(0.0, 1.0, (6, WIDE))
    memory = PatchMemory(GRID, WIDE, settings)
    for _ in range(30):
        memory.add_patrol(low_rank(rng, mixing))
    memory.calibrate()
    return memory, mixing


@pytest.mark.parametrize("bad", [{"project": 1}, {"project": 0}, {"knn": "gpu"}], ids=["project-1", "project-0", "knn-gpu"])
def test_the_knn_options_validate(bad):
    with pytest.raises(ValueError):
        PatchSettings(**bad)


def test_a_projection_wider_than_the_patches_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="patches.project"):
        PatchMemory(GRID, C, PatchSettings(project=C + 1))


def test_the_matmul_knn_gives_faiss_densities():
    """One matrix product per frame is the same exact kNN: calibration, τ and every map alike."""
    settings = PatchSettings(memory=600, neighbours=1)
    by_faiss, mixing = low_rank_memory(settings)
    by_matmul, _ = low_rank_memory(settings.model_copy(update={"knn": "matmul"}))
    assert by_matmul.tau == pytest.approx(by_faiss.tau, rel=1e-4)
    rng = np.random.default_rng(5)
    for flower in (False, True):
        view = low_rank(rng, mixing, flower)
        np.testing.assert_allclose(by_matmul.judge(view).density, by_faiss.judge(view).density, rtol=1e-3)


@pytest.mark.parametrize("k", [1, 3, 12, 13, 40])
def test_the_matmul_knns_few_smallest_are_the_partial_sorts_bit_for_bit(k):
    """k argmin passes (k ≤ 12) or the partial sort: the same k smallest squared distances, ties and a memory of k included."""
    rng = np.random.default_rng(k)
    for m in (k, k + 1, 500):
        q = rng.normal(size=(37, 20)).astype(np.float32)
        mem = rng.normal(size=(m, 20)).astype(np.float32)
        mem[: m // 3] = mem[0]  # a third of the memory one patch: ties among the nearest
        sq = np.einsum("ij,ij->i", mem, mem)
        d2 = q @ mem.T
        d2 *= -2.0
        d2 += sq
        want = np.sort(d2, axis=1)[:, :k] + np.einsum("ij,ij->i", q, q)[:, None]
        got, idx = knn_matmul(q, mem, sq, k, indices=False)
        assert idx is None and got.shape == (37, k)
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("knn", ["faiss", "matmul"])
def test_a_projected_map_decides_most_cells_as_the_exact_one(knn):
    exact, mixing = low_rank_memory(PatchSettings(memory=600))
    projected, _ = low_rank_memory(PatchSettings(memory=600, project=8, knn=knn))
    rng = np.random.default_rng(6)
    same, flowers = [], 0
    for i in range(20):
        view = low_rank(rng, mixing, flower=i % 2 == 0)
        a, b = exact.judge(view), projected.judge(view)
        same.append(np.mean(a.spared == b.spared))
        flowers += bool(b.spared[5:8, 5:8].all()) if i % 2 == 0 else 0
    assert np.mean(same) >= 0.97
    assert flowers == 10  # the flower still stands out in 8 of 32 dimensions


def test_the_projection_survives_a_snapshot_and_learns_consistently(tmp_path):
    """A restart judges the same: the projection is in the snapshot, and learned patches are projected alike."""
    settings = PatchSettings(memory=600, project=8, knn="matmul")
    memory, mixing = low_rank_memory(settings)
    store = PatchStore(tmp_path)
    store.snapshot(memory, {})
    rng = np.random.default_rng(7)
    for _ in range(5):
        view = low_rank(rng, mixing)
        slots, cells = memory.learn(view, memory.judge(view))
        store.learned(slots, view.reshape(-1, WIDE)[cells])
    store.close()
    restored = PatchStore(tmp_path).restore(settings)
    assert restored.problems == [] and restored.memory is not None
    np.testing.assert_array_equal(restored.memory.state().basis, memory.state().basis)
    probe = low_rank(np.random.default_rng(8), mixing, flower=True)
    np.testing.assert_array_equal(restored.memory.judge(probe).density, memory.judge(probe).density)
    exact_settings = settings.model_copy(update={"project": None})
    with pytest.raises(ValueError, match="patches.project"):
        PatchMemory.from_state(memory.state(), exact_settings)


def test_a_cell_like_the_patrols_rare_tail_looks_like_a_flower_and_long_grass_does_not():
    """flower_like: the overgrowth rule's check (issue 33 item 4). The patrol's flowers make its rare tail; grass grown
    long beside them is rare too (a look the patrol never met) but nearer the grass than the flowers."""
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    rng = np.random.default_rng(3)

    def flowered(view: np.ndarray, r: int, c: int) -> np.ndarray:  # a 3 × 3-cell flower: one look, less varied than grass
        view[r : r + 3, c : c + 3] = 0.5 * view[r : r + 3, c : c + 3] + np.eye(C)[0] * 8.0
        return view

    memory = PatchMemory(GRID, C, settings)
    for v in range(40):  # two views of the 40 hold a flower: rare enough for the leave-out (a look in many views is not)
        memory.add_patrol(flowered(grass(rng), 4, 4) if v % 20 == 0 else grass(rng))
    memory.calibrate()
    view = flowered(grass(rng), 2, 2)  # a flower of the patrol's look
    view[8:11, 8:11, 1] += 3.0  # long grass: off the grass, not towards the flowers
    cells = np.zeros(GRID, bool)
    cells[3, 3] = cells[9, 9] = cells[12, 0] = True  # the flower, the long grass, plain grass (row-major order)
    np.testing.assert_array_equal(memory.flower_like(view, cells), [True, False, False])
    assert memory.flower_like(view, np.zeros(GRID, bool)).shape == (0,)
    # kept through a snapshot; a memory with no rare tail cannot tell (the ratio decides then)
    restored = PatchMemory.from_state(memory.state(), settings)
    np.testing.assert_array_equal(restored.flower_like(view, cells), [True, False, False])
    assert patrolled(settings.model_copy(update={"leave_out": 0.0}), flowers_every=8).flower_like(view, cells) is None


def test_the_rare_tail_survives_the_store(tmp_path):
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    memory = patrolled(settings, flowers_every=4)
    store = PatchStore(tmp_path)
    store.snapshot(memory, {})
    store.close()
    again = PatchStore(tmp_path).restore(settings).memory
    assert again is not None
    np.testing.assert_array_equal(again.state().rare, memory.state().rare)
    assert len(memory.state().rare) > 0


def test_a_rare_tail_of_the_wrong_shape_or_not_finite_is_refused(tmp_path):
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    state = patrolled(settings, flowers_every=4).state()
    for bad in (state.rare[:, :-1], state.rare.ravel(), np.where(np.arange(C) == 0, np.nan, state.rare)):
        with pytest.raises(ValueError, match="rare patches"):
            PatchMemory.from_state(replace(state, rare=bad), settings)
    PatchStore(tmp_path).snapshot(PatchMemory.from_state(state, settings), {})  # the store moves a bad one aside
    with np.load(tmp_path / "memory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rare"] = np.full_like(arrays["rare"], np.inf)
    np.savez(tmp_path / "memory.npz", **arrays)
    found = PatchStore(tmp_path).restore(settings)
    assert found.memory is None and any("rare patches" in p for p in found.problems)


def test_the_rare_tail_holds_what_the_map_spares_on_the_patrol_too():
    """The leave-out's rarest patches (89 of the 889 candidates here) and the calibration views' cells spared at τ
    (5 % of 40 views × 196 cells, ~390): a look met in many views is not among the rarest, but the map spares it."""
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    memory = patrolled(settings, flowers_every=20)
    rare = memory.state().rare
    assert 89 + 300 < len(rare) < 89 + 500
    without_share = patrolled(settings.model_copy(update={"tau": SpareShareRule(share=0.001)}), flowers_every=20)
    assert len(without_share.state().rare) < 89 + 20  # τ spares almost nothing: the rarest patches alone


def test_a_memory_patch_not_finite_is_refused_and_the_store_moves_it_aside(tmp_path):
    """A corrupt snapshot's NaN patch would be every cell's nearest (the kNN's argmin passes take NaN first): ρ NaN, nothing
    spared, the flowers cut. The memory is refused and the patrol starts over."""
    settings = PatchSettings(memory=800, tau=SpareShareRule(share=0.05), leave_out=0.1)
    state = patrolled(settings, flowers_every=4).state()
    bad = state.memory.copy()
    bad[3, 0] = np.nan
    with pytest.raises(ValueError, match="memory patches"):
        PatchMemory.from_state(replace(state, memory=bad), settings)
    PatchStore(tmp_path).snapshot(PatchMemory.from_state(state, settings), {})
    with np.load(tmp_path / "memory.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["memory"][0, 0] = np.inf
    np.savez(tmp_path / "memory.npz", **arrays)
    found = PatchStore(tmp_path).restore(settings)
    assert found.memory is None and any("memory patches" in p for p in found.problems)
