"""map.png: the biodiversity map — per place, share spared, visits, days since mown, local σ_D.

Drawn with matplotlib's object API on an Agg canvas (no display, no global backend). y points
down, as in the simulated lawn's own map.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.tools.map.sources import PlaceMap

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
    """Write the four-panel map of ``pm`` to ``path`` (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure

    grids, extent = place_grids(pm)
    unit, per = _age_unit(float(np.nanmax(grids["age"])) if np.isfinite(grids["age"]).any() else 0.0)
    grids["age"] = grids["age"] / per
    w, h = extent[1] - extent[0], extent[2] - extent[3]
    panel_w = 4.2
    fig = Figure(figsize=(2 * panel_w, 2 * panel_w * h / max(w, 1e-9) + 1.4), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, squeeze=False).ravel()
    panels = [
        ("spared", "share of views spared", "RdYlGn", 0.0, 1.0),
        ("visits", "views (patrol included)", "Blues", 0.0, None),
        ("age", f"{unit} since last mown", "YlOrBr", 0.0, None),
        ("sigma", "local σ_D (3 × 3 places)", "viridis", None, None),
    ]
    for ax, (key, label, cmap, vmin, vmax) in zip(axes, panels):
        grid = grids[key]
        ax.set_facecolor("#d9d9d9")  # never seen
        im = ax.imshow(grid, extent=extent, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
        if key == "age" and np.isfinite(grids["never"]).any():
            ax.imshow(grids["never"], extent=extent, cmap=ListedColormap(["#7a0019"]), interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.8)
        ax.set_title(label + (" (dark red: never mown)" if key == "age" else ""), fontsize=9)
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    mown = sum(p.mown for p in pm.places)
    spared = sum(p.spared for p in pm.places)
    head = title or f"biodiversity map: {Path(pm.source).name}"
    sub = f"{len(pm.places)} places of {pm.cell_m:g} m; {mown} mow / {spared} spare decisions placed"
    fig.suptitle("\n".join([head, sub, *pm.notes]), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    return path
