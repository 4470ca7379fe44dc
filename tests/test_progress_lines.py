"""What a run's first line and its bad-strategy refusal say (issue 35.6): the counts they name are the run's."""

from __future__ import annotations

import pytest

from services.tools.demo.options import DemoOptions
from services.tools.demo.run import bar_title as demo_title
from services.tools.season.__main__ import bar_title as season_title
from services.tools.season.settings import load_season_settings
from shared.config import ConfigError
from shared.entrypoint import progress_bar


def first_line(capsys, total: int, title: str, unit: str) -> str:
    """The line a progress bar prints when stderr is no terminal (a log, CI, a pipe)."""
    with progress_bar(total, title, unit):
        pass
    return capsys.readouterr().err.strip()


def test_the_demos_first_line_names_the_patrol_and_the_mowing(capsys):
    """It said 'patrol: 450 frames' for a patrol of 150 and 300 mowing frames."""
    options = DemoOptions(patrol=150, mow=300)
    assert first_line(capsys, options.frames, demo_title(options), "frame") == "150 patrol + 300 mowing: 450 frames ..."


def test_the_seasons_first_line_counts_sessions_of_strategies_and_weeks(capsys):
    """It said 'season, strategies × weeks: 6 weeks' for two strategies over three weeks."""
    settings = load_season_settings(weeks=3, compare=["mow-all", "oracle"])
    line = first_line(capsys, len(settings.compare) * settings.weeks, season_title(settings), "session")
    assert line == "season: 2 strategies × 3 weeks: 6 sessions ..."


def test_an_unknown_strategy_is_named_with_the_field_and_the_known_ones():
    with pytest.raises(ConfigError) as info:
        load_season_settings(compare=["mow-all", "foo"])
    message = str(info.value)
    assert "<root>" not in message and "Value error" not in message
    line = next(line for line in message.splitlines() if "foo" in line)
    assert line.startswith("  compare: unknown strategy 'foo' (--strategies, or compare in the settings file); known: ")
    assert "mow-all" in line and "oracle" in line and "rewilding-zone" in line
