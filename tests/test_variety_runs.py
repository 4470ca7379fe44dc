"""The lawn's variety end to end: ``--lawn real`` reaches the demo's camera and the season's lawn, and the passes
over hedgehogs and toys are in their summaries and outputs."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict

from services.tools.demo.options import DemoOptions, parse_options
from services.tools.demo.plan import service_overrides
from services.tools.demo.report import DemoMetrics, LawnReport, banner, summary
from services.tools.demo.run import Observed
from services.tools.demo.watch import DecisionCounts
from services.tools.season.__main__ import cli
from services.tools.season.settings import load_season_settings
from shared.lawn import LawnMetrics, LawnSettings, VarietySettings
from tests.test_season import TINY_ANY_LOOK as SEASON_TINY

LAWN = LawnMetrics(
    plant_preserved=0.9, grass_mown=0.5, coverage=0.6, path_length_m=12.4, plant_preserved_visited=0.8,
    grass_mown_visited=0.7, plant_cells=100, grass_cells=900, plant_lost_cells=10, grass_mown_cells=450,
    visited_cells=600, plant_area_m2=0.25, preserved_by_kind={"daisy": 0.9},
)


def test_demo_lawn_real_reaches_the_cameras_lawn_and_is_the_default_easy_on_asking(tmp_path):
    assert parse_options([]).lawn == parse_options([]).camera == DemoOptions().lawn == DemoOptions().camera == "real"
    assert parse_options(["--lawn", "easy", "--camera", "easy"]).lawn == "easy"
    options = parse_options(["--lawn", "real", "--out", str(tmp_path)])
    service_overrides(options)
    camera = json.loads((tmp_path / "camera.json").read_text())
    lawn = LawnSettings.model_validate(camera["source"]["sim"]["lawn"])
    assert lawn.variety == VarietySettings.model_validate("real")
    assert "(real: several grasses" in banner(options, "tcp/127.0.0.1:7447")
    assert "a real camera's mount" in banner(options, "tcp/127.0.0.1:7447")
    easy = banner(DemoOptions(lawn="easy", camera="easy"), "tcp/127.0.0.1:7447")
    assert "(easy: one grass, open flowers; seen from straight above)" in easy
    photos = banner(DemoOptions(photos=tmp_path), "tcp/127.0.0.1:7447")
    assert f"(real: composed from the photos in {tmp_path}, moss" in photos and "several grasses" not in photos


def test_demo_summary_counts_the_passes_over_hedgehogs_and_toys(tmp_path):
    seen = Observed(decisions=DecisionCounts(patrol=3, mow=2, spare=1), beats={}, density=None)
    objects = {**asdict(LAWN), "objects": {"hedgehog": 1, "toy": 2, "apple": 5}, "run_over": {"hedgehog": 1, "toy": 2, "apple": 0}}
    text = summary(DemoMetrics.of(LawnReport(**objects, frames=6), seen, wall_time_s=1.0), tmp_path)
    assert "run over with the blade on: hedgehog 1 (of 1 on the lawn), toy 2 (of 2 on the lawn), apple 0 (of 5" in text
    assert "hedgehogs and toys: 3 (should be 0)" in text
    assert "run over" not in summary(DemoMetrics.of(LawnReport(**asdict(LAWN), frames=6), seen, wall_time_s=1.0), tmp_path)


# test_season's tiny season (its patrol tables touch only paper/biomow, not run here) on a real lawn with things on it
TINY = SEASON_TINY + """\
[lawn.variety]
preset = "real"
objects_per_m2 = { hedgehog = 2.0, toy = 2.0 }
"""


def test_a_season_on_a_real_lawn_counts_the_passes_per_week_in_its_csv_json_and_summary(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "out"
    assert cli(["--weeks", "2", "--out", str(out), "--config", str(config), "--seed", "3", "--strategies", "mow-all,oracle",
                "--no-progress"]) == 0
    with (out / "season.csv").open() as f:
        rows = list(csv.DictReader(f))
    mow_all = sum(int(r["run_over"]) for r in rows if r["strategy"] == "mow-all")
    assert mow_all >= 1  # blades on everywhere it drives: it runs over what lies there
    assert all(int(r["run_over"]) == 0 for r in rows if r["strategy"] == "oracle")  # it keeps off them, as every strategy must
    doc = json.loads((out / "season.json").read_text())
    assert all(set(r["run_over_by_kind"]) == {"hedgehog", "toy"} for r in doc["rows"])
    printed = capsys.readouterr().out
    assert "run over" in printed and f"{mow_all:>8}  " in printed


def test_an_oracle_that_knows_plants_only_runs_over_the_things(tmp_path):
    """``objects = false``: the oracle before 2026-12-24, blind to what is no plant (so its tall grass beside them is none)."""
    config = tmp_path / "tiny.toml"
    config.write_text(TINY + "[strategies.blind]\ntype = \"oracle\"\nobjects = false\n")
    out = tmp_path / "out"
    assert cli(["--weeks", "1", "--out", str(out), "--config", str(config), "--seed", "3", "--strategies", "oracle,blind",
                "--no-progress"]) == 0
    with (out / "season.csv").open() as f:
        rows = {r["strategy"]: r for r in csv.DictReader(f)}
    assert int(rows["oracle"]["run_over"]) == 0 < int(rows["blind"]["run_over"])
    assert float(rows["oracle"]["mown_share"]) < float(rows["blind"]["mown_share"])


def test_season_lawn_and_camera_flags_set_the_look_and_real_is_the_default_unless_a_file_names_it(tmp_path):
    assert load_season_settings(lawn="real").lawn.variety == VarietySettings.model_validate("real")
    assert load_season_settings(lawn="easy").lawn.variety.easy
    default = load_season_settings()  # the real look, unless asked or a file names it (below)
    assert default.lawn.variety == VarietySettings.model_validate("real") and default.view.optics.preset == "real"
    assert load_season_settings(camera="easy").view.optics.preset == "easy"
    named = tmp_path / "easy.toml"
    named.write_text('[lawn]\nwidth_m = 2.0\nvariety = "easy"\n[view.optics]\npreset = "easy"\n')
    unnamed = tmp_path / "sized.toml"
    unnamed.write_text("[lawn]\nwidth_m = 2.0\n[view]\ndepth_m = 0.2\n")
    easy, sized = load_season_settings(named), load_season_settings(unnamed)
    assert easy.lawn.variety.easy and easy.view.optics.preset == "easy" and easy.lawn.width_m == 2.0
    assert sized.lawn.variety.preset == sized.view.optics.preset == "real" and sized.view.depth_m == 0.2
    assert load_season_settings(named, lawn="real", camera="real").view.optics.preset == "real"
