"""Plants kept against grass mown as τ moves: a demo's recording replayed through the rarity map (issue 21).

``biomow demo`` records every embedding (vector and patches) and every pose. This replays one
recording, for each τ rule asked for, through a fresh density core (the density service's code),
the real spot planner and the lawn's truth (the demo's lawn, drawn again from its seed): the
patrol's views build the patch memory, each mowing view's spared cells become spots in the lawn
frame at its pose, and at each pose the planner says whether the disc runs over the stretch to
the next one. It reproduces the live demo (seed 0: 99.5 / 50.5 replayed against 99.5 / 50.2 live).
Beside it the **oracle** on the same path: off exactly while the disc's sweep over a stretch
would touch an intact plant, the best one disc can do there; and the **perfect map**: each mowing
view's cells that touch an intact plant, spared through the same planner — what the map's grid,
the spots and the planner's margins leave of the grass whatever τ, so a rule's gap to the oracle
splits into the map's part and theirs.

Writes ``OUT.json`` (the points) and ``OUT.png`` (plants kept against grass mown, a point per τ,
the oracle's point).

Run: ``python bench/spots_curve.py DEMO_OUT --seed N --z 5,6,7,8 --out docs/spots-curve-seedN``
(~3 min per τ on one core; DEMO_OUT is a ``biomow demo --seed N --out DEMO_OUT`` folder).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.tools.demo.plan import DEMO_PLANNER, SUBSTEP_M  # noqa: E402
from services.tools.season.perfect_map import truth_cells  # noqa: E402
from services.tools.season.spots import oracle_stretch  # noqa: E402
from shared.codec import decode  # noqa: E402
from shared.density import limit_threads  # noqa: E402
from shared.density.core import DensityCore  # noqa: E402
from shared.density.settings import DensityCoreSettings, GrassDeviationRule, PatchSettings, PatchUpdateSettings, TauRule  # noqa: E402
from shared.density.store import BankStore  # noqa: E402
from shared.ground import CameraModel, cell_grid, spots_of_cells, to_lawn  # noqa: E402
from shared.lawn import SimSettings, SimSourceSettings, camera_model  # noqa: E402
from shared.lawn.cutting import cut_along, stretches  # noqa: E402
from shared.lawn.lawn import CellState, Lawn  # noqa: E402
from shared.lawn.robot import Pose  # noqa: E402
from shared.messages import Decision, Embedding  # noqa: E402
from shared.messages import Pose as PoseMessage  # noqa: E402
from shared.recording import RecordingReader  # noqa: E402
from shared.spots import PlannerSettings, SpotPlanner  # noqa: E402


def demo_sim(folder: Path) -> SimSettings:
    """The lawn, robot and camera view a demo ran with: its ``camera.json`` (the shipped sim where it has none)."""
    path = folder / "camera.json"
    if not path.is_file():
        return SimSourceSettings().sim
    return SimSourceSettings.model_validate(json.loads(path.read_text())["source"]).sim


def read_recording(folder: Path) -> tuple[list[tuple], int]:
    """The recording's embeddings and poses in order, and how many poses came before the first mow decision."""
    paths = sorted(folder.glob("*.mcap"))
    if not paths:
        raise SystemExit(f"no .mcap recording in {folder}: run biomow demo --out {folder} first")
    events: list[tuple] = []
    first_mow = None
    with RecordingReader(paths[0]) as reader:
        for m in reader.messages():
            if m.key.endswith("localisation/pose"):
                p = decode(m.payload, PoseMessage)
                events.append(("pose", p.time_ns, Pose(p.x, p.y, p.heading)))
            elif m.key.endswith("embedding"):
                events.append(("embedding", 0, decode(m.payload, Embedding)))
            elif m.key.endswith("density/decision") and first_mow is None:
                d = decode(m.payload, Decision)
                first_mow = d.frame.capture_ns if d.stage == "mow" else None
    patrol_poses = sum(1 for kind, t, _ in events if kind == "pose" and (first_mow is None or t < first_mow))
    return events, patrol_poses


def score(lawn: Lawn) -> tuple[float, float]:
    plant = lawn.kind > 0
    lost = lawn.state == CellState.LOST
    return 1.0 - float(lost[plant].mean()), float((lawn.state == CellState.MOWN)[~plant].mean())


def oracle(lawn: Lawn, events: list[tuple], patrol_poses: int, width: float) -> tuple[float, float]:
    """The season's oracle (every plant, the demo's lawn has no flowering season) along the recorded mowing poses."""
    plant = lawn.kind > 0
    poses = [p for kind, _, p in events if kind == "pose"]
    for a, b in zip(poses[patrol_poses:], poses[patrol_poses + 1 :]):
        for s0, s1 in stretches([a, b], SUBSTEP_M):
            oracle_stretch(lawn, s0, s1, width, plant)
    return score(lawn)


def replay(lawn: Lawn, events: list[tuple], patches: PatchSettings, patrol_frames: int, model: CameraModel, width: float,
           planner_settings: PlannerSettings, learn_cut: bool = False) -> tuple[float, float]:
    """One τ rule over the recording: the density core's rarity map → spots → planner → cut.

    ``learn_cut``: the memory also learns the view's cells on ground the disc cut, as the season's
    spot strategy lets it (the live density does not know where the disc cut).
    """
    base = DensityCoreSettings(patches=patches)
    settings = base.model_copy(update={"patrol": base.patrol.model_copy(update={"switch_after_n": patrol_frames, "min_interval_s": 0.0})})
    planner = SpotPlanner(planner_settings)
    with tempfile.TemporaryDirectory() as tmp, BankStore(Path(tmp)) as store:
        core = DensityCore(settings, store)
        core.restore()
        last, frame_pose, t, mowing = None, None, 0.0, False
        for kind, _, item in events:
            if kind == "embedding":
                t = item.frame.seq / 10.0
                grid = np.asarray(item.patches, np.float32)
                cut = None
                if learn_cut and mowing and frame_pose is not None:
                    ground = to_lawn(cell_grid(model, grid.shape[:2])[0], frame_pose)
                    cut = planner.cut_ground.holds(ground.reshape(-1, 2)).reshape(grid.shape[:2])
                verdict = core.accept(np.asarray(item.vector), item.backbone, item.weights_hash, len(item.vector), patches=grid, cut=cut)
                if core.patrol_done() and core.stage == "patrol":
                    core.start_mowing()
                    mowing = True
                    continue
                if verdict.rarity is not None and frame_pose is not None and verdict.rarity.spared.any():
                    spared = verdict.rarity.spared
                    planner.add_lawn(spots_of_cells(model, spared, frame_pose)[1], t)
            else:
                if last is not None and mowing:
                    on = planner.clear_at(last.x, last.y, t, last.heading)
                    cut_along(lawn, [last, item], width, on)
                    if on:
                        planner.cut((last.x, last.y), (item.x, item.y))
                last = frame_pose = item
        print(f"  the memory learned {core.rarity.memory.learned} cells while mowing", flush=True)
    return score(lawn)


#: the point of the truth's cells through the planner (:func:`replay_truth`)
PERFECT = "perfect map"


def replay_truth(lawn: Lawn, events: list[tuple], patrol_frames: int, model: CameraModel, width: float,
                 planner_settings: PlannerSettings, grid: tuple[int, int]) -> tuple[float, float]:
    """The planner and the disc as :func:`replay`, fed each mowing view's :func:`truth_cells`: where the map's grid, the
    spots' radii and the planner leave the grass, whatever τ (between the oracle's point and any τ rule's)."""
    planner = SpotPlanner(planner_settings)
    last, frame_pose, t, seen = None, None, 0.0, 0
    for kind, _, item in events:
        if kind == "embedding":
            t, seen = item.frame.seq / 10.0, seen + 1
            if seen > patrol_frames and frame_pose is not None:
                spared = truth_cells(lawn, *cell_grid(model, grid), frame_pose, objects=False)  # the season's perfect map
                if spared.any():
                    planner.add_lawn(spots_of_cells(model, spared, frame_pose)[1], t)
        else:
            if last is not None and seen > patrol_frames:
                on = planner.clear_at(last.x, last.y, t, last.heading)
                cut_along(lawn, [last, item], width, on)
                if on:
                    planner.cut((last.x, last.y), (item.x, item.y))
            last = frame_pose = item
    return score(lawn)


def _label(rule: TauRule) -> str:
    """``capped-deviation z 2 share 0.2``: a rule's name and its numbers, for the points and the plot."""
    return " ".join([rule.rule] + [f"{k} {v:g}" for k, v in rule.model_dump().items() if k != "rule"])


def draw(points: dict[str, tuple[float, float]], seed: int, path: Path) -> None:
    """Plants kept against grass mown: grass-deviation as z moves (a line), other τ rules (points), the oracle (a star)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5.0), dpi=120)
    curve = [(k, p) for k, p in points.items() if k.startswith("z ")]  # one rule as its z moves: a line
    others = [(k, p) for k, p in points.items() if k not in ("oracle", PERFECT) and not k.startswith("z ")]  # other rules: points
    if curve:
        ax.plot([p[1] * 100 for _, p in curve], [p[0] * 100 for _, p in curve], "o-", color="#1b7f3b",
                label="spots, grass-deviation at z")
    if others:
        ax.plot([p[1] * 100 for _, p in others], [p[0] * 100 for _, p in others], "s", color="#1f5fbf", label="spots, other τ rules")
    for k, p in curve:
        ax.annotate(k, (p[1] * 100, p[0] * 100), textcoords="offset points", xytext=(5, 4), fontsize=8)
    for k, p in others:  # below their point, so a rule beside a z of the curve keeps both labels readable
        ax.annotate(k, (p[1] * 100, p[0] * 100), textcoords="offset points", xytext=(5, -11), fontsize=8, color="#1f5fbf")
    ax.margins(0.12)
    o = points["oracle"]
    ax.plot([o[1] * 100], [o[0] * 100], "*", ms=14, color="#333333", label="oracle (truth, one 0.2 m disc)")
    if PERFECT in points:  # JSON of a run before it has none
        m = points[PERFECT]
        ax.plot([m[1] * 100], [m[0] * 100], "D", ms=8, color="#b5651d", label="perfect map (truth cells, the planner)")
    ax.axhline(95, color="#999999", lw=0.8, ls="--", label="the spare-the-spot issue's target: plants ≥ 95 %, grass ≥ 62 %")
    ax.axvline(62, color="#999999", lw=0.8, ls="--")
    ax.set_xlabel("grass mown, % of the lawn's grass")
    ax.set_ylabel("plants kept, % of the lawn's plants")
    ax.set_title(f"biomow demo, seed {seed}: plants kept against grass mown as τ moves", fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, fontsize=7.5)  # below the axes: never over a point
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")  # the legend below the axes whole
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("demo", type=Path, help="a biomow demo --out folder (its recording)")
    parser.add_argument("--seed", type=int, required=True, help="the demo's --seed (the lawn is drawn again from it)")
    parser.add_argument("--z", default="5,6,7,8", help="grass-deviation z values, comma-separated")
    parser.add_argument("--patrol", type=int, default=150, help="the demo's --patrol")
    parser.add_argument("--rule", action="append", default=[], metavar="JSON",
                        help='another τ rule, e.g. \'{"rule": "capped-deviation", "z": 2, "share": 0.2}\' (repeatable; --z "" for none)')
    parser.add_argument("--learn-cut", action="store_true", help="the memory also learns cells on ground the disc cut (as the season does)")
    parser.add_argument("--update", default="{}", metavar="JSON",
                        help='how the memory learns while mowing (PatchUpdateSettings), e.g. \'{"gate": "tau"}\' for the old ratio gate')
    parser.add_argument("--out", type=Path, required=True, help="OUT.json and OUT.png")
    args = parser.parse_args(argv)
    limit_threads(1)
    events, patrol_poses = read_recording(args.demo)
    sim = demo_sim(args.demo)
    lawn_settings = sim.lawn.model_copy(update={"seed": args.seed})
    model, width = camera_model(sim.view), sim.robot.blade_width_m
    planner = PlannerSettings(**DEMO_PLANNER)  # the demo's: the sim's exact pose, lock-step
    points = {"oracle": oracle(Lawn.generate(lawn_settings), events, patrol_poses, width)}
    print(f"oracle: plants {points['oracle'][0]:.1%}, grass {points['oracle'][1]:.1%}", flush=True)
    grid = next(np.asarray(item.patches).shape[:2] for kind, _, item in events if kind == "embedding")
    points[PERFECT] = replay_truth(Lawn.generate(lawn_settings), events, args.patrol, model, width, planner, grid)
    print(f"perfect map: plants {points[PERFECT][0]:.1%}, grass {points[PERFECT][1]:.1%}", flush=True)
    rules = {f"z {z:g}": GrassDeviationRule(z=z) for z in (float(x) for x in args.z.split(",") if x)}
    rules |= {_label(r): r for r in (TypeAdapter(TauRule).validate_json(text) for text in args.rule)}
    update = PatchUpdateSettings.model_validate_json(args.update)
    for label, rule in rules.items():
        points[label] = replay(Lawn.generate(lawn_settings), events, PatchSettings(tau=rule, update=update), args.patrol, model, width,
                               planner, args.learn_cut)
        print(f"{label}: plants {points[label][0]:.1%}, grass {points[label][1]:.1%}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps({"seed": args.seed, "demo": str(args.demo), "update": update.model_dump(), "points": points}, indent=1))
    draw(points, args.seed, args.out.with_suffix(".png"))
    print(f"wrote {args.out.with_suffix('.json')} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
