"""Embeddings the bank must never learn, and journal records that must never stop a restart.

An all-zero vector under cosine has no direction and a 1e38 vector moves σ_D without limit: both
are refused before the journal. A journal written by an older version that checked less may
already hold one; start-up quarantines such a record and replays the rest.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
from pydantic import ValidationError

from shared.density.core import DensityCore
from services.density.settings import DensityServiceSettings
from shared.density.settings import PatrolMeanRule, PatrolSettings
from shared.density.store import BankStore
from shared.density import DensitySettings, EmbeddingJournal, EmbeddingRejected, MemoryBank, NormBounds
from tests.harness import service_process, wait_until, write_config
from tests.test_density_service import KEYS, Feeder
from tests.test_density_service_core import DIM, feed, lawn, new_core

ZERO = np.zeros(DIM, np.float32)
HUGE = np.full(DIM, 1e38, np.float32)  # finite in float32, norm 4e38


def settings(tmp_path, metric="l2", n=40, norm: NormBounds | None = None, bus=None) -> DensityServiceSettings:
    extra = {"bus": bus, "heartbeat_hz": 10} if bus is not None else {}
    return DensityServiceSettings(
        state_dir=tmp_path / "state", patrol=PatrolSettings(switch_after_n=n),
        density=DensitySettings(k=5, metric=metric, update="replace-oldest", tau=PatrolMeanRule()),
        norm=norm or NormBounds(), recalibrate="never", **extra,
    )


def journal_bytes(s: DensityServiceSettings) -> int:
    return (s.state_dir / "journal.bin").stat().st_size


# -- refused before the journal ----------------------------------------------------------------


@pytest.mark.parametrize(
    "metric, vector, reason",
    [
        pytest.param("cosine", ZERO, "zero_norm", id="cosine-zero"),
        pytest.param("cosine", np.full(DIM, 1e-30, np.float32), "zero_norm", id="cosine-near-zero"),
        pytest.param("l2", ZERO, "norm", id="l2-zero"),
        pytest.param("l2", HUGE, "norm", id="l2-1e38"),
        pytest.param("cosine", HUGE, "norm", id="cosine-1e38"),
    ],
)
def test_impossible_norms_are_rejected_before_the_journal(tmp_path, metric, vector, reason):
    s = settings(tmp_path, metric)
    core = new_core(s)
    feed(core, lawn(30))
    sigma, size = core.stats().sigma_d, journal_bytes(s)
    with pytest.raises(EmbeddingRejected) as info:
        core.accept(vector, "bb", "h1", DIM)
    assert info.value.reason == reason
    assert journal_bytes(s) == size
    assert core.stats().sigma_d == sigma and core.stats().patrol == 30
    core.accept(lawn(1, seed=4)[0], "bb", "h1", DIM)  # and the next good one is learned
    assert core.stats().patrol == 31


def test_a_1e38_vector_in_the_mow_stage_leaves_the_bank_alone(tmp_path):
    core = new_core(settings(tmp_path))
    feed(core, lawn(50))
    before = core.bank.state()
    with pytest.raises(EmbeddingRejected, match="norm") as info:
        core.accept(HUGE, "bb", "h1", DIM)
    assert info.value.reason == "norm"
    after = core.bank.state()
    np.testing.assert_array_equal(after.vectors, before.vectors)
    assert core.stats().mown + core.stats().spared == 10


def test_the_relative_bound_follows_the_bank_once_it_is_big_enough(tmp_path):
    v = lawn(1, seed=3)[0]
    far = v / np.linalg.norm(v) * 200  # under max_norm, but ~50× the lawn's norms
    s = settings(tmp_path, norm=NormBounds(relative_factor=10, relative_after=20))
    small = new_core(s)
    feed(small, lawn(5))
    small.accept(far, "bb", "h1", DIM)  # a 5-point bank gives no reliable scale yet
    big = new_core(settings(tmp_path / "big", norm=NormBounds(relative_factor=10, relative_after=20)))
    feed(big, lawn(25))
    with pytest.raises(EmbeddingRejected, match="median") as info:
        big.accept(far, "bb", "h1", DIM)
    assert info.value.reason == "norm"
    off = new_core(settings(tmp_path / "off", norm=NormBounds(relative_factor=None)))
    feed(off, lawn(25))
    off.accept(far, "bb", "h1", DIM)
    assert off.stats().patrol == 26


@pytest.mark.parametrize(
    "raw, field",
    [
        pytest.param({"min_norm": 5, "max_norm": 1}, "min_norm", id="min-above-max"),
        pytest.param({"max_norm": 0}, "max_norm", id="zero-max"),
        pytest.param({"relative_factor": 1}, "relative_factor", id="factor-1"),
    ],
)
def test_bad_norm_bounds_fail_at_start_up_naming_the_field(raw, field):
    with pytest.raises(ValidationError, match=field):
        DensityServiceSettings(norm=raw)


@pytest.mark.parametrize("scale", [pytest.param(1e37, id="huge"), pytest.param(1e-30, id="tiny")])
def test_cosine_judges_an_extreme_but_finite_vector_by_its_direction(scale):
    """Where the norm bounds are switched off, float32 norms must not overflow or underflow."""
    bank = MemoryBank(DIM, DensitySettings(k=5, metric="cosine"))
    bank.add(lawn(30))
    bank.calibrate()
    q = lawn(1, seed=6)[0]
    assert bank.density(q * np.float32(scale)) == pytest.approx(bank.density(q), rel=1e-5)


def test_a_bound_is_switched_off_only_explicitly_in_the_config_file(tmp_path):
    from shared.config import load_settings

    defaults = load_settings(DensityServiceSettings, write_toml(tmp_path / "d.toml", ""))
    assert defaults.norm == NormBounds() and defaults.norm.max_norm is not None
    off = load_settings(DensityServiceSettings, write_toml(tmp_path / "off.toml", "[norm]\nmax_norm = false\n"))
    assert off.norm.max_norm is None and off.norm.min_norm == NormBounds().min_norm
    core = new_core(off.model_copy(update={"state_dir": tmp_path / "state"}))
    core.accept(HUGE, "bb", "h1", DIM)
    assert core.stats().patrol == 1


def write_toml(path, text: str):
    path.write_text(text)
    return path


# -- quarantined on replay ---------------------------------------------------------------------


@pytest.mark.parametrize("metric, poison", [pytest.param("cosine", ZERO, id="cosine-zero"), pytest.param("l2", HUGE, id="l2-1e38")])
@pytest.mark.parametrize("before", [pytest.param(25, id="patrol"), pytest.param(60, id="mow")])
def test_a_poison_record_from_an_older_version_is_quarantined_and_the_rest_replayed(tmp_path, metric, poison, before):
    s = settings(tmp_path, metric)
    data = lawn(before + 5, seed=2)
    killed = new_core(s)
    feed(killed, data[:before])
    killed.store.close()
    # What an older version did: journal first, fail in the bank after.
    with EmbeddingJournal(s.state_dir / "journal.bin", DIM) as journal:
        journal.append(poison)
        for v in data[before:]:
            journal.append(v)

    resumed = DensityCore(s, BankStore(s.state_dir))
    problems = resumed.restore()
    assert len(problems) == 1 and "quarantined" in problems[0]
    assert resumed.quarantined == 1 and resumed.stats().quarantined == 1
    (kept,) = (s.state_dir / "quarantine").iterdir()
    with np.load(kept, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["vector"], poison)
        assert int(z["record"]) == (before if before < 40 else before - 40)  # mowing began at 40

    reference = new_core(settings(tmp_path / "never", metric))
    feed(reference, data)
    expect, got = reference.bank.state(), resumed.bank.state()
    np.testing.assert_array_equal(got.vectors, expect.vectors)
    np.testing.assert_array_equal(got.ids, expect.ids)
    assert (got.next_id, got.seen, got.tau) == (expect.next_id, expect.seen, expect.tau)
    assert resumed.counts == reference.counts and resumed.stage == reference.stage

    resumed.store.close()
    again = DensityCore(s, BankStore(s.state_dir))
    assert again.restore() == []  # folded into a snapshot: never replayed twice
    assert again.quarantined == 0
    np.testing.assert_array_equal(again.bank.vectors, expect.vectors)
    assert len(list((s.state_dir / "quarantine").iterdir())) == 1


# -- the real process --------------------------------------------------------------------------


def _stats(feeder: Feeder):
    replies = feeder.ask(KEYS.density_stats)
    return replies[0] if replies else None


def _counter(feeder: Feeder, name: str) -> int | None:
    stats = _stats(feeder)
    return None if stats is None else stats.heartbeat.counters.get(name)


@pytest.mark.process
def test_an_all_zero_embedding_under_cosine_neither_stops_the_service_nor_its_restart(router, client, tmp_path):
    s = settings(tmp_path, "cosine", bus=router.client_settings())
    config = write_config(tmp_path / "density.json", s)
    feeder = Feeder(client)
    with service_process("density", config) as first:
        for v in lawn(3):
            feeder.send(v)
        feeder.send(ZERO, wait=False)
        wait_until(lambda: _counter(feeder, "rejected_zero_norm") == 1, timeout=15, what="the rejection counted")
        assert feeder.send(lawn(1, seed=7)[0]).stage == "patrol"
        assert first.proc.poll() is None
        assert _stats(feeder).detail.patrol == 4
        first.signal(signal.SIGKILL)
        first.wait(10)
    with service_process("density", config) as second:
        wait_until(lambda: _stats(feeder) is not None, timeout=30, interval=0.2, what="restarted density")
        stats = _stats(feeder)
        assert stats.detail.patrol == 4 and stats.detail.quarantined == 0
        assert second.proc.poll() is None


@pytest.mark.process
def test_a_journal_poisoned_by_an_older_version_no_longer_stops_the_restart(router, client, tmp_path):
    s = settings(tmp_path, "cosine", bus=router.client_settings())
    config = write_config(tmp_path / "density.json", s)
    old = new_core(s)
    feed(old, lawn(5))
    old.store.close()
    with EmbeddingJournal(s.state_dir / "journal.bin", DIM) as journal:
        journal.append(ZERO)
    feeder = Feeder(client)
    with service_process("density", config) as first:
        wait_until(lambda: first.proc.poll() is not None or _stats(feeder) is not None, timeout=30, interval=0.2,
                   what="density up (or exited)")
        assert first.proc.poll() is None, first.output()
        stats = _stats(feeder)
        assert stats.heartbeat.counters["quarantined"] == 1 and stats.detail.quarantined == 1
        assert stats.detail.patrol == 5
        assert feeder.send(lawn(1, seed=8)[0]).stage == "patrol"
        first.signal(signal.SIGTERM)
        assert first.wait(15) == 0
    with service_process("density", config):
        wait_until(lambda: _stats(feeder) is not None, timeout=30, interval=0.2, what="second restart")
        stats = _stats(feeder)
        assert stats.heartbeat.counters["quarantined"] == 0 and stats.detail.patrol == 6
