"""Registering two ground images (:mod:`shared.ground_image`): the rigid motion between them and the method's own evidence.

Five methods, chosen by name (docs/odometry.md measures them on grass):

* ``phase``: phase correlation (windowed, on cv2.dft) of the older image with the newer one
  turned by each step of a turn search at half resolution (climbing from the last step's turn),
  then the fine turn from where the left and right halves' shifts part. Evidence: how the
  correlation peak stands out of the rest of its surface, 1 − second / top.
* ``phase-lk``: the same search, then turn and shift refined together by Lucas–Kanade
  (:mod:`shared.ground_refine`) from its best turn and shift. Evidence: the lower of the peak's
  and the aligned images' correlation.
* ``phase-ecc``: the same, refined by cv2.findTransformECC (MOTION_EUCLIDEAN) instead.
* ``ecc``: ECC alone, seeded with the last step's motion (and the shift phase correlation finds
  at that turn). Evidence: ECC's correlation.
* ``orb``: ORB features matched both ways, cv2.estimateAffinePartial2D by RANSAC. Evidence: the
  inliers, as a share of 40.

Every method returns a 2×3 map of the newer image's pixels (col, row) to the older's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from shared.ground_refine import RigidRefiner

__all__ = ["Method", "Prepared", "Registration", "Registrar"]

Method = Literal["phase", "phase-lk", "phase-ecc", "ecc", "orb"]
_ORB_FULL = 40  # inliers that make full evidence for ``orb``
_TRACKED = 0.8  # evidence of a clear match (the quality's full mark for the phase methods): no turn search after it
_NEAR = np.arange(-3, 4)  # a correlation peak's own neighbourhood, pixels either side


@dataclass(frozen=True, slots=True)
class Registration:
    """The motion of the newer ground image to the older, and how sure the method is of it.

    Attributes:
        motion: 2×3 float64, newer pixel (col, row, 1) → older pixel.
        evidence: 0…1 from the method's own figure (peak response, correlation, inliers).
        reason: why there is no motion ("" when there is one).
    """

    motion: np.ndarray
    evidence: float
    reason: str = ""


def _dft(image: np.ndarray) -> np.ndarray:
    return cv2.dft(image, flags=cv2.DFT_COMPLEX_OUTPUT)


def _subpixel(left: float, centre: float, right: float) -> float:
    """Offset of a correlation peak from its pixel, −½…½, by Foroosh et al.'s estimator for phase correlation's sinc-shaped peak."""
    side, sign = (right, 1.0) if right >= left else (left, -1.0)
    if side <= 0 or centre <= 0:
        return 0.0
    return sign * min(0.5, side / (side + centre))


def _turned(angle: float, centre: tuple[float, float], shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """2×3: turn by ``angle`` (radians, matrix sense in pixel coordinates) about ``centre``, then add ``shift``."""
    c, s = math.cos(angle), math.sin(angle)
    cx, cy = centre
    return np.array([[c, -s, cx - c * cx + s * cy + shift[0]], [s, c, cy - s * cx - c * cy + shift[1]]])


@dataclass(slots=True)
class Prepared:
    """A ground image and what each method computes of it once (it is the newer image, then the older).

    Attributes:
        image: (rows, cols) float32, zero mean, unit spread.
        windowed, coarse: the image and its half-resolution copy, each times its window (phase; the
            copy made only when a turn search needs it, in a few frames in a hundred).
        spectrum, coarse_spectrum: their DFTs (phase).
        tapered: the image faded to 0 at the edge of the ground seen (phase's halves).
        keypoints, descriptors: ORB's (orb).
    """

    image: np.ndarray
    windowed: np.ndarray | None = None
    coarse: np.ndarray | None = None
    spectrum: np.ndarray | None = None
    coarse_spectrum: np.ndarray | None = None
    tapered: np.ndarray | None = None
    keypoints: tuple = ()
    descriptors: np.ndarray | None = None


def _taper(mask: np.ndarray, width_px: float) -> np.ndarray:
    """(rows, cols) float32: 1 inside ``mask``, falling to 0 over ``width_px`` at its edge along a cosine (no sharp edge)."""
    inside = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    ramp = np.clip(inside / width_px, 0, 1)
    return (0.5 - 0.5 * np.cos(np.pi * ramp)).astype(np.float32)


class Registrar:
    """One method over ground images of one shape (rows, cols), with the (rows, cols) bool mask of the ground seen."""

    def __init__(self, method: Method, valid: np.ndarray, search_step_rad: float) -> None:
        self.method = method
        self.rows, self.cols = valid.shape
        self.centre = ((self.cols - 1) / 2, (self.rows - 1) / 2)
        self.taper = _taper(valid, max(3.0, 0.08 * min(self.rows, self.cols)))
        self.window = self.taper * cv2.createHanningWindow((self.cols, self.rows), cv2.CV_32F)
        self.coarse_window = cv2.pyrDown(self.window)
        pixels = self.coarse_window.size
        self._coarse_noise = math.sqrt(2 * math.log(pixels) / pixels)
        half = self.cols // 2
        hann = cv2.createHanningWindow((half, self.rows), cv2.CV_32F)
        self._halves = [(slice(0, half), np.ascontiguousarray(self.taper[:, :half] * hann)),
                        (slice(self.cols - half, self.cols), np.ascontiguousarray(self.taper[:, self.cols - half:] * hann))]
        self.step = search_step_rad
        self.mask = valid.astype(np.uint8)
        self._refiner = RigidRefiner(valid)
        self._orb = cv2.ORB_create(nfeatures=300, scaleFactor=1.3, nlevels=3, edgeThreshold=9, patchSize=15, fastThreshold=10)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def prepare(self, image: np.ndarray) -> Prepared:
        """What this method needs of a (rows, cols) float32 ground image, computed once."""
        if self.method in ("phase", "phase-lk", "phase-ecc"):
            windowed = image * self.window
            tapered = image * self.taper if self.method == "phase" else None  # only the halves' turn reads it
            return Prepared(image, windowed, spectrum=_dft(windowed), tapered=tapered)
        if self.method == "orb":
            grey = np.clip(128 + 40 * image, 0, 255).astype(np.uint8)
            keypoints, descriptors = self._orb.detectAndCompute(grey, self.mask)
            return Prepared(image, keypoints=tuple(keypoints), descriptors=descriptors)
        return Prepared(image)

    def register(self, older: Prepared, newer: Prepared, predicted: np.ndarray, span_rad: float) -> Registration:
        """The motion newer → older; ``predicted`` (2×3) is the motion expected (the last step's), ``span_rad`` the turn searched either side of none."""
        turn = math.atan2(predicted[1, 0], predicted[0, 0])
        if self.method == "phase":
            return self._phase(older, newer, turn, span_rad)
        if self.method in ("phase-lk", "phase-ecc"):
            return self._phase_refined(older, newer, turn, span_rad)
        if self.method == "ecc":
            return self._ecc(older.image, newer.image, predicted)
        return self._features(older, newer)

    @staticmethod
    def _peak(older: np.ndarray, newer: np.ndarray, angle: float, fine: bool = True) -> tuple[float, float, float, float]:
        """Phase correlation of ``older``'s spectrum (rows, cols, 2) with the windowed ``newer`` turned by ``angle``.

        Returns:
            the shift (dx, dy) where turned(x) = older(x − d), pixels; the peak's top; and how it
            stands out, 1 − (the highest point beyond 3 pixels of it) / top: about 0.9 for a
            match, 0 for none (where the top is one of many noise peaks). Not ``fine``: the top
            only, no shift. cv2.phaseCorrelate's own response (a 5 × 5 sum) reads high for a
            broad, wrong peak (a blurred view, a small image), so it is not used.
        """
        rows, cols = newer.shape
        turned = newer if angle == 0 else cv2.warpAffine(newer, _turned(angle, ((cols - 1) / 2, (rows - 1) / 2)), (cols, rows),
                                                         flags=cv2.INTER_LINEAR)
        cross = cv2.mulSpectrums(_dft(turned), older, 0, conjB=True)
        cross /= (cv2.magnitude(cross[..., 0], cross[..., 1]) + 1e-12)[..., None]
        surface = cv2.idft(cross, flags=cv2.DFT_REAL_OUTPUT | cv2.DFT_SCALE)
        _, top, _, (px, py) = cv2.minMaxLoc(surface)
        if not fine:
            return 0.0, 0.0, float(top), 0.0
        ri, ci = [(py - 1) % rows, py, (py + 1) % rows], [(px - 1) % cols, px, (px + 1) % cols]
        dx = px + _subpixel(surface[py, ci[0]], top, surface[py, ci[2]])
        dy = py + _subpixel(surface[ri[0], px], top, surface[ri[2], px])
        surface[np.ix_((py + _NEAR) % rows, (px + _NEAR) % cols)] = -1.0
        second = max(0.0, cv2.minMaxLoc(surface)[1])
        stands_out = 1.0 - second / top if top > 0 else 0.0
        return (dx - cols if dx > cols / 2 else dx), (dy - rows if dy > rows / 2 else dy), float(top), stands_out

    def _coarse_turn(self, older: Prepared, newer: Prepared, predicted: float, span_rad: float) -> float:
        """The turn whose half-resolution peak is highest within ±``span_rad``: the best search step, then a parabola.

        Climbs from the predicted turn (the last step's: most steps turn as the last did), and
        searches the whole grid only where the peak it reaches does not stand out of the noise
        (a random surface's top is about √(2 ln n / n) for n pixels).
        """
        for p in (older, newer):
            if p.coarse is None:
                p.coarse = cv2.pyrDown(p.image) * self.coarse_window
                p.coarse_spectrum = _dft(p.coarse)
        tops: dict[int, float] = {}

        def top(k: int) -> float:
            if k not in tops:
                tops[k] = self._peak(older.coarse_spectrum, newer.coarse, k * self.step, fine=False)[2]
            return tops[k]

        n = max(1, int(math.ceil(span_rad / self.step))) + 1  # a step beyond the span: its edge is no clamp on the peak
        k = max(-n, min(n, round(predicted / self.step)))
        for _ in range(2 * n):
            up = max((j for j in (k - 1, k + 1) if -n <= j <= n), key=top)
            if top(up) <= top(k):
                break
            k = up
        if top(k) < 2.5 * self._coarse_noise:
            k = max(range(-n, n + 1), key=top)
        if -n < k < n:  # a parabola through the top three: a closer start for the refinement
            r0, r1, r2 = top(k - 1), top(k), top(k + 1)  # (the climb has them all, the grid search too)
            curve = r0 - 2 * r1 + r2
            if curve < 0:
                return (k + max(-0.5, min(0.5, 0.5 * (r0 - r2) / curve))) * self.step
        return k * self.step

    def _phase(self, older: Prepared, newer: Prepared, predicted: float, span_rad: float) -> Registration:
        angle = self._coarse_turn(older, newer, predicted, span_rad)
        for _ in range(3):  # the halves' residual turn converges in one or two rounds from within a coarse step
            dx, dy, _, _ = self._peak(older.spectrum, newer.windowed, angle)
            residual = self._residual_turn(older.image, newer.tapered, angle, (dx, dy))
            angle += residual
            if abs(residual) < 1e-3:
                break
        dx, dy, _, stands_out = self._peak(older.spectrum, newer.windowed, angle)
        # turned(p) = newer(T⁻¹p) and turned(q) = older(q − d): a newer pixel p lies at T(p) − d in the older image
        return Registration(_turned(angle, self.centre, (-dx, -dy)), stands_out)

    def _phase_refined(self, older: Prepared, newer: Prepared, predicted: float, span_rad: float) -> Registration:
        """The turn and shift by phase correlation, refined by Lucas–Kanade (phase-lk) or ECC (phase-ecc).

        Tracks first: at the predicted turn (the last step's), one phase correlation and the
        refinement; kept when its evidence is that of a clear match (``_TRACKED``). Otherwise
        (a turn starts or ends, the last step was not trusted) the turn search, then the same.
        Evidence: the lower of how the phase peak stands out and the refined images'
        correlation (where a fixed pattern, the robot's shadow, pulls the refinement off the
        ground's motion, the correlation falls).
        """
        tracked = self._refined_at(older, newer, predicted)
        if tracked.evidence >= _TRACKED:
            return tracked
        return self._refined_at(older, newer, self._coarse_turn(older, newer, predicted, span_rad))

    def _refined_at(self, older: Prepared, newer: Prepared, angle: float) -> Registration:
        dx, dy, _, stands_out = self._peak(older.spectrum, newer.windowed, angle)
        seed = _turned(angle, self.centre, (-dx, -dy))
        found = (self._refiner.refine(older.image, newer.image, seed, iterations=4) if self.method == "phase-lk"
                 else self._refine(older.image, newer.image, seed))
        if found is None:
            return Registration(seed, 0.0, "no convergence")
        refined, rho = found
        moved = np.abs(refined - seed)[:, 2].max()
        turned = abs(math.atan2(refined[1, 0], refined[0, 0]) - angle)
        if moved > 0.3 * self.cols or turned > self.step:  # the refinement left the phase peak's basin: one of the two is wrong
            return Registration(seed, 0.0, "methods disagree")
        return Registration(refined, min(stands_out, rho))

    def _refine(self, older: np.ndarray, newer: np.ndarray, seed: np.ndarray, iterations: int = 10) -> tuple[np.ndarray, float] | None:
        """ECC (MOTION_EUCLIDEAN) from ``seed`` (2×3 newer → older): the refined 2×3 and the correlation it reached, or None where it fails."""
        start = np.linalg.inv(np.vstack([seed, [0, 0, 1]]))[:2].astype(np.float32)  # ECC's warp maps older → newer
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, 1e-4)
        try:
            rho, warp = cv2.findTransformECC(older, newer, start, cv2.MOTION_EUCLIDEAN, criteria, self.mask, 3)
        except cv2.error:
            return None
        return np.linalg.inv(np.vstack([warp.astype(np.float64), [0, 0, 1]]))[:2], float(rho)

    def _residual_turn(self, older: np.ndarray, tapered: np.ndarray, angle: float, shift: tuple[float, float]) -> float:
        """The turn left after turning the newer image by ``angle`` and shifting it by ``shift``, from its halves' shifts.

        The peak's height hardly changes with a turn of a degree, and a shift between pixels
        lowers it, so the fine turn is read from where the left and right halves' shifts part:
        a residual turn δ moves halves ``w`` pixels apart by ±δ·w/2 across.
        """
        rows, cols = tapered.shape
        aligned = cv2.warpAffine(tapered, _turned(angle, self.centre, (-shift[0], -shift[1])), (cols, rows), flags=cv2.INTER_LINEAR)
        across = [cv2.phaseCorrelate(np.ascontiguousarray(older[:, part]), np.ascontiguousarray(aligned[:, part]), window)[0][1]
                  for part, window in self._halves]
        return (across[0] - across[1]) / (cols - cols // 2)

    def _ecc(self, older: np.ndarray, newer: np.ndarray, predicted: np.ndarray) -> Registration:
        # phase correlation seeds the shift at the predicted turn: ECC's basin is a few pixels wide
        angle = math.atan2(predicted[1, 0], predicted[0, 0])
        dx, dy, _, _ = self._peak(_dft(older * self.window), newer * self.window, angle)
        start = np.linalg.inv(np.vstack([_turned(angle, self.centre, (-dx, -dy)), [0, 0, 1]]))[:2].astype(np.float32)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
        try:
            rho, warp = cv2.findTransformECC(older, newer, start, cv2.MOTION_EUCLIDEAN, criteria, self.mask, 3)
        except cv2.error:
            return Registration(np.eye(2, 3), 0.0, "no convergence")
        # ECC's warp maps an older pixel to the newer one
        motion = np.linalg.inv(np.vstack([warp.astype(np.float64), [0, 0, 1]]))[:2]
        return Registration(motion, float(max(rho, 0.0)))

    def _features(self, older: Prepared, newer: Prepared) -> Registration:
        ko, do, kn, dn = older.keypoints, older.descriptors, newer.keypoints, newer.descriptors
        if do is None or dn is None or len(ko) < 3 or len(kn) < 3:
            return Registration(np.eye(2, 3), 0.0, "too few features")
        matches = self._matcher.match(dn, do)
        if len(matches) < 3:
            return Registration(np.eye(2, 3), 0.0, "too few matches")
        src = np.float32([kn[m.queryIdx].pt for m in matches])
        dst = np.float32([ko[m.trainIdx].pt for m in matches])
        m, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=1.5, maxIters=500)
        if m is None:
            return Registration(np.eye(2, 3), 0.0, "no consensus")
        scale = math.hypot(m[0, 0], m[1, 0])
        if abs(scale - 1) > 0.05:  # the ground does not grow or shrink: a scaled fit is a wrong one
            return Registration(np.eye(2, 3), 0.0, "scale off")
        m = m.astype(np.float64)
        m[:, :2] /= scale
        return Registration(m, min(1.0, int(inliers.sum()) / _ORB_FULL))
