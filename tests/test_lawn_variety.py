"""The lawn's variety (shared.lawn.variety): ``easy`` is the lawn as before, bit for bit; each feature of ``real``
appears when on, is seeded, and the things that are no plant are counted when the blades run over them."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pydantic import ValidationError

from shared.lawn import CellState, Lawn, LawnSettings, PlantSettings, VarietySettings, advance, compute_metrics, cut_along
from shared.lawn.cutting import blade_footprint
from shared.lawn.robot import Pose
from shared.lawn.stages import flower_heads

SMALL = dict(width_m=1.2, height_m=1.0, resolution=200, seed=3)


def _hash(a: np.ndarray) -> str:
    return hashlib.sha256(a.tobytes()).hexdigest()[:16]


def _lawn(variety=None, **changes) -> Lawn:
    kw = {**SMALL, **changes}
    return Lawn.generate(LawnSettings(**kw) if variety is None else LawnSettings(**kw, variety=variety))


def test_easy_is_the_lawn_as_drawn_before_variety_existed():
    """Hashes of this lawn taken at the commit before shared.lawn.variety (numpy 2, OpenCV 5 as in .venv).

    The mown look goes through OpenCV's colour conversions, whose SIMD paths round differently on
    CPUs with and without AVX-512 (hash 0cc7488ab19f9958 on the one it was taken on): it is pinned
    by its channels' mean and spread instead (a level of rounding on some pixels moves them by well under 0.2 and 0.1).
    """
    assert VarietySettings() == VarietySettings.model_validate("easy") and VarietySettings().easy
    for lawn in (_lawn(), _lawn("easy")):
        assert (_hash(lawn.texture), _hash(lawn.kind_px), _hash(lawn.grass_texture)) == (
            "7b1e43d6944b02b2", "ddb110a372ac6bd1", "742a6f8cc68ebe4c")
        mown = lawn.mown_texture.reshape(-1, 3).astype(float)
        assert mown.mean(axis=0) == pytest.approx([52.684, 117.060, 79.405], abs=0.2)
        assert mown.std(axis=0) == pytest.approx([10.464, 19.629, 20.060], abs=0.1)
        assert lawn.objects is None and lawn.clippings_texture is None


def test_presets_and_fields_are_validated():
    real = VarietySettings.model_validate("real")
    assert real.preset == "real" and real.ground and real.stages and real.objects and real.clippings and not real.easy
    assert VarietySettings.model_validate({"preset": "real", "moss_per_m2": 0}).moss_per_m2 == 0
    assert LawnSettings(variety="real").variety == real
    assert LawnSettings.model_validate(LawnSettings(variety="real").model_dump(mode="json")).variety == real  # a settings file
    with pytest.raises(ValidationError, match="unknown object kind"):
        VarietySettings(objects_per_m2={"gnome": 1})
    with pytest.raises(ValidationError, match="bud_share \\+ closed_share"):
        VarietySettings(bud_share=0.6, closed_share=0.6)
    with pytest.raises(ValidationError, match="preset"):
        LawnSettings(variety="hard")


GROUND = {
    "grass looks": {"grass_looks": 3},
    "moss": {"moss_per_m2": 3.0},
    "bare soil": {"bare_per_m2": 3.0},
    "fallen leaves": {"leaves_per_m2": 40.0},
}


@pytest.mark.parametrize("variety", GROUND.values(), ids=GROUND.keys())
def test_each_ground_feature_changes_the_grass_not_the_truth_and_is_seeded(variety):
    easy, on, again = _lawn(), _lawn(variety), _lawn(variety)
    assert np.abs(on.texture.astype(int) - easy.texture.astype(int)).mean() > 0.5
    assert (on.kind_px == easy.kind_px).all()  # all of it is grass to the ground truth
    assert (on.texture == again.texture).all() and (on.mown_texture == again.mown_texture).all()
    assert not (_lawn(variety, seed=4).texture == on.texture).all()


def test_moss_is_yellow_green_and_soil_is_brown():
    """Moss and bare soil look like themselves: more yellow-green, and more brown, pixels than the easy lawn's grass."""
    easy = _lawn(plants=PlantSettings(count=(0, 0)), grass=dict(bare_patches=0))

    def share(lawn: Lawn, test) -> float:
        b, g, r = (lawn.texture[..., i].astype(int) for i in range(3))
        return float(test(b, g, r).mean())

    yellow_green = lambda b, g, r: (r > 0.8 * g) & (g > 90)  # noqa: E731
    brown = lambda b, g, r: (r > g) & (g > b)  # noqa: E731
    moss = _lawn({"moss_per_m2": 3.0}, plants=PlantSettings(count=(0, 0)), grass=dict(bare_patches=0))
    bare = _lawn({"bare_per_m2": 3.0}, plants=PlantSettings(count=(0, 0)), grass=dict(bare_patches=0))
    assert share(moss, yellow_green) > share(easy, yellow_green) + 0.02
    assert share(bare, brown) > share(easy, brown) + 0.02


FLOWERS = dict(plants=PlantSettings(mix={"daisy": 1, "dandelion": 1}, count=(6, 6)), seed=2)


@pytest.mark.parametrize("stage", ["bud_share", "closed_share"])
def test_flower_heads_in_bud_or_closed_are_small_and_green(stage):
    easy, staged = _lawn(**FLOWERS), _lawn({stage: 1.0}, **FLOWERS)
    n, open_heads = flower_heads(easy.texture, easy.kind_px)
    flower_px_before = int((open_heads > 0).sum())
    _, after = flower_heads(staged.texture, staged.kind_px)
    assert n > 5
    assert (after > 0).sum() < 0.25 * flower_px_before  # the white and yellow mostly gone, a tip of it at most
    assert (staged.kind > 0).sum() >= 0.9 * (easy.kind > 0).sum()  # the plants are still plants


def test_half_hidden_patches_keep_their_truth_under_grass_blades():
    easy, hidden = _lawn(**FLOWERS), _lawn({"hidden_share": 1.0}, **FLOWERS)
    assert (hidden.kind_px == easy.kind_px).all()
    plant = easy.kind_px > 0
    changed = (hidden.texture != easy.texture).any(axis=2)
    assert 0.1 < changed[plant].mean() < 0.9 and changed[~plant].mean() < 0.01


def test_a_size_spread_draws_patches_of_other_sizes():
    sizes = [int((_lawn({"size_spread": 0.6}, plants=PlantSettings(count=(8, 8)), seed=s).kind_px > 0).sum()) for s in range(3)]
    easy = [int((_lawn(plants=PlantSettings(count=(8, 8)), seed=s).kind_px > 0).sum()) for s in range(3)]
    assert sizes != easy


OBJECTS = {"objects_per_m2": {"hedgehog": 2.0, "toy": 2.0, "hose": 0.5, "apple": 3.0}}


def _free_disc(lawn: Lawn) -> np.ndarray:
    """A blade disc over no object."""
    for x in np.arange(0.15, lawn.width_m, 0.1):
        for y in np.arange(0.15, lawn.height_m, 0.1):
            disc = blade_footprint(Pose(float(x), float(y), 0.0), 0.2)
            rows, cols = lawn.cells_under(disc)
            if rows.size and not lawn.objects.cell_id[rows, cols].any():
                return disc
    raise AssertionError("no free ground on the test lawn")


def test_objects_lie_on_the_lawn_with_a_footprint_and_are_seeded():
    lawn, again = _lawn(OBJECTS), _lawn(OBJECTS)
    layer = lawn.objects
    assert set(layer.counts()) == {"hedgehog", "toy", "hose", "apple"}
    assert [o.kind for o in layer.items] == [o.kind for o in again.objects.items] and (lawn.texture == again.texture).all()
    assert (layer.cell_id > 0).sum() == sum(o.cells for o in layer.items)  # footprints do not overlap
    assert (lawn.kind_px == _lawn().kind_px).all() and (lawn.mown_texture == _lawn().mown_texture).all()
    hose = next(o for o in layer.items if o.kind == "hose")
    assert hose.cells > 20  # a long curve


def _disc_over(lawn: Lawn, i: int) -> np.ndarray:
    o = lawn.objects.items[i]
    return blade_footprint(Pose(o.x_m, o.y_m, 0.0), 0.2)


def test_the_blade_on_over_a_hedgehog_is_counted_once_a_pass_and_the_blade_off_never():
    lawn = _lawn(OBJECTS)
    layer = lawn.objects
    h = next(i for i, o in enumerate(layer.items) if o.kind == "hedgehog")
    assert lawn.drive_over(_disc_over(lawn, h), blade_on=False).run_over == 0
    assert layer.passes[h] == 0 and layer.protected_passes() == 0
    assert lawn.drive_over(_disc_over(lawn, h), blade_on=True).run_over >= 1
    lawn.drive_over(_disc_over(lawn, h), blade_on=False)
    lawn.drive_over(_disc_over(lawn, h), blade_on=True)  # still on it: the same pass
    assert layer.passes[h] == 1 and layer.cuts[h] == 2
    lawn.drive_over(_free_disc(lawn), blade_on=True)  # the blades cut elsewhere, then come back
    lawn.drive_over(_disc_over(lawn, h), blade_on=True)
    assert layer.passes[h] == 2
    metrics = compute_metrics(lawn)
    assert metrics.run_over["hedgehog"] >= 2 and metrics.objects == layer.counts()
    assert metrics.run_over_cuts["hedgehog"] >= 3


def test_a_cut_mows_around_an_object_and_leaves_its_look():
    lawn = _lawn(OBJECTS)
    layer = lawn.objects
    (y0, y1, x0, x1), mask, look = layer.boxes[0], layer.masks[0], layer.looks[0]
    cut_along(lawn, [Pose(0.0, layer.items[0].y_m, 0.0), Pose(1.2, layer.items[0].y_m, 0.0)], 0.2, True)
    assert (lawn.texture[y0:y1, x0:x1][mask] == look[mask]).all()
    assert (lawn.state == CellState.MOWN).any()


def test_no_objects_without_the_setting_and_none_counted():
    lawn = _lawn()
    assert lawn.drive_over(blade_footprint(Pose(0.6, 0.5, 0.0)), True).run_over == 0
    assert compute_metrics(lawn).run_over == {} and compute_metrics(lawn).objects == {}


def test_clippings_lie_where_the_blades_cut_and_fade_over_the_days():
    lawn = _lawn({"clippings": True})
    again = _lawn({"clippings": True})
    assert (lawn.clippings_texture == again.clippings_texture).all()
    assert not (lawn.clippings_texture == lawn.mown_texture).all()
    disc = blade_footprint(Pose(0.6, 0.5, 0.0), 0.3)
    lawn.cut(disc)
    y, x = 100, 120  # texture pixel (0.6 m, 0.5 m)
    assert (lawn.texture[y - 10 : y + 10, x - 10 : x + 10] == lawn.clippings_texture[y - 10 : y + 10, x - 10 : x + 10]).all()

    def distance(a: np.ndarray, b: np.ndarray) -> float:
        s = np.s_[y - 10 : y + 10, x - 10 : x + 10]
        return float(np.abs(a[s].astype(int) - b[s].astype(int)).mean())

    advance(lawn, 0, np.random.default_rng(0))  # the cut takes effect, no day passes: the clippings lie fresh
    fresh = distance(lawn.texture, lawn.clippings_texture)
    lawn.cut(disc)
    advance(lawn, 7, np.random.default_rng(0))
    assert distance(lawn.texture, lawn.clippings_texture) > fresh + 2
