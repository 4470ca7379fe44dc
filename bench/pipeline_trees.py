"""What a checked-out tree's code and configs/ set, for bench/pipeline.py's overrides of a faster drive."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path


def fitted_max(tree: Path) -> float:
    """The shipped planner's top speed: a faster drive runs with its margins at 4/3 of its speed."""
    return tomllib.loads((tree / "configs" / "actuator.toml").read_text()).get("spots", {}).get("planner", {}).get("speed_max_mps", math.inf)


def old_odometry_limit(tree: Path) -> bool:
    """Whether ``tree``'s visual odometry refuses steps above 0.6 m/s (before 2026-12-24: a 0.6 m/s drive then lost a third)."""
    code = tree / "shared" / "visual_odometry.py"
    return (tree / "services" / "camera" / "visual.py").exists() and "max_speed_mps: float = Field(default=0.6" in code.read_text()
