"""bench/season_seeds.py: seasons of several seeds, a seed's strategies gathered from several runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def season(folder: Path, seed: int, strategies: list[str], weeks: int = 2) -> Path:
    """A season.json of two weeks per strategy, the fields the tabulator reads."""
    rows = [{"strategy": name, "week": week, "mown_share": 0.1 * week + 0.01 * i, "flowers_kept": 0.9, "tall_grass_share": 0.05,
             "tall_grass_near_flower_share": 0.01, "tall_grass_near_object_share": 0.02,
             "flowers_by_kind": {"daisy": [10, 9]}, "run_over_by_kind": {"toy": 0}}
            for i, name in enumerate(strategies) for week in (1, 2)]
    folder.mkdir(parents=True)
    (folder / "season.json").write_text(json.dumps({"settings": {"seed": seed, "weeks": weeks, "jobs": len(strategies)}, "rows": rows}))
    return folder


def tabulate(*folders: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "bench" / "season_seeds.py"), *map(str, folders),
                           "--names", "biomow,oracle"], capture_output=True, text=True, cwd=ROOT)


def test_a_seeds_strategies_from_two_runs_are_one_seed(tmp_path):
    done = tabulate(season(tmp_path / "a", 0, ["biomow"]), season(tmp_path / "b", 0, ["oracle"]), season(tmp_path / "c", 1, ["biomow", "oracle"]))
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| biomow") or line.startswith("| oracle")]
    assert [r.split("|")[1:3] for r in rows] == [[" biomow ", " 0 "], [" biomow ", " 1 "], [" oracle ", " 0 "], [" oracle ", " 1 "]]
    assert "| oracle | 0 | 20.0–20.0 % |" in done.stdout and "| oracle | 1 | 21.0–21.0 % |" in done.stdout  # each from its own run


def test_a_strategy_given_twice_for_one_seed_is_refused(tmp_path):
    done = tabulate(season(tmp_path / "a", 0, ["biomow"]), season(tmp_path / "b", 0, ["biomow", "oracle"]))
    assert done.returncode != 0
    assert "biomow of seed 0 in two folders" in done.stderr


def test_a_strategy_twice_but_not_asked_for_is_left_out(tmp_path):
    done = tabulate(season(tmp_path / "a", 0, ["biomow", "g0"]), season(tmp_path / "b", 0, ["oracle", "g0"]))
    assert done.returncode == 0, done.stderr
    assert "g0" not in done.stdout


def test_a_folder_may_give_only_some_of_its_strategies(tmp_path):
    old = season(tmp_path / "a", 0, ["biomow", "oracle"])  # an older oracle beside biomow
    done = tabulate(Path(f"{old}:biomow"), season(tmp_path / "b", 0, ["oracle"]))
    assert done.returncode == 0, done.stderr
    assert "| oracle | 0 | 20.0–20.0 % |" in done.stdout  # the second folder's, not the first's (21.0)


def test_runs_of_one_seed_with_other_settings_are_refused_and_so_is_a_strategy_a_folder_lacks(tmp_path):
    done = tabulate(season(tmp_path / "a", 0, ["biomow"]), season(tmp_path / "b", 0, ["oracle"], weeks=3))
    assert done.returncode != 0 and "weeks differ" in done.stderr
    done = tabulate(Path(f"{season(tmp_path / 'c', 1, ['biomow'])}:biomow,orcale"))
    assert done.returncode != 0 and "holds no strategy orcale" in done.stderr


def test_a_folder_may_name_its_strategy_as_another_run_does(tmp_path):
    """One run called the shipped strategy g0 and the old one biomow; another called them biomow and before."""
    first = season(tmp_path / "a", 0, ["biomow", "g0"])
    done = tabulate(Path(f"{first}:biomow=before,g0=biomow"), season(tmp_path / "b", 1, ["oracle"]))
    assert done.returncode == 0, done.stderr
    assert "| biomow | 0 | 21.0–21.0 % |" in done.stdout  # g0's rows (the second strategy: 0.21 mown), as biomow
