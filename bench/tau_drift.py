"""Why one z of the rarity map's τ does not fit the simulator and real photos (issue 31 item 1).

The grass-deviation rule puts τ z robust deviations (σ⁺, read above the median) below the patrol's
typical cell log ρ. z = 6 was chosen on the simulator's demo; on real photos z ≈ 2 is needed. This
bench measures both with the same yardstick — how many σ⁺ of the patrol's calibration cells a
view's second-rarest cell lies below their median (``min_cells = 2`` cells decide a view):

* **real photos** (bench/real_photos.py's folds, forward passes from its cache): the share of
  flower photos spared and of grass photos mown, frozen, for τ by ``grass-deviation`` and
  ``view-deviation`` at several z;
* **a demo recording** (``biomow demo --seed N --out DIR``): the patch memory built from its patrol
  as the density builds it, then every mowing view judged against that memory as the patrol left
  it, with each cell's truth from the lawn drawn again from the seed. Reported per stretch of the
  run: the grass views' second-rarest cell, and the share of plant and grass cells below τ at z.

A frozen memory on purpose: it shows how far the lawn moves from what the patrol saw, which is
what τ has to allow for when the live memory does not follow (the live demo's figures come from
bench/spots_curve.py).

Run: ``python bench/tau_drift.py [--photos] [--demo out/demo-s0:0[=LABEL] ...] [--plot docs/tau-drift.png]``
(about a minute per demo and for the photos on one core; the photos need bench/real_photos.py's
``out/real-photos`` with its cache). Written up in docs/real-photos.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.real_photos import MAD_SIGMA, lay_out, make_folds  # noqa: E402
from bench.real_photos_sources import DEFAULT_MIRROR, rebuild  # noqa: E402
from bench.spots_curve import demo_sim, read_recording  # noqa: E402
from shared.density import limit_threads  # noqa: E402
from shared.density.patches import PatchMemory  # noqa: E402
from shared.density.settings import PatchSettings  # noqa: E402

#: mowing-frame stretches of a demo run (the demo mows 1350 frames)
STRETCHES = ((0, 100), (100, 300), (300, 700), (700, 1350))
Z_CELLS = (1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
Z_VIEWS = (1.0, 1.5, 2.0, 3.0)


def centre(log_rho: np.ndarray) -> tuple[float, float]:
    """(median, σ⁺) of log ρ: σ⁺ = 1.4826 · the median deviation above the median, as the τ rules read it."""
    m = float(np.median(log_rho))
    return m, MAD_SIGMA * float(np.median(log_rho[log_rho >= m] - m))


def second_rarest(maps: np.ndarray) -> np.ndarray:
    """(V,) each (V, gh, gw) map's second-smallest log ρ: the cell that decides a view at min_cells = 2."""
    flat = maps.reshape(len(maps), -1)
    return np.partition(flat, 1, axis=1)[:, 1]


def calibrated(patrol: list[np.ndarray]) -> tuple[PatchMemory, np.ndarray]:
    """The shipped patch memory of a patrol's (gh, gw, c) patches, and its calibration views' log maps (V, gh, gw)."""
    memory = PatchMemory(patrol[0].shape[:2], patrol[0].shape[2], PatchSettings())
    for view in patrol:
        memory.add_patrol(view)
    memory.calibrate()
    cal = np.stack([memory._map(v.astype(np.float32), view) for v, view in zip(memory._calibration, memory._calibration_view)])
    return memory, np.log(cal)


def photo_folds(out: Path, backbone=None) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """bench/real_photos.py's five folds from its patch cache: each fold's (patrol, frames) patches and which frames are flowers."""
    from services.tools.evaluate.patch_cache import patches_of
    from shared.backbones import load_backbone
    from shared.backbones.settings import BackboneSection

    photos, _ = rebuild(DEFAULT_MIRROR, out / "photos")
    folds, _ = make_folds(photos, 5, 0)
    backbone = backbone or load_backbone(BackboneSection().backbone)
    for fold in folds:
        patrol_dir, frames_dir, names = lay_out(fold, out / "photos", out / "folds" / f"f{fold.index}")
        frame_names = sorted(names)
        pp = patches_of(patrol_dir, sorted(p.name for p in fold.patrol), backbone, out / "cache")
        fp = patches_of(frames_dir, frame_names, backbone, out / "cache")
        yield pp, fp, np.array([names[n].role == "flower" for n in frame_names])


def photo_table(out: Path) -> list[str]:
    """Flower photos spared and grass photos mown (frozen) at each z, over bench/real_photos.py's five folds."""
    per_fold = []
    for pp, fp, flower in photo_folds(out):
        memory, cal = calibrated(list(pp))
        frames = np.log(np.stack([memory.judge(v).density for v in fp]))
        per_fold.append((cal, second_rarest(frames), flower))
    lines = ["| τ by | z | flower photos spared (worst fold) | grass photos mown |", "|---|---|---|---|"]
    for rule, zs in (("grass-deviation", Z_CELLS), ("view-deviation", Z_VIEWS)):
        for z in zs:
            spared, mown = [], []
            for cal, s2, flower in per_fold:
                m, s = centre(cal.ravel()) if rule == "grass-deviation" else centre(second_rarest(cal))
                tau = m - z * s
                spared.append(float(np.mean(s2[flower] <= tau)))
                mown += list(s2[~flower] > tau)
            lines.append(f"| {rule} | {z:g} | {np.mean(spared):.0%} ({min(spared):.0%}) | {np.mean(mown):.0%} |")
    return lines


def demo_drift(folder: Path, seed: int, patrol_frames: int) -> dict[str, object]:
    """A demo run's views against its patrol's memory: per stretch, where grass views and plant cells lie in σ⁺."""
    from shared.ground import cell_centres, to_lawn
    from shared.lawn import camera_model
    from shared.lawn.lawn import Lawn

    events, _ = read_recording(folder)
    sim = demo_sim(folder)
    lawn = Lawn.generate(sim.lawn.model_copy(update={"seed": seed}))
    model = camera_model(sim.view)
    views, poses, pose = [], [], None
    for kind, _, item in events:
        if kind == "pose":
            pose = item
        else:
            views.append(np.asarray(item.patches, np.float32))
            poses.append(pose)
    grid = views[0].shape[:2]
    centres = cell_centres(model, grid).reshape(-1, 2)

    def truth(p) -> np.ndarray:
        xy = to_lawn(centres, (p.x, p.y, p.heading))
        col = np.clip((xy[:, 0] / lawn.cell_m).astype(int), 0, lawn.cols - 1)
        row = np.clip((xy[:, 1] / lawn.cell_m).astype(int), 0, lawn.rows - 1)
        return (lawn.kind[row, col] > 0).reshape(grid)

    memory, cal = calibrated(views[:patrol_frames])
    cal_plant = np.stack([truth(poses[int(i)]).any() for i in memory._calibration_view])
    m, s = centre(cal.ravel())
    frames = np.log(np.stack([memory.judge(v).density for v in views[patrol_frames:]]))
    plant = np.stack([truth(p) for p in poses[patrol_frames:]])
    grass_view = ~plant.any(axis=(1, 2))
    below = (m - second_rarest(frames)) / s
    rows = []
    for a, b in STRETCHES:
        pick = slice(a, b)
        g = grass_view[pick]
        row = {"frames": f"{a}–{min(b, len(frames))}", "grass_views": int(g.sum()),
               "grass_view_below": float(np.median(below[pick][g])) if g.any() else float("nan")}
        for z in (3.0, 6.0):
            spared = frames[pick] <= m - z * s
            row[f"plant_z{z:g}"] = float(spared[plant[pick]].mean())
            row[f"grass_z{z:g}"] = float(spared[~plant[pick]].mean())
        rows.append(row)
    cal_below = (m - second_rarest(cal)) / s
    return {"seed": seed, "patrol_grass_below": float(np.median(cal_below[~cal_plant])),
            "patrol_grass_p90": float(np.quantile(cal_below[~cal_plant], 0.9)), "patrol_plant_below": float(np.median(cal_below[cal_plant])),
            "rows": rows, "series": (np.flatnonzero(grass_view), below[grass_view])}


def demo_lines(result: dict[str, object]) -> list[str]:
    lines = [f"seed {result['seed']}: the patrol's own grass views {result['patrol_grass_below']:.1f} σ⁺ below "
             f"(p90 {result['patrol_grass_p90']:.1f}), its plant views {result['patrol_plant_below']:.1f} (medians)", "",
             "| mowing frames | grass views | their 2nd-rarest cell, σ⁺ below (median) | plant cells below τ, z 3 / z 6 | grass cells below τ, z 3 / z 6 |",
             "|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['frames']} | {r['grass_views']} | {r['grass_view_below']:.1f} | {r['plant_z3']:.0%} / {r['plant_z6']:.0%} "
                     f"| {r['grass_z3']:.1%} / {r['grass_z6']:.1%} |")
    return lines


def draw(results: list[dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=120)
    for r in results:
        x, y = r["series"]
        ax.plot(x, y, ".", ms=3, alpha=0.6, label=f"{r['label']}: grass views")
    for z, style in ((3, ":"), (6, "--")):
        ax.axhline(z, color="#555555", ls=style, lw=1, label=f"τ at z = {z}")
    ax.set_xlabel("mowing frame")
    ax.set_ylabel("2nd-rarest cell, σ⁺ below the patrol's median")
    ax.set_title("Grass drifts away from the patrol's memory as the simulated lawn is mown", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photos", action="store_true", help="the z table on bench/real_photos.py's folds")
    parser.add_argument("--photos-out", type=Path, default=ROOT / "out" / "real-photos", help="bench/real_photos.py's --out")
    parser.add_argument("--demo", action="append", default=[], metavar="DIR:SEED[=LABEL]",
                        help="a biomow demo --out folder, its --seed and a label for the plot")
    parser.add_argument("--patrol", type=int, default=150, help="the demos' --patrol")
    parser.add_argument("--plot", type=Path, default=None, help="draw the demos' grass views over the run to this PNG")
    args = parser.parse_args(argv)
    limit_threads(1)
    if args.photos:
        print("\n".join(photo_table(args.photos_out)) + "\n", flush=True)
    results = []
    for spec in args.demo:
        spec, _, label = spec.partition("=")
        folder, _, seed = spec.rpartition(":")
        if not folder or not seed.isdigit():
            parser.error(f"--demo {spec!r}: give DIR:SEED, e.g. out/demo:0")
        results.append(demo_drift(Path(folder), int(seed), args.patrol) | {"label": label or f"demo seed {seed}"})
        print("\n".join(demo_lines(results[-1])) + "\n", flush=True)
    if args.plot is not None and results:
        draw(results, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
