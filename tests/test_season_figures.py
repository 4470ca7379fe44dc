"""season.png and season-map-<strategy>.png say what they show: whole weeks, per cent, named goals, axes, a key."""

from __future__ import annotations

import pytest

from services.tools.season.outputs import montage_figure, season_figure
from services.tools.season.runner import run_season
from services.tools.season.settings import load_season_settings
from tests.test_season import TINY


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    root = tmp_path_factory.mktemp("season")
    (root / "tiny.toml").write_text(TINY)
    settings = load_season_settings(root / "tiny.toml", weeks=3, seed=3, compare=["mow-all", "rewilding-zone", "oracle"])
    return run_season(settings, root / "out")


def _panel(fig, title):
    return next(ax for ax in fig.axes if ax.get_title() == title)


def test_weeks_are_whole_and_shares_are_per_cent(result):
    fig = season_figure(result)
    fig.canvas.draw()
    for ax in fig.axes:
        if ax.get_visible():
            assert all(float(t).is_integer() for t in ax.get_xticks()), ax.get_title()
    mown = _panel(fig, "mown this week")
    assert mown.get_ylabel() == "% of the lawn"
    assert all(20 <= y <= 100 for line in mown.get_lines()[:2] for y in line.get_ydata())  # per cent, not 0–1
    richness = _panel(fig, "richness (kinds alive)")
    assert all(float(t).is_integer() for t in richness.get_yticks())


def test_the_goal_lines_are_named_and_the_oracle_is_the_reference(result):
    """The old fixed lines (≥ 70 % mown, ≤ 5 % jungle every week) are gone: the oracle misses them itself."""
    fig = season_figure(result)
    texts = {t.get_text() for ax in fig.axes for t in ax.texts}
    assert "goal: ≥ 95 % over the season" in texts
    assert not any("every week" in t for t in texts)
    for title in ("mown this week", "jungle (uncut ≥ 6 weeks)"):
        lines = _panel(fig, title).get_lines()
        reference = [line for line in lines if line.get_label() == "oracle (reference)"]
        assert len(reference) == 1 and reference[0].get_linestyle() == "--" and reference[0].get_color() == "black"
        assert not any(line.get_linestyle() == "--" and line.get_label().startswith("_") for line in lines)  # no axhline


def test_a_panel_without_data_says_why(result):
    sigma = _panel(season_figure(result), "σ_D of the density's bank")
    assert [t.get_text() for t in sigma.texts] == ["no camera strategy in this run:\nσ_D is the density bank's"]


def test_the_weekly_maps_have_axes_in_metres_and_a_key(result):
    fig = montage_figure(result, "rewilding-zone")
    shown = [ax for ax in fig.axes if ax.axison]
    assert len(shown) == 3 and shown[0].get_ylabel() == "y (m)" and shown[-1].get_xlabel() == "x (m)"
    assert shown[0].get_xlim() == (0.0, 1.5)
    assert "never mown:" in fig._suptitle.get_text()
    assert any("light green: grass cut this session" in t.get_text() for t in fig.texts)
