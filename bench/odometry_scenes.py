"""What bench/odometry.py drives through: the cameras, the looks laid over their frames, and the failures.

Cameras:

* ``top``: the simulator's own view (a top-down rectangle, :class:`shared.ground.ViewModel`),
  the easy case: phase correlation of two such views recovers a step to a fraction of a mm;
* ``tilted``: a perspective camera made here before the simulator had one — the ground in front
  of the blades rendered from above at 0.6 mm/px, then warped into a 455 × 256 image through
  the homography of a camera looking down and ahead (a trapezoid 0.30 m wide at 0.20 m, 0.56 m
  wide at 0.52 m), given to the odometry as a :class:`shared.ground.HomographyModel`;
* ``sim-real``: the simulator's own camera with its ``real`` optics (shared.lawn.optics: the
  mount 0.22 m up tilted 50°, sun, clouds, the body's shadow, exposure and white-balance drift,
  sensor noise, motion blur), its model from :func:`shared.lawn.camera_model`. The looks below
  are for ``top`` and ``tilted``; ``sim-real`` brings its own.

Beyond the lawn's edge all three see paving (flat grey) rather than the simulator's default mirrored
lawn (the same patterns twice across the mirror line); bench/odometry.py's drives keep the views
on the lawn anyway.

Looks (per run, seeded): ``clean``; ``hard`` — a slow drift of exposure (±25 %) and white
balance (±10 % per channel), sensor noise (σ 3 grey levels), a motion blur along the travel
(10 ms exposure) and a defocus (σ 0.8 px), and the robot's own shadow: a soft dark band (45 %
darker) over the near part of the view that moves with the robot, not the ground.

Failures (one frame or a few, on a straight run): a blank view (a lift: the camera sees nothing),
a heavy blur, a bump (the view jumps: the image shifted 20 px and turned 3°), dropped frames,
low texture (the detail's contrast at 15 %, noise unchanged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from shared.ground import HomographyModel, ViewModel
from shared.lawn import Lawn, Pose, SimCamera, ViewSettings, camera_model, render_view
from shared.lawn.optics import OpticsSettings

FRAME = (455, 256)
#: the tilted camera's ground under the image corners: far-left, far-right, near-right, near-left (forward, right m)
TILTED_GROUND = ((0.52, -0.28), (0.52, 0.28), (0.20, 0.15), (0.20, -0.15))
_TILTED_PX_M = 0.0006


@dataclass
class Camera:
    """A camera over the simulated lawn: ``look`` → (h, w, 3) uint8 BGR, and the model the odometry is given."""

    name: str
    model: ViewModel | HomographyModel
    view: ViewSettings
    to_image: np.ndarray | None = None  # tilted: 3×3 rendered top-down pixel → camera pixel
    sim: SimCamera | None = None  # sim-real

    def look(self, lawn: Lawn, pose: Pose, t_s: float = 0.0, speed_mps: float = 0.0) -> np.ndarray:
        """The frame at ``pose``, ``t_s`` into the run, driving at ``speed_mps`` (the simulator's camera's light and blur)."""
        if self.sim is not None:
            return self.sim.shoot(lawn, pose, t_s, speed_mps)
        top = render_view(lawn, pose, self.view)
        if self.to_image is None:
            return top
        return cv2.warpPerspective(top, self.to_image, FRAME, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def camera(name: str, seed: int = 0) -> Camera:
    """``top``, ``tilted`` or ``sim-real`` (module docstring); ``seed``: the simulator camera's light and noise."""
    w, h = FRAME
    if name == "sim-real":
        view = ViewSettings(outside="paving", optics=OpticsSettings(preset="real", seed=seed))
        return Camera(name, camera_model(view), view, sim=SimCamera(view))
    if name == "top":
        view = ViewSettings(outside="paving")
        model = ViewModel(ahead_m=view.ahead_m, width_m=view.width_m, depth_m=view.depth_m, frame_size=FRAME)
        return Camera(name, model, view)
    if name != "tilted":
        raise ValueError(f"camera {name!r}: top, tilted or sim-real")
    g = np.array(TILTED_GROUND)
    far, near = g[:, 0].max(), g[:, 0].min()
    half = np.abs(g[:, 1]).max()
    view = ViewSettings(ahead_m=(far + near) / 2, width_m=2 * half, depth_m=far - near, outside="paving",
                        out_w=round(2 * half / _TILTED_PX_M), out_h=round((far - near) / _TILTED_PX_M))
    # rendered pixel (col, row) centre ↔ ground: right = -half + (col + ½)·px, forward = far - (row + ½)·px
    rendered = np.float32([[(r + half) / _TILTED_PX_M - 0.5, (far - f) / _TILTED_PX_M - 0.5] for f, r in g])
    corners = np.float32([[0, 0], [w, 0], [w, h], [0, h]]) - 0.5
    to_image = cv2.getPerspectiveTransform(rendered, corners)
    model = HomographyModel(image_points=((0, 0), (1, 0), (1, 1), (0, 1)), ground_points=TILTED_GROUND, frame_size=FRAME)
    return Camera(name, model, view, to_image.astype(np.float64))


@dataclass
class Looks:
    """A frame's light, sensor and optics, drifting slowly over a run (``hard``) or none (``clean``)."""

    name: str
    seed: int = 0
    _rng: np.random.Generator = field(init=False)
    _gain: np.ndarray = field(init=False)
    _shadow: np.ndarray | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        if self.name not in ("clean", "hard"):
            raise ValueError(f"looks {self.name!r}: clean or hard")
        self._rng = np.random.default_rng([self.seed, 0x1007])
        self._gain = np.ones(3)

    def apply(self, image: np.ndarray, travel_m: float, dt: float) -> np.ndarray:
        """The frame as the camera takes it, ``travel_m`` driven in ``dt`` seconds before it (the motion blur's length)."""
        if self.name == "clean":
            return image
        rng = self._rng
        exposure = float(np.clip(self._gain.mean() * math.exp(rng.normal(0, 0.03)), 0.75, 1.25))
        balance = np.clip(self._gain / self._gain.mean() * np.exp(rng.normal(0, 0.01, 3)), 0.9, 1.1)
        self._gain = exposure * balance
        img = image.astype(np.float32)
        blur_px = travel_m / max(dt, 1e-9) * 0.010 / (0.32 / FRAME[0])  # 10 ms exposure, ~0.7 mm a pixel
        if blur_px >= 1:
            k = np.zeros((int(math.ceil(blur_px)) | 1, 1), np.float32)
            k[:] = 1.0 / len(k)
            img = cv2.filter2D(img, -1, k)  # the travel runs up the image
        img = cv2.GaussianBlur(img, (0, 0), 0.8)
        img *= self._gain[None, None, :].astype(np.float32)
        img *= self._shadow_mask(image.shape[:2])[..., None]
        img += rng.normal(0, 3.0, img.shape[:2]).astype(np.float32)[..., None]
        return np.clip(img, 0, 255).astype(np.uint8)

    def _shadow_mask(self, shape: tuple[int, int]) -> np.ndarray:
        if self._shadow is None:
            h, w = shape
            rows = np.arange(h, dtype=np.float32)[:, None] / h
            cols = np.arange(w, dtype=np.float32)[None, :] / w
            edge = 0.62 + 0.15 * (cols - 0.5)  # a slanted soft edge: the chassis' shadow on the near ground
            self._shadow = (1 - 0.45 / (1 + np.exp(-(rows - edge) / 0.03))).astype(np.float32)
        return self._shadow


def blank(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A lift: the camera sees nothing (a dark, even view with sensor noise)."""
    return np.clip(35 + rng.normal(0, 3.0, image.shape[:2]), 0, 255).astype(np.uint8)[..., None].repeat(3, axis=2)


def heavy_blur(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A shake during the exposure: 12 px of defocus."""
    return cv2.GaussianBlur(image, (0, 0), 12)


def bump(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A bump: the view jumps (the chassis pitches and rolls), the image shifted 20 px and turned 3°."""
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), 3.0, 1.0)
    m[1, 2] += 20
    return cv2.warpAffine(image, m, (w, h), borderMode=cv2.BORDER_REFLECT)


def low_texture(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Freshly cut, even grass: the detail's contrast at 15 % of the lawn's, sensor noise as before."""
    img = image.astype(np.float32)
    local = cv2.GaussianBlur(img, (0, 0), 15)
    out = local + 0.15 * (img - local) + rng.normal(0, 3.0, image.shape[:2])[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)


#: one-frame failures: name → what it does to the frame
SPOILERS = {"blank (lift)": blank, "heavy blur": heavy_blur, "bump": bump, "low texture": low_texture}
