"""Seasons of several seeds side by side: one figure and one Markdown table from their ``season.json`` files.

``biomow season`` judges one seed; a claim about a strategy needs several. This reads the output
folders of runs that compared the same strategies on different seeds and shows, per strategy and
week, each seed's line for mown, flowers kept, tall grass and the passes over things that are no
plant (hedgehog, toy, hose, apple), and per strategy the seeds' figures over the season, including
which kinds of flower it loses.

Run: ``python bench/season_seeds.py out/season12-s0 out/season12-s1 out/season12-s2 --png docs/FIG.png
[--names biomow=before,g0=shipped]``
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the repository, for the season's REFERENCE

PANELS = (("mown_share", "mown, % of the lawn"), ("flowers_kept", "flowers kept, % of those passed over"),
          ("tall_grass_share", "tall grass, % of the lawn"), ("objects", "passes over hedgehog, toy, hose, apple"))
OBJECTS = ("hedgehog", "toy", "hose", "apple")


#: settings that may differ between runs gathered for one seed (what was run, and how fast)
PER_RUN = ("strategies", "compare", "jobs", "threads", "chunk")


def load(folder: Path) -> tuple[int, list[dict], dict]:
    """The seed, the week rows and the settings (less what may differ between runs) of one season's output folder."""
    doc = json.loads((folder / "season.json").read_text())
    settings = {k: v for k, v in doc["settings"].items() if k not in PER_RUN}
    return int(doc["settings"]["seed"]), doc["rows"], settings


def value(row: dict, metric: str) -> float:
    if metric == "objects":
        return float(sum(row.get("run_over_by_kind", {}).get(k, 0) for k in OBJECTS))
    v = row.get(metric)
    return float("nan") if v is None else 100 * float(v)


def beside(row: dict) -> str:
    """" (x %; y %)": the tall grass within the disc's radius of a flower, and of a thing that is no plant, where recorded."""
    flower, thing = row.get("tall_grass_near_flower_share"), row.get("tall_grass_near_object_share")
    if flower is None:
        return ""
    return f" ({100 * flower:.1f} %" + ("" if thing is None else f"; {100 * thing:.1f} %") + ")"


def table(runs: dict[int, list[dict]], names: dict[str, str]) -> str:
    """Per strategy and seed: the season's mean and worst week of flowers kept, mown weeks 2-12, tall grass at the end,
    passes over objects, and the three kinds of flower it loses most (kept % of those passed over)."""
    lines = ["| strategy | seed | mown, weeks 2+ | flowers kept: mean; worst | tall grass, last week (of it beside a flower; beside a thing) | "
             "passes over objects | flowers it loses most (kept) |", "|---|---|---|---|---|---|---|"]
    for name in names:
        for seed, rows in sorted(runs.items()):
            mine = [r for r in rows if r["strategy"] == name]
            if not mine:
                continue
            mown = [value(r, "mown_share") for r in mine if r["week"] >= 2] or [value(mine[0], "mown_share")]
            kept = [value(r, "flowers_kept") for r in mine]
            passed, saved = defaultdict(int), defaultdict(int)
            for r in mine:
                for kind, (n, k) in r.get("flowers_by_kind", {}).items():
                    passed[kind] += n
                    saved[kind] += k
            total = sum(passed.values())
            mean = f"{100 * sum(saved.values()) / total:.1f} %" if total else "n/a"
            worst = sorted(passed, key=lambda k: saved[k] / passed[k])[:3]
            lost = ", ".join(f"{k} {100 * saved[k] / passed[k]:.0f} %" for k in worst) if total else "n/a"
            lines.append(f"| {names[name]} | {seed} | {min(mown):.1f}–{max(mown):.1f} % | {mean}; {min(kept):.1f} % | "
                         f"{value(mine[-1], 'tall_grass_share'):.1f} %{beside(mine[-1])} | {int(sum(value(r, 'objects') for r in mine))} | {lost} |")
    return "\n".join(lines)


def figure(runs: dict[int, list[dict]], names: dict[str, str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.6))
    from services.tools.season.outputs import REFERENCE

    kinds = dict(zip(dict.fromkeys(names.values()), plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    colours = {name: kinds[label] for name, label in names.items()}  # one a label: a strategy named alike in other runs is one
    if REFERENCE in colours:
        colours[REFERENCE] = "black"  # the reference line, as season.png draws it
    styles = ("-", "--", ":", "-.")
    for ax, (metric, label) in zip(axes, PANELS):
        for name in names:
            for i, (seed, rows) in enumerate(sorted(runs.items())):
                mine = [r for r in rows if r["strategy"] == name]
                if mine:
                    ax.plot([r["week"] for r in mine], [value(r, metric) for r in mine], styles[i % len(styles)],
                            color=colours[name], label=f"{names[name]}, seed {seed}")
        if metric == "objects":  # mow-all (and an oracle with objects = false) passes them by the dozen; a few must show
            ax.set_yscale("symlog", linthresh=1)
            ax.set_ylim(-0.5, max(2.0, ax.get_ylim()[1]))  # none at all reads as 0, not as a scale of 10⁻²
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("week")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()  # below the panels, not over the lines
    fig.legend(handles, labels, loc="lower center", ncol=len(kinds), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.04 * len(runs), 1, 1))
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", help="output folders of biomow season (a seed's strategies may come from "
                        "several folders, each strategy of a seed once); FOLDER:a,b=c takes only strategies a and b from it, "
                        "b under the name c")
    parser.add_argument("--png", type=Path, help="write the figure here")
    parser.add_argument("--names", default="", help="strategy=label pairs (or strategy names), comma-separated: which "
                        "strategies, in which order, and what to call them (default: every strategy by its name)")
    args = parser.parse_args(argv)
    seasons = []
    for given in args.folders:
        folder, _, only = given.partition(":") if not Path(given).is_dir() else (given, "", "")
        folder = Path(folder)
        if not (folder / "season.json").is_file():
            parser.error(f"{folder} holds no season.json (an output folder of biomow season)")
        seed, rows, settings = load(folder)
        if only:  # a,b=c: strategies a and b of this folder only, b called c (one run's name for another's strategy)
            held = {r["strategy"] for r in rows}
            picked = dict((name, new or name) for name, _, new in (entry.partition("=") for entry in only.split(",")))
            if missing := [n for n in picked if n not in held]:
                parser.error(f"{folder} holds no strategy {', '.join(missing)} (it holds {', '.join(sorted(held))})")
            rows = [{**r, "strategy": picked[r["strategy"]]} for r in rows if r["strategy"] in picked]
        for other, other_seed, _, other_settings in seasons:
            if other_seed == seed and other_settings != settings:
                differ = sorted(k for k in settings.keys() | other_settings.keys() if settings.get(k) != other_settings.get(k))
                parser.error(f"seed {seed} ran with other settings in {other} and {folder} ({', '.join(differ)} differ): "
                             "their weeks are not one season")
        seasons.append((folder, seed, rows, settings))
    strategies = list(dict.fromkeys(r["strategy"] for _, _, rows, _ in seasons for r in rows))
    pairs = [pair.partition("=") for pair in args.names.split(",") if pair]
    names = {name: label or name for name, _, label in pairs} or {s: s for s in strategies}
    if unknown := [n for n in names if n not in strategies]:
        parser.error(f"no such strategy in these seasons: {', '.join(unknown)} (they hold {', '.join(strategies)})")
    runs: dict[int, list[dict]] = {}  # a seed's strategies may come from several runs; those not asked for are left out
    whence: dict[tuple[int, str], Path] = {}
    for folder, seed, rows, _ in seasons:
        for name in dict.fromkeys(r["strategy"] for r in rows if r["strategy"] in names):
            if (seed, name) in whence:
                parser.error(f"{name} of seed {seed} in two folders ({whence[seed, name]} and {folder}): give each strategy "
                             "of a seed once (or leave it out of --names)")
            whence[seed, name] = folder
        runs.setdefault(seed, []).extend(r for r in rows if r["strategy"] in names)
    print(table(runs, names))
    if args.png:
        figure(runs, names, args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
