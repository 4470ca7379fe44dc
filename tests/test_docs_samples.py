"""Sample outputs in the docs have the shape of what the programs print now (issue 35 item 1).

``python bench/docs_samples.py`` writes every ``console sample=NAME`` block from a real run; each
sample's shape (its lines and fields, not its numbers) is compared with the program's output by
the test it names: the demo's with tests/test_demo.py's short run, evaluate's and analyze's with
their tests' runs, the first hour's table here with the table analyze prints.
"""

from __future__ import annotations

import re

import numpy as np

from bench.docs_samples import SAMPLES, _page_code, block_of, names_on_pages, skeleton, table
from services.tools.analyze.report import text_table
from services.tools.analyze.stats import DatasetStats
from tests.docs_commands import node_file
from tests.harness import REPO


def test_every_sample_block_is_one_the_script_writes():
    assert names_on_pages() == {name: s.page for name, s in SAMPLES.items()}


def test_each_sample_names_the_test_that_compares_its_shape():
    for name, sample in SAMPLES.items():
        path = node_file(sample.checked_by)
        assert path is not None, f"{name}: {sample.checked_by} is no test"
        test = sample.checked_by.split("::")[1]
        body = path.read_text().split(f"def {test}(", 1)[1].split("\ndef ", 1)[0]
        assert f'"{name}"' in body, f"{sample.checked_by} does not compare sample {name}"


def test_each_sample_shows_the_command_of_its_page():
    """The command the script runs is the one the page gives: the block's ``$`` line, or the page's own line above it."""
    for name, sample in SAMPLES.items():
        if sample.prompt:
            assert block_of(sample.page, name)[0] == f"$ {sample.command}", name
        else:
            assert sample.command in (REPO / sample.page).read_text(), name
        for where in sample.setup:
            assert _page_code(where).startswith("python - <<'EOF'\n")


def test_the_first_hours_table_has_the_shape_analyze_prints():
    rng = np.random.default_rng(0)
    stats = [DatasetStats(name, 60, float(s), float(d), rng.random(60)) for name, s, d in [("patrol", 6.97, 0.22), ("meadow", 7.66, 0.16)]]
    shown = block_of("docs/first-hour.md", "first-hour-analyze")
    assert skeleton(shown) == skeleton(table(text_table(stats, 10).splitlines()))
    assert re.match(r"patrol\s+60\s", shown[2]) and re.match(r"meadow\s+60\s", shown[3])  # the page's two folders


def test_a_skeleton_keeps_the_words_and_drops_numbers_paths_and_column_widths():
    a = ["$ biomow demo --out out/demo", "biomow demo: plants preserved 99.5 % (99.4 %)", "  wrote out/demo/map.png, 127 places",
         "dataset  frames  σ_D", "-------  ------  ---", "patrol       60  6.970", "meadow       60  7.657"]
    b = ["biomow demo: plants preserved 88.6 % (90.1 %)", "  wrote /tmp/x/map.png, 75 places", "dataset     frames    σ_D",
         "----------  ------  -----", "grass-only      80  3.862"]
    assert skeleton(a) == skeleton(b) == ["biomow demo: plants preserved # % (# %)", "wrote PATH, # places", "dataset frames σ_D",
                                          "-- -- --", "NAME # #"]
    assert skeleton(["decisions: 150 patrol, 149 mow, 151 spare (50.3 % of the mowing frames with spots)"]) != \
        skeleton(["decisions: 150 patrol, 149 mow, 151 spare (50.3 % of the mowing frames hold spare spots)"])
