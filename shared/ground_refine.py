"""The last fraction of a pixel and of a degree between two ground images: inverse-compositional Lucas–Kanade, rigid.

Phase correlation finds the motion to a search step of turn and a sub-pixel shift; this refines
turn and shift together by least squares on the images themselves (Baker & Matthews, "Lucas-
Kanade 20 years on", the inverse-compositional form: the older image's gradients and Hessian are
computed once, each iteration warps the newer image once). It does what cv2.findTransformECC
(MOTION_EUCLIDEAN) does from a good start, on images already zero-mean and unit-spread (so
without ECC's photometric normalisation), at about half its cost.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

__all__ = ["RigidRefiner"]


class RigidRefiner:
    """Refines rigid motions between ground images of one shape, over the (rows, cols) bool mask of the ground seen."""

    def __init__(self, valid: np.ndarray) -> None:
        self.rows, self.cols = valid.shape
        self.valid = valid.astype(np.float32)
        self.cx, self.cy = (self.cols - 1) / 2, (self.rows - 1) / 2
        ys, xs = np.mgrid[0:self.rows, 0:self.cols].astype(np.float32)
        self._dx, self._dy = xs - self.cx, ys - self.cy
        self._area = float(self.valid.sum())
        self._inner = cv2.erode(self.valid, np.ones((3, 3), np.uint8))
        self._sd = np.empty((3, self.rows, self.cols), np.float32)

    def steepest(self, older: np.ndarray) -> np.ndarray:
        """(3, rows·cols) float32: the older image's steepest-descent images for (turn, shift x, shift y) about the centre."""
        gx = cv2.Sobel(older, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
        gy = cv2.Sobel(older, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
        out = self._sd
        cv2.multiply(gx, self._inner, dst=out[1])  # the edge of the ground seen is no gradient of the ground's
        cv2.multiply(gy, self._inner, dst=out[2])
        cv2.subtract(cv2.multiply(out[2], self._dx), cv2.multiply(out[1], self._dy), dst=out[0])
        return out.reshape(3, -1).copy()

    def refine(self, older: np.ndarray, newer: np.ndarray, seed: np.ndarray, iterations: int = 5,
               steepest: np.ndarray | None = None) -> tuple[np.ndarray, float] | None:
        """The motion ``seed`` (2×3, newer pixel → older pixel) refined, and the correlation of the images it aligns.

        Stops when an update moves less than 0.02 px and 1e-4 rad (0.05 mm and 0.006° at 2.5 mm a pixel: far below a
        step's error). Returns (2×3 refined, correlation −1…1), or None where the least squares has no solution (no
        gradient in the overlap) or the overlap is lost.
        """
        sd = self.steepest(older) if steepest is None else steepest
        to_newer = _inverse(np.vstack([seed, [0.0, 0.0, 1.0]]))  # older pixel → newer pixel
        t = older.reshape(-1)
        size = (self.cols, self.rows)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        seen = cv2.warpAffine(self.valid, to_newer[:2], size, flags=flags).reshape(-1)
        if float(seen.sum()) < 0.25 * self._area:
            return None
        weighted = sd * seen  # the overlap barely moves while refining: weights and Hessian from the seed's
        try:
            h_inv = np.linalg.inv(weighted @ sd.T)
        except np.linalg.LinAlgError:
            return None
        for _ in range(iterations):
            warped = cv2.warpAffine(newer, to_newer[:2], size, flags=flags).reshape(-1)
            dp = h_inv @ (weighted @ (warped - t))
            if not np.isfinite(dp).all():
                return None
            to_newer = to_newer @ _inverse(_motion(dp, self.cx, self.cy))
            if abs(dp[0]) < 1e-4 and abs(dp[1]) < 0.02 and abs(dp[2]) < 0.02:
                break
        warped = cv2.warpAffine(newer, to_newer[:2], size, flags=flags).reshape(-1)
        ts = t * seen
        norm = math.sqrt(float(ts @ t) * float((warped * seen) @ warped))
        correlation = float(ts @ warped) / norm if norm > 0 else 0.0
        return _inverse(to_newer)[:2], correlation


def _inverse(m: np.ndarray) -> np.ndarray:
    """3×3 inverse of a rigid motion (rotation block transposed)."""
    r = m[:2, :2].T
    out = np.eye(3)
    out[:2, :2] = r
    out[:2, 2] = -r @ m[:2, 2]
    return out


def _motion(p: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """3×3: turn p[0] radians about (cx, cy), then shift by (p[1], p[2]) pixels."""
    c, s = math.cos(p[0]), math.sin(p[0])
    return np.array([[c, -s, cx - c * cx + s * cy + p[1]], [s, c, cy - s * cx - c * cy + p[2]], [0.0, 0.0, 1.0]])
