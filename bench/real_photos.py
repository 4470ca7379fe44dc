"""Real photos in the loop (issue 31 item 2): the frame decision and the rarity map on real lawn photos.

The photos come from public GitHub repositories at pinned commits (``MANIFEST``: repository, commit,
folder, the files picked, role, licence). None of them is committed here: the bench rebuilds them
from local snapshots of those repositories into ``--out`` (default ``out/real-photos/``, git-ignored),
with an ``ATTRIBUTION.txt`` for the photos whose licence asks for one. A missing snapshot is an
error that says how to get it.

Protocol (the issue's: a patrol of ~50 grass photos and 6 dandelions, then held-out photos):

* the grass photos are split into ``--folds`` folds (seeded); fold f's patrol is every grass photo
  outside fold f plus the same 6 patrol dandelions, its frames are fold f's grass photos and every
  flower photo not in the patrol, in a seeded random order (which ``--sequential`` follows);
* each fold runs ``biomow evaluate`` twice at the shipped defaults (EfficientNet-Lite0, the
  ``[density]`` and ``[patches]`` defaults): frozen, and ``--sequential``;
* from the CSVs: AUROC of grass vs flower photos ranked by the frame's ρ and by the map's rarest
  cell ρ (``map_min_rho``), the share of flower photos spared and of grass photos mown, by the frame
  decision and by the map's;
* the grass's own spread (the simulator's yardstick, issue 31 item 3): per fold, the held-out grass
  photos' cells (the frozen map's smoothed ρ, the ``by_position`` offset off) give a median and a
  MAD-based σ of log ρ; each flower photo's rarest cell is (median − log ρ_min) / σ deviations below
  it (reported: median and p10 over the flower photos, with the same for the grass photos' rarest
  cells and where τ sits). The frame's ρ gets the same measure;
* the map's τ by grass-deviation at other z (``--map-z``, frozen), beside the shipped rule.

Run: ``python bench/real_photos.py [--mirror /work/.mirror] [--out out/real-photos] [--folds 5]
[--seed 0] [--map-z 3 4 5] [--plot docs/real-photos-rho.png]`` (5.5 min cold on two shared cores:
148 photos, 25 ``biomow evaluate`` runs; the forward passes stay cached under ``--out``/cache).
Results: ``results.json`` and ``results.md`` in ``--out``, written up in docs/real-photos.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.real_photos_sources import DEFAULT_MIRROR, MANIFEST, Photo, SnapshotMissing, rebuild  # noqa: E402

#: MAD → σ for a normal distribution
MAD_SIGMA = 1.4826

#: dandelions in the patrol, as in the issue's held-back photos (drawn from the dandelions of both sources)
PATROL_FLOWERS = 6


# -- the protocol -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Fold:
    """One fold: its patrol and its frames (frames in the order the robot meets them)."""

    index: int
    patrol: tuple[Photo, ...]
    frames: tuple[Photo, ...]


def make_folds(photos: list[Photo], folds: int, seed: int) -> tuple[list[Fold], list[Photo]]:
    """The seeded split: grass in ``folds`` folds, the same patrol dandelions in every fold.

    Returns:
        the folds, and the patrol dandelions.
    """
    rng = random.Random(seed)
    grass = [p for p in photos if p.role == "grass"]
    flowers = [p for p in photos if p.role == "flower"]
    rng.shuffle(grass)
    dandelions = sorted((p for p in flowers if p.source.kind == "dandelion"), key=lambda p: p.name)
    in_patrol = rng.sample(dandelions, PATROL_FLOWERS)
    held_flowers = [p for p in flowers if p not in in_patrol]
    out = []
    for f in range(folds):
        held_grass = grass[f::folds]
        patrol = tuple(p for p in grass if p not in held_grass) + tuple(in_patrol)
        frames = held_grass + held_flowers
        random.Random(seed * 1000 + f).shuffle(frames)
        out.append(Fold(f, patrol, tuple(frames)))
    return out, in_patrol


def lay_out(fold: Fold, photos_dir: Path, fold_dir: Path) -> tuple[Path, Path, dict[str, Photo]]:
    """The fold's ``patrol/`` and ``frames/`` folders (hard links, else copies; frames numbered in order).

    Returns:
        (patrol folder, frames folder, frame file name → photo).
    """
    patrol_dir, frames_dir = fold_dir / "patrol", fold_dir / "frames"
    shutil.rmtree(fold_dir, ignore_errors=True)
    patrol_dir.mkdir(parents=True)
    frames_dir.mkdir(parents=True)
    names = {}
    for folder, items, numbered in ((patrol_dir, fold.patrol, False), (frames_dir, fold.frames, True)):
        for i, photo in enumerate(items):
            name = f"{i:03d}_{photo.name}" if numbered else photo.name
            src, dst = photos_dir / photo.name, folder / name
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
            if numbered:
                names[name] = photo
    return patrol_dir, frames_dir, names


def evaluate(patrol: Path, frames: Path, out_csv: Path, cache: Path, sequential: bool,
             sets: tuple[str, ...] = ()) -> tuple[list[dict[str, str]], float, str]:
    """``biomow evaluate`` (shipped defaults unless ``sets``: ``--set`` pairs); its CSV rows, wall time and summary lines."""
    cmd = [sys.executable, "-m", "services.cli", "evaluate", "--patrol", str(patrol), "--frames", str(frames),
           "--out", str(out_csv), "--cache", str(cache), "--no-progress"] + (["--sequential"] if sequential else [])
    for pair in sets:
        cmd += ["--set", pair]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"biomow evaluate failed ({done.returncode}): {done.stderr.strip() or done.stdout.strip()}")
    with out_csv.open(newline="") as f:
        return list(csv.DictReader(f)), seconds, done.stdout.strip()


# -- measures (pure) --------------------------------------------------------------------------
def auroc(grass: np.ndarray, flowers: np.ndarray) -> float:
    """P(a flower photo's ρ < a grass photo's ρ), ties counting half: 1 ranks every flower rarer.

    Args:
        grass: (n,) ρ of grass photos; flowers: (m,) ρ of flower photos.
    """
    g, f = np.asarray(grass, float)[None, :], np.asarray(flowers, float)[:, None]
    return float(((f < g).sum() + 0.5 * (f == g).sum()) / (g.size * f.size))


def robust_centre(log_rho: np.ndarray) -> tuple[float, float, float]:
    """(median, σ, σ⁺) of log ρ: σ = 1.4826 · MAD, σ⁺ the same over the half above the median (the τ rule's)."""
    x = np.asarray(log_rho, float).ravel()
    m = float(np.median(x))
    return m, MAD_SIGMA * float(np.median(np.abs(x - m))), MAD_SIGMA * float(np.median(x[x >= m] - m))


def below(log_rho: np.ndarray, median: float, sigma: float) -> np.ndarray:
    """How many σ below ``median`` each log ρ lies (positive: rarer than the grass's typical)."""
    return (median - np.asarray(log_rho, float)) / sigma


def cell_measure(patrol_patches: np.ndarray, frame_patches: np.ndarray, is_flower: np.ndarray) -> dict[str, object]:
    """The rarity map's cells in the grass's own spread, frozen (issue 31 item 3).

    Args:
        patrol_patches: (n, gh, gw, c) the patrol photos' patch features.
        frame_patches: (m, gh, gw, c) the frames'.
        is_flower: (m,) bool.

    Returns:
        median, σ (MAD) and σ⁺ of the held-out grass cells' log ρ; per photo the rarest cell's
        deviations below the median (in σ); τ's; and each photo's smallest ρ (to check against the CSV).
    """
    from services.tools.evaluate.modes import judge_maps, patch_memory
    from shared.density.settings import PatchSettings

    memory = patch_memory(patrol_patches, PatchSettings())
    maps = np.stack([v.density for v in judge_maps(memory, frame_patches, "frozen")])
    log = np.log(maps)
    m, sigma, sigma_up = robust_centre(log[~is_flower])
    rarest = log.reshape(len(log), -1).min(axis=1)
    return {"median": m, "sigma": sigma, "sigma_up": sigma_up, "tau_below": float(below(np.log(memory.tau), m, sigma)),
            "rarest_below": below(rarest, m, sigma), "min_rho": np.exp(rarest)}


def shares(rows: list[dict[str, str]], roles: list[str], column: str) -> tuple[float, float]:
    """(share of flower photos spared, share of grass photos mown) by ``column`` (``action`` or ``map_action``)."""
    flowers = [r[column] == "spare" for r, role in zip(rows, roles) if role == "flower"]
    grass = [r[column] == "mow" for r, role in zip(rows, roles) if role == "grass"]
    return float(np.mean(flowers)), float(np.mean(grass))


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def _span(values: list[float], fmt: str = "{:.3f}") -> str:
    return f"{fmt.format(np.mean(values))} ({fmt.format(min(values))}–{fmt.format(max(values))})"


# -- the run ----------------------------------------------------------------------------------
def run(mirror: Path, out: Path, folds: int, seed: int, plot: Path | None, map_z: tuple[float, ...] = (),
        sets: tuple[str, ...] = ()) -> dict[str, object]:
    t_start = time.perf_counter()
    photos_dir, cache = out / "photos", out / "cache"
    photos, credits = rebuild(mirror, photos_dir)
    (out / "ATTRIBUTION.txt").write_text(
        "Photos under CC BY 2.0 (https://creativecommons.org/licenses/by/2.0/), as their source credits them:\n"
        + "\n".join(credits) + "\n")
    t_rebuilt = time.perf_counter()
    fold_list, in_patrol = make_folds(photos, folds, seed)

    from services.tools.evaluate.patch_cache import patches_of
    from shared.backbones import load_backbone
    from shared.backbones.settings import BackboneSection

    backbone = None
    per_fold, timings = [], []
    pooled: dict[str, list] = {"frame_below": [], "cell_below": []}
    for fold in fold_list:
        patrol_dir, frames_dir, names = lay_out(fold, photos_dir, out / "folds" / f"f{fold.index}")
        result = {"fold": fold.index, "patrol": len(fold.patrol), "frames": len(fold.frames),
                  "grass_held": sum(p.role == "grass" for p in fold.frames)}
        for mode in ("frozen", "sequential"):
            rows, seconds, summary = evaluate(patrol_dir, frames_dir, out / "folds" / f"f{fold.index}" / f"{mode}.csv",
                                              cache, mode == "sequential", sets)
            timings.append(seconds)
            photos_of = [names[Path(r["path"]).name] for r in rows]
            roles = [p.role for p in photos_of]
            rho = np.array([float(r["density"]) for r in rows])
            cell = np.array([float(r["map_min_rho"]) for r in rows])
            flower = np.array([ro == "flower" for ro in roles])
            res = {"summary": summary, "seconds": seconds,
                   "auroc_frame": auroc(rho[~flower], rho[flower]), "auroc_map": auroc(cell[~flower], cell[flower])}
            res["frame_flowers_spared"], res["frame_grass_mown"] = shares(rows, roles, "action")
            res["map_flowers_spared"], res["map_grass_mown"] = shares(rows, roles, "map_action")
            by_source = {}
            for key in sorted({p.source.key for p in photos_of if p.role == "flower"}):
                pick = np.array([p.source.key == key for p in photos_of])
                sub = [r for r, s in zip(rows, pick) if s]
                by_source[key] = {
                    "n": int(pick.sum()),
                    "auroc_frame": auroc(rho[~flower], rho[pick]), "auroc_map": auroc(cell[~flower], cell[pick]),
                    "frame_spared": float(np.mean([r["action"] == "spare" for r in sub])),
                    "map_spared": float(np.mean([r["map_action"] == "spare" for r in sub])),
                }
            res["by_source"] = by_source
            if mode == "frozen":
                # the grass's own spread: frame ρ from the CSV, cells from the cached patches
                m, s, s_up = robust_centre(np.log(rho[~flower]))
                tau = float(rows[0]["tau"])
                res["frame_spread"] = {"median": m, "sigma": s, "sigma_up": s_up, "tau_below": float(below(np.log(tau), m, s))}
                pooled["frame_below"] += [(float(d), p.source.key, p.role) for d, p in zip(below(np.log(rho), m, s), photos_of)]
                if backbone is None:
                    backbone = load_backbone(BackboneSection().backbone)
                patrol_names = sorted(p.name for p in fold.patrol)
                frame_names = [Path(r["path"]).name for r in rows]
                pp = patches_of(patrol_dir, patrol_names, backbone, cache)
                fp = patches_of(frames_dir, frame_names, backbone, cache)
                cm = cell_measure(pp, fp, flower)
                if not np.allclose(cm["min_rho"], cell, rtol=1e-3):
                    raise RuntimeError(f"fold {fold.index}: the rarest cells measured here differ from biomow evaluate's CSV")
                res["cell_spread"] = {k: cm[k] for k in ("median", "sigma", "sigma_up", "tau_below")}
                pooled["cell_below"] += [(float(d), p.source.key, p.role) for d, p in zip(cm["rarest_below"], photos_of)]
            result[mode] = res
        result["map_z"] = {}
        for z in map_z:  # the map's τ by grass-deviation at other z (frozen), beside the shipped rule
            rows, seconds, _ = evaluate(patrol_dir, frames_dir, out / "folds" / f"f{fold.index}" / f"frozen-z{z:g}.csv", cache,
                                        False, ("patches.tau.rule=grass-deviation", f"patches.tau.z={z:g}"))
            timings.append(seconds)
            roles = [names[Path(r["path"]).name].role for r in rows]
            spared, mown = shares(rows, roles, "map_action")
            result["map_z"][f"{z:g}"] = {"flowers_spared": spared, "grass_mown": mown}
        per_fold.append(result)
        print(f"fold {fold.index}: patrol {len(fold.patrol)}, frames {len(fold.frames)}: "
              f"AUROC frame {result['frozen']['auroc_frame']:.3f} map {result['frozen']['auroc_map']:.3f} (frozen)", flush=True)

    def below_stats(entries, role, keys=None):
        d = np.array([e[0] for e in entries if e[2] == role and (keys is None or e[1] in keys)])
        return {"n": int(d.size), "median": float(np.median(d)), "p10": float(np.percentile(d, 10)),
                "p90": float(np.percentile(d, 90)), "share_ge_6": float(np.mean(d >= 6.0))}

    spread = {}
    for level in ("frame", "cell"):
        entries = pooled[f"{level}_below"]
        per = [r["frozen"][f"{level}_spread"] for r in per_fold]
        spread[level] = {
            "sigma": [s["sigma"] for s in per], "sigma_up": [s["sigma_up"] for s in per], "tau_below": [s["tau_below"] for s in per],
            "flowers": below_stats(entries, "flower"),
            "grass": below_stats(entries, "grass"),
            "by_source": {k: below_stats(entries, "flower", {k}) for k in ("gd", "td", "ty")},
        }
    t_end = time.perf_counter()
    results = {
        "photos": {s.key: len(s.picked) for s in MANIFEST},
        "patrol_flowers": [p.name for p in in_patrol],
        "folds": per_fold, "spread": spread, "seed": seed, "map_z": list(map_z),
        "seconds": {"rebuild": t_rebuilt - t_start, "evaluate_runs": timings, "total": t_end - t_start},
        "manifest": [{"key": s.key, "repo": s.repo, "commit": s.commit, "folder": s.folder, "role": s.role,
                      "kind": s.kind, "licence": s.licence, "redistributable": s.redistributable, "photos": len(s.picked)}
                     for s in MANIFEST],
    }
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    (out / "results.md").write_text(report(results))
    if plot is not None:
        draw(pooled, spread, plot)
    return results


def report(results: dict[str, object]) -> str:
    """The Markdown tables of a run."""
    folds = results["folds"]
    lines = [f"{len(folds)} folds; per fold: patrol {folds[0]['patrol']} photos "
             f"({folds[0]['patrol'] - PATROL_FLOWERS} grass + {PATROL_FLOWERS} dandelions), "
             f"frames {min(f['frames'] for f in folds)}–{max(f['frames'] for f in folds)}. "
             "AUROC: mean over folds (min–max); shares: flowers averaged over folds, grass pooled (each photo held out once).", ""]
    lines += ["| mode | decision | AUROC (grass vs flowers) | flower photos spared | grass photos mown |", "|---|---|---|---|---|"]
    for mode in ("frozen", "sequential"):
        for level, col in (("frame (ρ)", "frame"), ("rarity map (rarest cell ρ)", "map")):
            au = [f[mode][f"auroc_{col}"] for f in folds]
            spared = [f[mode][f"{col}_flowers_spared"] for f in folds]
            mown_n = sum(f[mode][f"{col}_grass_mown"] * f["grass_held"] for f in folds)
            grass_n = sum(f["grass_held"] for f in folds)
            lines.append(f"| {mode} | {level} | {_span(au)} | {_pct(np.mean(spared))} | {_pct(mown_n / grass_n)} ({grass_n}) |")
    if results["map_z"]:
        lines += ["", "| rarity map, frozen, τ by grass-deviation at | flower photos spared | grass photos mown |", "|---|---|---|"]
        grass_n = sum(f["grass_held"] for f in folds)
        for z in results["map_z"]:
            key = f"{z:g}"
            spared = np.mean([f["map_z"][key]["flowers_spared"] for f in folds])
            mown = sum(f["map_z"][key]["grass_mown"] * f["grass_held"] for f in folds) / grass_n
            lines.append(f"| z = {key} | {_pct(spared)} | {_pct(mown)} |")
    lines += ["", "| flowers | n | AUROC frame | AUROC map | spared by frame | spared by map |", "|---|---|---|---|---|---|"]
    names = {"gd": "dandelions, same scrape as the grass (greenr)", "td": "dandelions, Flickr (TF flowers)", "ty": "daisies, Flickr (TF flowers)"}
    for mode in ("frozen", "sequential"):
        for key, label in names.items():
            rows = [f[mode]["by_source"][key] for f in folds]
            lines.append(f"| {label}, {mode} | {rows[0]['n']} | {_span([r['auroc_frame'] for r in rows])} | "
                         f"{_span([r['auroc_map'] for r in rows])} | {_pct(np.mean([r['frame_spared'] for r in rows]))} | "
                         f"{_pct(np.mean([r['map_spared'] for r in rows]))} |")
    lines += ["", "σ below the held-out grass's median log ρ, in its own σ (MAD); per photo its ρ (frame) or its rarest cell's (map).", "",
              "| level | σ of grass log ρ (MAD) | σ⁺ (upper half, as the τ rule reads it) | τ lies (σ below) | "
              "flower photos: median | p10 | share ≥ 6 σ | grass photos: median | p90 |",
              "|---|---|---|---|---|---|---|---|---|"]
    for level, label in (("frame", "frame ρ"), ("cell", "map cells")):
        s = results["spread"][level]
        lines.append(f"| {label} | {_span(s['sigma'])} | {_span(s['sigma_up'])} | {_span(s['tau_below'], '{:.1f}')} | "
                     f"{s['flowers']['median']:.1f} | {s['flowers']['p10']:.1f} | {_pct(s['flowers']['share_ge_6'])} | "
                     f"{s['grass']['median']:.1f} | {s['grass']['p90']:.1f} |")
    lines += ["", "| level | flowers | photo-judgements | median σ below | p10 |", "|---|---|---|---|---|"]
    for level in ("frame", "cell"):
        for key, label in names.items():
            b = results["spread"][level]["by_source"][key]
            lines.append(f"| {level} | {label} | {b['n']} | {b['median']:.1f} | {b['p10']:.1f} |")
    sec = results["seconds"]
    lines += ["", f"Time: rebuild {sec['rebuild']:.1f} s; {len(sec['evaluate_runs'])} biomow evaluate runs "
              f"{sum(sec['evaluate_runs']):.0f} s ({min(sec['evaluate_runs']):.0f}–{max(sec['evaluate_runs']):.0f} s each); "
              f"total {sec['total']:.0f} s."]
    return "\n".join(lines) + "\n"


def draw(pooled: dict[str, list], spread: dict[str, object], path: Path) -> None:
    """Histograms of how far below the held-out grass's median each photo lies, in its own σ (no photo drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, level, title in ((axes[0], "frame", "frame decision: the photo's ρ"),
                             (axes[1], "cell", "rarity map: the photo's rarest cell")):
        entries = pooled[f"{level}_below"]
        grass = [d for d, _, role in entries if role == "grass"]
        flowers = [d for d, _, role in entries if role == "flower"]
        hi = max(max(grass), max(flowers))
        lo = min(min(grass), min(flowers))
        bins = np.linspace(lo, hi, 40)
        ax.hist(grass, bins=bins, alpha=0.6, density=True, label=f"grass photos, held out ({len(grass)})", color="#3a7d2c")
        ax.hist(flowers, bins=bins, alpha=0.6, density=True, label=f"flower photos ({len(flowers)} over the folds)", color="#e0a800")
        tau = float(np.mean(spread[level]["tau_below"]))
        ax.axvline(tau, color="k", ls="--", lw=1, label=f"τ (mean over folds): {tau:.1f} σ")
        ax.set_xlabel("σ below the held-out grass's median log ρ  (right = rarer)")
        ax.set_title(title, fontsize=10)
        ax.set_ylim(0, ax.get_ylim()[1] * 1.45)
        ax.legend(fontsize=8, loc="upper center", ncol=2)
    axes[0].set_ylabel("density of photos")
    fig.suptitle("Real photos, frozen patrol bank, shipped defaults (bench/real_photos.py)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mirror", type=Path, default=DEFAULT_MIRROR,
                        help="folder holding the repositories' snapshots (owner+name/repo, or plain clones named by repository)")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "real-photos", help="where the photos, CSVs and results go (not committed)")
    parser.add_argument("--folds", type=int, default=5, help="grass folds: each grass photo is held out once")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", type=Path, default=None, help="draw the σ-below histograms to this PNG")
    parser.add_argument("--map-z", type=float, nargs="*", default=[3.0, 4.0, 5.0],
                        help="also run the frozen map with τ by grass-deviation at these z (the shipped rule runs anyway)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                        help="a density setting for every run, e.g. --set density.learn_margin=1.5 (default: the shipped ones)")
    parser.add_argument("--rebuild-only", action="store_true", help="rebuild the photos and stop")
    args = parser.parse_args(argv)
    try:
        if args.rebuild_only:
            photos, _ = rebuild(args.mirror, args.out / "photos")
            print(f"rebuilt {len(photos)} photos in {args.out / 'photos'}")
            return 0
        results = run(args.mirror, args.out, args.folds, args.seed, args.plot, tuple(args.map_z), tuple(args.sets))
    except (SnapshotMissing, FileNotFoundError) as exc:
        print(f"bench/real_photos.py: {exc}", file=sys.stderr)
        return 2
    print(report(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
