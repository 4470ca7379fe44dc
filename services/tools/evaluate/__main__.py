"""``biomow evaluate --patrol DIR --frames DIR --out FILE.csv [--sequential]``: mow or spare, offline.

The same backbone, density settings and bank as the live pipeline: the patrol folder becomes the
memory bank and τ is calibrated on it by the configured rule. Then every frame of ``--frames`` is
decided in one of two modes (``modes``):

* ``frozen`` (default): against the patrol bank and τ as calibrated, never updated by the frames —
  the paper's real-lawn evaluation, which processed each frame independently. Frame order does not
  matter.
* ``sequential`` (``--sequential``): frame by frame in name order through the density service's
  own core (``service_core``: ``DensityCore.accept``, on a throw-away state folder, the photos 1 s
  apart, no pose), so every core setting of the file (``density.update``, ``learn_margin``, the
  rules above the density, the rarity core's learning) acts as on the robot; the summary names
  those that cannot act on a folder of photos (no poses, one session).

Beside the frame's decision, each frame gets the rarity map's (issue 21, ARCHITECTURE §4b): the
patrol photos' patch features (whole view, one more forward pass a photo, cached: ``patch_cache``)
become a patch memory with its own τ (the ``[patches]`` table of ``--config`` and ``--set
patches.*``, ``PatchSettings`` defaults without them), each frame's patches are judged against it
(ρ per cell, spared cells, the map's action) in the same mode, and the contact sheet draws the map
over each thumbnail. ``--no-heatmap`` skips it all.

Writes one CSV row per frame (path, density, tau, action, mode, and the map's map_action,
map_spared_cells, map_spared_share, map_tau, map_min_rho: empty without a map), a contact sheet PNG
of mown vs spared frames beside the CSV (its title names the mode), and prints a summary line naming
the mode, and one comparing how many frames the frame decision and the map spare.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.entrypoint import INTERRUPTED, UsageError, exit_now, output_file, progress_bar, tool_parser

COLUMNS = ["path", "density", "tau", "action", "mode"]
MAP_COLUMNS = ["map_action", "map_spared_cells", "map_spared_share", "map_tau", "map_min_rho"]


def parse_args(argv=None) -> argparse.Namespace:
    parser = tool_parser("evaluate", "Run the density service's patrol → mow decisions offline over image folders: "
        "--patrol builds the bank and calibrates τ, every image of --frames gets mow or spare. "
        "By default (mode 'frozen') every frame is decided against the frozen patrol bank, as the "
        "paper's evaluation processed each frame independently: no frame updates the bank or τ, "
        "and frame order does not matter. --sequential (mode 'sequential') instead decides the "
        "frames one by one in name order through the density service's own core (bank update by density.update, learn margin, "
        "recalibration, the rules above the density, the rarity map's learning), as the density service does on the "
        "robot, with the photos 1 s apart and no pose; the summary names the settings a folder cannot exercise. The summary line, the CSV's mode column and the contact sheet say "
        "which mode ran. Each frame also gets the rarity map's verdict (patch features of the whole photo "
        "against a patch memory of the patrol's, settings from the [patches] table and --set patches.KEY=VALUE), "
        "drawn over its thumbnail; --no-heatmap skips it.")
    parser.add_argument("--patrol", type=Path, required=True, help="folder of patrol images (the lawn's memory bank)")
    parser.add_argument("--frames", type=Path, required=True, help="folder of images to decide (name order matters only with --sequential)")
    parser.add_argument("--out", type=Path, required=True,
                        help="CSV to write (.csv is added to a name without it); the contact sheet goes beside it, same name .png")
    parser.add_argument(
        "--sequential", action="store_true",
        help="decide frames in name order through the density service's own core, which learns after each as on the "
        "robot (default: frozen patrol bank, no updates)",
    )
    parser.add_argument(
        "--no-heatmap", action="store_true",
        help="no rarity map: no patch features (one forward pass a photo fewer), no map columns filled, no heat map on the sheet",
    )
    parser.add_argument("--config", type=Path, help="density service settings file (its [density] and [patches] sections and threads are used)")
    parser.add_argument("--embedder-config", type=Path, help="embedder settings file (its [backbone] section); default EfficientNet-Lite0")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="density service override, e.g. --set density.k=50 or, for the rarity map, --set patches.k=5")
    parser.add_argument("--cache", type=Path, default=None, help="embedding cache folder (default ~/.cache/biomow/embeddings)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none either when stderr is not a terminal)")
    return parser.parse_args(argv)


def load_sections(args: argparse.Namespace):
    """The density, backbone and rarity map settings: unknown keys, and each other's file, refused."""
    from services.tools.evaluate.service_core import CoreSection
    from services.tools.evaluate.settings import PatchSection, split_overrides
    from shared.backbones.settings import BackboneSection
    from shared.config import load_settings, set_overrides
    from shared.density.settings import DensitySection

    frame_pairs, patch_pairs = split_overrides(args.set)
    density = load_settings(
        DensitySection, args.config, overrides=set_overrides(frame_pairs),
        hints={"backbone": "an embedder setting: give the embedder's settings file with --embedder-config"},
        looks_like={BackboneSection: "give it with --embedder-config; --config takes the density service's (configs/density.toml)"},
    )
    embedder = load_settings(
        BackboneSection, args.embedder_config,
        looks_like={DensitySection: "give it with --config; --embedder-config takes the embedder's (configs/embedder.toml)"},
    )
    patches = load_settings(PatchSection, args.config, overrides=set_overrides(patch_pairs)).patches
    core = load_settings(CoreSection, args.config, overrides=set_overrides(frame_pairs)) if args.sequential else None
    return density, embedder, patches, core


def check_counts(patrol_n: int, frames_n: int, k: int, args: argparse.Namespace) -> None:
    """Refuse, before any photo is embedded, folders that cannot give a decision: τ needs k+1 patrol photos.

    Raises:
        UsageError: naming the folder, the count and the fix.
    """
    if patrol_n < k + 1:
        raise UsageError(f"density.k = {k} needs at least k+1 = {k + 1} patrol images, {args.patrol} holds {patrol_n}: "
                         f"give a longer patrol or a lower k (--set density.k={max(1, patrol_n - 1)})")
    if frames_n == 0:
        raise UsageError(f"{args.frames} holds no images to decide")


def _rule_of(rule) -> str:
    """A τ rule in a few words: ``spare-share 20 %``, ``capped-deviation z=2, at most 15 %``, ``fixed 0.3``, ``patrol-mean``."""
    extra = {"spare-share": lambda r: f" {100 * r.share:g} %", "grass-deviation": lambda r: f" z={r.z:g}",
             "view-deviation": lambda r: f" z={r.z:g}", "capped-deviation": lambda r: f" z={r.z:g}, at most {100 * r.share:g} %",
             "fixed": lambda r: f" {r.value:g}"}.get(rule.rule)
    return rule.rule + (extra(rule) if extra else "")


def map_row(verdict) -> list[str]:
    """The CSV's map columns (``MAP_COLUMNS``) for one frame's RarityVerdict; empty without one."""
    if verdict is None:
        return [""] * len(MAP_COLUMNS)
    n = int(verdict.spared.sum())
    return [verdict.action, str(n), f"{n / verdict.spared.size:.4g}", f"{verdict.tau:.6g}", f"{float(verdict.density.min()):.6g}"]


def map_line(verdicts: list, actions: list[str], memory, mode: str, rule: str, seconds: float) -> str:
    """The summary line of the rarity map: how many frames it spares beside the frame decision, and its cost."""
    n = len(verdicts)
    by_map = [v.action == "spare" for v in verdicts]
    by_frame = [a == "spare" for a in actions]
    both = sum(m and f for m, f in zip(by_map, by_frame))
    cells = sum(int(v.spared.sum()) for v in verdicts) / max(1, sum(v.spared.size for v in verdicts))
    gh, gw = memory.grid
    use = "memory learns each frame's grass cells" if mode == "sequential" else "memory frozen after patrol"
    return (
        f"biomow evaluate: rarity map ({gh}x{gw} cells, τ={memory.tau:.4g} ({rule}; {memory.size} patches; {use})): "
        f"{sum(by_map)} of {n} frames spare ({100 * sum(by_map) / max(1, n):.1f} %), {100 * cells:.1f} % of the cells spared; "
        f"the frame decision spares {sum(by_frame)}: both {both}, only the map {sum(by_map) - both}, only the frame "
        f"{sum(by_frame) - both}; patches and maps {seconds:.1f} s ({1e3 * seconds / max(1, n):.0f} ms a frame)"
    )


def check(args: argparse.Namespace):
    """Everything the command line names, before torch is imported or a photo embedded (exit code 2 on a problem).

    Returns:
        The CSV's path, the settings (:func:`load_sections`) and the patrol's and frames' image counts.

    Raises:
        ConfigError, UsageError: one line naming the key, folder or file and the fix.
    """
    from shared.entrypoint import preflight
    from shared.imagefiles import count_images

    out = output_file(args.out, (".csv",))
    sections = load_sections(args)
    for folder in (args.patrol, args.frames):
        if not folder.is_dir():
            raise UsageError(f"{folder} is not a folder of images")
    preflight(sections[1])  # the embedder's weights file
    counts = count_images(args.patrol), count_images(args.frames)
    check_counts(*counts, sections[0].density.k, args)
    return out, sections, counts


def cli(argv=None) -> int:
    args = parse_args(argv)  # before the heavy imports: --help and usage errors come at once
    from shared.config import ConfigError

    try:
        out, (settings, embedder, patch_settings, core_settings), (patrol_n, frames_n) = check(args)
    except (ConfigError, UsageError) as exc:
        print(f"biomow evaluate: {exc}", file=sys.stderr)
        return 2
    import csv
    import time

    from services.tools.evaluate.contact_sheet import Tile, contact_sheet
    from services.tools.evaluate.modes import Mode, decide_frames, judge_maps, patch_memory
    from services.tools.evaluate.service_core import offline_limits, run_sequential
    from services.tools.evaluate.patch_cache import patches_of
    from shared.backbones import load_backbone
    from shared.density import BankDecision, BankTooSmall, DensityError, MemoryBank, limit_threads
    from shared.logs import setup_logging
    from shared.offline import DEFAULT_CACHE, DatasetError, embed_inputs, skipped_line

    mode: Mode = "sequential" if args.sequential else "frozen"
    cache = args.cache or DEFAULT_CACHE
    setup_logging("WARNING")
    memory, maps, no_map = None, None, None
    try:
        limit_threads(settings.threads)
        backbone = load_backbone(embedder.backbone)
        total = patrol_n + frames_n
        with progress_bar(total, "embedding", "image", off=args.no_progress) as bar:
            patrol = embed_inputs([args.patrol], backbone, cache=cache, progress=bar.update)
            frames = embed_inputs([args.frames], backbone, cache=cache, progress=bar.update)
        patrol_patches = frame_patches = None
        if not args.no_heatmap:
            t0 = time.perf_counter()
            with progress_bar(len(patrol.items) + len(frames.items), "patches (whole view)", "image", off=args.no_progress) as bar:
                patrol_patches = patches_of(args.patrol, patrol.items, backbone, cache, progress=bar.update)
                frame_patches = patches_of(args.frames, frames.items, backbone, cache, progress=bar.update)
        if mode == "sequential":
            run = run_sequential(core_settings, patrol.vectors, frames.vectors, (backbone.id, backbone.weights_hash),
                                 patrol_patches, frame_patches, None if args.no_heatmap else patch_settings)
            tau, sigma = run.tau, run.core.patrol_end["sigma_d"]  # the core's bank when its patrol ended
            decisions = [BankDecision(v.density, v.tau, a) for v, a in zip(run.verdicts, run.frame_actions)]
            rarity = run.core.rarity
            if rarity is not None and rarity.calibrated:
                memory, maps = rarity.memory, [v.rarity for v in run.verdicts]
            elif not args.no_heatmap:
                no_map = "biomow evaluate: no rarity map: too few patrol photos for the patch memory (--set patches.min_patrol_views=N, or --no-heatmap)"
        else:
            bank = MemoryBank(backbone.dim, settings.density)
            bank.add(patrol.vectors)
            tau, sigma = bank.calibrate(), bank.sigma_d()
            decisions = decide_frames(bank, frames.vectors, mode)
            if not args.no_heatmap:
                try:
                    memory = patch_memory(patrol_patches, patch_settings)
                except BankTooSmall as exc:  # the frame decisions stand without a map, as in the density service
                    no_map = f"biomow evaluate: no rarity map: {exc} (--set patches.min_patrol_views=N, or --no-heatmap)"
                else:
                    maps = judge_maps(memory, frame_patches, mode)
        map_s = time.perf_counter() - t0 if not args.no_heatmap else 0.0
    except (ConfigError, DatasetError, BankTooSmall, DensityError, UsageError, ValueError, OSError) as exc:
        print(f"biomow evaluate: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nbiomow evaluate: interrupted; what was embedded is cached: run the same command again to go on", file=sys.stderr)
        return INTERRUPTED
    verdicts = maps if maps is not None else [None] * len(decisions)
    tiles = [Tile(args.frames / name, d.density, d.tau, d.action, v) for name, d, v in zip(frames.items, decisions, verdicts)]
    with out.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS + MAP_COLUMNS)
        writer.writerows([str(t.path), f"{t.density:.6g}", f"{t.tau:.6g}", t.action, mode, *map_row(t.rarity)] for t in tiles)
    spared = sum(t.action == "spare" for t in tiles)
    d = settings.density
    share = f"{100 * spared / max(1, len(tiles)):.1f} % spared"
    aim = f", aiming at {100 * d.tau.share:g} %" if d.tau.rule == "spare-share" else ""
    rule = f"{d.tau.rule}{aim}, k={d.k}, {d.metric}"
    by_map = f"; rarity map spares {sum(v.action == 'spare' for v in maps)}" if maps is not None else ""
    sheet = contact_sheet(tiles, out.with_suffix(".png"),
                          title=f"biomow evaluate, mode {mode}: {len(tiles)} frames, {len(tiles) - spared} mow, {spared} spare "
                          f"({share}); tau = {tau:.4g} ({rule}){by_map}")
    bank_use = "bank frozen after patrol"
    if mode == "sequential":
        margin = f", learn margin {d.learn_margin:g}" if d.learn_margin is not None else ""
        bank_use = (f"the density service's core: bank updated by {d.update}{margin} after each frame; "
                    f"not exercised offline: {'; '.join(offline_limits(core_settings))}")
    print(
        f"biomow evaluate: mode={mode}: {len(tiles)} frames: {len(tiles) - spared} mow, {spared} spare "
        f"({share}); patrol {len(patrol.items)} images, σ_D={sigma:.4g}, "
        f"τ={tau:.4g} ({rule}; {bank_use}); wrote {out}, {sheet}"
    )
    if maps is not None:
        print(map_line(maps, [t.action for t in tiles], memory, mode, _rule_of(patch_settings.tau), map_s))
    if no_map:
        print(no_map, file=sys.stderr)
    if line := skipped_line("evaluate", patrol.skipped + frames.skipped):
        print(line, file=sys.stderr)
    return 0


if __name__ == "__main__":
    exit_now(cli())
