"""Frames per metre with and without the ground rule (issue 34): the camera's own travel rule, the blade on.

The camera polls at ``fps`` (10) and asks :class:`shared.capture.TravelRule` at every poll, as
``services/camera/pacing.py`` does; the robot drives straight at a mean speed, its speed wandering
±20 % (a mower on real ground, the synthetic robot's bounce), the polls ±10 ms late, the pose
fresh at every poll (a localiser faster than the camera), the blade on throughout. Without the
ground rule the floor is ``floor_hz`` (4 Hz), with it ``ground_floor_hz`` (1.5 Hz); the shipped
camera settings give the step (0.09 m). Seeded, no processes: a count of what the rule asks for,
not a measure of CPU (bench/pipeline.py measures that, and its blade is not always on).

Run: ``python bench/ground_floor.py [--speeds 0.15,0.25,0.3,0.6] [--seconds 60]``.
"""

from __future__ import annotations

import argparse
import random
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.camera.settings import CameraSettings  # noqa: E402
from shared.capture import TravelRule  # noqa: E402
from shared.config import load_settings  # noqa: E402


def count(speed: float, floor_hz: float, camera: CameraSettings, seconds: float, seed: int) -> tuple[int, int, float]:
    """(frames, of them floor frames, metres) of a ``seconds`` drive at mean ``speed`` m/s with the blade on."""
    rng = random.Random(seed)
    rule = TravelRule(step_m=camera.step_m(), floor_s=1 / floor_hz)
    x, t, frames, floors = 0.0, 0.0, 0, 0
    poll = 1 / camera.fps
    while t < seconds:
        dt = poll + rng.uniform(-0.01, 0.01)
        t += dt
        x += speed * (1 + rng.uniform(-0.2, 0.2)) * dt
        reason = rule.due((x, 0.0, 0.0), t, True)
        if reason is not None:
            rule.took(reason, (x, 0.0, 0.0), t)
            frames += 1
            floors += reason == "floor"
    return frames, floors, x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--speeds", default="0.15,0.25,0.3,0.6", help="mean speeds, m/s, comma-separated")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each drive, s")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    camera = load_settings(CameraSettings, ROOT / "configs" / "camera.toml", environ={})
    print(f"configs/camera.toml: step {camera.step_m():.3f} m, polls at {camera.fps:g} fps, floor {camera.floor_hz:g} Hz, "
          f"ground floor {camera.ground_floor_hz:g} Hz; {args.seconds:g} s drives, seed {args.seed}, blade on\n")
    print("| m/s | floor | frames (by floor) | metres | frames per metre | floor frames per metre |")
    print("|---|---|---|---|---|---|")
    for speed in (float(s) for s in args.speeds.split(",")):
        for name, hz in ((f"{camera.floor_hz:g} Hz (today)", camera.floor_hz), (f"{camera.ground_floor_hz:g} Hz (ground rule)", camera.ground_floor_hz)):
            frames, floors, metres = count(speed, hz, camera, args.seconds, args.seed)
            print(f"| {speed:g} | {name} | {frames} ({floors}) | {metres:.2f} | {frames / metres:.1f} | {floors / metres:.1f} |")


if __name__ == "__main__":
    main()
