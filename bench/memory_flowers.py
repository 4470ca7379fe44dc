"""Memory benchmark (issue 23): does the memory learn to mow the flowers, on a mower with no pose?

The case of the held-back photos, built in the simulator: a patrol of views of which ~10 % hold
plants, then ``--plants`` different plants of one kind one after another (each view centred on
another patch of that kind, none of them met in the patrol), then grass. No pose anywhere, as on
a random mower. Every view is rendered by the lawn simulator, through the camera's JPEG round
trip, and embedded by the real EfficientNet-Lite0 (vector and patches, one forward pass).

Each memory runs twice over the same views: **frozen** (nothing learnt after the patrol) and
**sequential** (learning as the density service does, in this order). The memories:

* frame, old default: the frame bank, τ = spare-share 0.2, every mow-stage view may enter;
* frame, new: τ by ``grass-deviation`` and ``learn_margin`` (only views with ρ > margin · τ enter);
* patches: the rarity map (the default since issue 21; its memory learns cells with ρ > 1.5 τ
  only); a view counts as spared when its map's decision is ``spare``.

The patrol's plant views are of the same kind as the plants that follow (as the held-back photos'
patrol held 6 dandelions; ``--patrol-plants any`` for any kind). A plant view holds ≥ 3 % plant ground (some part of the plant, not always its middle), a grass
view ≤ 1 %, by the lawn's truth.

Reported per memory and mode: plant views spared, grass views mown (targets of issue 23: ≥ 90 %
and ≥ 60 %, benchmarks, not test thresholds).

Run: ``python bench/memory_flowers.py [--seed 0] [--plants 50] [--kind dandelion] [--out FILE]``
(~2 min on two cores, most of it rendering a 24 × 18 m lawn and embedding ~400 views).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.tools.season.session import look  # noqa: E402
from services.tools.season.settings import SeasonSettings  # noqa: E402
from shared.backbones import load_backbone  # noqa: E402
from shared.density.core import DensityCore  # noqa: E402
from shared.density.settings import (  # noqa: E402
    DensityCoreSettings,
    GrassDeviationRule,
    PatchSettings,
    PatchUpdateSettings,
    SpareShareRule,
)
from shared.density.store import BankStore  # noqa: E402
from shared.lawn import Lawn, LawnSettings, Pose, ViewSettings, view_corners, view_truth  # noqa: E402

PATROL, PLANT_SHARE, GRASS_AFTER = 200, 0.1, 100
#: a plant view holds at least this share of plant ground; a grass view at most the other (a speck of clover)
MIN_PLANT, MAX_GRASS = 0.03, 0.01


def _pose_looking_at(x: float, y: float, heading: float, ahead_m: float) -> Pose:
    """The pose whose view is centred on (x, y)."""
    return Pose(x - ahead_m * math.cos(heading), y - ahead_m * math.sin(heading), heading)


def _holds(lawn: Lawn, pose: Pose, view, kind_id: int) -> bool:
    """Whether the view's middle lies on a plant of ``kind_id``."""
    x = pose.x + view.ahead_m * math.cos(pose.heading)
    y = pose.y + view.ahead_m * math.sin(pose.heading)
    r, c = int(y / lawn.cell_m), int(x / lawn.cell_m)
    return 0 <= r < lawn.rows and 0 <= c < lawn.cols and int(lawn.kind[r, c]) == kind_id


def build_views(seed: int, plants: int, kind: str, season: SeasonSettings, same_kind: bool = True) -> dict[str, list[Pose]]:
    """Poses of the patrol (grass and ~10 % plant views, random places; with ``same_kind`` the plants are of ``kind``,
    as in the held-back photos), the plants of ``kind`` not met in the patrol, and grass."""
    lawn_settings = season.lawn.model_copy(update={"seed": seed, "width_m": 24.0, "height_m": 18.0})
    lawn = Lawn.generate(lawn_settings)
    rng = np.random.default_rng(seed)
    view = season.view

    def random_pose() -> Pose:
        return Pose(rng.uniform(0.5, lawn.width_m - 0.5), rng.uniform(0.5, lawn.height_m - 0.5), rng.uniform(-math.pi, math.pi))

    kind_id = next(i for i, name in lawn.kind_names.items() if name == kind)
    grass: list[Pose] = []
    with_plants: list[Pose] = []
    while len(grass) < PATROL + GRASS_AFTER or len(with_plants) < PATROL * PLANT_SHARE:
        p = random_pose()
        share = view_truth(lawn, p, view)
        if share <= MAX_GRASS and len(grass) < PATROL + GRASS_AFTER:
            grass.append(p)
        elif share >= MIN_PLANT and len(with_plants) < PATROL * PLANT_SHARE and (not same_kind or _holds(lawn, p, view, kind_id)):
            with_plants.append(p)
    n_plant = round(PATROL * PLANT_SHARE)
    patrol = grass[: PATROL - n_plant] + with_plants[:n_plant]
    patrol = [patrol[i] for i in rng.permutation(len(patrol))]
    seen = np.zeros(lawn.kind.shape, bool)  # ground cells any patrol view covered
    for p in patrol:
        c = view_corners(p, view) / lawn.cell_m
        r0, r1 = int(max(0, c[:, 1].min())), int(min(lawn.rows, c[:, 1].max() + 1))
        c0, c1 = int(max(0, c[:, 0].min())), int(min(lawn.cols, c[:, 0].max() + 1))
        seen[r0:r1, c0:c1] = True
    labels, n = ndimage.label(lawn.kind == kind_id)
    tests: list[Pose] = []
    for label in rng.permutation(np.arange(1, n + 1)):
        patch = labels == label
        if patch.sum() < 4 or (patch & seen).any():
            continue
        rows, cols = np.nonzero(patch)
        j = rng.integers(len(rows))  # a view over some part of the plant, not always its middle
        x, y = (cols[j] + rng.uniform(0, 1)) * lawn.cell_m, (rows[j] + rng.uniform(0, 1)) * lawn.cell_m
        p = _pose_looking_at(x, y, rng.uniform(-math.pi, math.pi), view.ahead_m)
        if view_truth(lawn, p, view) >= MIN_PLANT:
            tests.append(p)
        if len(tests) == plants:
            break
    if len(tests) < plants:
        raise SystemExit(f"only {len(tests)} {kind} patches outside the patrol on seed {seed}; ask for fewer --plants")
    return {"lawn": lawn, "patrol": patrol, "plants": tests, "grass": grass[PATROL - n_plant :][:GRASS_AFTER]}


def embed(lawn: Lawn, poses: list[Pose], season: SeasonSettings, backbone) -> tuple[np.ndarray, np.ndarray]:
    batch = np.stack([backbone.preprocess(look(lawn, p, season), view="whole") for p in poses])
    vectors, patches = [], []
    for i in range(0, len(batch), 16):
        v, pt = backbone.embed_with_patches(batch[i : i + 16])
        vectors.append(v)
        patches.append(pt)
    return np.concatenate(vectors), np.concatenate(patches)


def memories(z_frame: float, margin: float) -> dict[str, tuple[DensityCoreSettings, DensityCoreSettings]]:
    """name → (frozen, sequential) settings."""
    base = DensityCoreSettings()
    patrol = base.patrol.model_copy(update={"switch_after_n": PATROL, "min_interval_s": 0.0})

    def core(tau, update: str, margin_: float | None = None, patches: PatchSettings | None = None) -> DensityCoreSettings:
        density = base.density.model_copy(update={"tau": tau, "update": update, "learn_margin": margin_})
        return base.model_copy(update={"density": density, "patrol": patrol, "patches": patches})

    old, new = SpareShareRule(share=0.2), GrassDeviationRule(z=z_frame)
    spots = PatchSettings()
    return {
        "frame, old default (spare-share 0.2, every view learnt)": (core(old, "none"), core(old, "per-place")),
        f"frame, new (grass-deviation z {z_frame:g}, learn ρ > {margin:g} τ)": (core(new, "none"), core(new, "per-place", margin)),
        "frame, spare-share 0.2, learn ρ > {:g} τ".format(margin): (core(old, "none"), core(old, "per-place", margin)),
        "patches (rarity map, default)": (
            core(old, "none", patches=spots.model_copy(update={"update": PatchUpdateSettings(per_view=0)})),
            core(old, "per-place", patches=spots),
        ),
    }


def run(settings: DensityCoreSettings, views: dict[str, tuple[np.ndarray, np.ndarray]], backbone) -> dict[str, float]:
    uses_patches = settings.patches is not None
    with tempfile.TemporaryDirectory() as tmp, BankStore(Path(tmp)) as store:
        core = DensityCore(settings, store)
        core.restore()
        for vector, patches in zip(*views["patrol"]):
            core.accept(vector, backbone.id, backbone.weights_hash, len(vector), patches=patches if uses_patches else None)
        core.start_mowing()
        out = {}
        for part in ("plants", "grass"):
            actions = [core.accept(v, backbone.id, backbone.weights_hash, len(v), patches=p if uses_patches else None).action
                       for v, p in zip(*views[part])]
            out[part] = float(np.mean([a == "spare" for a in actions]))
        out["bank"] = len(core.bank) if core.bank is not None else 0
    return {"plant views spared": out["plants"], "grass views mown": 1.0 - out["grass"], "bank": out["bank"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plants", type=int, default=50)
    parser.add_argument("--kind", default="dandelion")
    parser.add_argument("--patrol-plants", choices=("same", "any"), default="same",
                        help="the patrol's plant views: of the same kind as the plants that follow (the photos' case), or any")
    parser.add_argument("--z", type=float, default=3.0, help="the frame bank's grass-deviation z")
    parser.add_argument("--margin", type=float, default=1.5, help="the frame bank's learn_margin")
    parser.add_argument("--out", type=Path, default=None, help="write the table (Markdown) and JSON beside it")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    season = SeasonSettings(lawn=LawnSettings(), view=ViewSettings())  # the easy look its figures were measured on
    backbone = load_backbone(season.backbone)
    poses = build_views(args.seed, args.plants, args.kind, season, args.patrol_plants == "same")
    lawn = poses.pop("lawn")
    views = {part: embed(lawn, ps, season, backbone) for part, ps in poses.items()}
    t_embed = time.perf_counter() - t0
    rows = []
    for name, (frozen, sequential) in memories(args.z, args.margin).items():
        for mode, settings in (("frozen", frozen), ("sequential", sequential)):
            r = run(settings, views, backbone)
            rows.append({"memory": name, "mode": mode, **r})
            print(f"{name:60s} {mode:10s} plants spared {r['plant views spared']:6.1%}  grass mown {r['grass views mown']:6.1%}"
                  f"  bank {r['bank']}", flush=True)
    lines = [f"seed {args.seed}: patrol {PATROL} views ({PLANT_SHARE:.0%} with plants), then {args.plants} different {args.kind} "
             f"plants one after another, then {GRASS_AFTER} grass views; no pose; {time.perf_counter() - t0:.0f} s "
             f"({t_embed:.0f} s rendering and embedding)", "",
             "| memory | mode | plant views spared | grass views mown | bank at the end |", "|---|---|---|---|---|"]
    lines += [f"| {r['memory']} | {r['mode']} | {r['plant views spared']:.1%} | {r['grass views mown']:.1%} | {r['bank']} |" for r in rows]
    print("\n".join(lines))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(lines) + "\n")
        args.out.with_suffix(".json").write_text(json.dumps({"args": vars(args) | {"out": str(args.out)}, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
