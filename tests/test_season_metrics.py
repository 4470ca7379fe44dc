"""A week's metrics of a lawn (shared.lawn.season_metrics): diversity, what is mown, the flowers kept, the tall grass and where it lies."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.lawn import PLANT_KINDS, DynamicsSettings, Lawn, LawnLife, ObjectLayer, season_metrics, shannon_index

S = DynamicsSettings()
NAMES = {k.id: k.name for k in PLANT_KINDS.values()}
ID = {k.name: k.id for k in PLANT_KINDS.values()}


def metric_lawn() -> Lawn:
    """4 × 4 cells of 0.25 m: kinds 1, 1, 2, 5 in four cells, the rest grass."""
    kind = np.zeros((4, 4), np.uint8)
    kind[0, 0] = kind[0, 1] = ID["daisy"]
    kind[1, 0], kind[1, 1] = ID["dandelion"], ID["clover"]
    return Lawn(np.zeros((4, 4, 3), np.uint8), kind, px_per_m=4, cell_m=0.25, kind_names=NAMES)


def test_shannon_index_of_known_distributions():
    assert shannon_index([5, 5]) == pytest.approx(math.log(2))
    assert shannon_index([1, 1, 1, 1]) == pytest.approx(math.log(4))
    assert shannon_index([7]) == 0.0 and shannon_index([]) == 0.0
    p = np.array([0.5, 0.25, 0.25])
    assert shannon_index([2, 1, 1, 0]) == pytest.approx(-(p * np.log(p)).sum())


def test_season_metrics_on_a_hand_made_state():
    lawn = metric_lawn()
    lawn.life = LawnLife.fresh(lawn.kind, S)
    lawn.life.flowering[1, 1] = False  # the clover is out of flower
    lawn.life.days_uncut[3] = 50  # the bottom row six weeks uncut and more
    lawn.life.bare[2, 3] = True
    lawn.cut(np.array([(0.0, 0.0), (0.25, 0.0), (0.25, 0.5), (0.0, 0.5)]))  # this session: cells (0,0) and (1,0)
    lawn.cut(np.array([(0.0, 0.75), (0.25, 0.75), (0.25, 1.0), (0.0, 1.0)]))  # and (3,0), jungle no more
    m = season_metrics(lawn)
    assert m.richness == 3
    assert m.shannon == pytest.approx(-(0.5 * math.log(0.5) + 2 * 0.25 * math.log(0.25)))
    assert m.plant_cover == pytest.approx(4 / 16)
    assert m.flowering_cover == pytest.approx(1 / 16)  # (0,1) only: (0,0), (1,0) were cut, the clover is not in flower
    assert m.mown_share == pytest.approx(3 / 16)
    assert m.jungle_share == pytest.approx(3 / 16)
    assert m.bare_share == pytest.approx(1 / 16)
    assert m.cover_by_kind == {"clover": 1 / 16, "daisy": 2 / 16, "dandelion": 1 / 16}
    assert m.to_dict()["richness"] == 3
    lawn.visited[:] = True
    assert season_metrics(lawn).flowers_by_kind == {"daisy": (2, 1), "dandelion": (1, 0)}  # (0,1) kept; the clover not in flower


def test_tall_grass_beside_a_flower_is_told_from_tall_grass_elsewhere():
    """Within the disc's radius of a plant in flower, tall grass is what sparing the flower leaves; the rest is not."""
    lawn = metric_lawn()
    lawn.life = LawnLife.fresh(lawn.kind, S)
    lawn.life.days_uncut[0, 2] = lawn.life.days_uncut[3, 3] = 50  # grass beside the daisy at (0, 1), and in a far corner
    lawn.life.days_uncut[1, 2] = 50  # beside the clover, which is out of flower
    lawn.life.flowering[1, 1] = False
    m = season_metrics(lawn, near_m=0.25)  # one cell of 0.25 m
    assert m.tall_grass_share == pytest.approx(3 / 16) and m.tall_grass_near_flower_share == pytest.approx(1 / 16)
    assert season_metrics(lawn, near_m=0.1).tall_grass_near_flower_share == 0.0  # a disc of 0.1 m spares no neighbour
    cell_id = np.zeros((4, 4), np.int32)
    cell_id[3, 2] = 1  # a toy beside the far corner's tall grass
    lawn.objects = ObjectLayer(items=[], cell_id=cell_id, boxes=[], masks=[], looks=[])
    m = season_metrics(lawn, near_m=0.25)
    assert (m.tall_grass_near_flower_share, m.tall_grass_near_object_share) == (pytest.approx(1 / 16), pytest.approx(1 / 16))
    cell_id[0, 3] = 2  # a second thing beside the grass at (0, 2), which the daisy already accounts for: counted once
    assert season_metrics(lawn, near_m=0.25).tall_grass_near_object_share == pytest.approx(1 / 16)


def test_season_metrics_of_a_fresh_lawn():
    m = season_metrics(metric_lawn())
    assert (m.mown_share, m.jungle_share, m.flowering_cover) == (0.0, 0.0, 4 / 16)


# ------------------------------------------------------------------ looks
