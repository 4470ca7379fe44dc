"""``biomow season``'s strategies that switch within a step: the ground-truth oracle and the camera with spare spots."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from services.tools.season.__main__ import cli
from services.tools.season.session import week_robot
from services.tools.season.settings import OracleStrategy, SeasonSettings
from services.tools.season.spots import drive_oracle
from shared.lawn import CellState, Lawn, LawnSettings, ViewSettings

# A 1.5 × 1 m lawn, 80 frames a week, patrols of 20 frames (patch memory from 10 views): seconds per strategy.
TINY = """\
frames = 80
thumb_px = 64
[lawn]
width_m = 1.5
height_m = 1.0
resolution = 200
[strategies.biomow.core.patrol]
switch_after_n = 20
[strategies.biomow-nopose.core.patrol]
switch_after_n = 20
[lawn.variety]
preset = "easy"
[view.optics]
preset = "easy"
"""


def _settings(**update) -> SeasonSettings:
    return SeasonSettings(frames=400, lawn=LawnSettings(width_m=1.5, height_m=1.0, resolution=200, seed=4), view=ViewSettings(),
                          **update)  # the easy look: fast, and its seeds' cases chosen on it


def test_the_oracle_never_cuts_a_flowering_plant_and_mows_the_rest_it_drives_over():
    season = _settings()
    for width in (None, 0.1):
        lawn = Lawn.generate(season.lawn)
        plant = lawn.kind > 0
        assert plant.any()
        drive_oracle(lawn, week_robot(season, 1, lawn), season, OracleStrategy(blade_width_m=width))
        assert not (lawn.state[plant] == CellState.LOST).any()
        assert (lawn.state[~plant] == CellState.MOWN).mean() > 0.2


def test_a_tiny_season_with_spots_and_the_oracle_writes_their_rows(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "out"
    names = ["oracle", "biomow", "biomow-nopose"]
    assert cli(["--weeks", "2", "--out", str(out), "--config", str(config), "--seed", "3", "--no-progress",
                "--strategies", ",".join(names)]) == 0
    with (out / "season.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["strategy"], r["week"]) for r in rows] == [(n, str(w)) for n in names for w in (1, 2)]
    for r in rows:
        assert 0 <= float(r["tall_grass_share"]) <= float(r["jungle_share"]) + 1e-9
        assert (r["sigma_d"] != "") == (r["strategy"] != "oracle")
        spots = r["strategy"] != "oracle"  # the rarity map's share of the ground spared each week; grass-deviation aims at none
        assert (r["ground_spared_share"] != "") == spots and r["ground_aim_share"] == ""
        assert not spots or 0 <= float(r["ground_spared_share"]) <= 1
    for name in names[1:]:  # the rarity map's memory is kept between weeks beside the bank
        assert any((out / "state" / name / "patches").iterdir()), name


@pytest.mark.parametrize("check", ['flower = "ratio"\nflower_ratio = 0', 'flower = "patrol-tail"'], ids=["no-flower-kept", "patrol-tail"])
def test_the_spots_overgrowth_rule_cuts_ground_spared_since_last_week_and_keeps_its_ledger(tmp_path, check):
    import json

    config = tmp_path / "tiny.toml"
    config.write_text(TINY + f"[strategies.biomow.overgrowth]\nmax_spared_days = 3\n{check}\n")
    out = tmp_path / "out"
    assert cli(["--weeks", "2", "--out", str(out), "--config", str(config), "--seed", "1", "--no-progress",
                "--strategies", "biomow"]) == 0  # seed 1: this tiny lawn's map spares some ground in week 1
    ledger = json.loads((out / "state" / "biomow" / "ground-overgrowth.json").read_text())
    judged = ledger["judged"]  # every due spot, by the check's word and the lawn's truth
    assert judged["flower_cut"] + judged["other_cut"] == ledger["dropped"]
    if "ratio" in check:
        assert ledger["dropped"] > 0  # week 2 cut ground spared since week 1, 7 days > 3
        assert judged["flower_kept"] == judged["other_kept"] == 0  # nothing is a flower at ratio 0
    else:
        assert sum(judged.values()) > 0


def _tiny_season(tmp_path, weeks: int, strategies: str, extra: str = "") -> tuple[Path, list[dict[str, str]]]:
    """A tiny season (seed 3) of ``strategies`` with ``extra`` TOML after TINY: its output folder and season.csv's rows."""
    config = tmp_path / "tiny.toml"
    config.write_text(TINY + extra)
    out = tmp_path / "out"
    assert cli(["--weeks", str(weeks), "--out", str(out), "--config", str(config), "--seed", "3", "--no-progress",
                "--strategies", strategies]) == 0
    with (out / "season.csv").open() as f:
        return out, list(csv.DictReader(f))


def test_a_tiny_season_with_the_visual_pose_only_logs_how_far_it_drifted(tmp_path):
    """biomow-spots-visual (issue 32 item 5): spots placed with the camera's own visual pose, integrated from each session's start."""
    out, rows = _tiny_season(tmp_path, 2, "biomow-spots-visual", "[strategies.biomow-spots-visual.core.patrol]\nswitch_after_n = 20\n")
    assert [(r["strategy"], r["week"]) for r in rows] == [("biomow-spots-visual", str(w)) for w in (1, 2)]
    drift = json.loads((out / "state" / "biomow-spots-visual" / "visual-drift.json").read_text())
    assert len(drift) == 2 and all(d["frames"] == 80 and d["ticks"] == 79 * 5 + 1 and d["way_m"] > 5 for d in drift)
    assert all(0 <= d["end_m"] <= d["max_m"] < 1.0 and d["untrusted_frames"] < d["frames"] for d in drift)
    # A spot's way: placed within a few mm as a rule; the 2 cm at p95 is a season's benchmark (docs/season.md), not a
    # bound on 80 frames of a 1.5 m lawn, whose few frames after an untrusted stretch reach 3 cm (seed 3 with the ground rule,
    # seed 5's week 2 without it).
    assert all(0 < d["spot_p50_m"] < 0.005 and d["spot_p50_m"] <= d["spot_p95_m"] < 0.05 for d in drift)


def test_the_ground_rule_in_a_season_holds_the_blade_on_ground_no_view_has_shown(tmp_path):
    """biomow ships the actuator's ground rule: the disc runs only on ground placed views covered, so after each turn on
    the spot (the view starts ahead of the disc) it waits for the views to reach it: less blade than without the rule."""
    extra = '[strategies.unguarded]\ntype = "spots"\nground = false\ncore = { patches = {}, overgrowth = { max_unmown_days = false }, ' \
            'patrol = { switch_after_n = 20 } }\n'
    _, found = _tiny_season(tmp_path, 1, "biomow,unguarded", extra)
    rows = {r["strategy"]: r for r in found}
    plain, ground = float(rows["unguarded"]["blade_on_share"]), float(rows["biomow"]["blade_on_share"])
    assert 0 < ground < plain, (ground, plain)
    assert float(rows["biomow"]["mown_share"]) <= float(rows["unguarded"]["mown_share"])


def test_biomow_in_the_season_is_what_the_shipped_configs_run():
    """The season's biomow is configs/: the actuator's ground rule on, the density's place overgrowth off under the map."""
    from services.actuator.settings import ActuatorSettings
    from services.density.settings import DensityServiceSettings
    from services.tools.season.settings import BUILT_IN, RENAMED
    from shared.config import read_file

    root = Path(__file__).resolve().parent.parent
    actuator = ActuatorSettings.model_validate(read_file(root / "configs" / "actuator.toml"))
    density = DensityServiceSettings.model_validate(read_file(root / "configs" / "density.toml"))
    biomow = BUILT_IN["biomow"]
    assert actuator.spots is not None and biomow.ground == actuator.spots.ground
    assert density.patches is not None and density.overgrowth.max_unmown_days is None
    assert biomow.core.overgrowth.max_unmown_days is None and biomow.core.patches is not None
    assert RENAMED["biomow-ground"] == "biomow"
