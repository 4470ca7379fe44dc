"""``perfect-map``: spots from the lawn's truth through the real planner and ground rule — the yardstick between the
oracle and any rarity map (issue 33)."""

from __future__ import annotations

import numpy as np
import pytest

from services.tools.season.perfect_map import drive_perfect_map, truth_cells
from services.tools.season.session import week_robot
from services.tools.season.settings import OracleStrategy, PerfectMapStrategy, SeasonSettings
from services.tools.season.spots import drive_oracle
from shared.ground import cell_grid, to_lawn
from shared.lawn import CellState, Lawn, LawnSettings, ViewSettings, camera_model
from shared.lawn.robot import Pose


def _settings(variety: str = "easy") -> SeasonSettings:
    return SeasonSettings(frames=400, lawn=LawnSettings(width_m=1.5, height_m=1.0, resolution=200, seed=4, variety=variety),
                          view=ViewSettings())


def test_the_perfect_map_spares_the_cells_on_a_plant_in_flower_and_no_other():
    season = _settings()
    lawn = Lawn.generate(season.lawn)
    model = camera_model(season.view)
    centres, radii = cell_grid(model, (14, 14))
    flowering = (lawn.kind > 0) & (lawn.life.flowering if lawn.life is not None else True)
    rng = np.random.default_rng(0)
    spared_somewhere = False
    for _ in range(30):
        pose = Pose(float(rng.uniform(0.2, 1.3)), float(rng.uniform(0.2, 0.8)), float(rng.uniform(-np.pi, np.pi)))
        spared = truth_cells(lawn, centres, radii, pose, objects=False)
        rows, cols, inside = lawn.cell_at(to_lawn(centres.reshape(-1, 2), (pose.x, pose.y, pose.heading)))
        on_plant = (flowering[rows, cols] & inside).reshape(spared.shape)
        assert spared[on_plant].all()  # every cell whose centre is on a plant in flower is spared
        spared_somewhere |= bool(spared.any())
        # and a spared cell has a plant in flower within its reach: its footprint (about a centimetre) spans at most the
        # 5 cm truth cell of its centre and the eight around it
        near = np.zeros_like(flowering)
        padded = np.pad(flowering, 1)
        for dr in (0, 1, 2):
            for dc in (0, 1, 2):
                near |= padded[dr:dr + flowering.shape[0], dc:dc + flowering.shape[1]]
        assert (near[rows, cols] & inside).reshape(spared.shape)[spared].all()
        assert radii.max() < lawn.cell_m  # what makes the neighbourhood enough
    assert spared_somewhere


@pytest.mark.parametrize("variety", ["easy", "real"])
def test_the_perfect_map_keeps_every_flower_runs_over_nothing_and_mows_below_the_oracle(variety):
    season = _settings(variety)
    mown = {}
    for name, strategy in (("perfect-map", PerfectMapStrategy()), ("oracle", OracleStrategy())):
        lawn = Lawn.generate(season.lawn)
        flowering = (lawn.kind > 0) & (lawn.life.flowering if lawn.life is not None else True)
        robot = week_robot(season, 1, lawn)
        if name == "oracle":
            drive_oracle(lawn, robot, season, strategy)
        else:
            report = drive_perfect_map(lawn, robot, season, strategy)
            assert 0 < report.blade_on_share < 1
            assert not (lawn.state[flowering] == CellState.LOST).any()  # no flower cut
            if lawn.objects is not None:
                assert sum(lawn.objects.passes_by_kind().values()) == 0  # nor a thing run over
        mown[name] = float((lawn.state == CellState.MOWN).mean())
    assert 0.1 < mown["perfect-map"] < mown["oracle"]  # the grid, the spots and the margins cost grass; no map does better


def test_biomow_season_runs_the_perfect_map_beside_the_oracle(tmp_path):
    import csv

    from services.tools.season.__main__ import cli

    config = tmp_path / "tiny.toml"
    config.write_text('frames = 200\nthumb_px = 64\n[lawn]\nwidth_m = 1.5\nheight_m = 1.0\nresolution = 200\n')
    out = tmp_path / "out"
    assert cli(["--weeks", "1", "--out", str(out), "--config", str(config), "--seed", "2", "--no-progress",
                "--strategies", "perfect-map,oracle"]) == 0
    with (out / "season.csv").open() as f:
        rows = {r["strategy"]: r for r in csv.DictReader(f)}
    assert float(rows["perfect-map"]["flowers_kept"]) == 1.0 and int(rows["perfect-map"]["run_over"]) == 0
    assert float(rows["perfect-map"]["mown_share"]) < float(rows["oracle"]["mown_share"])
