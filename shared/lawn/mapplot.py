"""map.png: the lawn after a session, the path by blade state, plants preserved vs lost.

Drawn with matplotlib's object API on an Agg canvas, so no global backend is set and it works
without a display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from shared.lawn.lawn import CellState, Lawn
from shared.lawn.metrics import LawnMetrics, compute_metrics, format_metrics
from shared.palette import MOW, rgba

__all__ = ["save_map"]

_PRESERVED = (0.0, 0.9, 1.0, 0.45)  # cyan
_LOST = rgba(MOW, 0.75)  # the palette's red: cut
_BLADE_ON = "white"
_BLADE_OFF = "#ffd400"  # yellow
_SOIL = "#6e5236"  # the bare patches' brown (shared.lawn.grass draws soil in this range)


def _mown_rgb(lawn: Lawn) -> tuple[float, float, float]:
    """The average colour of the grass as the map shows it where it was mown, for the legend's swatch."""
    mown = np.repeat(np.repeat(lawn.state == CellState.MOWN, lawn.cell_px, 0), lawn.cell_px, 1)
    where = mown & (lawn.kind_px[: mown.shape[0], : mown.shape[1]] == 0)
    if where.any():
        pixels = lawn.texture[: mown.shape[0], : mown.shape[1]][where]
    else:
        pixels = (lawn.mown_texture if lawn.mown_texture is not None else lawn.texture)[lawn.kind_px == 0]
    b, g, r = np.percentile(pixels[::7], 85, axis=0) / 255.0  # the eye sees the light cut tips more than the mean
    return float(r), float(g), float(b)


def _has_bare_soil(lawn: Lawn) -> bool:
    """Whether the grass shows brown soil somewhere (red above green), so the legend must say what it is."""
    tex = lawn.texture[::8, ::8].astype(np.int16)
    grass = lawn.kind_px[::8, ::8] == 0
    brown = (tex[..., 2] > tex[..., 1] + 8) & grass
    return bool(brown.sum() > 0.001 * grass.sum())


def save_map(
    lawn: Lawn,
    poses: np.ndarray | list,
    blade_on: np.ndarray | list,
    out_png: str | Path,
    *,
    metrics: LawnMetrics | None = None,
    title: str | None = None,
    dpi: int = 100,
) -> Path:
    """Write the session map to ``out_png`` and return its path.

    Args:
        lawn: the lawn after the session (its texture shows what was mown).
        poses: N×3 (x, y, heading) or N×2 path, metres, in time order.
        blade_on: N flags; segment i → i+1 is coloured by ``blade_on[i]``.
        metrics: shown in the title; None: computed from ``lawn`` and ``poses``.
        title: a first title line (e.g. the run's settings); the metrics line follows.
    """
    p = np.asarray(poses, np.float64)
    p = p.reshape(len(p), -1)[:, :2] if len(p) else np.zeros((0, 2))
    on = np.asarray(blade_on, bool).reshape(-1)
    if len(on) != len(p):
        msg = f"blade_on has {len(on)} flags for {len(p)} poses; give one flag per pose"
        raise ValueError(msg)
    if metrics is None:
        metrics = compute_metrics(lawn, p)
    w, h = lawn.width_m, lawn.height_m
    extent = (0.0, w, h, 0.0)  # y down, as in the texture

    fig = Figure(figsize=(12, 12 * h / w * 0.82 + 2.2), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.05, 0.15, 0.9, 0.75))
    step = max(1, int(lawn.texture.shape[1] / 1600))  # enough pixels for the figure, no more
    ax.imshow(lawn.texture[::step, ::step, ::-1], extent=extent, interpolation="antialiased")
    overlay = np.zeros((lawn.rows, lawn.cols, 4), np.float32)
    plant = lawn.kind > 0
    lost = plant & (lawn.state == CellState.LOST)
    overlay[plant & ~lost] = _PRESERVED
    overlay[lost] = _LOST
    ax.imshow(overlay, extent=extent, interpolation="nearest")
    if len(p) > 1:
        seg = np.stack([p[:-1], p[1:]], 1)
        colours = np.where(on[:-1, None], np.array([[1.0, 1.0, 1.0, 0.85]]), np.array([[1.0, 0.83, 0.0, 0.85]]))
        ax.add_collection(LineCollection(seg, colors=colours, linewidths=0.8))
    if len(p):
        ax.plot(p[0, 0], p[0, 1], marker="o", color="black", markersize=6, markeredgecolor="white")
    objects = lawn.objects.items if lawn.objects is not None else []
    for o, n in zip(objects, lawn.objects.passes if objects else []):
        ax.plot(o.x_m, o.y_m, marker="o", markersize=14, markerfacecolor="none", markeredgewidth=2,
                markeredgecolor=_LOST if n else "black")
        ax.annotate(o.kind if not n else f"{o.kind} ×{n}", (o.x_m, o.y_m), xytext=(8, 8), textcoords="offset points", fontsize=8)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    lines = [title or "The lawn after the session, seen from above: where the blades cut, the path, the plants", format_metrics(metrics)]
    ax.set_title("\n".join(lines), fontsize=11)
    handles = [
        Line2D([], [], color=_BLADE_ON, lw=2, label="path, blades on"),
        Line2D([], [], color=_BLADE_OFF, lw=2, label="path, blades off"),
        Line2D([], [], marker="o", color="black", markeredgecolor="white", lw=0, label="start"),
        Patch(facecolor=_PRESERVED, edgecolor="none", label="plant preserved"),
        Patch(facecolor=_LOST, edgecolor="none", label="plant lost (cut)"),
        Patch(facecolor=_mown_rgb(lawn), edgecolor="none", label="lighter strips: grass mown"),
    ]
    if objects:
        handles.append(Line2D([], [], marker="o", markersize=10, markerfacecolor="none", markeredgewidth=2, lw=0,
                              markeredgecolor=_LOST, label="no plant (hedgehog, toy, ...): black ring, red where run over, ×passes"))
    if _has_bare_soil(lawn):
        handles.append(Patch(facecolor=_SOIL, edgecolor="none", label="brown: thin grass on bare soil (grass, not a plant)"))
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=True, facecolor="0.55", framealpha=1.0, fontsize=10)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
