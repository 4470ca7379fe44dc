"""Visual odometry's accuracy against the simulator's true pose, its failures, and its cost (issue 32 items 3 and 4).

A random-bounce robot drives a simulated lawn at 0.3 m/s, turning 0.7 m from its edge so that
the camera sees lawn only, not what the simulator draws beyond it (the lawn mirrored, or flat
paving: neither is a real border); the camera takes a frame each 0.1 s
(10 fps: 3 cm of travel) and :class:`shared.visual_odometry.VisualOdometry` turns each into a
step. The steps are integrated from the true start; a step of quality 0 is replaced by the last
trusted one (constant velocity), as a pose built on the odometry alone would. Reported:

* drift over straight runs: every 1 m window of travel without a turn (one every 0.25 m), the
  error of the window's relative pose — position error as a share of the distance, heading error
  per metre — mean and p95; the same over the 1 m windows that hold a turn, and each turn's
  heading error;
* what the blade needs: a spot seen 0.4 m ahead, placed in the lawn with the odometry's pose at
  that frame, against where the odometry's pose says the blade is when the disc (0.2 m) reaches
  it — the error of that relative position, p50 / p95 / max, cm;
* failures on a straight run (bench/odometry_scenes.py): each spoilt frame's steps in and out,
  and dropped frames — quality and error;
* cost: CPU ms per frame of ``step`` (time.process_time, cv2.setNumThreads(1)) beside a baseline
  in the same run: the JPEG encode + decode of the same frame (the camera's own per-frame work).

Run: ``python bench/odometry.py [--frames 600] [--seeds 0] [--cameras top,tilted,sim-real] [--looks clean,hard]
[--variety easy,real] [--methods phase-lk] [--failures] [--json PATH]`` (10-20 s per run of
600 frames on one core); ``--tables PATH`` prints a ``--json`` file as markdown; ``--cost N`` times the methods alone on N
pre-rendered frames per camera. Written up in docs/odometry.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.odometry_scenes import SPOILERS, Camera, Looks, camera  # noqa: E402
from shared.ground import to_lawn  # noqa: E402
from shared.lawn import Lawn, LawnSettings, Pose, Robot, RobotSettings  # noqa: E402
from shared.visual_odometry import VisualOdometry, VisualOdometrySettings, VisualStep, advance  # noqa: E402

FPS = 10.0
EDGE_M = 0.7  # the robot turns this far from the lawn's edge, so its view stays on the lawn (what lies beyond is no ground)
WINDOW_M = 1.0
SPOT_AHEAD_M = 0.4
DISC_RADIUS_M = 0.1


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Run:
    """One drive: per frame the true pose, the odometry's, the step (None first) and the CPU of ``step`` and of the baseline."""

    truth: list[Pose]
    estimate: list[tuple[float, float, float]]
    steps: list[VisualStep | None]
    cpu_ms: list[float]
    baseline_ms: list[float]


def drive(lawn: Lawn, seed: int, cam: Camera, looks: Looks, settings: VisualOdometrySettings, frames: int) -> Run:
    """``frames`` frames of a random-bounce drive, the odometry integrated from the true start."""
    robot = Robot(RobotSettings(seed=seed, margin_m=EDGE_M), lawn.width_m, lawn.height_m)
    vo = VisualOdometry(cam.model, settings)
    truth, estimate, steps, cpu, base = [], [], [], [], []
    last_good: VisualStep | None = None
    pose = robot.pose
    for k in range(frames):
        if k:
            before = robot.odometer_m
            robot.step(1 / FPS)
            travel = robot.odometer_m - before
        else:
            travel = 0.0
        image = looks.apply(cam.look(lawn, robot.pose, k / FPS, robot.speed_mps if travel > 0 else 0.0), travel, 1 / FPS)
        t0 = time.process_time()
        step = vo.step(image, int(k * 1e9 / FPS) + 1)
        t1 = time.process_time()
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        t2 = time.process_time()
        cpu.append((t1 - t0) * 1e3)
        base.append((t2 - t1) * 1e3)
        if k == 0:
            pose = tuple(robot.pose)
        elif step is not None:
            used = step if step.quality > 0 else last_good
            if step.quality > 0:
                last_good = step
            if used is not None:
                pose = advance(pose, used)
        truth.append(robot.pose)
        estimate.append(pose)
        steps.append(step)
    return Run(truth, estimate, steps, cpu, base)


def _relative(a: tuple[float, float, float], b: tuple[float, float, float]) -> np.ndarray:
    """b in a's frame (forward, right, turn), y-down lawn."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([dx * c + dy * s, -dx * s + dy * c, _wrap(b[2] - a[2])])


def drift(run: Run) -> dict:
    """Relative pose error over 1 m windows: straight, with a turn, and with an untrusted step (a gap, filled at constant
    velocity); each turn's heading error (turns with a gap left out); the whole run's."""
    truth = run.truth
    odo = np.concatenate([[0.0], np.cumsum([math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(truth[:-1], truth[1:])])])
    turning = np.array([False] + [abs(_wrap(b.heading - a.heading)) > 1e-9 for a, b in zip(truth[:-1], truth[1:])])
    untrusted = np.array([s is not None and s.quality == 0 for s in run.steps])
    out: dict[str, list[tuple[float, float]]] = {"straight": [], "turn": [], "gap": []}
    next_start = 0.0
    for k in range(len(truth)):
        if odo[k] < next_start:
            continue
        ends = np.nonzero(odo >= odo[k] + WINDOW_M)[0]
        if not len(ends):
            break
        j = int(ends[0])
        next_start = odo[k] + 0.25
        err = _relative(run.estimate[k], run.estimate[j]) - _relative(tuple(truth[k]), tuple(truth[j]))
        dist = odo[j] - odo[k]
        kind = "gap" if untrusted[k + 1:j + 1].any() else "turn" if turning[k + 1:j + 1].any() else "straight"
        out[kind].append((100 * math.hypot(err[0], err[1]) / dist, math.degrees(abs(_wrap(err[2]))) / dist))
    turns = []
    k = 1
    while k < len(truth):
        if turning[k]:
            j = k
            while j < len(truth) and turning[j]:
                j += 1
            e = _relative(run.estimate[k - 1], run.estimate[j - 1]) - _relative(tuple(truth[k - 1]), tuple(truth[j - 1]))
            if not untrusted[k:j].any():
                turns.append(math.degrees(abs(_wrap(e[2]))))
            k = j
        k += 1
    end = _relative(tuple(truth[0]), tuple(truth[-1])) - _relative(run.estimate[0], run.estimate[-1])
    summary = {}
    for kind, rows in out.items():
        a = np.array(rows) if rows else np.zeros((0, 2))
        summary[kind] = {"windows": len(rows), "pos_pct_mean": _stat(a[:, 0], np.mean), "pos_pct_p95": _stat(a[:, 0], _p95),
                         "deg_per_m_mean": _stat(a[:, 1], np.mean), "deg_per_m_p95": _stat(a[:, 1], _p95)}
    summary["turns"] = {"count": len(turns), "deg_mean": _stat(np.array(turns), np.mean), "deg_p95": _stat(np.array(turns), _p95)}
    summary["run"] = {"metres": float(odo[-1]), "end_error_m": float(math.hypot(end[0], end[1])),
                      "end_heading_deg": float(math.degrees(abs(_wrap(end[2]))))}
    return summary


def _p95(a: np.ndarray) -> float:
    return float(np.percentile(a, 95))


def _stat(a: np.ndarray, f) -> float | None:
    return float(f(a)) if len(a) else None


def spots(run: Run) -> dict:
    """A spot 0.4 m ahead at each frame, where the odometry puts it relative to the blade when the disc reaches it (cm)."""
    truth = run.truth
    xy = np.array([(p.x, p.y) for p in truth])
    errors = []
    horizon = int(2 * SPOT_AHEAD_M / (0.3 / FPS)) + 1
    for k in range(len(truth) - 1):
        spot = to_lawn(np.array([SPOT_AHEAD_M, 0.0]), tuple(truth[k]))
        d = np.linalg.norm(xy[k + 1:k + 1 + horizon] - spot, axis=1)
        if not len(d) or d.min() > DISC_RADIUS_M:
            continue  # the robot turned away: the disc never reached it
        j = k + 1 + int(np.argmin(d))
        seen = to_lawn(np.array([SPOT_AHEAD_M, 0.0]), run.estimate[k])
        ej, tj = run.estimate[j], truth[j]
        est = _relative(ej, (float(seen[0]), float(seen[1]), ej[2]))[:2]
        true = _relative(tuple(tj), (float(spot[0]), float(spot[1]), tj.heading))[:2]
        errors.append(100 * float(np.linalg.norm(est - true)))
    e = np.array(errors)
    return {"spots": len(e), "cm_p50": _stat(e, np.median), "cm_p95": _stat(e, _p95), "cm_max": _stat(e, np.max)}


def quality(run: Run) -> dict:
    """Steps untrusted and why; of the trusted, the step error (mm) p99 / max and how many are off by more than 3 mm."""
    reasons: dict[str, int] = {}
    errors, qualities = [], []
    for k, s in enumerate(run.steps):
        if s is None:
            continue
        qualities.append(s.quality)
        if s.quality == 0:
            reasons[s.reason] = reasons.get(s.reason, 0) + 1
            continue
        true = _relative(tuple(run.truth[k - 1]), tuple(run.truth[k]))
        errors.append(1e3 * math.hypot(s.forward_m - true[0], s.right_m - true[1]))
    e = np.array(errors)
    return {"steps": len(qualities), "untrusted": sum(reasons.values()), "reasons": reasons,
            "quality_p05": float(np.percentile(qualities, 5)) if qualities else None,
            "step_mm_p99": _stat(e, lambda a: np.percentile(a, 99)), "step_mm_max": _stat(e, np.max),
            "steps_off_3mm": int((e > 3).sum())}


def failures(lawn: Lawn, cam: Camera, looks: Looks, settings: VisualOdometrySettings) -> list[dict]:
    """Each spoiler on the sixth frame of a straight run at 3 cm a frame, and 1, 2, 4 frames dropped there."""
    rng = np.random.default_rng(7)
    start = Pose(lawn.width_m * 0.3, lawn.height_m * 0.5, 0.05)

    def pose_at(k: int) -> Pose:
        d = 0.03 * k
        return Pose(start.x + d * math.cos(start.heading), start.y + d * math.sin(start.heading), start.heading)

    rows = []
    cases = [(name, spoil, 0) for name, spoil in SPOILERS.items()] + [(f"{n} dropped", None, n) for n in (1, 2, 4)]
    for name, spoil, dropped in cases:
        cam = camera(cam.name)  # the simulator's camera afresh: its light and exposure start again
        vo = VisualOdometry(cam.model, settings)
        out = []
        k = 0
        for frame in range(10):
            image = looks.apply(cam.look(lawn, pose_at(k), k / FPS, 0.3), 0.03, 1 / FPS)
            if spoil is not None and frame == 5:
                image = spoil(image, rng)
            step = vo.step(image, int(k * 1e9 / FPS) + 1)
            if step is not None and frame in (5, 6):
                true_forward = 0.03 * (dropped + 1 if (dropped and frame == 5) else 1)
                err = 1e3 * math.hypot(step.forward_m - true_forward, step.right_m) if step.quality > 0 else None
                out.append({"quality": round(step.quality, 3), "reason": step.reason, "error_mm": err})
            k += 1 + (dropped if frame == 4 else 0)
        rows.append({"case": name, "in": out[0], "out": out[1]})
    return rows


def cost_table(cameras: list[str], methods: list[str], frames: int, reps: int = 3) -> list[dict]:
    """CPU of ``step`` on the same pre-rendered frames (a drive on seed 0's real lawn, hard looks where a camera takes them),
    each method and the JPEG baseline timed ``reps`` times in turn: the least and the mean of the reps, ms per frame.

    The least is the cost with the least interference from the machine's other work (the estimator of choice on a shared
    machine); the load average is recorded beside it.
    """
    lawn = Lawn.generate(LawnSettings(seed=0, variety="real"))
    rows = []
    for cam_name in cameras:
        cam = camera(cam_name)
        looks = Looks("clean" if cam_name == "sim-real" else "hard", 0)
        robot = Robot(RobotSettings(seed=0, margin_m=EDGE_M), lawn.width_m, lawn.height_m)
        images = []
        for k in range(frames):
            robot.step(1 / FPS)
            images.append(looks.apply(cam.look(lawn, robot.pose, k / FPS, robot.speed_mps), 0.03, 1 / FPS))
        times: dict[str, list[float]] = {m: [] for m in [*methods, "baseline"]}
        for _ in range(reps):
            for method in methods:
                vo = VisualOdometry(cam.model, VisualOdometrySettings(method=method))
                vo.step(images[0], 1)
                t0 = time.process_time()
                for k, image in enumerate(images[1:]):
                    vo.step(image, int((k + 1) * 1e9 / FPS) + 1)
                times[method].append((time.process_time() - t0) / (len(images) - 1) * 1e3)
            t0 = time.process_time()
            for image in images[1:]:
                cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], cv2.IMREAD_COLOR)
            times["baseline"].append((time.process_time() - t0) / (len(images) - 1) * 1e3)
        load = os.getloadavg()[0]
        for name, t in times.items():
            rows.append({"camera": cam_name, "method": name, "ms_least": min(t), "ms_mean": float(np.mean(t)), "load": load})
            print(f"cost {cam_name} {name}: {min(t):.2f} ms/frame least of {reps}, mean {np.mean(t):.2f} (load {load:.1f})", flush=True)
    return rows


def cost(run: Run) -> dict:
    c, b = np.array(run.cpu_ms[1:]), np.array(run.baseline_ms[1:])
    return {"frames": len(c), "ms_mean": float(c.mean()), "ms_p95": _p95(c), "baseline_ms_mean": float(b.mean())}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=600, help="frames per drive (10 fps: 600 = 60 s, about 15 m)")
    p.add_argument("--seeds", default="0", help="lawn and drive seeds, comma-separated")
    p.add_argument("--cameras", default="top,tilted,sim-real", help="top, tilted, sim-real (bench/odometry_scenes.py)")
    p.add_argument("--looks", default="clean,hard", help="clean, hard")
    p.add_argument("--variety", default="easy,real", help="the lawn's content: easy, real (shared.lawn.variety)")
    p.add_argument("--methods", default="phase-lk", help="phase-lk, phase-ecc, phase, ecc, orb")
    p.add_argument("--failures", action="store_true", help="also the failure cases (each camera and looks, real lawn)")
    p.add_argument("--json", type=Path, default=None, help="write every figure here")
    p.add_argument("--tables", type=Path, default=None, help="only print a --json file's figures as markdown tables")
    p.add_argument("--cost", type=int, default=0, help="only the cost: this many pre-rendered frames per camera through each "
                   "method and the JPEG baseline, 3 times in turn")
    args = p.parse_args(argv)
    if args.tables is not None:
        print(tables(json.loads(args.tables.read_text())))
        return
    cv2.setNumThreads(1)
    if args.cost:
        rows = cost_table(args.cameras.split(","), args.methods.split(","), args.cost)
        if args.json is not None:
            args.json.write_text(json.dumps({"cost": rows}, indent=1))
        return
    results = []
    lawns: dict[tuple[int, str], Lawn] = {}
    for seed in (int(s) for s in args.seeds.split(",")):
        for variety in args.variety.split(","):
            lawn = lawns.setdefault((seed, variety), Lawn.generate(LawnSettings(seed=seed, variety=variety)))
            for cam_name in args.cameras.split(","):
                for look in args.looks.split(","):
                    if cam_name == "sim-real" and look != "clean":
                        continue  # the simulator's camera brings its own light, blur and noise
                    for method in args.methods.split(","):
                        settings = VisualOdometrySettings(method=method)
                        run = drive(lawn, seed, camera(cam_name, seed), Looks(look, seed), settings, args.frames)
                        row = {"seed": seed, "variety": variety, "camera": cam_name, "looks": look, "method": method,
                               "drift": drift(run), "spots": spots(run), "quality": quality(run), "cost": cost(run)}
                        results.append(row)
                        print(_line(row), flush=True)
    fails = []
    if args.failures:
        lawn = lawns.get((0, "real")) or Lawn.generate(LawnSettings(seed=0, variety="real"))
        for cam_name in args.cameras.split(","):
            for look in args.looks.split(","):
                if cam_name == "sim-real" and look != "clean":
                    continue
                for method in args.methods.split(","):
                    rows = failures(lawn, camera(cam_name), Looks(look, 0), VisualOdometrySettings(method=method))
                    fails.append({"camera": cam_name, "looks": look, "method": method, "cases": rows})
                    for r in rows:
                        print(f"  failure {cam_name}/{look}/{method} {r['case']}: in {r['in']} out {r['out']}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps({"runs": results, "failures": fails}, indent=1))


def tables(doc: dict) -> str:
    """Markdown tables of a ``--json`` file: the drives, then the failures."""

    def f(x: float | None, fmt: str = ".2f") -> str:
        return "-" if x is None else format(x, fmt)

    if "cost" in doc:
        out = ["| camera | method | ms a frame, least of 3 | mean of 3 | load average |", "|---|---|---|---|---|"]
        out += [f"| {r['camera']} | {'JPEG encode + decode (baseline)' if r['method'] == 'baseline' else r['method']} | "
                f"{r['ms_least']:.2f} | {r['ms_mean']:.2f} | {r['load']:.1f} |" for r in doc["cost"]]
        return "\n".join(out)
    out = ["| seed | lawn | camera | looks | method | straight % (p95) | straight deg/m (p95) | with turns %, deg/m | per turn deg (p95) "
           "| spot 0.4 m cm p50 / p95 / max | untrusted | trusted > 3 mm | CPU ms/frame (JPEG) |", "|" + "---|" * 13]
    for r in doc["runs"]:
        d, s, q, c = r["drift"], r["spots"], r["quality"], r["cost"]
        st, tu = d["straight"], d["turn"]
        out.append(f"| {r['seed']} | {r['variety']} | {r['camera']} | {r['looks']} | {r['method']} | {f(st['pos_pct_mean'])} "
                   f"({f(st['pos_pct_p95'])}) | {f(st['deg_per_m_mean'])} ({f(st['deg_per_m_p95'])}) | {f(tu['pos_pct_mean'])}, "
                   f"{f(tu['deg_per_m_mean'])} | {f(d['turns']['deg_mean'])} ({f(d['turns']['deg_p95'])}) | {f(s['cm_p50'])} / "
                   f"{f(s['cm_p95'])} / {f(s['cm_max'])} | {q['untrusted']}/{q['steps']} | {q['steps_off_3mm']} | "
                   f"{c['ms_mean']:.2f} ({c['baseline_ms_mean']:.2f}) |")
    if doc["failures"]:
        heads = [f"{x['camera']}/{x['looks']}/{x['method']}" for x in doc["failures"]]
        out += ["", "| case | " + " | ".join(heads) + " |", "|" + "---|" * (len(heads) + 1)]

        def cell(step: dict) -> str:
            return f"{step['quality']:.2f} {step['reason']}".strip() if step["quality"] == 0 else \
                f"{step['quality']:.2f} ({step['error_mm']:.1f} mm)"

        for i, case in enumerate(doc["failures"][0]["cases"]):
            out.append(f"| {case['case']} | " + " | ".join(f"{cell(x['cases'][i]['in'])}; {cell(x['cases'][i]['out'])}"
                                                          for x in doc["failures"]) + " |")
    return "\n".join(out)


def _line(r: dict) -> str:
    d, s, q, c = r["drift"], r["spots"], r["quality"], r["cost"]

    def f(x: float | None, fmt: str = ".2f") -> str:
        return "-" if x is None else format(x, fmt)

    return (f"seed {r['seed']} {r['variety']}/{r['camera']}/{r['looks']}/{r['method']}: {d['run']['metres']:.1f} m; "
            f"straight {f(d['straight']['pos_pct_mean'])} % (p95 {f(d['straight']['pos_pct_p95'])}), "
            f"{f(d['straight']['deg_per_m_mean'])} deg/m (p95 {f(d['straight']['deg_per_m_p95'])}); "
            f"with turns {f(d['turn']['pos_pct_mean'])} %, {f(d['turn']['deg_per_m_mean'])} deg/m; "
            f"with gaps ({d['gap']['windows']} of {d['gap']['windows'] + d['turn']['windows'] + d['straight']['windows']}) "
            f"{f(d['gap']['pos_pct_mean'])} %, {f(d['gap']['deg_per_m_mean'])} deg/m; "
            f"per turn {f(d['turns']['deg_mean'])} deg (p95 {f(d['turns']['deg_p95'])}, n {d['turns']['count']}); "
            f"end {d['run']['end_error_m']:.3f} m {d['run']['end_heading_deg']:.1f} deg; "
            f"spot p50/p95/max {f(s['cm_p50'])}/{f(s['cm_p95'])}/{f(s['cm_max'])} cm (n {s['spots']}); "
            f"untrusted {q['untrusted']}/{q['steps']} {q['reasons']}; trusted step error p99/max {f(q['step_mm_p99'])}/"
            f"{f(q['step_mm_max'])} mm, {q['steps_off_3mm']} off > 3 mm; cpu {c['ms_mean']:.2f} ms/frame "
            f"(p95 {c['ms_p95']:.2f}; baseline jpeg {c['baseline_ms_mean']:.2f})")


if __name__ == "__main__":
    main()
