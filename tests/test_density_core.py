"""Unit and property tests of the pure density core (shared.density): ρ, σ_D and τ by hand and against the reference, indices, rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from shared.density import (
    BankTooSmall,
    action_for,
    density_from_distances,
    tau_from_rule,
)
from shared.density import reference as ref
from shared.density.settings import FixedRule, GrassDeviationRule, PatrolMeanRule, SpareShareRule
from tests.banks import EPS, PROPERTY, RTOL, make_bank

# ------------------------------------------------------------------ hand-computed cases


def test_density_1d_by_hand():
    bank = make_bank([0.0, 1.0, 3.0, 6.0], k=2)
    # f = 2: distances 2, 1, 1, 4 -> two nearest sum to 2 -> rho = 2 / 2
    assert bank.density([2.0]) == pytest.approx(1.0, rel=1e-7)
    distances, ids = bank.knn([2.0])
    np.testing.assert_allclose(distances, [1.0, 1.0])
    assert sorted(ids.tolist()) == [1, 2]


def test_patrol_densities_1d_by_hand():
    bank = make_bank([0.0, 1.0, 3.0, 6.0], k=2)
    # each point's two nearest others: 0 -> 1+3, 1 -> 1+2, 3 -> 2+3, 6 -> 3+5
    np.testing.assert_allclose(bank.patrol_densities(), [2 / 4, 2 / 3, 2 / 5, 2 / 8], rtol=1e-7)


def test_patrol_mean_tau_1d_by_hand():
    bank = make_bank([0.0, 1.0, 3.0, 6.0], k=2)
    assert bank.calibrate() == pytest.approx((1 / 2 + 2 / 3 + 2 / 5 + 2 / 8) / 4, rel=1e-7)


def test_spare_share_tau_1d_by_hand():
    bank = make_bank([0.0, 1.0, 3.0, 6.0], k=2, tau={"rule": "spare-share", "share": 0.5})
    # sorted densities 0.25, 0.4, 0.5, 0.667: half of them (two) must satisfy rho <= tau
    assert bank.calibrate() == pytest.approx(0.4, rel=1e-7)


def test_density_2d_square_by_hand():
    bank = make_bank([[0, 0], [1, 0], [0, 1], [1, 1]], k=2)
    assert bank.density([0.5, 0.5]) == pytest.approx(2 / (2 * math.sqrt(0.5)), rel=1e-7)


def test_cosine_density_by_hand():
    bank = make_bank([[1, 0], [0, 1], [1, 1]], k=2, metric="cosine")
    # cosine distances from (2, 0): 0, 1, 1 - 1/sqrt(2)
    assert bank.density([2.0, 0.0]) == pytest.approx(2 / (1 - 1 / math.sqrt(2)), rel=1e-7)


def test_sigma_d_by_hand():
    bank = make_bank([[0, 0], [2, 0]], k=1)
    assert bank.sigma_d() == pytest.approx(1.0)


def test_sigma_d_is_euclidean_on_raw_embeddings_under_cosine():
    points = [[0.0, 1.0], [0.0, 3.0]]
    bank = make_bank(points, k=1, metric="cosine")
    assert bank.sigma_d() == pytest.approx(1.0)


def test_duplicates_exclude_exactly_one_self_entry():
    # 25 points so the patrol search takes FAISS's batched (BLAS) path
    rng = np.random.default_rng(3)
    points = rng.normal(size=(25, 4)).astype(np.float32) * 10
    points[1] = points[0]
    points[2] = points[0]
    bank = make_bank(points, k=2, eps=1e-3)
    rho = bank.patrol_densities()
    # points 0, 1, 2 each still see the other two copies at distance 0
    np.testing.assert_allclose(rho[:3], 2 / 1e-3)
    np.testing.assert_allclose(rho, ref.patrol_densities(points, 2, 1e-3, "l2"), rtol=RTOL)


def test_density_of_query_equal_to_bank_point_counts_that_point():
    bank = make_bank([0.0, 1.0, 3.0], k=1, eps=0.5)
    assert bank.density([1.0]) == pytest.approx(1 / 0.5)


# ------------------------------------------------------------------ against the reference


@st.composite
def banks(draw, metric=None):
    k = draw(st.integers(1, 5))
    n = draw(st.integers(k + 1, 60))
    d = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    grid = draw(st.booleans())  # small integer grids force ties and duplicates
    rng = np.random.default_rng(seed)
    if grid:
        points = rng.integers(-2, 3, size=(n, d)).astype(np.float32)
        queries = rng.integers(-2, 3, size=(5, d)).astype(np.float32)
    else:
        scale = draw(st.sampled_from([1e-3, 1.0, 30.0]))
        points = (rng.normal(size=(n, d)) * scale + rng.normal()).astype(np.float32)
        queries = (rng.normal(size=(5, d)) * scale).astype(np.float32)
    metric = metric or draw(st.sampled_from(["l2", "cosine"]))
    if metric == "cosine":  # zero vectors have no direction
        points[np.all(points == 0, axis=1)] = 1.0
        queries[np.all(queries == 0, axis=1)] = 1.0
    return k, metric, points, queries


@PROPERTY
@given(banks())
def test_patrol_densities_match_reference(case):
    k, metric, points, _ = case
    bank = make_bank(points, k=k, metric=metric)
    np.testing.assert_allclose(
        bank.patrol_densities(), ref.patrol_densities(points, k, EPS, metric), rtol=RTOL
    )


@PROPERTY
@given(banks())
def test_query_densities_match_reference(case):
    k, metric, points, queries = case
    bank = make_bank(points, k=k, metric=metric)
    got = [bank.density(q) for q in queries]
    np.testing.assert_allclose(got, ref.densities(queries, points, k, EPS, metric), rtol=RTOL)


@PROPERTY
@given(banks())
def test_knn_distances_match_reference(case):
    k, metric, points, queries = case
    bank = make_bank(points, k=k, metric=metric)
    distances, _ = bank.knn(queries[0])
    np.testing.assert_allclose(
        distances, ref.knn(queries[:1], points, k, metric)[0], rtol=RTOL, atol=1e-9
    )


@PROPERTY
@given(banks(metric="l2"))
def test_sigma_d_matches_reference(case):
    _, _, points, _ = case
    assert make_bank(points, k=1).sigma_d() == pytest.approx(
        ref.sigma_d(points), rel=RTOL, abs=1e-9
    )


def test_densities_match_reference_at_embedding_size():
    rng = np.random.default_rng(7)
    points = (np.abs(rng.normal(size=(300, 1280))) * 0.5).astype(np.float32)
    queries = (np.abs(rng.normal(size=(10, 1280))) * 0.5).astype(np.float32)
    for metric in ("l2", "cosine"):
        bank = make_bank(points, k=10, metric=metric)
        np.testing.assert_allclose(
            bank.patrol_densities(), ref.patrol_densities(points, 10, EPS, metric), rtol=RTOL
        )
        got = [bank.density(q) for q in queries]
        np.testing.assert_allclose(got, ref.densities(queries, points, 10, EPS, metric), rtol=RTOL)


# ------------------------------------------------------------------ approximate indices

APPROX = [
    pytest.param({"type": "pca", "dim": 4, "refine": 2}, id="pca"),
    pytest.param({"type": "ivf", "nprobe": 1}, id="ivf"),
]


@pytest.mark.parametrize("index", APPROX)
@pytest.mark.parametrize("metric", ["l2", "cosine"])
def test_approximate_density_never_exceeds_exact(index, metric):
    """Distances are exact, so a missed neighbour can only lower ρ (err towards spare)."""
    rng = np.random.default_rng(11)
    points = rng.normal(size=(600, 24)).astype(np.float32)
    queries = rng.normal(size=(40, 24)).astype(np.float32)
    exact = make_bank(points, k=5, metric=metric)
    approx = make_bank(points, k=5, metric=metric, index=index)
    exact.calibrate()
    approx.calibrate()
    assert np.all(approx.patrol_densities() <= exact.patrol_densities() * (1 + 1e-9))
    for q in queries:
        assert approx.density(q) <= exact.density(q) * (1 + 1e-9)


@pytest.mark.parametrize(
    "index",
    [
        pytest.param({"type": "pca", "dim": 16, "refine": 1}, id="pca-full-rank"),
        pytest.param({"type": "ivf", "nlist": 4, "nprobe": 4}, id="ivf-all-cells"),
    ],
)
def test_approximate_index_is_exact_when_it_scans_everything(index):
    rng = np.random.default_rng(5)
    points = rng.normal(size=(400, 16)).astype(np.float32)
    queries = rng.normal(size=(20, 16)).astype(np.float32)
    bank = make_bank(points, k=4, index=index)
    bank.calibrate()
    np.testing.assert_allclose(
        bank.patrol_densities(), ref.patrol_densities(points, 4, EPS, "l2"), rtol=1e-5
    )
    got = [bank.density(q) for q in queries]
    np.testing.assert_allclose(got, ref.densities(queries, points, 4, EPS, "l2"), rtol=1e-5)


@pytest.mark.parametrize("index", APPROX)
def test_approximate_index_follows_updates(index):
    rng = np.random.default_rng(2)
    points = rng.normal(size=(300, 8)).astype(np.float32)
    bank = make_bank(
        points, k=3, index=index, update="mow-removes-nearest", tau={"rule": "fixed", "value": 1e-9}
    )
    bank.calibrate()
    for q in rng.normal(size=(50, 8)).astype(np.float32):
        assert bank.step(q).action == "mow"
    assert len(bank) == 250
    # every remaining point is still found as its own nearest neighbour
    for slot in range(0, len(bank), 25):
        _, ids = bank.knn(bank.vectors[slot])
        assert ids[0] == bank.ids[slot]


# ------------------------------------------------------------------ rules


def test_density_formula():
    assert density_from_distances(np.array([1.0, 2.0, 3.0]), 0.5) == pytest.approx(3 / 6.5)


def test_fixed_tau_needs_no_densities():
    assert tau_from_rule(FixedRule(value=0.3), None) == 0.3


def test_mean_tau_needs_densities():
    with pytest.raises(BankTooSmall, match="patrol-mean"):
        tau_from_rule(PatrolMeanRule(), np.array([]))


@given(
    st.lists(st.floats(0.01, 100), min_size=1, max_size=200, unique=True),
    st.floats(0.01, 0.99),
)
def test_spare_share_spares_that_share_of_patrol_points(rho, share):
    rho = np.array(rho)
    tau = tau_from_rule(SpareShareRule(share=share), rho)
    assert int((rho <= tau).sum()) == math.ceil(share * len(rho) - 1e-9)


def test_grass_deviation_by_hand():
    # log rho = -30 (a flower), 0, 1, 1, 2, 3: median 1; above it 0, 0, 1, 2 -> median deviation 0.5
    rho = np.exp([-30.0, 0.0, 1.0, 1.0, 2.0, 3.0])
    assert tau_from_rule(GrassDeviationRule(z=2.0), rho) == pytest.approx(math.exp(1.0 - 2.0 * 1.4826 * 0.5))


@given(st.floats(0.02, 0.3), st.integers(0, 2**16))
def test_grass_deviation_spares_the_flowers_whatever_their_share(flower_share, seed):
    """Grass and flowers apart in log ρ: τ falls between them for 2 % or 30 % flowers (a fixed spare share cannot)."""
    rng = np.random.default_rng(seed)
    grass = np.exp(rng.normal(0.0, 0.2, 4000))
    flowers = np.exp(rng.normal(-3.0, 0.3, round(4000 * flower_share / (1 - flower_share))))
    rho = np.concatenate([grass, flowers])
    spared = rho <= tau_from_rule(GrassDeviationRule(z=4.0), rho)
    assert spared[len(grass):].mean() > 0.99
    assert spared[: len(grass)].mean() < 0.01


@pytest.mark.parametrize(
    ("density", "tau", "action"),
    [(2.0, 1.0, "mow"), (1.0, 2.0, "spare"), (1.0, 1.0, "spare")],
    ids=["above-mows", "below-spares", "tie-spares"],
)
def test_action_rule(density, tau, action):
    assert action_for(density, tau) == action
