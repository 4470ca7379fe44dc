"""Unit tests of the lawn's dynamics between sessions (shared.lawn.dynamics, life, looks; the metrics: test_season_metrics.py).

Each rule alone on a tiny grid of cells with a seeded generator, then advance() on a generated
lawn, the week's metrics on hand-built states, and the looks following the state.
"""

from __future__ import annotations


import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from shared.lawn import (
    DEFAULT_TRAITS,
    PLANT_KINDS,
    CellState,
    DynamicsSettings,
    KindTable,
    Lawn,
    LawnLife,
    LawnSettings,
    PlantSettings,
    advance,
    apply_cuts,
    flower,
    green_over,
    grow,
    open_ground,
    repaint,
    set_seed,
    shade_out,
    sow,
)

S = DynamicsSettings()
NAMES = {k.id: k.name for k in PLANT_KINDS.values()}
ID = {k.name: k.id for k in PLANT_KINDS.values()}
CELL_M = 0.05


def grid(shape: tuple[int, int] = (20, 20), plants: dict[tuple[int, int], str] | None = None) -> np.ndarray:
    kind = np.zeros(shape, np.uint8)
    for (r, c), name in (plants or {}).items():
        kind[r, c] = ID[name]
    return kind


def with_traits(**changes: dict) -> DynamicsSettings:
    """Default settings with some kinds' traits changed, e.g. ``dandelion={"seedlings_per_day": 1.0}``."""
    traits = dict(DEFAULT_TRAITS)
    for name, update in changes.items():
        traits[name] = traits[name].model_copy(update=update)
    return DynamicsSettings(traits=traits)


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ------------------------------------------------------------------ settings


def test_settings_need_every_life_form():
    with pytest.raises(ValidationError, match="every life form"):
        DynamicsSettings(cut_survival={"rosette": 0.9})
    assert S.traits_of("poppy") == S.default_traits  # a kind from photos gets the defaults


# ------------------------------------------------------------------ grass


def test_grass_grows_each_day_up_to_the_cap():
    kind = grid()
    life = LawnLife.fresh(kind, S)
    start = S.cut_height_cm + S.growth_cm_per_day * S.initial_days_uncut
    np.testing.assert_allclose(life.height_cm, start)
    grow(kind, life, S, days=10)
    np.testing.assert_allclose(life.height_cm, start + 10 * S.growth_cm_per_day)
    assert (life.days_uncut == S.initial_days_uncut + 10).all()
    grow(kind, life, S, days=1000)
    np.testing.assert_allclose(life.height_cm, S.max_height_cm)


def test_cut_grass_regrows_from_the_cut_height():
    kind = grid()
    life = LawnLife.fresh(kind, S)
    grow(kind, life, S, days=30)
    cut = np.zeros(kind.shape, bool)
    cut[:, :10] = True
    apply_cuts(kind, life, cut, KindTable.build(NAMES, S), S, rng())
    np.testing.assert_allclose(life.height_cm[cut], S.cut_height_cm)
    assert (life.days_uncut[cut] == 0).all() and (life.days_uncut[~cut] == S.initial_days_uncut + 30).all()
    tall = life.height_cm[~cut].copy()
    for _ in range(7):
        grow(kind, life, S)
    np.testing.assert_allclose(life.height_cm[cut], S.cut_height_cm + 7 * S.growth_cm_per_day)
    np.testing.assert_allclose(life.height_cm[~cut], np.minimum(S.max_height_cm, tall + 7 * S.growth_cm_per_day))


# ------------------------------------------------------------------ cuts


@pytest.mark.parametrize(
    ("name", "life_form"),
    [("daisy", "rosette"), ("plantain", "rosette"), ("clover", "creeping"), ("buttercup", "upright"), ("yarrow", "upright")],
)
def test_a_cut_plant_survives_by_its_life_form(name, life_form):
    kind = np.full((100, 100), ID[name], np.uint8)
    life = LawnLife.fresh(kind, S)
    plants_cut, killed = apply_cuts(kind, life, np.ones(kind.shape, bool), KindTable.build(NAMES, S), S, rng(1))
    assert plants_cut == kind.size
    survived = kind > 0
    assert survived.mean() == pytest.approx(S.cut_survival[life_form], abs=0.02)
    assert killed == int((~survived).sum())
    np.testing.assert_allclose(life.leaf[survived], S.leaf_after_cut[life_form])  # leaves kept, regrowing
    assert not life.flowering.any()  # the flowers are gone
    assert life.bare[~survived].all() and not life.bare[survived].any()  # a dead plant leaves a gap


def test_rosettes_outlive_upright_herbs_under_weekly_cuts():
    kind = np.zeros((60, 60), np.uint8)
    kind[:, :30], kind[:, 30:] = ID["dandelion"], ID["buttercup"]
    life, table, g = LawnLife.fresh(kind, S), KindTable.build(NAMES, S), rng(2)
    for _ in range(4):
        apply_cuts(kind, life, np.ones(kind.shape, bool), table, S, g)
        grow(kind, life, S, days=7)
    assert (kind[:, :30] > 0).mean() > 0.8 > 0.05 > (kind[:, 30:] > 0).mean()


def test_leaves_regrow_after_a_cut():
    kind = grid(plants={(5, 5): "daisy"})
    life = LawnLife.fresh(kind, S)
    apply_cuts(kind, life, kind > 0, KindTable.build(NAMES, S), S, rng(0))
    assert kind[5, 5] == ID["daisy"]  # survival 0.97: this seed keeps it
    assert life.leaf[5, 5] == pytest.approx(S.leaf_after_cut["rosette"])
    grow(kind, life, S, days=3)
    assert life.leaf[5, 5] == pytest.approx(S.leaf_after_cut["rosette"] + 3 * S.leaf_regrowth_per_day)
    grow(kind, life, S, days=30)
    assert life.leaf[5, 5] == 1.0


# ------------------------------------------------------------------ flowers


def test_a_plant_flowers_after_its_uncut_days_and_not_before():
    kind = grid(plants={(2, 2): "dandelion", (2, 8): "yarrow"})
    life, table = LawnLife.fresh(kind, S), KindTable.build(NAMES, S)
    assert life.flowering[2, 2] and life.flowering[2, 8]  # a fresh lawn is in flower, as drawn
    apply_cuts(kind, life, np.ones(kind.shape, bool), table, S, rng(0))
    kind[2, 8] = ID["yarrow"]  # whatever the cut decided, keep both for this rule
    life.bare[2, 8], life.leaf[2, 8] = False, 0.1
    need = {"dandelion": DEFAULT_TRAITS["dandelion"].flower_after_days, "yarrow": DEFAULT_TRAITS["yarrow"].flower_after_days}
    assert need["dandelion"] < need["yarrow"]
    for day in range(1, need["yarrow"] + 1):
        grow(kind, life, S)
        flower(kind, life, table, S)
        assert life.flowering[2, 2] == (day >= need["dandelion"]), day
        assert life.flowering[2, 8] == (day >= need["yarrow"]), day
    assert life.days_flowering[2, 2] == need["yarrow"] - need["dandelion"] + 1


def test_a_seedling_flowers_only_once_established():
    kind = grid(plants={(2, 2): "daisy"})
    life, table = LawnLife.fresh(kind, S), KindTable.build(NAMES, S)
    life.flowering[:] = False
    life.age_days[2, 2] = 0
    for _ in range(S.seedling_flower_days - 1):
        grow(kind, life, S)
        flower(kind, life, table, S)
    assert not life.flowering[2, 2]
    grow(kind, life, S)
    flower(kind, life, table, S)
    assert life.flowering[2, 2]


# ------------------------------------------------------------------ seed


def seed_bed(shape=(41, 41), ripe: bool = True) -> tuple[np.ndarray, LawnLife]:
    """Short grass everywhere, one flowering dandelion in the middle."""
    kind = grid(shape, {(shape[0] // 2, shape[1] // 2): "dandelion"})
    life = LawnLife.fresh(kind, S)
    life.height_cm[:] = S.cut_height_cm
    life.days_flowering[:] = S.seed_ripen_days if ripe else 0
    return kind, life


def test_seed_falls_only_near_a_ripe_flowering_plant():
    s = with_traits(dandelion={"seedlings_per_day": 1.0, "dispersal_m": 0.1})  # σ = 2 cells
    kind, life = seed_bed()
    table, g = KindTable.build(NAMES, s), rng(3)
    new = np.zeros(kind.shape, bool)
    for _ in range(30):
        new |= set_seed(kind, life, table, s, g, CELL_M)
    rows, cols = np.nonzero(new)
    assert len(rows) > 10
    assert (kind[new] == ID["dandelion"]).all()
    assert np.hypot(rows - 20, cols - 20).max() <= 4 * 2 + 1  # within ~4 σ
    assert (life.leaf[new] == s.seedling_leaf).all() and (life.age_days[new] == 0).all()


def test_no_seed_before_it_ripens_or_without_flowers():
    s = with_traits(dandelion={"seedlings_per_day": 1.0})
    table = KindTable.build(NAMES, s)
    kind, life = seed_bed(ripe=False)
    assert not set_seed(kind, life, table, s, rng(0), CELL_M).any()
    kind, life = seed_bed()
    life.flowering[:] = False
    assert not set_seed(kind, life, table, s, rng(0), CELL_M).any()


def test_seedlings_establish_in_gaps_and_short_grass_never_in_meadow():
    s = with_traits(dandelion={"seedlings_per_day": 1.0, "dispersal_m": 0.2})
    kind, life = seed_bed()
    life.height_cm[:, 21:] = 30.0  # the right half is tall meadow
    life.days_uncut[:, 21:] = s.meadow_after_days + 7
    gap = np.s_[16:19, :]  # a strip of gaps just above the plant, through both halves
    life.bare[gap], life.height_cm[gap] = True, 0.0
    meadow = np.ones(kind.shape, bool)
    meadow[:, :21], meadow[gap] = False, False
    can = open_ground(kind, life, s)
    assert can[:, :20].all() and can[gap].all() and not can[meadow].any()
    table, g = KindTable.build(NAMES, s), rng(4)
    new = np.zeros(kind.shape, bool)
    for _ in range(60):
        new |= set_seed(kind, life, table, s, g, CELL_M)
    assert new[:, :20].sum() > 10
    assert new[16:19, 21:].any()  # in the gaps amid the meadow
    assert not new[meadow].any()
    assert not life.bare[new].any()  # a seedling fills its gap


# ------------------------------------------------------------------ meadow and gaps


def test_grass_uncut_for_weeks_turns_meadow_and_shades_out_small_plants():
    columns = zip((2, 6, 10, 14), ("daisy", "selfheal", "thistle", "ground_ivy"))
    plants = {(r, c): name for c, name in columns for r in range(2, 38, 4)}
    kind = grid((40, 20), plants)
    life, table, g = LawnLife.fresh(kind, S), KindTable.build(NAMES, S), rng(5)
    before = kind.copy()
    life.days_uncut[:] = 0
    life.height_cm[:] = S.cut_height_cm
    for _ in range(S.meadow_after_days - 1):
        grow(kind, life, S)
        assert shade_out(kind, life, table, S, g) == 0  # not meadow yet
    for _ in range(90):
        grow(kind, life, S)
        shade_out(kind, life, table, S, g)
    gone = lambda name: (kind[before == ID[name]] == 0).mean()  # noqa: E731
    assert gone("daisy") > 0.75 and gone("selfheal") > 0.75  # small rosettes under tall grass
    assert gone("thistle") == 0.0  # taller than the meadow
    assert gone("ground_ivy") == 0.0  # shade-tolerant
    assert life.bare[(before > 0) & (kind == 0)].all()


def test_a_plant_in_mown_grass_is_never_shaded():
    kind = grid(plants={(5, 5): "daisy"})
    life, table, g = LawnLife.fresh(kind, S), KindTable.build(NAMES, S), rng(0)
    for _ in range(20):
        apply_cuts(kind, life, np.ones(kind.shape, bool) & (kind == 0), table, S, g)  # mow around it weekly
        for _ in range(7):
            grow(kind, life, S)
            assert shade_out(kind, life, table, S, g) == 0


def test_gaps_green_over_from_the_grass_around_them():
    kind = grid((30, 30))
    life = LawnLife.fresh(kind, S)
    life.bare[10:14, 10:14] = True
    g = rng(6)
    greened = sum(green_over(kind, life, S, g) for _ in range(60))
    assert greened == 16 and not life.bare.any()
    np.testing.assert_allclose(life.height_cm[10:14, 10:14], S.cut_height_cm)
    all_bare = LawnLife.fresh(kind, S)
    all_bare.bare[:] = True
    assert sum(green_over(kind, all_bare, S, g) for _ in range(60)) == 0  # nothing to grow in from


# ------------------------------------------------------------------ advance


SMALL = dict(width_m=2.0, height_m=1.5, resolution=100)


def small_lawn(seed: int = 3, **plants) -> Lawn:
    return Lawn.generate(LawnSettings(**SMALL, seed=seed, plants=PlantSettings(cover=0.25, **plants)))


def strip_cut(lawn: Lawn) -> None:
    lawn.cut(np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.5), (0.0, 1.5)]))


def test_advance_applies_the_session_and_starts_the_next():
    lawn = small_lawn()
    strip_cut(lawn)
    cut = lawn.state != CellState.INTACT
    report = advance(lawn, 7, rng(1))
    assert report.cut_cells == int(cut.sum()) and report.days == 7
    assert (lawn.state == CellState.INTACT).all() and not lawn.visited.any()
    assert (lawn.life.days_uncut[cut] == 7).all() and (lawn.life.days_uncut[~cut] == S.initial_days_uncut + 7).all()
    with pytest.raises(ValueError, match="days"):
        advance(lawn, -1, rng(1))


def test_advance_is_deterministic_for_a_seed():
    def run(seed: int) -> Lawn:
        lawn, g = small_lawn(), rng(seed)
        for _ in range(6):
            strip_cut(lawn)
            advance(lawn, 7, g)
        return lawn

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.kind, b.kind)
    np.testing.assert_array_equal(a.texture, b.texture)
    for name, arr in a.life.__dict__.items():
        np.testing.assert_array_equal(arr, getattr(b.life, name), err_msg=name)
    assert not np.array_equal(a.kind, c.kind)


def test_a_fresh_lawn_looks_as_drawn():
    lawn = small_lawn()
    drawn = lawn.texture.copy()
    advance(lawn, 0, rng(0))  # no cut, no days: only repainted from its state
    assert np.abs(lawn.texture.astype(np.int16) - drawn).mean() < 3


# ------------------------------------------------------------------ metrics


def texture_of(lawn: Lawn, height_cm: float) -> np.ndarray:
    lawn.life.height_cm[:] = height_cm
    repaint(lawn, S)
    return lawn.texture.copy()


def detail(img: np.ndarray) -> float:
    """Fine texture: the mean absolute Laplacian of the grey image."""
    return float(np.abs(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.CV_32F)).mean())


def test_short_long_and_meadow_grass_look_different():
    lawn = Lawn.generate(LawnSettings(**SMALL, seed=1, plants=PlantSettings(cover=0.0)))
    advance(lawn, 0, rng(0))
    short, drawn, meadow = (texture_of(lawn, h) for h in (S.cut_height_cm, 7.5, 40.0))
    assert np.abs(short.astype(np.int16) - drawn).mean() > 8
    assert np.abs(meadow.astype(np.int16) - drawn).mean() > 8
    assert short[..., 1].mean() > drawn[..., 1].mean()  # cut grass is lighter
    assert detail(meadow) != pytest.approx(detail(drawn), rel=0.1)


def test_a_rosette_out_of_flower_is_closer_to_grass_than_in_flower():
    lawn = small_lawn(seed=5, mix={"daisy": 1.0, "dandelion": 1.0})
    advance(lawn, 0, rng(0))
    plant_px = cv2.resize((lawn.kind > 0).astype(np.uint8), lawn.texture.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
    grass_mean = lawn.texture[~plant_px].astype(np.float32).mean(axis=0)

    def distance_to_grass() -> float:
        return float(np.linalg.norm(lawn.texture[plant_px].astype(np.float32) - grass_mean, axis=1).mean())

    in_flower = distance_to_grass()
    lawn.life.flowering[:] = False
    repaint(lawn, S)
    leaves_only = distance_to_grass()
    assert leaves_only < 0.7 * in_flower
    hsv = cv2.cvtColor(lawn.texture, cv2.COLOR_BGR2HSV)[plant_px]
    assert ((hsv[:, 1] < 60) & (hsv[:, 2] > 150)).mean() < 0.02  # no white petals left
    assert ((hsv[:, 0] < 35) & (hsv[:, 1] > 60)).mean() < 0.02  # nor yellow ones


def test_a_dead_plant_leaves_soil_and_a_seedling_gets_a_look():
    lawn = small_lawn()
    advance(lawn, 0, rng(0))
    c = lawn.cell_px
    cells = lambda: lawn.texture.reshape(lawn.rows, c, lawn.cols, c, 3).astype(np.float32).mean(axis=(1, 3))  # noqa: E731
    r, col = map(int, np.argwhere(lawn.kind == ID["daisy"])[0])
    before = cells()[r, col]
    lawn.kind[r, col] = 0
    lawn.life.bare[r, col] = True
    repaint(lawn, S)
    gr, gc = map(int, np.argwhere((lawn.kind == 0) & ~lawn.life.bare)[0])
    soil, grass = cells()[r, col], cells()[gr, gc]
    assert np.abs(soil - before).sum() > 30
    assert soil[2] - soil[1] > grass[2] - grass[1] + 20  # brown: red close to green, unlike grass
    lawn.kind[gr, gc], lawn.life.leaf[gr, gc] = ID["daisy"], 1.0
    new = np.zeros(lawn.kind.shape, bool)
    new[gr, gc] = True
    sow(lawn, new, rng(0))
    repaint(lawn, S)
    assert (lawn.kind_px[gr * c : (gr + 1) * c, gc * c : (gc + 1) * c] == ID["daisy"]).mean() > 0.3
    assert np.abs(cells()[gr, gc] - grass).sum() > 30  # white daisies now where grass was
