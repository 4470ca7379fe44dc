"""map.png: the biodiversity map — per place, share spared, visits, days since mown, local σ_D.

Drawn with matplotlib's object API on an Agg canvas (no display, no global backend). y points
down, as in the simulated lawn's own map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.tools.map.sources import PlaceMap
from shared.palette import NEVER_MOWN, UNSEEN

__all__ = ["place_grids", "save_place_map"]

DAY_S = 86_400.0


def place_grids(pm: PlaceMap) -> tuple[dict[str, np.ndarray], tuple[float, float, float, float]]:
    """Grids (rows = y cells, cols = x cells; NaN where no place was seen) and their extent (x0, x1, y1, y0).

    ``age`` holds the age of the last mow in seconds (the map's "now" is the latest view).
    """
    c = pm.cell_m
    ix = np.array([round(p.x / c - 0.5) for p in pm.places])
    iy = np.array([round(p.y / c - 0.5) for p in pm.places])
    x0, y0 = ix.min(), iy.min()
    shape = (iy.max() - y0 + 1, ix.max() - x0 + 1)
    now = max((p.last_seen_s for p in pm.places if p.last_seen_s is not None), default=None)
    grids = {name: np.full(shape, np.nan) for name in ("spared", "visits", "age", "never", "sigma")}
    for p, i, j in zip(pm.places, ix - x0, iy - y0):
        decided = p.mown + p.spared
        grids["spared"][j, i] = p.spared / decided if decided else np.nan
        grids["visits"][j, i] = p.visits
        if p.last_mown_s is not None and now is not None:
            grids["age"][j, i] = max(0.0, now - p.last_mown_s)  # seconds; save_place_map picks the unit
        elif decided:
            grids["never"][j, i] = 1.0
        grids["sigma"][j, i] = np.nan if p.local_sigma_d is None else p.local_sigma_d
    extent = (x0 * c, (ix.max() + 1) * c, (iy.max() + 1) * c, y0 * c)
    return grids, extent


def _age_unit(longest_s: float) -> tuple[str, float]:
    """Minutes for a session, hours for a day, days for a season: whichever keeps the numbers readable."""
    if longest_s < 2 * 3600:
        return "minutes", 60.0
    if longest_s < 2 * DAY_S:
        return "hours", 3600.0
    return "days", DAY_S


def save_place_map(pm: PlaceMap, path: Path, title: str | None = None) -> Path:
    """Write the four-panel map of ``pm`` to ``path`` (PNG, or SVG/PDF by its suffix).

    Grey is a place with no view; the lawn's outline and the robot's path are drawn where
    ``pm`` knows them.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle
    from matplotlib.ticker import MaxNLocator

    grids, extent = place_grids(pm)
    if pm.lawn_m is not None:  # the views reach past the lawn's edges: show the whole lawn and the rim
        w_lawn, h_lawn = pm.lawn_m
        extent = (min(extent[0], 0.0), max(extent[1], w_lawn), max(extent[2], h_lawn), min(extent[3], 0.0))
        grids = _pad_to(grids, place_grids(pm)[1], extent, pm.cell_m)
    unit, per = _age_unit(float(np.nanmax(grids["age"])) if np.isfinite(grids["age"]).any() else 0.0)
    grids["age"] = grids["age"] / per
    w, h = extent[1] - extent[0], extent[2] - extent[3]
    panel_w = 4.6
    fig = Figure(figsize=(2 * panel_w + 0.6, 2 * panel_w * h / max(w, 1e-9) + 2.4), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, squeeze=False).ravel()
    panels = [
        ("spared", "share of views spared", "share spared (red: mown, green: spared)", "RdYlGn", 0.0, 1.0),
        ("visits", "views (patrol included)", "views", "Blues", 0.0, None),
        ("age", f"{unit} since last mown", unit, "YlOrBr", 0.0, None),
        ("sigma", "local σ_D (3 × 3 places)", "σ_D (embedding units)", "viridis", None, None),
    ]
    for ax, (key, label, bar_label, cmap, vmin, vmax) in zip(axes, panels):
        grid = grids[key]
        ax.set_facecolor(UNSEEN)
        im = ax.imshow(grid, extent=extent, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        if key == "age" and np.isfinite(grids["never"]).any():
            ax.imshow(grids["never"], extent=extent, cmap=ListedColormap([NEVER_MOWN]), interpolation="nearest")
        bar = fig.colorbar(im, ax=ax, shrink=0.85)
        if key == "visits":  # views are counted
            bar.locator = MaxNLocator(integer=True)
            bar.update_ticks()
        bar.set_label(bar_label, fontsize=9)
        bar.ax.tick_params(labelsize=9)
        if pm.lawn_m is not None:
            ax.add_patch(Rectangle((0, 0), *pm.lawn_m, fill=False, edgecolor="black", linewidth=1.2))
        if pm.path is not None and len(pm.path) > 1:
            ax.plot(pm.path[:, 0], pm.path[:, 1], color="black", linewidth=0.5, alpha=0.45)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_title(label + (" (dark red: never mown)" if key == "age" else ""), fontsize=10)
        ax.set_xlabel("x (m)", fontsize=9)
        ax.set_ylabel("y (m)", fontsize=9)
        ax.tick_params(labelsize=9)
    handles = [Patch(facecolor=UNSEEN, edgecolor="none", label="no view of this place")]
    if pm.lawn_m is not None:
        handles.append(Patch(facecolor="none", edgecolor="black", label=f"the lawn ({pm.lawn_m[0]:g} × {pm.lawn_m[1]:g} m); "
                             "places past it: views ahead of the robot at the edge"))
    if pm.path is not None and len(pm.path) > 1:
        handles.append(Line2D([], [], color="black", linewidth=0.8, alpha=0.6, label="the robot's path"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    head = title or f"biodiversity map: {Path(pm.source).name}"
    fig.suptitle("\n".join([head, pm.caption(), *pm.notes]), fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path)
    return path


def _pad_to(grids: dict[str, np.ndarray], old: tuple[float, float, float, float], new: tuple[float, float, float, float],
            cell: float) -> dict[str, np.ndarray]:
    """The grids of extent ``old`` placed into NaN grids covering ``new`` (both on the same cell grid)."""
    cols, rows = round((new[1] - new[0]) / cell), round((new[2] - new[3]) / cell)
    dx, dy = round((old[0] - new[0]) / cell), round((old[3] - new[3]) / cell)
    out = {}
    for name, g in grids.items():
        big = np.full((rows, cols), np.nan)
        big[dy : dy + g.shape[0], dx : dx + g.shape[1]] = g
        out[name] = big
    return out
