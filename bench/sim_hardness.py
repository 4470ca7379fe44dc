"""Is the simulator as hard as a real lawn? (issue 31 item 3) The photos' protocol on simulated views, side by side.

The real-photo protocol (docs/real-photos.md): a patrol of 50 grass views and 6 plant views, then
53 other plant views and 29 other grass views judged by the rarity map's frozen memory (the
shipped ``PatchSettings``, EfficientNet-Lite0 patches). Here the views come from the simulator,
seeded, for each camera (``--camera``: ``easy``, the top-down rectangle; ``real``, the mount in
perspective with light, blur and noise, shared.lawn.optics) and each lawn (``--lawn``: ``easy``;
``real``, shared.lawn.variety's grass looks, soil, leaves, objects, plant stages). The views are
bench/lawn_variety.py's (``pick_views``: the default 6 × 4 m lawn at random poses; a plant view
holds ≥ 3 % intact plant ground, a grass view ≤ 1 %, neither touches an object), here seen
through each camera's own view, shot in that order 0.5 s apart (``--frame-s``) at 0.3 m/s and
through the camera's JPEG round trip. The photos (``--photos``, from bench/real_photos.py's
cache) are measured by the same code over its five folds.

Two yardsticks, both the project's own code:

* **the τ rule's** (bench/tau_drift.py: ``calibrated``, ``centre``): the patrol's calibration cells'
  median log ρ and σ⁺ (the grass-deviation rule's σ, issue 31's "grass spread"); a view's rarest
  cell in σ⁺ below that median (issue 31's "plant rarest cell at 16.3 spreads on sim, 3.8 on photos");
* **the held-out grass's** (bench/real_photos.py: ``cell_measure``): median and MAD σ of the held-out
  grass views' cells, the rarest cell in that σ (docs/real-photos.md's table);

and the AUROC of grass against plant views ranked by their rarest cell's ρ (``auroc``). The
render cost per frame (``SimCamera.shoot``, one OpenCV thread, no JPEG) is timed beside.

Run: ``python bench/sim_hardness.py [--seed 0] [--camera easy real] [--lawn easy real] [--photos]
[--frame-s 0.5] [--out out/sim-hardness]`` (about a minute per lawn and camera on one core, most of
it the forward passes), ``python bench/sim_hardness.py --cost`` for the render cost alone. Written
up in docs/lawn-simulator.md ("The camera").
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.lawn_variety import GRASS, PATROL_GRASS, PATROL_PLANTS, PLANTS, pick_views  # noqa: E402
from bench.real_photos import auroc, cell_measure  # noqa: E402
from bench.tau_drift import calibrated, centre, photo_folds  # noqa: E402
from shared.density import limit_threads  # noqa: E402

FRAME_S, SPEED_MPS = 0.5, 0.3
#: the cameras: the two presets, and each half of real alone (which of the geometry and the light does what)
CAMERAS = {
    "easy": {"preset": "easy"},
    "real": {"preset": "real"},
    "perspective": {"projection": "perspective"},
    "light": {"preset": "real", "projection": "top-down"},
}


def sim_views(seed: int, camera: str, lawn_look: str, backbone, frame_s: float = FRAME_S) -> dict[str, object]:
    """The simulated patrol and frames' patches, which frames are plant views, and the camera's cost per frame."""
    import cv2

    from services.tools.season.session import look
    from services.tools.season.settings import SeasonSettings
    from shared.lawn import Lawn, LawnSettings, OpticsSettings, SimCamera, VarietySettings, ViewSettings

    view = ViewSettings(optics=OpticsSettings(seed=seed, **CAMERAS[camera]))
    t0 = time.perf_counter()
    lawn = Lawn.generate(LawnSettings(seed=seed, variety=VarietySettings.model_validate(lawn_look)))
    drawn_s = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    views = pick_views(lawn, view, rng)  # bench/lawn_variety.py's protocol, through this camera's view
    grass, plants = views["grass"], views["plants"]
    patrol = grass[:PATROL_GRASS] + plants[:PATROL_PLANTS]
    frames = plants[PATROL_PLANTS:] + grass[PATROL_GRASS:]
    is_plant = np.array([True] * PLANTS + [False] * GRASS)
    patrol = [patrol[i] for i in rng.permutation(len(patrol))]
    order = rng.permutation(len(frames))
    frames, is_plant = [frames[i] for i in order], is_plant[order]
    season, shoot = SeasonSettings(view=view), SimCamera(view)
    cv2.setNumThreads(1)
    render_s = 0.0
    for i, p in enumerate(patrol + frames):
        t1 = time.perf_counter()
        shoot.shoot(lawn, p, i * frame_s, SPEED_MPS)
        render_s += time.perf_counter() - t1
    shoot = SimCamera(view)  # the same shots again, through the JPEG round trip (timed above without it)
    images = [look(lawn, p, season, shoot, i * frame_s, SPEED_MPS) for i, p in enumerate(patrol + frames)]
    batch = np.stack([backbone.preprocess(im, view="whole") for im in images])
    patches = np.concatenate([backbone.embed_with_patches(batch[i : i + 16])[1] for i in range(0, len(batch), 16)])
    return {"patrol": patches[: len(patrol)], "frames": patches[len(patrol) :], "plant": is_plant,
            "render_ms": 1e3 * render_s / len(images), "lawn_s": drawn_s, "images": images, "n_patrol": len(patrol)}


def measure(patrol: np.ndarray, frames: np.ndarray, plant: np.ndarray) -> dict[str, object]:
    """Both yardsticks and the AUROC of one patrol and its frames (frozen memory)."""
    memory, cal = calibrated(list(patrol.astype(np.float32)))
    m, s_up = centre(cal.ravel())
    logs = np.log(np.stack([memory.judge(v.astype(np.float32)).density for v in frames]))
    rarest = logs.reshape(len(logs), -1).min(axis=1)
    held = cell_measure(patrol, frames, plant)
    return {"tau_median": m, "tau_sigma_up": s_up, "tau_below": (m - rarest) / s_up, "held_sigma": held["sigma"],
            "held_below": held["rarest_below"], "min_rho": np.exp(rarest), "plant": plant, **view_measure(logs, plant)}


def view_measure(logs: np.ndarray, plant: np.ndarray) -> dict[str, object]:
    """The held-out grass's spread split into within one view and between views, and each view's rarest cell in the former.

    Photos of many lawns (other cameras, heights, days) differ from each other by more than one
    lawn's views do; within a view the task is the robot's: a plant against the grass around it.
    ``within_sigma``: the grass views' median of each view's own MAD σ of log ρ; ``between_sigma``:
    the MAD σ of their medians; ``within_below``: each view's rarest cell below its own median, in
    ``within_sigma`` (a plant view's median is its grass's while plants hold under half its cells).
    """
    cells = logs.reshape(len(logs), -1)
    medians = np.median(cells, axis=1)
    spread = 1.4826 * np.median(np.abs(cells - medians[:, None]), axis=1)
    within = float(np.median(spread[~plant]))
    between = float(1.4826 * np.median(np.abs(medians[~plant] - np.median(medians[~plant]))))
    return {"within_sigma": within, "between_sigma": between, "within_below": (medians - cells.min(axis=1)) / within}


def pooled(parts: list[dict[str, object]], label: str, **extra) -> dict[str, object]:
    """One row: the folds' σ (mean) and every frame's rarest cell pooled."""
    plant = np.concatenate([p["plant"] for p in parts])
    row = {"data": label, **extra, "views": int(plant.size), "plant_views": int(plant.sum()),
           "tau_sigma_up": float(np.mean([p["tau_sigma_up"] for p in parts])),
           "held_sigma": float(np.mean([p["held_sigma"] for p in parts])),
           "within_sigma": float(np.mean([p["within_sigma"] for p in parts])),
           "between_sigma": float(np.mean([p["between_sigma"] for p in parts])),
           "auroc": float(np.mean([auroc(p["min_rho"][~p["plant"]], p["min_rho"][p["plant"]]) for p in parts]))}
    for key in ("tau_below", "held_below", "within_below"):
        d = np.concatenate([p[key] for p in parts])
        row[key] = {"plant_median": float(np.median(d[plant])), "plant_p10": float(np.percentile(d[plant], 10)),
                    "grass_median": float(np.median(d[~plant])), "grass_p90": float(np.percentile(d[~plant], 90))}
    return row


def photo_parts(out: Path, backbone) -> list[dict[str, object]]:
    """bench/real_photos.py's five folds, frozen, from its patch cache (the forward passes are not run again)."""
    return [measure(pp, fp, flower) for pp, fp, flower in photo_folds(out, backbone)]


#: the render cost's steps: each adds one effect to the one before (the last is the real preset)
COST_STEPS = {
    "easy (top-down)": {},
    "perspective": {"projection": "perspective"},
    "+ sun, cloud, shadow": {"projection": "perspective", "sun": True, "cloud": True, "shadow": True},
    "+ exposure and colour drift": {"projection": "perspective", "sun": True, "cloud": True, "shadow": True, "drift": True},
    "+ sensor noise": {"projection": "perspective", "sun": True, "cloud": True, "shadow": True, "drift": True, "noise": True},
    "+ motion blur (real)": {"preset": "real"},
}


def render_costs(seed: int, frames: int = 300) -> list[str]:
    """p50 and p90 ms of ``SimCamera.shoot`` per frame (455 × 256, one OpenCV thread) along a drive, each step adding an effect."""
    import cv2

    from shared.lawn import Lawn, LawnSettings, OpticsSettings, Robot, RobotSettings, SimCamera, ViewSettings

    cv2.setNumThreads(1)
    lawn = Lawn.generate(LawnSettings(seed=seed))
    lines = ["| camera | p50 ms | p90 ms | blur, rows (p90) |", "|---|---|---|---|"]
    for name, fields in COST_STEPS.items():
        camera = SimCamera(ViewSettings(optics=OpticsSettings(seed=seed, **fields)))
        robot = Robot(RobotSettings(seed=seed), lawn.width_m, lawn.height_m)
        ms, blur = [], []
        for i in range(frames):
            robot.step(0.5)
            t0 = time.perf_counter()
            camera.shoot(lawn, robot.pose, 0.5 * i, 0.0 if robot.turning else robot.speed_mps)
            ms.append(1e3 * (time.perf_counter() - t0))
            blur.append(camera.last.blur_px)
        lines.append(f"| {name} | {np.median(ms):.1f} | {np.percentile(ms, 90):.1f} | {np.percentile(blur, 90):.2f} |")
    return lines


def table(rows: list[dict[str, object]]) -> str:
    head = ("| data | camera | lawn | grass σ⁺ (τ rule's) | plant view's rarest cell, σ⁺ below: median (p10) | grass view's: median (p90) "
            "| held-out grass σ (MAD) | plant rarest, σ below: median (p10) | grass σ within a view / between views "
            "| plant rarest below its view's median, σ within: median (p10) | grass view's: median (p90) | AUROC | render ms/frame |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        t, h, w = r["tau_below"], r["held_below"], r["within_below"]
        cost = f"{r['render_ms']:.1f}" if "render_ms" in r else "–"
        lines.append(f"| {r['data']} | {r.get('camera', '–')} | {r.get('lawn', '–')} | {r['tau_sigma_up']:.3f} "
                     f"| {t['plant_median']:.1f} ({t['plant_p10']:.1f}) | {t['grass_median']:.1f} ({t['grass_p90']:.1f}) "
                     f"| {r['held_sigma']:.3f} | {h['plant_median']:.1f} ({h['plant_p10']:.1f}) "
                     f"| {r['within_sigma']:.3f} / {r['between_sigma']:.3f} | {w['plant_median']:.1f} ({w['plant_p10']:.1f}) "
                     f"| {w['grass_median']:.1f} ({w['grass_p90']:.1f}) | {r['auroc']:.3f} | {cost} |")
    return "\n".join(lines)


def contact_sheet(images: dict[str, list[np.ndarray]], path: Path) -> None:
    """The first three patrol views of each simulated run, one row each (for the docs)."""
    import cv2

    rows = [np.hstack([cv2.resize(im, (228, 128), interpolation=cv2.INTER_AREA) for im in ims[:3]]) for ims in images.values()]
    cv2.imwrite(str(path), np.vstack(rows))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the lawn, the views and the camera")
    parser.add_argument("--camera", nargs="+", default=["easy", "real"], choices=list(CAMERAS),
                        help="cameras to run: the presets easy and real; perspective: real's mount only; light: real's light, "
                        "blur and noise on the top-down view")
    parser.add_argument("--lawn", nargs="+", default=["easy", "real"], choices=["easy", "real"], help="lawn variety presets to run")
    parser.add_argument("--photos", action="store_true", help="measure bench/real_photos.py's photos the same way (needs its --out)")
    parser.add_argument("--photos-out", type=Path, default=ROOT / "out" / "real-photos", help="bench/real_photos.py's --out")
    parser.add_argument("--frame-s", type=float, default=FRAME_S,
                        help="seconds between the views (default 0.5, the demo's frame interval: the protocol's 138 views then span "
                        "69 s of light; 5 spans a session's 11 minutes of cloud and drift)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "sim-hardness", help="results.json, results.md, views.png")
    parser.add_argument("--cost", action="store_true", help="only the render cost per frame, each effect added in turn")
    args = parser.parse_args(argv)
    limit_threads(1)
    if args.cost:
        print("\n".join(render_costs(args.seed)))
        return 0
    from shared.backbones import load_backbone
    from shared.backbones.settings import BackboneSection

    backbone = load_backbone(BackboneSection().backbone)
    args.out.mkdir(parents=True, exist_ok=True)
    rows, sheets = [], {}
    if args.photos:
        rows.append(pooled(photo_parts(args.photos_out, backbone), "real photos (5 folds)"))
        print(table(rows[-1:]), flush=True)
    for lawn_look in args.lawn:
        for camera in args.camera:
            run = sim_views(args.seed, camera, lawn_look, backbone, args.frame_s)
            sheets[f"{lawn_look}/{camera}"] = run["images"]
            label = f"simulator, seed {args.seed}" + ("" if args.frame_s == FRAME_S else f", views {args.frame_s:g} s apart")
            rows.append(pooled([measure(run["patrol"], run["frames"], run["plant"])], label, camera=camera,
                               lawn=lawn_look, render_ms=run["render_ms"], lawn_s=run["lawn_s"]))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    (args.out / "results.md").write_text(table(rows) + "\n")
    if sheets:
        contact_sheet(sheets, args.out / "views.png")
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
