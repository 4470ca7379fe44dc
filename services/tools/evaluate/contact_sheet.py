"""The contact sheet of ``biomow evaluate``: what was mown, what was spared, and the cases nearest τ.

Built from :class:`Tile` s, one per frame: :func:`render_tile` draws a thumbnail framed in its
decision's colour (:mod:`shared.palette`: mow red, spare green), its first caption line naming that
decision in the same colour with ρ/τ, the file name last (its start kept). Panels
are rows of tiles; the sheet is a title, the MOW and SPARE panels side by side (each sorted by ρ,
from the most common frame to the rarest, evenly sampled when there are more than fit) and a
strip of the frames nearest τ on either side. Something drawn over a frame belongs in
:func:`render_tile`: where a tile carries its rarity map (issue 21), the map is drawn over the
thumbnail (:func:`draw_heat`): each cell tinted magenta, a colour no flower or leaf has, the more
the rarer it is, from none at the sheet's typical cell to the full tint at τ, and the spared cells
(ρ ≤ τ) outlined in the spare colour; a neutral caption line counts them. Only the frame and the
first line carry a decision's colour, so a card never shows two verdicts in two colours. The
map's grid covers the whole photo as the network saw it, so thumbnails show the pixels as read for
it (EXIF orientation ignored, as :mod:`shared.offline` reads photos), in their own aspect
(:func:`fit_thumb`: a square photo is not stretched to the 16:9 box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from shared.density.patches import RarityVerdict
from shared.palette import BORDERLINE, MOW, RARE, SPARE, bgr

THUMB = (176, 99)  # width, height of a thumbnail
BORDER = 3
LINE = 17  # caption line height
HEADER = 34
GAP = 6
FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE, BLACK, GREY = (255, 255, 255), (20, 20, 20), (90, 90, 90)
MAT = (235, 235, 235)  # the box around a thumbnail whose aspect is not the box's
HEAT = bgr(RARE)  # magenta: no flower's (a yellow-to-orange tint was the dandelion's own colour)
HEAT_ALPHA = 0.6  # the tint's opacity at τ; a typical cell is not tinted
HEAT_FLOOR = 1.1  # the typical ρ/τ used at least, so a sheet of rare photos still has a scale


@dataclass(frozen=True)
class Tile:
    """One frame on the sheet and the numbers it was decided by."""

    path: Path
    density: float  # ρ
    tau: float  # τ it was compared with
    action: str  # "mow" or "spare"
    rarity: RarityVerdict | None = field(default=None, compare=False)  # the photo's rarity map, drawn over the thumbnail

    @property
    def ratio(self) -> float:
        """ρ/τ: above 1 the frame is common (mow), at or below 1 rare (spare)."""
        return self.density / self.tau if self.tau else float("inf")


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45, colour=BLACK, bold: bool = False) -> None:
    cv2.putText(img, text, org, FONT, scale, colour, 2 if bold else 1, cv2.LINE_AA)


def _fit(text: str, width: int, scale: float = 0.45, middle: bool = False) -> str:
    """``text`` shortened with ... until it fits ``width`` pixels (Hershey fonts are ASCII only).

    ``middle``: cut from the middle, keeping the start and the end (a file name's prefix and its
    number or suffix); else the end goes.
    """
    thick = 2 if scale >= 0.6 else 1
    if cv2.getTextSize(text, FONT, scale, thick)[0][0] <= width:
        return text
    keep = len(text)
    while keep > 0:
        keep -= 1
        head = text[: (keep + 1) // 2] if middle else text[:keep]
        tail = text[len(text) - keep // 2 :] if middle and keep // 2 else ""
        short = f"{head}...{tail}"
        if cv2.getTextSize(short, FONT, scale, thick)[0][0] <= width:
            return short
    return "..."


def fit_thumb(image: np.ndarray, box: tuple[int, int] = THUMB) -> tuple[np.ndarray, tuple[int, int]]:
    """``image`` resized to fit ``box`` (width, height) in its own aspect, and where it goes in the box.

    Returns:
        (h, w, 3) uint8 with w ≤ box width, h ≤ box height and one of them equal; (x, y) of its top
        left corner in the box, centred.
    """
    bw, bh = box
    ih, iw = image.shape[:2]
    scale = min(bw / iw, bh / ih)
    w, h = max(1, min(bw, round(iw * scale))), max(1, min(bh, round(ih * scale)))
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA), ((bw - w) // 2, (bh - h) // 2)


def _digits(x: float, significant: int = 4) -> str:
    """``x`` with ``significant`` digits, trailing zeros kept (0.2420, not 0.242), so a column of them reads evenly."""
    if not math.isfinite(x) or x == 0:
        return f"{x:g}"
    return f"{x:.{max(0, significant - 1 - math.floor(math.log10(abs(x))))}f}"


def typical_ratio(tiles: list[Tile]) -> float:
    """The median cell's ρ/τ over the tiles' rarity maps (at least ``HEAT_FLOOR``): where the heat starts."""
    ratios = [t.rarity.density / t.rarity.tau for t in tiles if t.rarity is not None and t.rarity.tau > 0]
    return max(HEAT_FLOOR, float(np.median(np.concatenate([r.ravel() for r in ratios])))) if ratios else HEAT_FLOOR


def _edges(n: int, size: int) -> np.ndarray:
    """(n + 1,) first pixel of each of ``n`` cells over ``size`` pixels (and ``size``): pixel y is in cell y·n // size."""
    return -(-np.arange(n + 1) * size // n)


def draw_heat(thumb: np.ndarray, verdict: RarityVerdict, typical: float = HEAT_FLOOR) -> np.ndarray:
    """The rarity map over a thumbnail, in place: rare cells tinted magenta, spared cells outlined.

    Args:
        thumb: (h, w, 3) uint8 BGR, the whole photo (the grid's rows top → bottom, columns left → right).
        verdict: the photo's map; (gh, gw) cells.
        typical: ρ/τ of a typical cell: no tint there, more as ρ falls to τ (in log ρ), the full
            tint at and below τ.

    Returns:
        ``thumb``, drawn on.
    """
    h, w = thumb.shape[:2]
    gh, gw = verdict.density.shape
    ratio = np.maximum(verdict.density / verdict.tau, 1e-12) if verdict.tau > 0 else np.full((gh, gw), np.inf)
    heat = np.clip(np.log(typical / ratio) / np.log(typical), 0.0, 1.0)  # (gh, gw): 0 typical or commoner, 1 at τ
    ys, xs = _edges(gh, h), _edges(gw, w)
    cell_of_y, cell_of_x = np.arange(h) * gh // h, np.arange(w) * gw // w
    pixel_heat = heat[cell_of_y][:, cell_of_x][..., None]  # (h, w, 1), cells as blocks
    alpha = HEAT_ALPHA * pixel_heat
    thumb[:] = np.round(thumb * (1 - alpha) + np.asarray(HEAT, np.float64) * alpha).astype(np.uint8)
    spared = np.pad(verdict.spared.astype(bool), 1)
    spare = bgr(SPARE)
    for r, c in np.argwhere(verdict.spared):
        y0, y1, x0, x1 = ys[r], ys[r + 1] - 1, xs[c], xs[c + 1] - 1
        if not spared[r, c + 1]:  # the cell above is not spared: its top side is the spot's edge
            thumb[y0, x0 : x1 + 1] = spare
        if not spared[r + 2, c + 1]:
            thumb[y1, x0 : x1 + 1] = spare
        if not spared[r + 1, c]:
            thumb[y0 : y1 + 1, x0] = spare
        if not spared[r + 1, c + 2]:
            thumb[y0 : y1 + 1, x1] = spare
    return thumb


def render_tile(tile: Tile, image: np.ndarray | None, typical: float = HEAT_FLOOR) -> np.ndarray:
    """(H, W, 3) BGR: the thumbnail framed in its decision's colour, the decision and ρ/τ, ρ, the file name.

    The first line names the frame decision in the frame's colour. With ``tile.rarity``, the map
    is drawn over the thumbnail (:func:`draw_heat`, ``typical``: the ρ/τ where its tint starts)
    and a neutral line counts the cells it spares: the map's verdict is the outlined cells, not a
    second colour on the card.
    """
    tw, th = THUMB
    rarity = tile.rarity
    lines = 3 if rarity is not None else 2
    decided = bgr(MOW if tile.action == "mow" else SPARE)
    cell = np.full((th + 2 * BORDER + lines * LINE + 4, tw + 2 * BORDER, 3), 255, np.uint8)
    cell[: th + 2 * BORDER] = decided
    cell[BORDER : BORDER + th, BORDER : BORDER + tw] = MAT
    if image is not None:
        thumb, (x, y) = fit_thumb(image)
        if rarity is not None:
            draw_heat(thumb, rarity, typical)
        cell[BORDER + y : BORDER + y + thumb.shape[0], BORDER + x : BORDER + x + thumb.shape[1]] = thumb
    else:
        cell[BORDER : BORDER + th, BORDER : BORDER + tw] = 200
        _text(cell, "unreadable", (BORDER + 8, BORDER + th // 2))
    y = th + 2 * BORDER + LINE - 3
    _text(cell, f"{tile.action.upper()}  rho/tau {tile.ratio:.2f}  rho {_digits(tile.density)}", (2, y), 0.4, decided)
    if rarity is not None:
        n = int(rarity.spared.sum())
        said = f"map: {n} of {rarity.spared.size} cells spared" if n else f"map: none of {rarity.spared.size} cells spared"
        _text(cell, _fit(said, cell.shape[1] - 4, 0.4), (2, y + LINE), 0.4, BLACK)
        y += LINE
    _text(cell, _fit(tile.path.name, cell.shape[1] - 4, 0.4, middle=True), (2, y + LINE), 0.4, GREY)
    return cell


def _load(tile: Tile) -> np.ndarray | None:
    """The photo's pixels as the network read them (EXIF orientation ignored), so a rarity map's cells line up."""
    return cv2.imread(str(tile.path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)


def _panel(title: str, tiles: list[Tile], columns: int, colour: str, typical: float = HEAT_FLOOR) -> np.ndarray:
    """A header bar in ``colour`` over the tiles in rows of ``columns``."""
    cells = [render_tile(t, _load(t), typical) for t in tiles]
    ch, cw = np.max([c.shape[:2] for c in [render_tile(Tile(Path("x"), 1.0, 1.0, "mow"), None), *cells]], axis=0)
    rows = max(1, -(-len(cells) // columns))
    panel = np.full((HEADER + GAP + rows * (ch + GAP), columns * (cw + GAP) + GAP, 3), 255, np.uint8)
    panel[: HEADER] = bgr(colour)
    _text(panel, _fit(title, panel.shape[1] - 16, 0.6), (8, HEADER - 11), 0.6, WHITE, bold=True)
    if not cells:
        _text(panel, "none", (GAP + 4, HEADER + GAP + 24), 0.6, GREY)
    for i, cell in enumerate(cells):
        r, c = divmod(i, columns)
        y, x = HEADER + GAP + r * (ch + GAP), GAP + c * (cw + GAP)
        panel[y : y + cell.shape[0], x : x + cell.shape[1]] = cell
    return panel


def sample(tiles: list[Tile], n: int) -> list[Tile]:
    """At most ``n`` of ``tiles`` (already in order), evenly spread, always the first and the last."""
    if len(tiles) <= n:
        return list(tiles)
    return [tiles[int(round(i))] for i in np.linspace(0, len(tiles) - 1, n)]


@dataclass(frozen=True)
class Choice:
    """What the sheet shows: per decision (how many there are, the tiles shown), and the tiles nearest τ."""

    mown: tuple[int, list[Tile]]
    spared: tuple[int, list[Tile]]
    nearest: list[Tile]


def choose(tiles: list[Tile], per_panel: int, near: int) -> Choice:
    """Each decision's tiles by ρ, high to low, sampled to ``per_panel``; the ``near`` each side of τ."""
    by_rho = sorted(tiles, key=lambda t: -t.density)
    mown = [t for t in by_rho if t.action == "mow"]
    spared = [t for t in by_rho if t.action == "spare"]
    nearest = (mown[-near:] if near else []) + spared[:near]
    return Choice((len(mown), sample(mown, per_panel)), (len(spared), sample(spared, per_panel)), nearest)


def _stack(parts: list[np.ndarray], axis: int) -> np.ndarray:
    """Parts side by side (axis 1) or one under another (axis 0), padded white to a common size."""
    size = max(p.shape[1 - axis] for p in parts)
    padded = []
    for p in parts:
        pad = size - p.shape[1 - axis]
        shape = (p.shape[0], pad, 3) if axis == 0 else (pad, p.shape[1], 3)
        padded.append(np.concatenate([p, np.full(shape, 255, np.uint8)], axis=1 - axis))
        padded.append(np.full((GAP * 2, size, 3) if axis == 0 else (size, GAP * 2, 3), 255, np.uint8))
    return np.concatenate(padded[:-1], axis=axis)


def contact_sheet(
    tiles: list[Tile], out: Path, *, title: str = "", per_panel: int = 24, columns: int = 4, near: int = 4
) -> Path:
    """Write the sheet of ``tiles`` to ``out`` (PNG) and return its path.

    Args:
        title: the first line (what was evaluated, how, the share spared).
        per_panel: thumbnails at most per decision.
        near: frames per side in the strip nearest τ.
    """
    picked = choose(tiles, per_panel, near)
    (mown, shown_m), (spared, shown_s) = picked.mown, picked.spared
    typical = typical_ratio(tiles)
    left = _panel(f"MOW: {len(shown_m)} of {mown} shown, most common first", shown_m, columns, MOW, typical)
    right = _panel(f"SPARE: {len(shown_s)} of {spared} shown, rarest last", shown_s, columns, SPARE, typical)
    edge = picked.nearest
    n_m = sum(t.action == "mow" for t in edge)
    strip = _panel(f"NEAREST TAU: the {n_m} mown and {len(edge) - n_m} spared frames closest to the threshold",
                   edge, max(1, len(edge)), BORDERLINE, typical)
    body = _stack([_stack([left, right], axis=1), strip], axis=0)
    maps = any(t.rarity is not None for t in tiles)
    head = np.full(((3 if maps else 2) * LINE + 22, body.shape[1], 3), 255, np.uint8)
    _text(head, _fit(title, body.shape[1] - 16, 0.6), (8, LINE + 4), 0.6, BLACK, bold=True)
    _text(head, _fit("Frame and first line: the frame decision. rho: the frame's kNN density against the patrol bank; "
                     "rho/tau > 1: common, MOW (red); <= 1: rare, SPARE (green). Sorted by rho, high to low.",
                     body.shape[1] - 16), (8, 2 * LINE + 10), 0.45, GREY)
    if maps:
        _text(head, _fit(f"Over each photo its rarity map: a cell is tinted magenta the more the rarer its patch (none at the "
                         f"typical cell, rho/tau {typical:.2f}; full at tau); 'map': the cells it spares (rho <= tau), "
                         "outlined green.", body.shape[1] - 16), (8, 3 * LINE + 10), 0.45, GREY)
    sheet = np.concatenate([head, body], axis=0)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise OSError(f"could not write {out}")
    return out
