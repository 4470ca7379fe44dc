"""The season's files: season.csv, season.json, season.png, one map montage per strategy, and the summary.

* ``season.csv`` — one row per strategy × week (:attr:`WeekRow.CSV_COLUMNS`); deterministic for a seed.
* ``season.json`` — the same rows (with cover by kind), the lawn at the start, the settings used,
  the goal check and the timings.
* ``season.png`` — a panel per metric, a line per strategy over the weeks (week 0: the start).
* ``season-map-<strategy>.png`` — the lawn as it looked after each week's session.

Figures are drawn with matplotlib's object API on an Agg canvas (no display, no global backend).
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.tools.season.runner import SeasonResult, WeekRow

#: The goal the issue holds biomow to (not a test threshold).
GOAL = {
    "shannon_vs_mow_all": 2.0,  # final Shannon ≥ 2 × mow-all's
    "shannon_vs_zone": 1.0,  # final Shannon ≥ rewilding-zone's
    "min_mown_share": 0.70,  # every week
    "max_jungle_share": 0.05,  # every week
    "min_flowers_kept": 0.95,  # over the season: of the flowering plants passed over, share not cut (issue 13)
}

PANELS = (
    ("shannon", "Shannon index H"),
    ("richness", "richness (kinds alive)"),
    ("plant_cover", "plant cover"),
    ("flowering_cover", "flowering cover"),
    ("mown_share", "mown this week"),
    ("jungle_share", "jungle (uncut ≥ 6 weeks)"),
    ("bare_share", "bare soil"),
    ("flowers_kept", "flowers kept (of those passed over)"),
    ("sigma_d", "σ_D of the density's bank"),
)
#: Panels whose values are shares, drawn in per cent, with what they are a share of.
PERCENT = {"plant_cover": "% of the lawn", "flowering_cover": "% of the lawn", "mown_share": "% of the lawn",
           "jungle_share": "% of the lawn", "bare_share": "% of the lawn", "flowers_kept": "% of those passed over"}
#: The goal's lines: panel → (value, label). The share mown and the jungle have none: the oracle
#: (it spares exactly the plants in flower and the things, and mows all else) misses a fixed 70 % / 5 % itself (60-64 % mown,
#: 18 % jungle on seeds 0-2: the spared plants count as uncut ground), so its own line is the
#: reference there (:data:`REFERENCE`).
GOAL_LINES = {"flowers_kept": (GOAL["min_flowers_kept"], "goal: ≥ 95 % over the season")}
#: The strategy drawn as every panel's reference (black, dashed) when the run compares it.
REFERENCE = "oracle"


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def write_csv(rows: list[WeekRow], path: Path) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(WeekRow.CSV_COLUMNS)
        for row in rows:
            d = row.to_dict()
            writer.writerow([_cell(d[c]) for c in WeekRow.CSV_COLUMNS])
    return path


@dataclass(frozen=True)
class GoalCheck:
    """One strategy's season against the goal; a share or ratio per criterion and whether it is met."""

    strategy: str
    final_shannon: float
    shannon_ratio_mow_all: float | None  # final H / mow-all's final H
    shannon_minus_zone: float | None  # final H − rewilding-zone's final H
    final_richness: int
    start_richness: int
    min_mown_share: float
    max_jungle_share: float
    flowers_kept: float | None  # over the season: flowering plants passed over and not cut, of all passed over
    met: dict[str, bool | None]

    @property
    def all_met(self) -> bool:
        return all(v for v in self.met.values() if v is not None)


def goal_checks(result: SeasonResult) -> list[GoalCheck]:
    """Every compared strategy against the goal (the Shannon criteria need mow-all / rewilding-zone in the run)."""
    by: dict[str, list[WeekRow]] = {}
    for row in result.rows:
        by.setdefault(row.strategy, []).append(row)
    final = {name: rows[-1] for name, rows in by.items()}
    mow_all = final.get("mow-all")
    zone = final.get("rewilding-zone")
    checks = []
    for name, rows in by.items():
        last = final[name]
        ratio = last.shannon / mow_all.shannon if mow_all is not None and mow_all.shannon > 0 else None
        minus = last.shannon - zone.shannon if zone is not None else None
        mown = min(r.mown_share for r in rows)
        jungle = max(r.jungle_share for r in rows)
        kept = [r.flowers_kept for r in rows if r.flowers_kept is not None]
        flowers = float(np.mean(kept)) if kept else None
        met = {
            "shannon_2x_mow_all": None if ratio is None else ratio >= GOAL["shannon_vs_mow_all"],
            "shannon_ge_zone": None if minus is None else minus >= 0,
            "richness_ge_start": last.richness >= result.start.richness,
            "mown_ge_70_every_week": mown >= GOAL["min_mown_share"],
            "jungle_le_5": jungle <= GOAL["max_jungle_share"],
            "flowers_kept_ge_95": None if flowers is None else flowers >= GOAL["min_flowers_kept"],
        }
        checks.append(GoalCheck(
            name, last.shannon, ratio, minus, last.richness, result.start.richness, mown, jungle, flowers, met,
        ))
    return checks


def write_json(result: SeasonResult, path: Path) -> Path:
    doc = {
        "settings": result.settings.model_dump(mode="json"),
        "start": result.start.to_dict(),
        "rows": [r.to_dict() for r in result.rows],
        "goal": {"criteria": GOAL, "checks": [asdict(c) | {"all_met": c.all_met} for c in goal_checks(result)]},
        "zones": result.zones,
        "timing": {
            "wall_s": round(result.wall_s, 2),
            "backbone_load_s": round(result.backbone_load_s, 2),
            "strategies": {
                name: asdict(t) | {"frames_per_s": round(t.frames_per_s, 2)} for name, t in result.timing.items()
            },
        },
    }
    path.write_text(json.dumps(doc, indent=2, default=float))
    return path


def _series(result: SeasonResult, name: str, metric: str) -> tuple[list[int], list[float]]:
    weeks, values = [], []
    start = getattr(result.start, metric, None)
    if start is not None and metric != "mown_share":
        weeks.append(0)
        values.append(float(start))
    for row in result.rows:
        value = getattr(row, metric)
        if row.strategy == name and value is not None:
            weeks.append(row.week)
            values.append(float(value))
    return weeks, values


def plot_season(result: SeasonResult, path: Path) -> Path:
    """season.png: a panel per metric, a line per strategy over the weeks (shares in per cent, the goal's lines named)."""
    season_figure(result).savefig(path)
    return path


def season_figure(result: SeasonResult):
    """The matplotlib Figure of season.png."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    cols = 3
    rows = math.ceil(len(PANELS) / cols)
    fig = Figure(figsize=(4.4 * cols, 3.3 * rows + 0.8), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    names = list(result.settings.compare)
    colour = {name: f"C{i % 10}" for i, name in enumerate(names)}  # one colour per strategy in every panel
    for ax, (metric, label) in zip(axes, PANELS):
        scale = 100.0 if metric in PERCENT else 1.0
        drawn = False
        for name in names:
            weeks, values = _series(result, name, metric)
            if values:
                style = {"color": "black", "ls": "--", "label": f"{name} (reference)"} if name == REFERENCE else \
                    {"color": colour[name], "label": name}
                ax.plot(weeks, [v * scale for v in values], marker="o", markersize=3, **style)
                drawn = True
        if metric in GOAL_LINES:
            value, text = GOAL_LINES[metric]
            ax.axhline(value * scale, color="grey", lw=0.9, ls="--")
            ax.annotate(text, xy=(0.01, value * scale), xycoords=("axes fraction", "data"), xytext=(0, 2),
                        textcoords="offset points", fontsize=8, color="dimgrey")
        if not drawn:
            ax.text(0.5, 0.5, "no camera strategy in this run:\nσ_D is the density bank's" if metric == "sigma_d" else "no data",
                    ha="center", va="center", transform=ax.transAxes, fontsize=9, color="dimgrey")
            ax.set_yticks([])
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("week (0: the start)", fontsize=9)
        if metric in PERCENT:
            ax.set_ylabel(PERCENT[metric], fontsize=9)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if metric == "richness" and drawn:  # kinds are counted: whole numbers, at least a kind either side
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
            lo, hi = ax.get_ylim()
            ax.set_ylim(min(lo, math.floor(lo + 0.5) - 1), max(hi, math.ceil(hi - 0.5) + 1))
        ax.set_xlim(-0.3, result.settings.weeks + 0.3)
        ax.tick_params(labelsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[len(PANELS):]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    s = result.settings
    fig.suptitle(f"biomow season: seed {s.seed}, {s.weeks} weeks, {s.frames} frames per session", y=0.99, fontsize=11)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.965), ncol=len(names), fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.935))
    return fig


def montage(result: SeasonResult, name: str, path: Path) -> Path:
    """season-map-<name>.png: the lawn after each week's session, in metres, with the week's H and mown share."""
    montage_figure(result, name).savefig(path)
    return path


def montage_figure(result: SeasonResult, name: str):
    """The matplotlib Figure of season-map-<name>.png."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    thumbs = result.thumbs[name]
    rows = [r for r in result.rows if r.strategy == name]
    cols = min(6, len(thumbs))
    lines = math.ceil(len(thumbs) / cols)
    h, w = thumbs[0].shape[:2]
    lawn = result.settings.lawn
    extent = (0.0, lawn.width_m, lawn.height_m, 0.0)  # y down, as the lawn's own map
    fig = Figure(figsize=(2.6 * cols + 0.4, (2.6 * h / w + 0.6) * lines + 1.2), dpi=100)
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(lines, cols, squeeze=False)).ravel()
    for ax in axes[len(thumbs):]:
        ax.set_axis_off()
    for i, (ax, thumb, row) in enumerate(zip(axes, thumbs, rows)):
        ax.imshow(thumb[..., ::-1], extent=extent)
        ax.set_title(f"week {row.week}: H {row.shannon:.2f}, mown {100 * row.mown_share:.0f} %", fontsize=8)
        ax.tick_params(labelsize=7)
        if i % cols == 0:
            ax.set_ylabel("y (m)", fontsize=8)
        if i >= len(thumbs) - cols:
            ax.set_xlabel("x (m)", fontsize=8)
    zone = result.zones.get(name)
    width_in = fig.get_figwidth()
    title = f"{name}: the lawn after each week's session, seen from above" + (f"; never mown: {zone}" if zone else "")
    caption = ("light green: grass cut this session · darker: grass left long · lighter tangle with pale seed heads: tall "
               "meadow (uncut ≥ 6 weeks) · patches: plants, coloured where in flower · brown: bare soil")
    fig.suptitle(textwrap.fill(title, int(width_in * 12)), fontsize=10)
    wrapped = textwrap.fill(caption, int(width_in * 15))
    fig.text(0.5, 0.01, wrapped, ha="center", va="bottom", fontsize=8)
    lines_below = wrapped.count("\n") + 1
    fig.tight_layout(rect=(0, 0.05 * lines_below, 1, 0.97 - 0.03 * title.count("\n")))
    return fig


def write_outputs(result: SeasonResult, out: Path) -> list[Path]:
    """Every output file into ``out``; returns their paths."""
    paths = [write_csv(result.rows, out / "season.csv"), write_json(result, out / "season.json"), plot_season(result, out / "season.png")]
    paths += [montage(result, name, out / f"season-map-{name}.png") for name in result.settings.compare]
    paths += [p for name in result.settings.compare if (p := place_map(result, name, out)) is not None]
    return paths


def place_map(result: SeasonResult, name: str, out: Path) -> Path | None:
    """season-places-<name>.png: a camera strategy's biodiversity map (its density's places) after the last week.

    None for a strategy without a camera, or one whose density never had a place (``pose = false``).
    """
    from services.tools.map.plot import save_place_map
    from services.tools.map.sources import MapSourceError, from_state_dir

    state = out / "state" / name
    if not state.is_dir():
        return None
    try:
        pm = from_state_dir(state)
    except MapSourceError:
        return None
    title = f"{name}: the density's place map after week {result.settings.weeks}"
    return save_place_map(pm, out / f"season-places-{name}.png", title=title)


def run_over_totals(result: SeasonResult) -> dict[str, int]:
    """Blade-on passes over hedgehogs and toys over the season, per strategy; empty on a lawn without objects."""
    totals: dict[str, int] = {}
    for row in result.rows:
        if row.run_over is not None:
            totals[row.strategy] = totals.get(row.strategy, 0) + row.run_over
    return totals


def summary(result: SeasonResult) -> str:
    """The final week per strategy, the goal check, and the timings."""
    s = result.settings
    run_over = run_over_totals(result)
    head = f" {'run over':>8}" if run_over else ""
    lines = [f"biomow season: {s.weeks} weeks, seed {s.seed}; start: richness {result.start.richness}, H {result.start.shannon:.3f}",
             f"  {'strategy':<16} {'H':>6} {'rich':>4} {'flower':>7} {'plants':>7} {'mown min':>8} {'jungle max':>10} {'kept':>6} {'σ_D':>6}"
             f"{head}  goal"]
    final = {r.strategy: r for r in result.rows}
    for c in goal_checks(result):
        row = final[c.strategy]
        sigma = "" if row.sigma_d is None else f"{row.sigma_d:.2f}"
        missed = [k for k, v in c.met.items() if v is False]
        kept = "" if c.flowers_kept is None else f"{100 * c.flowers_kept:.1f}%"
        lines.append(
            f"  {c.strategy:<16} {c.final_shannon:6.3f} {c.final_richness:4d} {100 * row.flowering_cover:6.1f}% "
            f"{100 * row.plant_cover:6.1f}% {100 * c.min_mown_share:7.1f}% {100 * c.max_jungle_share:9.1f}% {kept:>6} {sigma:>6}"
            + (f" {run_over[c.strategy]:>8}" if run_over else "") + "  "
            + ("met" if not missed else "missed: " + ", ".join(missed))
        )
    fps = {n: t.frames_per_s for n, t in result.timing.items()}
    lines.append(f"  wall time {result.wall_s:.0f} s; session frames/s: " + ", ".join(f"{n} {v:.0f}" for n, v in fps.items()))
    return "\n".join(lines)
