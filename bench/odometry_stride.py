"""The visual pose registering a tick in two (services/camera/stride.py) against every tick: its error against the truth.

The simulated lawn driven in real time at 0.3 m/s (a fake clock, 10 Hz ticks), the shipped camera's view with the
simulator's ``easy`` and ``real`` optics, several seeds; each drive registered twice, every tick and by the stride's
rule, through the camera's own VisualPose and its wheel-less integrator. Reports each drive's looks, untrusted steps,
and the pose's error at the end and at its worst (position m, heading degrees), and the drift figure the pose claims.

    python bench/odometry_stride.py --seeds 0,1,2,3 --seconds 60
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.camera.settings import CameraSettings  # noqa: E402
from services.camera.sources import SyntheticSettings  # noqa: E402
from services.camera.sources.sim import LawnDrive  # noqa: E402
from services.camera.stride import Stride, StrideSettings  # noqa: E402
from services.camera.visual import VisualPose  # noqa: E402
from shared.lawn.optics import OpticsSettings  # noqa: E402

TICK_S = 0.1


def drive(seed: int, optics: str, seconds: float, stride_on: bool, speed_mps: float) -> dict[str, float]:
    """One drive, registered every tick or by the stride: its looks and the pose's errors against the truth."""
    source = SyntheticSettings(seed=seed, speed_mps=speed_mps, optics=OpticsSettings(preset=optics, seed=seed))
    clock = [0.0]
    lawn = LawnDrive(source.sim(), 0.03, "real-time", clock=lambda: clock[0])
    visual = VisualPose(lawn.camera_model(), CameraSettings().visual, "mower")
    stride = Stride(StrideSettings(on=stride_on), TICK_S)
    start = lawn.robot.pose
    looks = untrusted = 0
    worst_m = worst_deg = 0.0
    pose = None
    for i in range(round(seconds / TICK_S)):
        clock[0] = i * TICK_S
        lawn.advance()
        if stride.skip(clock[0], visual.depth_m):
            continue
        pose, why = visual.frame(lawn.look(), i * 100_000_000 + 1, i * 100_000_000 + 1)
        step = visual.last
        stride.step(None if step is None else (step.forward_m, step.right_m, step.turn_rad), 0.0 if step is None else step.quality,
                    clock[0])
        looks += 1
        untrusted += bool(why)
        truth = lawn.robot.pose
        # the visual pose starts at the lawn frame's origin, the truth at the drive's start: compare in the start's frame
        dx, dy = truth.x - start.x, truth.y - start.y
        c, s = math.cos(start.heading), math.sin(start.heading)
        tx, ty = c * dx + s * dy, -s * dx + c * dy
        err = math.hypot(pose.x - tx, pose.y - ty)
        herr = abs((pose.heading - (truth.heading - start.heading) + math.pi) % (2 * math.pi) - math.pi)
        worst_m, worst_deg = max(worst_m, err), max(worst_deg, math.degrees(herr))
    assert pose is not None
    return {"looks": looks, "untrusted": untrusted, "end_m": err, "worst_m": worst_m, "worst_deg": worst_deg,
            "claimed_sd_m": pose.drift_sd_m or 0.0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="0,1,2,3", help="lawn and drive seeds, comma-separated")
    parser.add_argument("--seconds", type=float, default=60.0, help="each drive's length (s)")
    parser.add_argument("--optics", default="easy,real", help="the simulator's optics presets, comma-separated")
    parser.add_argument("--speed", type=float, default=0.3, help="m/s")
    args = parser.parse_args(argv)
    print(f"| optics | seed | registered | looks | untrusted | end error (cm) | worst error (cm) | worst heading (°) |")
    print("|---|---|---|---|---|---|---|---|")
    for optics in args.optics.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            for on in (False, True):
                r = drive(seed, optics, args.seconds, on, args.speed)
                print(f"| {optics} | {seed} | {'stride' if on else 'every tick'} | {r['looks']} | {r['untrusted']} | "
                      f"{100 * r['end_m']:.1f} | {100 * r['worst_m']:.1f} | {r['worst_deg']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
