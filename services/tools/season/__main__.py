"""``biomow season --weeks N --out DIR [--strategies A,B,…] [--seed S] [--config FILE]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from shared.config import ConfigError, folder_problem
from shared.entrypoint import exit_now, progress_bar, tool_parser
from shared.logs import setup_logging

from services.tools.season.settings import BUILT_IN, DEFAULT_COMPARISON, load_season_settings

DESCRIPTION = """\
Judge mowing strategies over a season: one mowing session per week per strategy, on copies of
the same simulated lawn (6 x 4 m by default) with the same robot drive each week; between
sessions the lawn grows, flowers, sets seed and overgrows (shared.lawn.dynamics). Camera
strategies run the services' code in this process: the rendered view -> JPEG -> EfficientNet-Lite0
-> the density core (its bank kept between weeks in DIR/state/<strategy>) -> the blade rule -> the cut.

Built-in strategies: mow-all (blades always on), rewilding-zone (a fixed 10 % strip never mown),
paper (the authors' settings: one patrol, tau = patrol mean, their evolving bank, k = 10, cosine),
biomow (what biomow up ships: the blade lifts over the rarity map's spare spots, placed with the
pose, and runs only on ground fresh views have shown), biomow-nopose (the same as time holds, without a pose), biomow-spots-visual (the spots placed
with the camera's own visual odometry only, from each session's start), biomow-frame (the per-frame
decision with its spare hold), biomow-v1, oracle (the ground truth: off exactly while the disc
would touch a plant in flower or a hedgehog, toy, hose or apple), oracle-10cm, perfect-map (biomow's spots,
planner and ground rule fed a perfect map from the ground truth: the best spots can do). A TOML --config may change them or add more
(see docs/season.md).

Writes to DIR: season.csv (one row per strategy x week), season.json (the rows, the settings, the
goal check, timings), season.png (a panel per metric) and season-map-<strategy>.png (the lawn
after each week). The default comparison (5 strategies x 12 weeks) takes about half an hour on two
cores, the two camera strategies side by side (jobs = 2); strategies without a camera take seconds."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = tool_parser("season", DESCRIPTION, raw=True)
    parser.add_argument("--weeks", type=int, default=None, help="sessions, one a week (default 12)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; its season files are replaced)")
    parser.add_argument(
        "--strategies", default=None, metavar="A,B,...",
        help=f"strategies to compare, comma-separated (default {','.join(DEFAULT_COMPARISON)}; "
        f"built in: {', '.join(BUILT_IN)}, plus any the --config defines)",
    )
    parser.add_argument("--seed", type=int, default=None, help="seed of the lawn, the robot drives and the dynamics (default 0)")
    parser.add_argument("--config", type=Path, default=None, help="season settings, TOML or JSON (strategies, lawn, session length, ...)")
    parser.add_argument(
        "--photos", type=Path, default=None, metavar="DIR",
        help="compose the lawn from photos, as biomow demo --photos does: files whose path contains 'grass' tile the "
        "ground, every other image is a plant of its folder's kind (docs/lawn-simulator.md; bench/photo_lawn.py lays out "
        "the real photos this way)",
    )
    parser.add_argument(
        "--lawn", default=None, choices=("easy", "real"),
        help="how varied the simulated lawn is, as biomow demo --lawn: real (default, unless the --config names a variety): "
        "several grasses, moss, soil, leaves, clippings, plant stages, hedgehogs, toys, a hose and apples, with the passes "
        "over them counted; easy: one grass and open flowers, the fast look of the figures before 2026-12-24",
    )
    parser.add_argument(
        "--camera", default=None, choices=("easy", "real"),
        help="the simulated camera, as biomow demo --camera: real (default, unless the --config names the optics): its mount "
        "in perspective, sun, cloud, the mower's shadow, exposure drift, blur and noise; easy: the ground from straight above",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (none either when stderr is not a terminal)")
    return parser.parse_args(argv)


def _writable(out: Path) -> str | None:
    """None when ``out`` can be created and written to, else why not."""
    problem = folder_problem(out)
    return f"--out {problem}" if problem else None


def bar_title(settings) -> str:
    """The progress bar's start: its total counts weekly sessions, one per strategy and week."""
    n = len(settings.compare)
    return f"season: {n} {'strategy' if n == 1 else 'strategies'} × {settings.weeks} weeks"


def cli(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from services.tools.season.outputs import summary, write_outputs
    from services.tools.season.runner import run_season

    setup_logging("WARNING")
    if args.weeks is not None and args.weeks <= 0:
        print(f"biomow season: --weeks must be at least 1, got {args.weeks}", file=sys.stderr)
        return 2
    compare = [s.strip() for s in args.strategies.split(",") if s.strip()] if args.strategies is not None else None
    if compare is not None and not compare:
        print(f"biomow season: --strategies names none; known: {', '.join(BUILT_IN)}", file=sys.stderr)
        return 2
    if args.photos is not None:
        from shared.lawn.photos import photo_folder_problem

        if (problem := photo_folder_problem(args.photos)) is not None:
            print(f"biomow season: --photos {args.photos}: {problem}", file=sys.stderr)
            return 2
    try:
        settings = load_season_settings(args.config, weeks=args.weeks, seed=args.seed, compare=compare,
                                        photos=args.photos.resolve() if args.photos is not None else None, lawn=args.lawn,
                                        camera=args.camera)
    except ConfigError as exc:
        print(f"biomow season: {exc}", file=sys.stderr)
        return 2
    problem = _writable(args.out)
    if problem is not None:
        print(f"biomow season: {problem}", file=sys.stderr)
        return 2
    for stale in args.out.glob("season*.*"):
        stale.unlink()  # a failed run must not leave last run's results to mistake for its own
    total = len(settings.compare) * settings.weeks
    with progress_bar(total, bar_title(settings), "session", off=args.no_progress, mininterval=0.5) as bar:

        def tick(name: str, week: int, frames: int, done: bool) -> None:
            bar.set_description(f"{name} week {week}/{settings.weeks}", refresh=False)
            bar.set_postfix_str(f"frame {frames}/{settings.frames}", refresh=False)
            if done:
                bar.update(1)

        result = run_season(settings, args.out, tick)
    paths = write_outputs(result, args.out)
    print(summary(result))
    print("  wrote " + ", ".join(str(p) for p in paths))
    return 0


if __name__ == "__main__":
    exit_now(cli())
