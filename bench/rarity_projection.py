"""Does a cheaper patch kNN decide as today's does (issue 34)? Agreement of the rarity map, exact against cheaper.

Variants of ``PatchSettings`` (everything else the shipped defaults): today's ``knn = "faiss"``
exact (the reference), ``knn = "matmul"`` exact, and ``matmul`` with the memory projected by PCA
to ``--dims``. Each builds its own memory from the same patrol and judges the same views, frozen
(judge only) and sequential (judge, then learn from its own map, as the density core does).
Agreement is the share of cells spared alike and of frames decided alike (``spare``/``mow``);
"exact's spares kept" is the share of the cells the reference spared that the variant spares too
(most cells are mown by both, so the first share alone flatters).

Data:

* real photos: the folds ``bench/real_photos.py`` laid out under ``out/real-photos/folds``
  (patrol photos → memory, the fold's frames judged), their patches read from its cache;
* simulator: seeds 0 and 1, the default lawn and camera, week 0's drive: ``--views`` patrol
  views, then ``--views`` views judged.

Run: ``python bench/rarity_projection.py [--dims 128 64 32] [--views 200] [--out docs/bench-rarity-agreement.md]``
(after ``python bench/real_photos.py --rebuild-only`` if ``out/real-photos`` is missing).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from shared.density import limit_threads  # noqa: E402
from shared.density.patches import PatchMemory  # noqa: E402
from shared.density.settings import PatchSettings  # noqa: E402


def variants(dims: list[int]) -> dict[str, PatchSettings]:
    base = PatchSettings()
    out = {"faiss, exact (today)": base, "matmul, exact": base.model_copy(update={"knn": "matmul"})}
    out |= {f"matmul, PCA {d}": base.model_copy(update={"knn": "matmul", "project": d}) for d in dims}
    return out


def judge_all(settings: PatchSettings, patrol: np.ndarray, views: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """mode → ((v, gh, gw) spared, (v,) frame spared, CPU ms per judge) for ``views`` (v, gh, gw, c) against ``patrol``'s memory."""
    memory = PatchMemory(patrol.shape[1:3], patrol.shape[3], settings)
    for p in patrol:
        memory.add_patrol(p)
    memory.calibrate()
    frozen_state = memory.state()
    out = {}
    for mode in ("frozen", "sequential"):
        mem = PatchMemory.from_state(frozen_state, settings)
        spared, frame, cpu = [], [], 0.0
        for v in views:
            t0 = time.process_time()
            verdict = mem.judge(v)
            cpu += time.process_time() - t0
            spared.append(verdict.spared)
            frame.append(verdict.action == "spare")
            if mode == "sequential":
                mem.learn(v, verdict)
        out[mode] = (np.stack(spared), np.asarray(frame), cpu / len(views) * 1e3)
    return out


def real_sets(root: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    from services.tools.evaluate.patch_cache import patches_of
    from shared.backbones import load_backbone
    from shared.backbones.settings import BackboneSection

    folds = sorted((root / "folds").glob("f*"))
    if not folds:
        raise SystemExit(f"no folds under {root / 'folds'}: run python bench/real_photos.py first")
    backbone = load_backbone(BackboneSection().backbone)
    out = []
    for fold in folds:
        patrol, frames = fold / "patrol", fold / "frames"
        pp = patches_of(patrol, sorted(p.name for p in patrol.iterdir()), backbone, root / "cache")
        fp = patches_of(frames, sorted(p.name for p in frames.iterdir()), backbone, root / "cache")
        out.append((f"real photos, fold {fold.name[1:]}", pp, fp))
    return out


def sim_set(seed: int, views: int) -> tuple[str, np.ndarray, np.ndarray]:
    import torch

    from services.tools.season.runner import initial_lawn
    from services.tools.season.session import look, week_robot
    from services.tools.season.settings import SeasonSettings
    from shared.backbones import load_backbone
    from shared.lawn import LawnSettings, ViewSettings

    torch.set_num_threads(1)
    season = SeasonSettings(seed=seed, lawn=LawnSettings(), view=ViewSettings())  # the easy look its figures were measured on
    backbone = load_backbone(season.backbone)
    lawn = initial_lawn(season)
    robot = week_robot(season, 0, lawn)
    frames = []
    for _ in range(2 * views):
        robot.step(season.dt_s)
        frames.append(backbone.preprocess(look(lawn, robot.pose, season), view="whole"))
    patches = np.concatenate([backbone.embed_with_patches(np.stack(frames[i : i + 16]))[1] for i in range(0, len(frames), 16)])
    return f"simulator, seed {seed}", patches[:views], patches[views:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, nargs="+", default=[128, 64, 32])
    parser.add_argument("--views", type=int, default=200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--real", type=Path, default=ROOT / "out" / "real-photos")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    limit_threads(1)
    sets = real_sets(args.real) + [sim_set(s, args.views) for s in args.seeds]
    kinds = variants(args.dims)
    lines = ["| data | views judged | mode | variant | cells alike | exact's spares kept | frames alike | cells spared (share) | frames spared | judge CPU ms |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    pooled: dict[tuple[str, str, str], list[np.ndarray]] = {}
    for name, patrol, views in sets:
        results = {k: judge_all(s, patrol, views) for k, s in kinds.items()}
        ref = results["faiss, exact (today)"]
        for mode in ("frozen", "sequential"):
            for k, res in results.items():
                cells, frames, ms = res[mode]
                same_cells, same_frames = cells == ref[mode][0], frames == ref[mode][1]
                group = "real photos" if name.startswith("real") else "simulator"
                kept = (cells & ref[mode][0]).sum() / max(1, ref[mode][0].sum())
                acc = pooled.setdefault((group, mode, k), [np.zeros(0), np.zeros(0), 0, 0])
                acc[0] = np.concatenate([acc[0], same_cells.ravel()])
                acc[1] = np.concatenate([acc[1], same_frames])
                acc[2] += int((cells & ref[mode][0]).sum())
                acc[3] += int(ref[mode][0].sum())
                lines.append(f"| {name} | {len(views)} | {mode} | {k} | {same_cells.mean():.2%} | {kept:.2%} | {same_frames.mean():.2%} | "
                             f"{cells.mean():.2%} | {frames.mean():.2%} | {ms:.2f} |")
        print(f"{name}: done", flush=True)
    summary = ["| data | mode | variant | cells alike | exact's spares kept | frames alike |", "|---|---|---|---|---|---|"]
    summary += [f"| {g} | {m} | {k} | {c.mean():.2%} | {both / max(1, ref_n):.2%} | {f.mean():.2%} |"
                for (g, m, k), (c, f, both, ref_n) in pooled.items()]
    text = "\n".join(["Pooled (every fold / seed):", "", *summary, "", "Per data set:", "", *lines])
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
