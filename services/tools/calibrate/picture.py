"""The check picture: the photo with the ground grid and the rarity cells over it, and the photo laid on the ground.

Left, the photo as the camera took it: the lines of constant forward (yellow) and constant right
(cyan) distance every ``step_m``, mapped into the image through the inverse homography, the
rarity map's 14 × 14 cells (white) and the four points (red). Right, the same photo warped onto
the ground, seen from above with forward up: a good calibration makes the ground look as it is
(square tiles square, straight edges straight, the marks on their grid lines). A caption below
says what is drawn and the footprint. Pure numpy and OpenCV; the caller writes the file.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from services.tools.calibrate.geometry import Calibration
from shared.ground import project

__all__ = ["draw_calibration"]

_MIN_WIDTH = 900            # a smaller photo is scaled up (by a whole factor) so the labels are readable
_FORWARD = (0, 215, 255)    # BGR yellow: lines of constant forward distance
_RIGHT = (255, 230, 0)      # BGR cyan: lines of constant right
_CELLS = (255, 255, 255)
_POINTS = (255, 0, 255)   # BGR magenta
_GREY = (90, 90, 90)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 of a label, pixels


def place(size: tuple[int, int], at: tuple[float, float], shape: tuple[int, ...], taken: list[Box] | None = None) -> Box | None:
    """Where a label of ``size`` (w, h) goes: its bottom-left at ``at``, kept inside an image of ``shape``.

    With ``taken``, the labels already drawn: a label that would overlap one is moved down by its
    height, then up, a step at a time (at most three each way); where it fits nowhere it is left
    out (None). Its box is added to ``taken``. The grid's corner labels ("0.90 m" of a forward
    line and "-0.50" of a right line) otherwise land on one another.
    """
    tw, th = size
    x = int(min(max(at[0], 2), shape[1] - tw - 2))
    y0 = int(min(max(at[1], th + 2), shape[0] - 3))
    step = th + 6
    for dy in (0, step, -step, 2 * step, -2 * step, 3 * step, -3 * step):
        y = y0 + dy
        if y < th + 2 or y > shape[0] - 3:
            continue
        box = (x - 2, y - th - 3, x + tw + 2, y + 4)
        if taken is None or not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in taken):
            if taken is not None:
                taken.append(box)
            return box
    return None


def _text(img: np.ndarray, text: str, at: tuple[float, float], colour, fs: float, taken: list[Box] | None = None) -> None:
    """``text`` with a dark outline, its bottom-left corner at ``at``, kept inside the image and clear of ``taken`` (:func:`place`)."""
    thick = max(1, round(fs * 2))
    (tw, th), _ = cv2.getTextSize(text, _FONT, fs, thick + 2)
    box = place((tw, th), at, img.shape, taken)
    if box is None:
        return
    x, y = box[0] + 2, box[3] - 4
    cv2.putText(img, text, (x, y), _FONT, fs, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), _FONT, fs, colour, thick, cv2.LINE_AA)


def _line(img: np.ndarray, a: np.ndarray, b: np.ndarray, colour, thickness: int) -> None:
    cv2.line(img, (round(a[0]), round(a[1])), (round(b[0]), round(b[1])), colour, thickness, cv2.LINE_AA)


def _ticks(lo: float, hi: float, step: float) -> np.ndarray:
    """Multiples of ``step`` in [lo, hi] (at most 200 of them, coarser beyond)."""
    while (hi - lo) / step > 200:
        step *= 2
    return np.arange(math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9) + 1) * step


def _label_every(n: int) -> int:
    return max(1, math.ceil(n / 10))


def _bounds(cal: Calibration) -> tuple[float, float, float, float]:
    """forward lo, hi, right lo, hi of the footprint, metres."""
    c = cal.footprint.corners
    return float(c[:, 0].min()), float(c[:, 0].max()), float(c[:, 1].min()), float(c[:, 1].max())


def _on_photo(img: np.ndarray, cal: Calibration, step_m: float, fs: float, t: int, taken: list[Box] | None = None) -> None:
    """Draw the cells, the ground grid and the points over the (scaled) photo ``img`` in place; ``taken``: its labels' boxes."""
    taken = [] if taken is None else taken
    h, w = img.shape[:2]
    px = np.array([w, h], np.float64)
    gh, gw = cal.cell_size.shape[:2]
    cells = img.copy()
    for i in range(1, gw):
        _line(cells, np.array([i / gw * w, 0]), np.array([i / gw * w, h]), _CELLS, 1)
    for j in range(1, gh):
        _line(cells, np.array([0, j / gh * h]), np.array([w, j / gh * h]), _CELLS, 1)
    cv2.addWeighted(cells, 0.35, img, 0.65, 0, dst=img)
    f_lo, f_hi, r_lo, r_hi = _bounds(cal)
    for axis, values, (lo, hi), colour in ((0, _ticks(f_lo, f_hi, step_m), (r_lo, r_hi), _FORWARD),
                                           (1, _ticks(r_lo, r_hi, step_m), (f_lo, f_hi), _RIGHT)):
        every = _label_every(len(values))
        for n, value in enumerate(values):
            ground = np.empty((400, 2))
            ground[:, axis] = value
            ground[:, 1 - axis] = np.linspace(lo, hi, 400)
            uv, inside = cal.ground_to_image(ground)
            if inside.sum() < 2:
                continue
            seen = uv[inside] * px
            _line(img, seen[0], seen[-1], colour, 2 * t if abs(value) < 1e-9 and axis == 1 else t)
            if n % every == 0:
                if axis == 0:
                    end = seen[np.argmin(seen[:, 0])]
                    _text(img, f"{value:.2f} m", (end[0] + 4, end[1] - 4), colour, fs, taken)
                else:  # where the line leaves through the bottom edge (else the top): clear of the forward labels
                    ends = [e for e in (seen[np.argmax(seen[:, 1])], seen[np.argmin(seen[:, 1])]) if min(e[1], h - e[1]) < 2]
                    if ends:
                        _text(img, "0" if abs(value) < 1e-9 else f"{value:+.2f}", (ends[0][0] + 4, ends[0][1] - 6), colour, fs, taken)
    for i, (u, v) in enumerate(cal.model.image_points, 1):
        centre = (round(u * w), round(v * h))
        cv2.circle(img, centre, 6 * t, _POINTS, t + 1, cv2.LINE_AA)
        cv2.drawMarker(img, centre, _POINTS, cv2.MARKER_CROSS, 8 * t, t, cv2.LINE_AA)
        _text(img, str(i), (centre[0] + 7 * t, centre[1] - 7 * t), _POINTS, fs)


def _on_ground(photo: np.ndarray, cal: Calibration, step_m: float, fs: float, t: int, max_w: int,
               taken: list[Box] | None = None) -> np.ndarray:
    """The (scaled) photo warped onto the ground seen from above, forward up, with the grid, cells and points."""
    taken = [] if taken is None else taken
    h, w = photo.shape[:2]
    f_lo, f_hi, r_lo, r_hi = _bounds(cal)
    margin = 0.08 * max(f_hi - f_lo, r_hi - r_lo)
    f_lo, f_hi, r_lo, r_hi = f_lo - margin, f_hi + margin, r_lo - margin, r_hi + margin
    ppm = min(h / (f_hi - f_lo), max_w / (r_hi - r_lo))
    pw = max(8, math.ceil((r_hi - r_lo) * ppm))
    # panel pixel (x, y, 1) → ground (forward, right, 1) → photo unit (u, v, 1) → photo pixel
    to_ground = np.array([[0, -1 / ppm, f_hi - 0.5 / ppm], [1 / ppm, 0, r_lo + 0.5 / ppm], [0, 0, 1]])
    to_px = np.array([[w, 0, -0.5], [0, h, -0.5], [0, 0, 1]])
    m = to_px @ cal.to_image @ to_ground
    panel = cv2.warpPerspective(photo, m, (pw, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=_GREY)

    def at(ground: np.ndarray) -> np.ndarray:
        """(…, 2) forward, right → (…, 2) panel pixel x, y."""
        return np.stack([(ground[..., 1] - r_lo) * ppm - 0.5, (f_hi - ground[..., 0]) * ppm - 0.5], -1)

    outside = np.full((h, pw), 255, np.uint8)
    cv2.fillConvexPoly(outside, np.round(at(cal.footprint.corners)).astype(np.int32), 0)
    panel[outside > 0] = _GREY
    gh, gw = cal.cell_size.shape[:2]
    cells = panel.copy()
    for i in range(gw + 1):
        ends, _ = project(cal.to_ground, np.array([[i / gw, 0.0], [i / gw, 1.0]]))
        _line(cells, *at(ends), _CELLS, 1)
    for j in range(gh + 1):
        ends, _ = project(cal.to_ground, np.array([[0.0, j / gh], [1.0, j / gh]]))
        _line(cells, *at(ends), _CELLS, 1)
    cv2.addWeighted(cells, 0.45, panel, 0.55, 0, dst=panel)
    forward, right = _ticks(f_lo, f_hi, step_m), _ticks(r_lo, r_hi, step_m)
    for n, f in enumerate(forward):
        y = at(np.array([f, r_lo]))[1]
        _line(panel, np.array([0, y]), np.array([pw, y]), _FORWARD, t)
        if n % _label_every(len(forward)) == 0:
            _text(panel, f"{f:.2f} m", (4, y - 4), _FORWARD, fs, taken)
    for n, r in enumerate(right):
        x = at(np.array([f_lo, r]))[0]
        _line(panel, np.array([x, 0]), np.array([x, h]), _RIGHT, 2 * t if abs(r) < 1e-9 else t)
        if n % _label_every(len(right)) == 0:
            _text(panel, "0" if abs(r) < 1e-9 else f"{r:+.2f}", (x + 4, h - 6), _RIGHT, fs, taken)
    for i, p in enumerate(at(np.asarray(cal.model.ground_points)), 1):
        centre = (round(p[0]), round(p[1]))
        cv2.circle(panel, centre, 6 * t, _POINTS, t + 1, cv2.LINE_AA)
        _text(panel, str(i), (centre[0] + 7 * t, centre[1] - 7 * t), _POINTS, fs)
    return panel


def _wrapped(lines: list[str], width: int, fs: float) -> list[str]:
    out = []
    for line in lines:
        words, current = line.split(" "), ""
        for word in words:
            trial = f"{current} {word}".strip()
            if current and cv2.getTextSize(trial, _FONT, fs, 1)[0][0] > width:
                out.append(current)
                current = word
            else:
                current = trial
        out.append(current)
    return out


def draw_calibration(photo: np.ndarray, cal: Calibration, step_m: float, caption: list[str]) -> np.ndarray:
    """The check picture of ``cal`` over ``photo`` (H × W × 3 uint8 BGR) → uint8 BGR.

    The photo's own pixels are its top-left corner, scaled by ``ceil(900 / W)`` when it is
    narrower than 900 px (1 otherwise), so a line at image point (u, v) is at (u·W·s, v·H·s).
    """
    h, w = photo.shape[:2]
    s = max(1, math.ceil(_MIN_WIDTH / w))
    left = cv2.resize(photo, (w * s, h * s), interpolation=cv2.INTER_LINEAR) if s > 1 else photo.copy()
    fs, t = 0.45 * max(1.0, left.shape[0] / 480), max(1, round(left.shape[0] / 500))
    right = _on_ground(left, cal, step_m, fs, t, max_w=int(1.5 * left.shape[1]))
    _on_photo(left, cal, step_m, fs, t)
    gap = 8
    width = left.shape[1] + gap + right.shape[1]
    text = _wrapped(caption, width - 16, fs)
    line_h = cv2.getTextSize("Ag", _FONT, fs, 1)[0][1] * 2
    canvas = np.full((left.shape[0] + line_h * len(text) + line_h // 2, width, 3), 30, np.uint8)
    canvas[: left.shape[0], : left.shape[1]] = left
    canvas[: right.shape[0], left.shape[1] + gap:] = right
    for i, line in enumerate(text):
        cv2.putText(canvas, line, (8, left.shape[0] + line_h * (i + 1)), _FONT, fs, (235, 235, 235), 1, cv2.LINE_AA)
    return canvas
