"""The camera's view warped to the ground seen from above, at a fixed metric resolution.

Visual odometry registers consecutive views of the ground; in the image a perspective camera
sees the near grass larger than the far, so two views of the same ground differ by more than a
rigid motion. Through the camera model (:mod:`shared.ground`) each view becomes a top-down
image of the ground plane in the robot's frame, where the robot's motion *is* a rigid motion.

A ground image's pixel (col, row) is the ground point ``right = right0 + (col + ½)·res`` and
``forward = far − (row + ½)·res`` metres from the blade centre: the far edge at the top, the
robot's right to the right, as the camera's own image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from shared.ground import HomographyModel, ViewModel, project

__all__ = ["GroundImage"]



class GroundImage:
    """The warp of ``width × height`` BGR frames to a top-down grey ground image, built once per camera.

    Args:
        model: the camera model (image → ground).
        size: (width, height) of the frames, pixels.
        resolution_m: metres per ground pixel; coarsened (and ``resolution_m`` says so) where the
            ground seen would take more than ``max_pixels`` (the cost grows with them).
        max_ahead_m: the ground farther than this from the blade centre is left out (a tilted
            camera sees far ground in few pixels, and the horizon maps to infinity).
        detail_m: the spread (1 σ, metres) of the local mean taken off each ground image.
    Raises:
        ValueError: the model sees no ground nearer than ``max_ahead_m`` in these frames.
    """

    def __init__(self, model: ViewModel | HomographyModel, size: tuple[int, int], resolution_m: float,
                 max_ahead_m: float, detail_m: float = 0.01, max_pixels: int = 128 * 80) -> None:
        w, h = size
        self.size = size
        to_ground = model.homography() @ np.diag([1.0 / w, 1.0 / h, 1.0])  # image pixel (x, y) → (forward, right)
        border = _border(w, h)
        ground, wt = project(to_ground, border)
        ok = (wt * np.sign(np.median(wt)) > 0) & np.isfinite(ground).all(-1) & (ground[:, 0] <= max_ahead_m)
        if not ok.any() or np.median(wt) == 0:
            msg = f"the camera model sees no ground within {max_ahead_m} m of the blade centre in {w}x{h} frames; check the model"
            raise ValueError(msg)
        g = ground[ok]
        far, near = min(float(g[:, 0].max()), max_ahead_m), float(g[:, 0].min())
        left, right = float(g[:, 1].min()), float(g[:, 1].max())
        res = max(resolution_m, math.sqrt((far - near) * (right - left) / max_pixels))
        self.resolution_m = res
        self.shape = (_smooth(int((far - near) / res)), _smooth(int((right - left) / res)))  # rows, cols
        rows, cols = self.shape
        far -= (far - near - rows * res) / 2  # the fast DFT size trims the ground seen evenly on both sides
        left += (right - left - cols * res) / 2
        # ground pixel (col, row, 1) → (forward, right, 1)
        self.to_metric = np.array([[0.0, -res, far - res / 2], [res, 0.0, left + res / 2], [0.0, 0.0, 1.0]])
        self.levels = _levels(to_ground, w, h, res)
        scale = 2.0 ** self.levels  # the frame is halved ``levels`` times before the warp
        # frame pixel i is centred at i + ½ of the model's image coordinates; cv2.pyrDown centres pixel i of the halved
        # frame on pixel 2i, so after L halvings pixel i is centred at 2^L·i + ½ (not at 2^L·(i + ½): a perspective
        # model would stretch that offset into a scale error of the travel)
        to_index = np.array([[1 / scale, 0.0, -0.5 / scale], [0.0, 1 / scale, -0.5 / scale], [0.0, 0.0, 1.0]])
        to_image = to_index @ np.linalg.inv(to_ground) @ self.to_metric
        cc, rr = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
        pts, wi = project(to_image, np.stack([cc, rr], -1))
        sw, sh = w, h
        for _ in range(self.levels):
            sw, sh = (sw + 1) // 2, (sh + 1) // 2  # cv2.pyrDown's sizes
        inside = (wi * np.sign(np.median(wt)) > 0) & (pts[..., 0] >= 0) & (pts[..., 0] <= sw - 1) & (pts[..., 1] >= 0) & (pts[..., 1] <= sh - 1)
        pts[~inside] = -10.0  # remapped to the border value, then masked out
        self._maps = cv2.convertMaps(pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.CV_16SC2)
        mask = inside.astype(np.float32)
        self.valid = inside
        self.coverage = float(mask.mean())
        hann = cv2.createHanningWindow((cols, rows), cv2.CV_32F)
        self.window = (cv2.erode(mask, np.ones((3, 3), np.uint8)) * hann).astype(np.float32)
        self._count = max(1.0, float(inside.sum()))
        self._mask = mask
        self._sigma = max(1.0, detail_m / res)
        cover = cv2.GaussianBlur(mask, (0, 0), self._sigma)
        self._inv_cover = np.where(inside, 1.0 / np.maximum(cover, 1e-3), 0.0).astype(np.float32)

    def warp(self, image_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """(rows, cols) float32 ground detail, unit spread over the ground seen (0 elsewhere), and its spread in grey levels.

        Detail is the ground less its local mean over ``detail_m``: what moves with the ground
        (grass blades, leaves), without the slow shading that does not (the robot's own shadow,
        a cloud, vignetting), and without which a blurred view has little left. The spread is
        that detail's contrast before normalising: a blank or blurred view has next to none.
        """
        grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
        for _ in range(self.levels):
            grey = cv2.pyrDown(grey)
        ground = cv2.remap(grey, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
        ground *= self._mask
        local = cv2.GaussianBlur(ground, (0, 0), self._sigma) * self._inv_cover  # the mean over the ground seen only
        ground -= local
        ground *= self._mask
        spread = cv2.norm(ground) / math.sqrt(self._count)
        if spread > 0:
            ground *= 1.0 / spread
        return ground, spread

    def to_robot(self, pixel_motion: np.ndarray) -> np.ndarray:
        """A 2×3 (or 3×3) map of ground pixels of the newer image → the older → 3×3 map of the robot frames' (forward, right)."""
        m = np.eye(3)
        m[:2] = pixel_motion[:2]
        return self.to_metric @ m @ np.linalg.inv(self.to_metric)


def _smooth(n: int) -> int:
    """The largest size ≤ ``n`` (at least 16) whose half is a product of 2, 3 and 5: the DFT's fast sizes at both resolutions.

    (A 76 × 133 image takes three times as long to transform as an 80 × 128 one.)
    """
    for m in range(max(n, 16), 15, -1):
        k = m // 2
        if m % 2 == 0:
            for p in (2, 3, 5):
                while k % p == 0:
                    k //= p
            if k == 1:
                return m
    return 16


def _border(w: int, h: int, n: int = 16) -> np.ndarray:
    """(4n, 2) image pixel points along the frame's edge."""
    t = np.linspace(0, 1, n, endpoint=False)
    return np.concatenate([np.stack([t * w, np.zeros(n)], -1), np.stack([np.full(n, w), t * h], -1),
                           np.stack([(1 - t) * w, np.full(n, h)], -1), np.stack([np.zeros(n), (1 - t) * h], -1)])


def _levels(to_ground: np.ndarray, w: int, h: int, res: float) -> int:
    """How many times to halve the frame while its pixels, at the view's centre, stay no larger than a ground pixel (less aliasing)."""
    c = np.array([[w / 2, h / 2], [w / 2 + 1, h / 2], [w / 2, h / 2 + 1]])
    g, _ = project(to_ground, c)
    (ax, ay), (bx, by) = g[1] - g[0], g[2] - g[0]
    px = math.sqrt(abs(ax * by - ay * bx))  # ground metres per image pixel there
    return max(0, int(math.floor(math.log2(max(res / px, 1.0)))))
