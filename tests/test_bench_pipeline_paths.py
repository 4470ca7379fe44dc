"""bench/pipeline.py's decision paths: each path's overrides come last, so they win over the bench's own."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.pipeline import PATHS, service_args  # noqa: E402

from services.camera.settings import CameraSettings  # noqa: E402
from shared.config import load_settings, set_overrides  # noqa: E402


def _args() -> argparse.Namespace:
    return argparse.Namespace(fps=10.0, patrol=30, frame=None)


def _sets(argv: list[str]) -> dict[str, str]:
    pairs = [argv[i + 1] for i, arg in enumerate(argv) if arg == "--set"]
    return dict(pair.split("=", 1) for pair in pairs)  # a later --set of a key replaces an earlier one, as the services read them


def test_the_5hz_path_runs_the_camera_at_5_hz_over_the_benchs_own_rate(tmp_path):
    argv = service_args("camera", tmp_path, _args(), None, drive=("travel", 0.3), path="5hz")
    assert _sets(argv)["fps"] == "5"
    assert service_args("actuator", tmp_path, _args(), None, drive=("travel", 0.3), path="5hz")[-2:] == ["--set", "spots.planner.step_m=0.08"]
    assert _sets(service_args("camera", tmp_path, _args(), None, drive=("travel", 0.3)))["fps"] == "10.0"
    assert set(PATHS) >= {"shipped", "ground", "noground", "frame", "5hz"}


def test_a_later_set_wins_in_the_services_settings(tmp_path):
    """What the ordering relies on: --set pairs are applied in order."""
    argv = service_args("camera", tmp_path, _args(), None, drive=("travel", 0.3), path="5hz")
    sets = [argv[i + 1] for i, arg in enumerate(argv) if arg == "--set"]
    settings = load_settings(CameraSettings, ROOT / "configs" / "camera.toml", overrides=set_overrides(sets))
    assert settings.fps == 5
