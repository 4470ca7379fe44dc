"""Rarity-map cost benchmark (issue 21): what the patches add per frame, beside the frame-only path, in one run.

Per frame of the sim's camera (455 × 256, rendered on the default lawn, JPEG round trip), one
thread as the shipped embedder and density run, CPU time (``time.process_time``) over ``--frames``
frames after a warm-up:

* embedder: the frame's vector alone (the centre crop, as before issue 21) against vector and
  patches from one forward pass (the whole view);
* density: the frame bank's decision (kNN over the patrol's 150 vectors) against the patch
  memory's rarity map (196 cells against ``memory`` patches, smoothed) and its learning step;
* planner: spots of a map with 10 spared cells into the planner and one clearance check;
* the patch kNN's variants (issue 34), side by side with the shipped one on the same frames:
  ``knn = "matmul"`` (one matrix product per frame) exact, and projected by PCA to ``--dims``
  (their agreement with the shipped map: ``bench/rarity_projection.py``).

Also CPU per metre, at the sim's 0.15 m per frame and for a clock-driven camera at 10 fps on a
mower driving 0.3 m/s (33 frames a metre).

Run: ``python bench/rarity_cost.py [--frames 100] [--dims 128 64 32] [--out docs/bench-rarity.md]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.tools.season.session import look  # noqa: E402
from services.tools.season.settings import SeasonSettings  # noqa: E402
from shared.backbones import load_backbone  # noqa: E402
from shared.density import DensitySettings, MemoryBank, limit_threads  # noqa: E402
from shared.density.patches import PatchMemory  # noqa: E402
from shared.density.settings import PatchSettings  # noqa: E402
from shared.ground import ViewModel, spots_of_cells  # noqa: E402
from shared.lawn import Lawn, LawnSettings, Robot, ViewSettings  # noqa: E402
from shared.spots import SpotPlanner  # noqa: E402


def cpu_ms(fn, n: int) -> float:
    """CPU ms per call of ``fn(i)`` over ``n`` calls."""
    t0 = time.process_time()
    for i in range(n):
        fn(i)
    return (time.process_time() - t0) / n * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--dims", type=int, nargs="+", default=[128, 64, 32])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    limit_threads(1)  # faiss's and numpy's pools, as the density service sets them
    season = SeasonSettings(lawn=LawnSettings(), view=ViewSettings())  # the easy look its figures were measured on
    backbone = load_backbone(season.backbone)
    lawn = Lawn.generate(season.lawn)
    robot = Robot(season.robot, lawn.width_m, lawn.height_m)
    frames = []
    for _ in range(150 + args.frames):
        robot.step(season.dt_s)
        frames.append(look(lawn, robot.pose, season))
    crop = [backbone.preprocess(f) for f in frames]
    whole = [backbone.preprocess(f, view="whole") for f in frames]
    n = args.frames
    for x in crop[:5]:  # warm-up
        backbone.embed(x[None])
        backbone.embed_with_patches(x[None])
    rows: list[tuple[str, str, float]] = []
    rows.append(("embedder", "vector only (centre crop, before issue 21)", cpu_ms(lambda i: backbone.embed(crop[150 + i][None]), n)))
    rows.append(("embedder", "vector + patches (whole view, one pass)", cpu_ms(lambda i: backbone.embed_with_patches(whole[150 + i][None]), n)))
    vectors, patches = [], []
    for i in range(0, len(whole), 16):
        v, p = backbone.embed_with_patches(np.stack(whole[i : i + 16]))
        vectors.append(v)
        patches.append(p)
    vectors, patches = np.concatenate(vectors), np.concatenate(patches)
    bank = MemoryBank(vectors.shape[1], DensitySettings())
    bank.add(vectors[:150])
    bank.calibrate()
    rows.append(("density", "frame decision (kNN over 150 patrol vectors)", cpu_ms(lambda i: bank.decide(vectors[150 + i]), n)))
    settings = PatchSettings()
    memory = PatchMemory(patches.shape[1:3], patches.shape[3], settings)
    for p in patches[:150]:
        memory.add_patrol(p)
    t0 = time.process_time()
    memory.calibrate()
    calibrate_s = time.process_time() - t0
    rows.append(("density", f"rarity map (196 cells against {memory.size} patches, smoothed)", cpu_ms(lambda i: memory.judge(patches[150 + i]), n)))
    rows.append(("density", "rarity map and its learning step", cpu_ms(lambda i: memory.learn(patches[150 + i], memory.judge(patches[150 + i])), n)))
    model = ViewModel()
    grid = patches.shape[1:3]
    spared = np.zeros(grid, bool)
    spared[5:7, 3:8] = True
    ahead, _ = spots_of_cells(model, spared)
    planner = SpotPlanner()

    def plan(i: int) -> None:  # the robot drives along +x, 0.15 m a frame; the spots (forward, right) land in the lawn frame
        x = 0.15 * i
        planner.add_lawn(np.column_stack([ahead[:, 0] + x, ahead[:, 1], ahead[:, 2]]), 0.1 * i)
        planner.clear_at(x, 0.0, 0.1 * i, 0.0)

    rows.append(("actuator", "spot planner: a map's spots in, one clearance check", cpu_ms(plan, n)))
    knn_rows = []
    kinds = [("faiss", None), ("matmul", None)] + [("matmul", d) for d in args.dims]
    memories = {}
    for knn, d in kinds:
        mem = PatchMemory(patches.shape[1:3], patches.shape[3], settings.model_copy(update={"knn": knn, "project": d}))
        for p in patches[:150]:
            mem.add_patrol(p)
        t0 = time.process_time()
        mem.calibrate()
        memories[(knn, d)] = (mem, time.process_time() - t0)
    for _ in range(2):  # interleaved rounds: every variant meets the same load on the shared cores
        for key, (mem, cal_s) in memories.items():
            knn_rows.append((key, cpu_ms(lambda i, m=mem: m.judge(patches[150 + i]), n), cal_s))
    before = rows[0][2] + rows[2][2]
    after = rows[1][2] + rows[2][2] + rows[4][2] + rows[5][2]  # the core still decides the frame too
    lines = [f"{n} frames of the sim's 455 × 256 view, one thread, CPU ms per frame (other work may share the cores)", "",
             "| process | path | CPU ms / frame |", "|---|---|---|"]
    lines += [f"| {p} | {what} | {ms:.2f} |" for p, what, ms in rows]
    lines += ["", f"Patch memory calibration (once, end of patrol): {calibrate_s:.2f} s CPU.", "",
              "| path | CPU ms / frame | s / m at 0.15 m a frame | s / m at 10 fps, 0.3 m/s |", "|---|---|---|---|",
              f"| frame only (before issue 21) | {before:.1f} | {before / 0.15 / 1e3:.3f} | {before * 10 / 0.3 / 1e3:.2f} |",
              f"| rarity map (default) | {after:.1f} | {after / 0.15 / 1e3:.3f} | {after * 10 / 0.3 / 1e3:.2f} |"]
    lines += ["", f"The patch kNN's variants (issue 34): the rarity map of the same {n} frames against the same patrol's "
              f"memory, two interleaved rounds (each round's CPU ms / frame):", "",
              "| knn | dimensions | rarity map CPU ms / frame | vs faiss exact | calibration s CPU |", "|---|---|---|---|---|"]
    by_key: dict[tuple[str, int | None], list[float]] = {}
    for key, ms, _ in knn_rows:
        by_key.setdefault(key, []).append(ms)
    base = min(by_key[("faiss", None)])
    for (knn, d), ms in by_key.items():
        dims = f"PCA {d}" if d else f"{patches.shape[3]} (exact)"
        lines.append(f"| {knn} | {dims} | {' / '.join(f'{m:.2f}' for m in ms)} | {base / min(ms):.1f}× | {memories[(knn, d)][1]:.2f} |")
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
