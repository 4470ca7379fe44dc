"""``biomow season``: a tiny 2-week season end to end through the CLI, its errors, and the strategy pieces."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from services.density.settings import DensityServiceSettings
from services.tools.season.__main__ import cli
from services.tools.season.session import drive_blind, week_robot
from services.tools.season.settings import (
    BUILT_IN,
    DEFAULT_COMPARISON,
    DensityStrategy,
    MowAllStrategy,
    OracleStrategy,
    RewildingZoneStrategy,
    SeasonSettings,
    SpotsStrategy,
    load_season_settings,
)
from services.tools.season.strategies import CameraBlades, Zone
from shared.config import ConfigError, load_settings
from shared.density.settings import DensityCoreSettings, PatrolSettings
from shared.lawn import CellState, Lawn, LawnSettings, ViewSettings

REPO = Path(__file__).resolve().parents[1]

# A 1.5 × 1 m lawn at 200 px/m, 60 frames a week, patrols of 20 frames: seconds per strategy.
TINY = """\
frames = 60
thumb_px = 64
[lawn]
width_m = 1.5
height_m = 1.0
resolution = 200
[strategies.paper.core.patrol]
switch_after_n = 20
[strategies.biomow.core.patrol]
switch_after_n = 20
"""
#: the easy look (one grass, the top-down view): fast, and the seeds' cases these tests assert were chosen on it;
#: the default real look runs in tests/test_variety_runs.py
EASY_LOOK = """\
[lawn.variety]
preset = "easy"
[view.optics]
preset = "easy"
"""
TINY_ANY_LOOK, TINY = TINY, TINY + EASY_LOOK

COLUMNS = ["strategy", "week", "richness", "shannon", "flowering_cover", "plant_cover", "mown_share", "jungle_share", "sigma_d"]


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def _season(tiny, out, *extra) -> int:
    return cli(["--weeks", "2", "--out", str(out), "--config", str(tiny), "--seed", "3", "--no-progress", *extra])


def test_a_tiny_season_end_to_end_writes_every_file_and_repeats_for_a_seed(tiny, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _season(tiny, a) == 0
    names = ["mow-all", "rewilding-zone", "paper", "biomow", "oracle"]  # the default comparison
    for name in ["season.csv", "season.json", "season.png", *(f"season-map-{n}.png" for n in names)]:
        assert (a / name).stat().st_size > 0, name
    for name in ("paper", "biomow"):  # the camera strategies' place maps (the sim gives them the true pose)
        assert (a / f"season-places-{name}.png").read_bytes()[:4] == b"\x89PNG", name
    assert not (a / "season-places-mow-all.png").exists()
    with (a / "season.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert set(COLUMNS) <= set(rows[0])
    assert [(r["strategy"], r["week"]) for r in rows] == [(n, str(w)) for n in names for w in (1, 2)]
    for r in rows:
        camera = r["strategy"] in ("paper", "biomow")
        assert (r["sigma_d"] != "") == camera
        assert 0 <= float(r["mown_share"]) <= 1 and 0 <= float(r["shannon"])
    doc = json.loads((a / "season.json").read_text())
    assert len(doc["rows"]) == 10 and doc["settings"]["seed"] == 3 and doc["settings"]["weeks"] == 2
    assert {c["strategy"] for c in doc["goal"]["checks"]} == set(names)
    assert "biomow" in capsys.readouterr().out
    one_process = tmp_path / "one.toml"
    one_process.write_text(TINY.replace("frames = 60", "frames = 60\njobs = 1"))
    assert _season(one_process, b) == 0  # again, and all in this process rather than two workers
    assert (a / "season.csv").read_text() == (b / "season.csv").read_text()


def test_strategies_pick_a_subset_in_their_order(tiny, tmp_path):
    out = tmp_path / "out"
    assert _season(tiny, out, "--strategies", "rewilding-zone,mow-all") == 0
    with (out / "season.csv").open() as f:
        assert [r["strategy"] for r in csv.DictReader(f)] == ["rewilding-zone"] * 2 + ["mow-all"] * 2
    assert not (out / "state").exists()  # no camera strategy, no bank


@pytest.mark.parametrize(
    "args, words",
    [
        (["--strategies", "mow-all,lawnmower-man"], ["lawnmower-man", "known", "biomow", "mow-all", "paper", "rewilding-zone"]),
        (["--strategies", ","], ["names none", "biomow"]),
        (["--strategies", "mow-all,biomow-spots"], ["'biomow-spots' is now 'biomow'", "'biomow-frame'"]),
        (["--weeks", "0"], ["--weeks", "at least 1"]),
        (["--weeks", "-3"], ["--weeks", "at least 1"]),
    ],
    ids=["unknown-strategy", "no-strategy", "renamed-strategy", "zero-weeks", "negative-weeks"],
)
def test_bad_arguments_exit_2_and_say_why(tmp_path, capsys, args, words):
    assert cli(["--out", str(tmp_path / "out"), "--no-progress", *args]) == 2
    err = capsys.readouterr().err
    for word in words:
        assert word in err
    assert not (tmp_path / "out").exists()


def test_an_unwritable_out_exits_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert cli(["--weeks", "1", "--out", str(blocker / "out"), "--no-progress"]) == 2
    assert "not a writable folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, words",
    [
        ("frames = [", ["not valid TOML"]),
        ("framez = 10", ["framez"]),
        ("[strategies.mine]\nshare = 0.2", ["strategies.mine", "type"]),
        ("[strategies.paper.core.density]\nk = 0", ["strategies.paper.core.density.k"]),
        ("[strategies.biomow-spots-nopose.core.patrol]\nswitch_after_n = 20", ["biomow-spots-nopose", "now 'biomow-nopose'"]),
    ],
    ids=["not-toml", "unknown-field", "strategy-without-type", "bad-value", "renamed-strategy"],
)
def test_a_bad_config_exits_2_and_names_the_field(tmp_path, capsys, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli(["--weeks", "1", "--out", str(tmp_path / "out"), "--config", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    for word in words:
        assert word in err


def test_a_missing_config_exits_2(tmp_path, capsys):
    assert cli(["--out", str(tmp_path / "out"), "--config", str(tmp_path / "nope.toml"), "--no-progress"]) == 2
    assert "does not exist" in capsys.readouterr().err


# -- settings --------------------------------------------------------------------------------


def test_the_density_core_defaults_are_the_density_services():
    service = DensityServiceSettings()
    fields = set(DensityCoreSettings.model_fields)
    assert service.model_dump(include=fields) == DensityCoreSettings().model_dump()
    assert BUILT_IN["biomow-frame"] == DensityStrategy(core=DensityCoreSettings())


def test_biomow_is_the_spot_strategy_biomow_up_ships_and_the_default_comparison_holds_the_oracle():
    shipped = load_settings(DensityServiceSettings, REPO / "configs" / "density.toml")
    biomow = BUILT_IN["biomow"]
    assert isinstance(biomow, SpotsStrategy) and biomow.pose
    assert biomow.core.model_dump() == shipped.model_dump(include=set(DensityCoreSettings.model_fields))
    assert isinstance(BUILT_IN["biomow-nopose"], SpotsStrategy) and not BUILT_IN["biomow-nopose"].pose
    compare = SeasonSettings().compare
    assert compare == list(DEFAULT_COMPARISON) and "biomow" in compare
    assert isinstance(BUILT_IN["oracle"], OracleStrategy) and "oracle" in compare


def test_paper_is_the_authors_settings():
    d = BUILT_IN["paper"].core.density
    assert (d.k, d.tau.rule, d.update, d.metric) == (10, "patrol-mean", "mow-removes-nearest", "cosine")


def test_a_config_tweaks_a_built_in_adds_new_ones_and_replaces_on_a_new_type(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        "[strategies.paper.core.patrol]\nswitch_after_n = 50\n"
        "[strategies.spare-15]\ntype = \"density\"\ncore.density.tau = { rule = \"spare-share\", share = 0.15 }\n"
        "[strategies.biomow]\ntype = \"mow-all\"\n"
    )
    s = load_season_settings(path, compare=["paper", "spare-15", "biomow"])
    assert s.strategies["paper"].core.patrol.switch_after_n == 50
    assert s.strategies["paper"].core.density.update == "mow-removes-nearest"  # the rest of the built-in stays
    assert s.strategies["spare-15"].core.density.tau.share == 0.15
    assert s.strategies["biomow"] == MowAllStrategy()


def test_a_strategy_name_must_be_a_file_name(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[strategies."Bad Name"]\ntype = "mow-all"\n')
    with pytest.raises(ConfigError, match="lower-case"):
        load_season_settings(path)


def test_the_spare_hold_covers_the_view_to_the_blades():
    s = SeasonSettings(view=ViewSettings())  # the easy top-down view
    # (0.3 + 0.09 + 0.1) / 0.15 + 1 frames of 0.5 s each, as biomow demo computes it in frames
    assert s.spare_hold_s(DensityStrategy()) == pytest.approx(((0.3 + 0.09 + 0.1) / 0.15 + 1) * 0.5)
    assert s.spare_hold_s(DensityStrategy(spare_hold_s=1.5)) == 1.5
    real = SeasonSettings()  # the default real mount sees 0.29-0.55 m ahead: the hold runs to its far edge
    assert real.view.optics.projection == "perspective"
    assert real.spare_hold_s(DensityStrategy()) == pytest.approx(((0.55 + 0.1) / 0.15 + 1) * 0.5, abs=0.05)


def test_a_perspective_views_frame_bank_place_is_the_middle_of_the_ground_it_shows():
    """As the demo's: 0.42 m ahead for the real mount (0.29-0.55 m), the places' 0.3 m for the top-down view."""
    core = DensityCoreSettings()
    assert SeasonSettings().placed(core).places.view_ahead_m == pytest.approx(0.42, abs=0.005)
    assert SeasonSettings(view=ViewSettings()).placed(core).places.view_ahead_m == pytest.approx(0.3)
    own = DensityCoreSettings.model_validate({"places": {"view_ahead_m": 0.35}})  # a strategy's own place is kept
    assert SeasonSettings().placed(own).places.view_ahead_m == 0.35


# -- strategy pieces -------------------------------------------------------------------------


def _lawn(seed: int = 0) -> Lawn:
    return Lawn.generate(LawnSettings(width_m=1.5, height_m=1.0, resolution=200, seed=seed))


def _season_settings(**update) -> SeasonSettings:
    return SeasonSettings(frames=400, lawn=LawnSettings(width_m=1.5, height_m=1.0, resolution=200), view=ViewSettings(),
                          **update)  # the easy look, as the lawn object's


@pytest.mark.parametrize("edge", ["left", "right", "top", "bottom"])
def test_the_rewilding_zone_is_a_tenth_of_the_lawn_and_never_cut(edge):
    lawn, season = _lawn(), _season_settings()
    zone = Zone.on(lawn, RewildingZoneStrategy(edge=edge), seed=0)
    mask = zone.mask(lawn)
    assert mask.mean() == pytest.approx(0.10, abs=1e-9)
    drive_blind(lawn, week_robot(season, 1, lawn), season, zone)
    assert (lawn.state[mask] == CellState.INTACT).all()
    assert lawn.visited[mask].any()  # it drove there, blades lifted
    assert (lawn.state[~mask] != CellState.INTACT).mean() > 0.5


def test_a_seeded_zone_picks_an_edge_by_seed():
    lawn = _lawn()
    edges = {Zone.on(lawn, RewildingZoneStrategy(), seed=s).edge for s in range(12)}
    assert len(edges) > 1
    assert Zone.on(lawn, RewildingZoneStrategy(), seed=4) == Zone.on(lawn, RewildingZoneStrategy(), seed=4)


def test_clipping_keeps_the_part_outside_the_zone():
    zone = Zone(edge="left", border_m=1.0, cells=20)
    square = np.array([[0.5, 0.0], [1.5, 0.0], [1.5, 1.0], [0.5, 1.0]])
    kept = zone.clip(square)
    assert kept[:, 0].min() == pytest.approx(1.0) and kept[:, 0].max() == pytest.approx(1.5)
    assert len(zone.clip(square - [1.0, 0.0])) < 3  # wholly inside the zone: nothing left


def test_mow_all_cuts_wherever_it_drives():
    lawn, season = _lawn(), _season_settings()
    drive_blind(lawn, week_robot(season, 1, lawn), season)
    assert lawn.visited.mean() > 0.5
    assert ((lawn.state != CellState.INTACT) == lawn.visited).all()


def test_every_strategy_drives_the_same_path_in_a_week():
    lawn, season = _lawn(), _season_settings()
    a, b = week_robot(season, 3, lawn), week_robot(season, 3, lawn)
    for _ in range(50):
        assert a.step(0.5) == b.step(0.5)
    assert week_robot(season, 4, lawn).step(0.5) != week_robot(season, 3, lawn).step(0.5)


def _camera(tmp_path, patrol: int = 20) -> CameraBlades:
    strategy = DensityStrategy(core=DensityCoreSettings(patrol=PatrolSettings(switch_after_n=patrol)))
    return CameraBlades(strategy, SeasonSettings(view=ViewSettings()), tmp_path / "state", "test-backbone", "0" * 16)


def test_the_camera_strategy_patrols_with_blades_off_then_mows_and_keeps_its_bank_between_weeks(tmp_path):
    rng = np.random.default_rng(0)
    grass = rng.normal(1.0, 0.05, (20, 32)).astype(np.float32)
    common = grass.mean(axis=0) + rng.normal(0, 0.001, (20, 32)).astype(np.float32)  # the densest spot there is
    with _camera(tmp_path) as blades:
        patrol = [blades.decide(i, v) for i, v in enumerate(grass)]
        assert not any(patrol) and blades.counts.patrol == 20
        assert blades.core.stage == "mow"
        mowing = [blades.decide(20 + i, v) for i, v in enumerate(common)]
        assert blades.counts.mow == 20 and all(mowing)
        tau = blades.core.bank.tau
    with _camera(tmp_path) as blades:  # next week: the service restarts on its state directory
        assert blades.core.stage == "mow" and blades.core.bank.tau == tau
        blades.decide(0, common[0])
        assert blades.counts.patrol == 0 and blades.counts.mow == 1


def test_a_spare_keeps_the_blades_off_for_the_hold(tmp_path):
    rng = np.random.default_rng(1)
    grass = rng.normal(1.0, 0.05, (20, 32)).astype(np.float32)
    flower = np.full(32, 5.0, np.float32)
    with _camera(tmp_path) as blades:
        for i, v in enumerate(grass):
            blades.decide(i, v)
        assert blades.decide(20, flower) is False
        after = [blades.decide(21 + i, grass.mean(axis=0)) for i in range(8)]  # dense: mow
    assert blades.counts.spare == 1 and blades.counts.mow == 8
    season = SeasonSettings(view=ViewSettings())  # _camera's easy view
    hold = season.spare_hold_s(DensityStrategy()) / season.dt_s  # in frames: 4.27
    # frame 21 + i may cut once (i + 1) frames have passed since the spare: i ≥ hold − 1
    assert after.index(True) == math.ceil(hold - 1) == 4
    assert all(after[4:])


def test_a_camera_strategy_cannot_decide_before_it_is_opened(tmp_path):
    with pytest.raises(RuntimeError, match="open"):
        _camera(tmp_path).decide(0, np.ones(32, np.float32))


def test_a_season_on_a_lawn_composed_from_photos(tiny, tmp_path):
    """--photos composes the season's lawn as the demo's: its plants are the photos' kinds, and a camera strategy mows it."""
    from tests.test_lawn import write_photos

    photos, out = tmp_path / "photos", tmp_path / "out"
    photos.mkdir()
    write_photos(photos)
    assert cli(["--weeks", "1", "--out", str(out), "--config", str(tiny), "--photos", str(photos), "--lawn", "easy",
                "--camera", "easy", "--strategies", "biomow,oracle", "--no-progress"]) == 0
    doc = json.loads((out / "season.json").read_text())
    assert doc["settings"]["lawn"]["photos_dir"] == str(photos.resolve())
    assert doc["settings"]["lawn"]["variety"]["preset"] == doc["settings"]["view"]["optics"]["preset"] == "easy"
    kinds = set(doc["start"]["cover_by_kind"])
    assert kinds and kinds <= {"daisy", "poppy", "bluebell"}, kinds  # none of the drawn lawn's kinds
    assert [r["strategy"] for r in doc["rows"]] == ["biomow", "oracle"]


@pytest.mark.parametrize("make, words", [(None, "no such folder"), ("not a jpeg", "no image OpenCV can read")], ids=["missing", "unreadable"])
def test_photos_that_cannot_compose_a_lawn_are_refused_before_the_season(tmp_path, capsys, make, words):
    photos = tmp_path / "photos"
    if make is not None:
        photos.mkdir()
        (photos / "grass_01.jpg").write_text(make)
    assert cli(["--weeks", "1", "--out", str(tmp_path / "out"), "--photos", str(photos), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--photos {photos}: " in err and words in err and not (tmp_path / "out").exists()
