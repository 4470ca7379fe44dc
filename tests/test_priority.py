"""The shipped units and supervisord give the blade path its scheduling priority, the same in both (issue #16)."""

from __future__ import annotations

import configparser
import re

import pytest

from shared.launcher import START_ORDER
from tests.harness import REPO

DEPLOY = REPO / "deploy"
BLADE_PATH = ("router", "camera", "embedder", "density")


def unit_nice(service: str) -> int:
    text = (DEPLOY / "systemd" / f"biomow-{service}.service").read_text()
    found = re.findall(r"^Nice=(-?\d+)\s*$", text, re.MULTILINE)
    assert len(found) == 1, f"biomow-{service}.service sets Nice= {len(found)} times"
    return int(found[0])


def supervisord_nice(service: str) -> int:
    conf = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    conf.read(DEPLOY / "supervisord.conf")
    command = conf.get(f"program:{service}", "command")
    found = re.match(r"nice -n (-?\d+) ", command)
    assert found, f"program:{service} does not start under nice: {command}"
    return int(found.group(1))


@pytest.mark.parametrize("service", START_ORDER)
def test_supervisord_starts_each_service_at_its_units_niceness(service):
    assert supervisord_nice(service) == unit_nice(service)


def test_the_actuator_comes_first_the_blade_path_before_the_robots_own_programs_and_the_recorder_last():
    nice = {s: unit_nice(s) for s in START_ORDER}
    assert nice["actuator"] < min(nice[s] for s in BLADE_PATH)
    assert max(nice[s] for s in BLADE_PATH) < 0  # navigation and the rest of the board run at 0
    assert nice["recorder"] > 0
