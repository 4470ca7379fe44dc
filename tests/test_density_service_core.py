"""DensityCore without zenoh: stages, rejections, and resuming from the state directory."""

from __future__ import annotations

import numpy as np
import pytest

from shared.density.core import DensityCore
from services.density.settings import DensityServiceSettings
from shared.density.settings import PatrolMeanRule, PatrolSettings
from shared.density.store import BankStore
from shared.density import BankTooSmall, DensitySettings, EmbeddingRejected, MemoryBank

DIM = 16


def lawn(n: int, seed: int = 0, rare_share: float = 0.1) -> np.ndarray:
    """Embeddings of a lawn: a dominant grass cluster and a few rare plants far from it."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 1, (n, DIM)).astype(np.float32)
    rare = rng.random(n) < rare_share
    x[rare] += rng.normal(6, 1, (int(rare.sum()), DIM)).astype(np.float32)
    return x


def settings(tmp_path, n=40, **density) -> DensityServiceSettings:
    return DensityServiceSettings(
        state_dir=tmp_path / "state", patrol=PatrolSettings(switch_after_n=n), density=DensitySettings(**({"k": 5, "update": "replace-oldest", "tau": PatrolMeanRule(), "learn_margin": None} | density)),
        recalibrate="never"
    )


def new_core(s: DensityServiceSettings) -> DensityCore:
    core = DensityCore(s, BankStore(s.state_dir))
    assert core.restore() == []
    return core


def feed(core: DensityCore, vectors: np.ndarray) -> list:
    out = []
    for v in vectors:
        out.append(core.accept(v, "bb", "h1", DIM))
        if core.patrol_done():
            core.start_mowing()
    return out


def test_patrol_then_mow_matches_the_bank_directly(tmp_path):
    s = settings(tmp_path)
    core = new_core(s)
    data = lawn(100)
    verdicts = feed(core, data)
    assert all(v.stage == "patrol" and v.action == "spare" for v in verdicts[:40])
    assert all(v.stage == "mow" for v in verdicts[40:])
    reference = MemoryBank(DIM, s.density)
    reference.add(data[:40])
    tau = reference.calibrate()
    expected = [reference.step(v) for v in data[40:]]
    assert [v.action for v in verdicts[40:]] == [e.action for e in expected]
    np.testing.assert_allclose([v.density for v in verdicts[40:]], [e.density for e in expected])
    assert verdicts[41].tau == pytest.approx(tau)
    stats = core.stats()
    assert stats.stage == "mow" and stats.patrol == 40 and stats.mown + stats.spared == 60
    assert stats.sigma_d > 0 and stats.k == 5


@pytest.mark.parametrize(
    "vector, backbone, hsh, dim, reason",
    [
        pytest.param(np.full(DIM, np.nan, np.float32), "bb", "h1", DIM, "nonfinite", id="nan"),
        pytest.param(np.full(DIM, np.inf, np.float32), "bb", "h1", DIM, "nonfinite", id="inf"),
        pytest.param(np.ones(DIM + 1, np.float32), "bb", "h1", DIM + 1, "dim", id="wrong-dim"),
        pytest.param(np.ones(DIM, np.float32), "other", "h1", DIM, "backbone", id="other-backbone"),
        pytest.param(np.ones(DIM, np.float32), "bb", "h2", DIM, "backbone", id="other-weights"),
    ],
)
def test_bad_embeddings_are_rejected_and_not_learned(tmp_path, vector, backbone, hsh, dim, reason):
    core = new_core(settings(tmp_path))
    feed(core, lawn(3))
    with pytest.raises(EmbeddingRejected) as info:
        core.accept(vector, backbone, hsh, dim)
    assert info.value.reason == reason
    assert core.stats().patrol == 3


def test_mowing_needs_k_plus_one_patrol_embeddings(tmp_path):
    core = new_core(settings(tmp_path, n=1000))
    with pytest.raises(BankTooSmall):
        core.start_mowing()
    feed(core, lawn(5))
    with pytest.raises(BankTooSmall, match="k\\+1"):
        core.start_mowing()


def test_restart_mid_patrol_loses_nothing(tmp_path):
    s = settings(tmp_path)
    data = lawn(100)
    killed = new_core(s)
    feed(killed, data[:25])
    killed.store.close()  # dies: no shutdown snapshot, only the journal and its locks released
    resumed = new_core(s)
    assert resumed.stage == "patrol" and len(resumed.bank) == 25
    after = feed(resumed, data[25:])
    never_killed = feed(new_core(settings(tmp_path / "other")), data)
    assert [(v.action, v.density) for v in after] == [(v.action, v.density) for v in never_killed[25:]]


def test_restart_mid_mowing_resumes_same_bank_tau_and_decisions(tmp_path):
    s = settings(tmp_path)
    data = lawn(120)
    killed = new_core(s)
    feed(killed, data[:70])
    killed.store.close()
    before = killed.stats()
    resumed = new_core(s)
    assert resumed.stage == "mow"
    assert resumed.stats() == before
    np.testing.assert_array_equal(resumed.bank.vectors, killed.bank.vectors)
    after = feed(resumed, data[70:])
    never = feed(new_core(settings(tmp_path / "other")), data)
    assert [(v.action, v.density, v.tau) for v in after] == [(v.action, v.density, v.tau) for v in never[70:]]


def test_periodic_snapshot_then_journal_replay(tmp_path):
    s = settings(tmp_path)
    data = lawn(120)
    core = new_core(s)
    feed(core, data[:60])
    assert core.snapshot_if_due(force=True)
    feed(core, data[60:80])
    core.store.close()
    resumed = new_core(s)
    np.testing.assert_array_equal(resumed.bank.vectors, core.bank.vectors)
    assert resumed.counts == core.counts


def test_corrupt_snapshot_is_moved_aside_and_reported(tmp_path):
    s = settings(tmp_path)
    first = new_core(s)
    feed(first, lawn(50))
    first.store.close()
    snap = s.state_dir / "bank.snap"
    raw = bytearray(snap.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    snap.write_bytes(bytes(raw))
    core = DensityCore(s, BankStore(s.state_dir))
    problems = core.restore()
    assert len(problems) == 1 and "checksum" in problems[0] and "moved aside" in problems[0]
    assert core.bank is None and core.stage == "patrol"
    assert any(p.name.startswith("bank.snap.corrupt") for p in s.state_dir.iterdir())


def test_changed_density_settings_move_the_old_bank_aside(tmp_path):
    first = new_core(settings(tmp_path))
    feed(first, lawn(50))
    first.store.close()
    changed = settings(tmp_path, metric="cosine")
    core = DensityCore(changed, BankStore(changed.state_dir))
    problems = core.restore()
    assert problems and "density settings" in problems[0]
    assert core.bank is None


def test_reset_moves_files_aside_and_starts_a_new_patrol(tmp_path):
    s = settings(tmp_path)
    core = new_core(s)
    feed(core, lawn(50))
    moved = core.reset()
    assert moved and core.stage == "patrol" and core.bank is None
    feed(core, lawn(3, seed=9))
    core.store.close()
    assert new_core(s).stats().patrol == 3


def test_a_second_service_on_the_same_state_dir_is_refused(tmp_path):
    from shared.density.store import StateDirInUse

    s = settings(tmp_path)
    first = new_core(s)
    feed(first, lawn(3))
    with pytest.raises(StateDirInUse, match="in use"):
        DensityCore(s, BankStore(s.state_dir)).restore()
    assert (s.state_dir / "journal.bin").exists()


# -- why the bank has its size (issue 26.7: "resumed mow stage: bank 78 × 1280" after 200 views) --
def _drive(core: DensityCore, vectors: np.ndarray, places: int, start: int = 0) -> None:
    """Views along a drive that comes back over ``places`` places (0.5 m cells in a row) again and again."""
    for i, v in enumerate(vectors, start):
        core.accept(v, "bb", "h1", DIM, where=(0.25 + 0.5 * (i % places), 0.25), t=float(i))
        if core.patrol_done():
            core.start_mowing()


def _same_bank(a: MemoryBank, b: MemoryBank) -> None:
    sa, sb = a.state(), b.state()
    np.testing.assert_array_equal(sa.vectors, sb.vectors)
    np.testing.assert_array_equal(sa.ids, sb.ids)
    assert (sa.next_id, sa.seen, sa.tau, sa.limit, sa.same_distance) == (sb.next_id, sb.seen, sb.tau, sb.limit, sb.same_distance)


def test_a_per_place_bank_holds_one_view_per_place_restarts_exactly_and_the_log_says_why(tmp_path, caplog):
    """200 patrol views over 78 places (the synthetic lawn's reachable 0.5 m cells) leave a bank of
    78: each place seen again replaced its earlier view. A kill after a periodic snapshot and more
    journalled mow-stage views restores that bank point for point, and the restart says why it has
    that size, not just the size."""
    s = settings(tmp_path, n=200, update="per-place")
    data = lawn(260, seed=3)
    killed = new_core(s)
    _drive(killed, data[:230], places=78)
    assert killed.stage == "mow" and len(killed.bank) == 78
    assert killed.snapshot_if_due(force=True)
    _drive(killed, data[230:], places=78, start=230)  # in the journal only
    killed.store.close()  # dies: no shutdown snapshot
    caplog.set_level("INFO", logger="biomow.density")
    resumed = new_core(s)
    _same_bank(resumed.bank, killed.bank)
    assert resumed.stats() == killed.stats() and resumed.places.to_json() == killed.places.to_json()
    assert resumed.bank_changes == killed.bank_changes == {"added": 78, "replaced_place": 182, "replaced": 0, "removed": 0, "not_kept": 0}
    line = next(r.getMessage() for r in caplog.records if r.getMessage().startswith("resumed mow stage"))
    assert "bank 78 × 16 (per-place, capacity 20000: 200 patrol + 60 mow-stage views; 78 added, 182 replaced the earlier view of their place (78 places hold a view))" in line, line


@pytest.mark.parametrize("update", ["replace-oldest", "mow-removes-nearest", "novelty", "none"])
def test_every_view_is_accounted_for_in_the_bank_size_and_survives_a_restart(tmp_path, update):
    s = settings(tmp_path, n=40, update=update)
    data = lawn(160, seed=4)
    killed = new_core(s)
    feed(killed, data[:100])
    assert killed.snapshot_if_due(force=True)
    feed(killed, data[100:])
    killed.store.close()
    c = killed.bank_changes
    assert sum(c.values()) == 160 and c["added"] - c["removed"] == len(killed.bank)
    if update == "mow-removes-nearest":
        assert c["removed"] > 0
    resumed = new_core(s)
    _same_bank(resumed.bank, killed.bank)
    assert resumed.bank_changes == c
    assert resumed.bank_story().startswith(f"{update}, capacity 20000: 40 patrol + 120 mow-stage views; {c['added']} added")


def test_a_snapshot_of_an_older_version_resumes_and_says_it_does_not_know_how_the_bank_came_to_be(tmp_path):
    s = settings(tmp_path, n=40)
    core = new_core(s)
    feed(core, lawn(50))
    meta = core._metadata()
    del meta["bank_changes"]
    core.store.snapshot(core.bank, meta)
    core.store.close()
    resumed = new_core(s)
    assert resumed.bank_changes is None and len(resumed.bank) == 40
    assert "not in this snapshot (written by an older version)" in resumed.bank_story()
    feed(resumed, lawn(5, seed=9))  # keeps deciding


def test_stats_keep_the_bank_as_the_patrol_left_it_across_a_restart(tmp_path):
    """The demo's "patrol σ_D" is the bank's when τ was set, not the bank's after the mowing changed it."""
    s = settings(tmp_path)
    core = new_core(s)
    feed(core, lawn(40))
    at_patrol_end = (core.bank.sigma_d(), len(core.bank))
    feed(core, lawn(60, seed=1, rare_share=0.5))
    stats = core.stats()
    assert (stats.sigma_d_patrol, stats.patrol_bank) == (pytest.approx(at_patrol_end[0]), at_patrol_end[1])
    assert stats.sigma_d != pytest.approx(at_patrol_end[0])  # the bank moved on
    core.store.close()  # killed: the journal replays the mowing onto the snapshot taken when τ was set
    again = new_core(s)
    assert (again.stats().sigma_d_patrol, again.stats().patrol_bank) == (pytest.approx(at_patrol_end[0]), at_patrol_end[1])
    again.reset()
    assert again.stats().sigma_d_patrol is None


@pytest.mark.parametrize("update", ["novelty", "replace-oldest", "per-place"])
def test_a_run_of_different_flowers_never_teaches_a_bank_with_a_learn_margin_to_mow_the_next(tmp_path, update):
    """Issue 23: without a pose each new-looking flower was stored, and after a few the next one looked common."""
    rng = np.random.default_rng(5)
    patrol = rng.normal(0, 1, (40, DIM)).astype(np.float32)
    centre = np.full(DIM, 6.0, np.float32)
    flowers = centre + rng.normal(0, 0.8, (50, DIM)).astype(np.float32)  # fifty different plants of one kind
    grass = rng.normal(0, 1, (30, DIM)).astype(np.float32)

    def run(margin):
        core = new_core(settings(tmp_path / f"{update}-{margin}", update=update, learn_margin=margin,
                                 tau={"rule": "spare-share", "share": 0.1}))
        out = feed(core, np.concatenate([patrol, flowers, grass]))
        return [v.action for v in out[40:90]], [v.action for v in out[90:]]

    learnt_flowers, _ = run(None)
    kept_flowers, kept_grass = run(1.5)
    assert learnt_flowers.count("spare") < 25  # the old behaviour: the bank learnt the flowers
    assert kept_flowers.count("spare") == 50
    assert kept_grass.count("mow") >= 24
