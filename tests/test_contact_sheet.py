"""The evaluate contact sheet: mow red and spare green as everywhere, sorted by ρ, the cases nearest τ, counts,
and each photo's rarity map drawn over its thumbnail."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import pytest
import numpy as np

from services.tools.evaluate.contact_sheet import (
    BORDER,
    HEADER,
    MAT,
    LINE,
    THUMB,
    Tile,
    choose,
    _fit,
    contact_sheet,
    fit_thumb,
    render_tile,
    typical_ratio,
)
from shared.density.patches import RarityVerdict
from shared.palette import MOW, SPARE, bgr

INDEX = Path(__file__).resolve().parents[1] / "services" / "tools" / "web" / "static" / "index.html"


def test_the_web_page_draws_mow_and_spare_in_the_palettes_colours():
    html = INDEX.read_text()
    legend = re.search(r'<span style="color:(#\w{6})">● mow</span> <span style="color:(#\w{6})">● spare</span>', html)
    assert legend and legend.groups() == (MOW, SPARE)
    assert f'p[3] === "mow" ? "{MOW}" : "{SPARE}"' in html  # the chart's points
    assert f'spared: ["{MOW}", "#f2c94c", "{SPARE}"]' in html  # the place map: 0 spared red → all spared green


def tiles(n_mow: int, n_spare: int) -> list[Tile]:
    tau = 1.0
    out = [Tile(Path(f"m{i}.jpg"), tau * (1.05 + i), tau, "mow") for i in range(n_mow)]
    return out + [Tile(Path(f"s{i}.jpg"), tau * (0.95 - 0.01 * i), tau, "spare") for i in range(n_spare)]


def test_each_panel_is_sorted_by_rho_sampled_with_its_ends_and_counted():
    picked = choose(tiles(39, 10), per_panel=24, near=4)
    total, shown = picked.mown
    assert total == 39 and len(shown) == 24
    rho = [t.density for t in shown]
    assert rho == sorted(rho, reverse=True) and rho[0] == 39.05 and rho[-1] == 1.05  # the most common and the nearest τ
    assert picked.spared[0] == 10 and len(picked.spared[1]) == 10


def test_the_strip_holds_the_frames_nearest_tau_on_both_sides():
    near = choose(tiles(39, 10), per_panel=24, near=4).nearest
    assert [t.path.name for t in near] == ["m3.jpg", "m2.jpg", "m1.jpg", "m0.jpg", "s0.jpg", "s1.jpg", "s2.jpg", "s3.jpg"]
    assert all(t.ratio > 1 for t in near[:4]) and all(t.ratio <= 1 for t in near[4:])


def test_a_tile_is_framed_in_its_decisions_colour():
    image = np.full((90, 160, 3), 128, np.uint8)
    for tile, colour in ((tiles(1, 0)[0], MOW), (tiles(0, 1)[0], SPARE)):
        cell = render_tile(tile, image)
        assert tuple(int(c) for c in cell[1, cell.shape[1] // 2]) == bgr(colour)
        assert tuple(int(c) for c in cell[BORDER + 5, BORDER + 5]) == (128, 128, 128)


def test_the_sheet_has_the_panels_in_their_colours(tmp_path):
    for i in range(6):
        cv2.imwrite(str(tmp_path / f"m{i}.jpg"), np.full((90, 160, 3), 40 * i, np.uint8))
        cv2.imwrite(str(tmp_path / f"s{i}.jpg"), np.full((90, 160, 3), 40 * i, np.uint8))
    given = [Tile(tmp_path / t.path.name, t.density, t.tau, t.action) for t in tiles(6, 6)]
    sheet = cv2.imread(str(contact_sheet(given, tmp_path / "sheet.png", title="test")))
    header = sheet[2 * LINE + 22 + HEADER // 2]  # the row through the MOW and SPARE header bars
    colours = {tuple(int(c) for c in px) for px in header}
    assert bgr(MOW) in colours and bgr(SPARE) in colours


# ------------------------------------------------------------------ the rarity map over a thumbnail

GRID = (14, 14)


def verdict(spared_cells: list[tuple[int, int]], tau: float = 1.0) -> RarityVerdict:
    """A map of common cells (ρ = 2τ) but for ``spared_cells`` (ρ = τ/2)."""
    density = np.full(GRID, 2.0 * tau)
    for r, c in spared_cells:
        density[r, c] = 0.5 * tau
    return RarityVerdict(density, density <= tau, tau, "spare" if spared_cells else "mow")


def thumb_of(cell: np.ndarray) -> np.ndarray:
    tw, th = THUMB
    return cell[BORDER : BORDER + th, BORDER : BORDER + tw].astype(int)


def cell_box(r: int, c: int) -> tuple[slice, slice]:
    """Pixels of grid cell (r, c) on the thumbnail: row 0 at the top, columns left to right."""
    (tw, th), (gh, gw) = THUMB, GRID
    return slice(-(-r * th // gh), -(-(r + 1) * th // gh)), slice(-(-c * tw // gw), -(-(c + 1) * tw // gw))


def test_a_spared_cell_is_outlined_in_the_spare_colour_where_it_lies():
    image = np.full((90, 160, 3), 128, np.uint8)
    plain = Tile(Path("s.jpg"), 0.5, 1.0, "spare")
    r, c = 3, 10  # upper right
    without = thumb_of(render_tile(plain, image))
    with_map = thumb_of(render_tile(Tile(plain.path, 0.5, 1.0, "spare", verdict([(r, c)])), image))
    ys, xs = cell_box(r, c)
    spare = np.asarray(bgr(SPARE))
    outline = [with_map[ys.start, xs.start], with_map[ys.stop - 1, xs.stop - 1], with_map[ys.start, xs.stop - 1], with_map[ys.stop - 1, xs.start]]
    assert all((px == spare).all() for px in outline)  # the cell's four corners lie on its outline
    assert not (without[ys, xs] == spare).all(axis=-1).any()
    is_spare = (with_map == spare).all(axis=-1)
    assert is_spare[ys, xs].any() and is_spare.sum() == is_spare[ys, xs].sum()  # nowhere else
    assert (with_map[ys.start + 1 : ys.stop - 1, xs.start + 1 : xs.stop - 1] != 128).any()  # the cell inside: tinted


def test_rare_cells_are_tinted_magenta_and_typical_ones_not():
    image = np.full((90, 160, 3), 128, np.uint8)
    density = np.full(GRID, 1.5)
    density[10, 2] = 1.0  # at τ: the full tint
    density[10, 6] = 1.2  # between τ and the typical cell: a lighter tint
    tile = Tile(Path("s.jpg"), 0.5, 1.0, "spare", RarityVerdict(density, density < 1.0, 1.0, "mow"))
    drawn = thumb_of(render_tile(tile, image, typical=1.5))
    full, light, none = (drawn[cell_box(10, c)] for c in (2, 6, 12))
    assert (none == 128).all()  # a typical cell: the photo as it is
    b, g, r = full[..., 0], full[..., 1], full[..., 2]
    assert (b > g + 60).all() and (r > g + 60).all()  # magenta: red and blue, no green (no yellow, orange or leaf)
    assert (full[..., 1]).max() < (light[..., 1]).min() < 128  # the rarer, the stronger the tint
    assert not (drawn == np.asarray(bgr(SPARE))).all(axis=-1).any()  # no cell at or below τ spared: no outline


def test_the_heat_starts_at_the_sheets_typical_cell():
    tau = 0.05
    tiles = [Tile(Path(f"{i}.jpg"), 1.0, 1.0, "mow", verdict([], tau)) for i in range(3)]
    assert typical_ratio(tiles) == 2.0
    assert typical_ratio(tiles[:0]) == typical_ratio([Tile(Path("x.jpg"), 1.0, 1.0, "mow")]) > 1  # no maps: the floor


def test_a_sheet_with_maps_says_each_maps_decision(tmp_path):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"s{i}.jpg"), np.full((90, 160, 3), 128, np.uint8))
    given = [Tile(tmp_path / "s0.jpg", 0.5, 1.0, "spare", verdict([(1, 1), (1, 2)])), Tile(tmp_path / "s1.jpg", 0.6, 1.0, "spare", verdict([]))]
    sheet = cv2.imread(str(contact_sheet(given, tmp_path / "sheet.png", title="test")))
    assert (sheet == np.asarray(bgr(SPARE))).all(axis=-1).sum() > 0
    plain = cv2.imread(str(contact_sheet([Tile(t.path, t.density, t.tau, t.action) for t in given], tmp_path / "plain.png")))
    assert sheet.shape[0] > plain.shape[0]  # a line more in the legend and under each tile


# ------------------------------------------------------------------ one signal per card (issue 35.5)


def caption(cell: np.ndarray, line: int) -> np.ndarray:
    """The pixels of caption line ``line`` (0: the decision, 1: the map's line where there is one)."""
    top = THUMB[1] + 2 * BORDER + line * LINE
    return cell[top : top + LINE].astype(int)


def reddish(pixels: np.ndarray) -> bool:
    pixels = pixels.astype(int)
    b, g, r = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return bool(((r > g + 60) & (r > b + 60)).any())


def test_a_spare_card_whose_map_spares_nothing_shows_no_red():
    """A green-framed SPARE card carried a red "map mow: 0 of 196 cells": the decision's colour is the frame's alone."""
    image = np.full((90, 160, 3), 128, np.uint8)
    cell = render_tile(Tile(Path("s.jpg"), 0.5, 1.0, "spare", verdict([])), image)
    assert tuple(int(c) for c in cell[1, cell.shape[1] // 2]) == bgr(SPARE)
    assert not reddish(cell)
    first = caption(cell, 0)
    green = (np.abs(first - np.asarray(bgr(SPARE))) < 40).all(axis=-1)
    assert green.any()  # the first line says SPARE in the frame's green


def test_a_mow_card_whose_map_spares_a_spot_names_the_cells_in_neutral_ink():
    image = np.full((90, 160, 3), 128, np.uint8)
    cell = render_tile(Tile(Path("m.jpg"), 2.0, 1.0, "mow", verdict([(2, 2)])), image)
    line = caption(cell, 1)
    b, g, r = line[..., 0], line[..., 1], line[..., 2]
    assert (line < 128).all(axis=-1).any()  # there is text
    assert not ((np.abs(r - g) > 40) | (np.abs(g - b) > 40)).any()  # in grey ink, neither red nor green


@pytest.mark.parametrize("size", [(128, 128), (300, 100), (90, 160)], ids=["square", "tall", "wide"])
def test_a_thumbnail_keeps_its_photos_aspect(size):
    h, w = size
    thumb, (x, y) = fit_thumb(np.zeros((h, w, 3), np.uint8))
    th, tw = thumb.shape[:2]
    assert tw <= THUMB[0] and th <= THUMB[1] and (tw == THUMB[0] or th == THUMB[1])
    assert abs(tw / th - w / h) < 0.05 * (w / h)
    assert x == (THUMB[0] - tw) // 2 and y == (THUMB[1] - th) // 2


def test_a_square_photo_is_framed_not_stretched():
    cell = render_tile(Tile(Path("s.jpg"), 0.5, 1.0, "spare"), np.zeros((128, 128, 3), np.uint8))
    box = thumb_of(cell)
    assert (box[:, 0] == MAT).all() and (box[:, -1] == MAT).all()  # the mat beside a square photo
    assert (box[:, THUMB[0] // 2] == 0).all()  # the photo in the middle, full height


def test_a_long_file_name_keeps_its_start_and_its_end():
    name = "IMG_20240614_lawn_front_garden_near_the_hedge_0042.jpg"
    short = _fit(name, 150, 0.4, middle=True)
    head, _, tail = short.partition("...")
    assert short != name and name.startswith(head) and name.endswith(tail)
    assert head.startswith("IMG_2") and tail.endswith(".jpg")
    assert _fit("short.jpg", 150, 0.4, middle=True) == "short.jpg"
