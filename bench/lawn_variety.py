"""How hard the simulated lawn's content is (issue 31 item 3): the real photos' yardstick on ``--lawn easy`` and ``real``.

The protocol of bench/real_photos.py's "grass's own spread", on simulated views of the default
6 × 4 m lawn (seed ``--seed``) seen by today's camera (the ``easy`` camera, through the JPEG round
trip), so only the lawn's content changes between the rows:

* a patrol of 50 grass views and 6 plant views, then 53 other plant views and 29 other grass views
  (random poses; a plant view holds ≥ 3 % plant ground by the lawn's truth, a grass view ≤ 1 %;
  neither touches an object's footprint), embedded by EfficientNet-Lite0, the patch memory frozen
  at the shipped defaults;
* the held-out grass views' cells give a median and a robust σ (1.4826 · MAD) of log ρ; each view's
  rarest cell lies (median − log ρ) / σ below it: the plant views' median and p10, the grass
  views' median and p90;
* on a lawn with objects, views over each kind of object (its footprint ≥ 2 cells in view) are
  placed the same way: a hedgehog or a toy the map does not find rare is one the blade runs over.

Run: ``python bench/lawn_variety.py [--seed 0] [--lawn easy real real-ground real-plants] [--out FILE]`` (about a minute a
lawn on two shared cores). Written up in docs/lawn-simulator.md; the photos' figures are in
docs/real-photos.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.real_photos import below, robust_centre  # noqa: E402
from shared.backbones import decode_jpeg, load_backbone  # noqa: E402
from shared.backbones.settings import BackboneSection  # noqa: E402
from shared.lawn import Lawn, LawnSettings, Pose, ViewSettings, render_view, view_corners, view_truth  # noqa: E402

PATROL_GRASS, PATROL_PLANTS, PLANTS, GRASS = 50, 6, 53, 29
MIN_PLANT, MAX_GRASS = 0.03, 0.01
OBJECT_VIEWS = 12  # per kind, at most
#: the lawns measured: the presets, and real with only its ground or only its plant stages (which part does what)
LAWNS = {
    "easy": "easy",
    "real": "real",
    "real-ground": {"preset": "real", "bud_share": 0, "closed_share": 0, "hidden_share": 0, "size_spread": 0},
    "real-plants": {"preset": "real", "grass_looks": 1, "moss_per_m2": 0, "bare_per_m2": 0, "leaves_per_m2": 0},
}


def _object_cells(lawn: Lawn, pose: Pose, view: ViewSettings) -> dict[int, int]:
    """Object index → its footprint cells inside the view."""
    if lawn.objects is None:
        return {}
    rows, cols = lawn.cells_under(view_corners(pose, view))
    ids, n = np.unique(lawn.objects.cell_id[rows, cols], return_counts=True)
    return {int(i) - 1: int(c) for i, c in zip(ids, n) if i > 0}


def pick_views(lawn: Lawn, view: ViewSettings, rng: np.random.Generator) -> dict[str, list[Pose]]:
    """Random poses sorted into grass, plant and per-kind object views (see the module's protocol)."""
    out: dict[str, list[Pose]] = {"grass": [], "plants": []}
    need = {"grass": PATROL_GRASS + GRASS, "plants": PATROL_PLANTS + PLANTS}
    for _ in range(200_000):
        if all(len(out[k]) >= n for k, n in need.items()):
            break
        p = Pose(rng.uniform(0.2, lawn.width_m - 0.2), rng.uniform(0.2, lawn.height_m - 0.2), rng.uniform(-math.pi, math.pi))
        if _object_cells(lawn, p, view):
            continue
        share = view_truth(lawn, p, view)
        group = "grass" if share <= MAX_GRASS else "plants" if share >= MIN_PLANT else None
        if group is not None and len(out[group]) < need[group]:
            out[group].append(p)
    if lawn.objects is not None:  # views aimed at each object from random sides, up to OBJECT_VIEWS a kind
        for i, o in enumerate(lawn.objects.items):
            views = out.setdefault(o.kind, [])
            for _ in range(200):
                if len(views) >= OBJECT_VIEWS or sum(_object_cells(lawn, q, view).get(i, 0) >= 2 for q in views) >= 4:
                    break
                h = rng.uniform(-math.pi, math.pi)
                x, y = o.x_m + rng.normal(0, 0.05), o.y_m + rng.normal(0, 0.05)
                p = Pose(x - view.ahead_m * math.cos(h), y - view.ahead_m * math.sin(h), h)
                if _object_cells(lawn, p, view).get(i, 0) >= 2:
                    views.append(p)
    return out


def embed(lawn: Lawn, poses: list[Pose], view: ViewSettings, backbone) -> np.ndarray:
    """(n, gh, gw, c) patch features of the views, rendered and through a JPEG round trip at quality 90."""
    frames = []
    for p in poses:
        ok, data = cv2.imencode(".jpg", render_view(lawn, p, view), [cv2.IMWRITE_JPEG_QUALITY, 90])
        frames.append(backbone.preprocess(decode_jpeg(data.tobytes()), view="whole"))
    patches = [backbone.embed_with_patches(np.stack(frames[i : i + 16]))[1] for i in range(0, len(frames), 16)]
    return np.concatenate(patches)


def measure(lawn_preset: str, seed: int, backbone) -> dict[str, object]:
    from services.tools.evaluate.modes import judge_maps, patch_memory
    from shared.density.settings import PatchSettings

    t0 = time.perf_counter()
    lawn = Lawn.generate(LawnSettings(seed=seed, variety=LAWNS[lawn_preset]))
    view = ViewSettings()
    views = pick_views(lawn, view, np.random.default_rng(seed))
    grass, plants = views.pop("grass"), views.pop("plants")
    patrol = grass[:PATROL_GRASS] + plants[:PATROL_PLANTS]
    groups = {"plants": plants[PATROL_PLANTS:], "grass": grass[PATROL_GRASS:], **views}
    memory = patch_memory(embed(lawn, patrol, view, backbone), PatchSettings())
    logs = {}
    for name, poses in groups.items():
        if poses:
            logs[name] = np.log(np.stack([v.density for v in judge_maps(memory, embed(lawn, poses, view, backbone), "frozen")]))
    m, sigma, _ = robust_centre(logs["grass"])
    rarest = {name: below(log.reshape(len(log), -1).min(axis=1), m, sigma) for name, log in logs.items()}
    tau_below = float(below(np.log(memory.tau), m, sigma))
    objects = {k: {"views": len(v), "median": float(np.median(v)), "beyond_tau": float(np.mean(v >= tau_below))}
               for k, v in rarest.items() if k not in ("plants", "grass")}
    result: dict[str, object] = {
        "lawn": lawn_preset, "seed": seed, "grass_sigma": sigma, "tau_below": tau_below,
        "plants_median": float(np.median(rarest["plants"])), "plants_p10": float(np.percentile(rarest["plants"], 10)),
        "plants_beyond_tau": float(np.mean(rarest["plants"] >= tau_below)),
        "grass_median": float(np.median(rarest["grass"])), "grass_p90": float(np.percentile(rarest["grass"], 90)),
        "objects": objects, "views": {k: len(v) for k, v in groups.items()}, "wall_s": round(time.perf_counter() - t0, 1),
    }
    return result


def table(results: list[dict]) -> str:
    lines = ["| lawn | σ of grass log ρ (MAD) | τ lies (σ below) | plant views' rarest cell: median | p10 | beyond τ "
             "| grass views': median | p90 |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['lawn']} | {r['grass_sigma']:.3f} | {r['tau_below']:.1f} | {r['plants_median']:.1f} | {r['plants_p10']:.1f} "
                     f"| {100 * r['plants_beyond_tau']:.0f} % | {r['grass_median']:.1f} | {r['grass_p90']:.1f} |")
    for r in results:
        for kind, o in r["objects"].items():
            lines.append(f"  {r['lawn']}: {o['views']} {kind} views, rarest cell {o['median']:.1f} σ below (median), "
                         f"{100 * o['beyond_tau']:.0f} % beyond τ")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--lawn", nargs="+", default=["easy", "real"], choices=list(LAWNS),
                        help="real-ground: real's ground only (its plants as easy's); real-plants: real's plant stages only")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = parser.parse_args(argv)
    backbone = load_backbone(BackboneSection().backbone)
    results = [measure(preset, args.seed, backbone) for preset in args.lawn]
    print(table(results))
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
