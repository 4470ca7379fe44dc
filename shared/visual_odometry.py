"""Visual odometry on the ground the camera already sees: each view registered against the last on the ground plane.

A mower with no localisation still has the camera that looks for flowers, and the grass under it
is the texture an optical mouse tracks. Each frame is warped through the camera model to the
ground seen from above (:class:`shared.ground_image.GroundImage`), registered against the last
(:mod:`shared.ground_registration`), and the rigid motion between the two ground images is the
robot's own: the ground image is in the robot's frame, measured from the blade centre, so a turn
about the blade centre (or the wheel axis) needs nothing more than the registration's rotation.

Each step carries a quality, 0…1: the method's own evidence (the phase-correlation peak, ECC's
correlation, RANSAC's inliers), set to 0 where the view has no texture, or the step is one the
mower cannot drive (faster than it drives or turns, sideways). A step of quality 0 carries no
motion: the pose built on it falls back (the wheels, or the frame's time hold), never trusts it.
docs/odometry.md measures the methods and the failures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.ground import HomographyModel, LawnAxes, ViewModel, to_lawn
from shared.ground_image import GroundImage
from shared.ground_registration import Method, Prepared, Registrar

__all__ = ["VisualOdometry", "VisualOdometrySettings", "VisualStep", "advance"]


@dataclass(frozen=True, slots=True)
class VisualStep:
    """The robot's motion between two frames, in the older frame's robot frame (the blade centre's).

    Attributes:
        forward_m: travel along the older heading.
        right_m: sideways travel, + to the robot's right.
        turn_rad: heading change, the sign of the lawn frame's heading (:attr:`shared.messages.Pose.heading`).
        quality: 0…1, how far to trust the step; 0: no motion measured that can be trusted (the
            three motions are then 0).
        mono_ns: capture time of the newer frame.
        reason: why the quality is 0 ("" otherwise): ``low texture``, ``weak match``, ``too fast``,
            ``turns too fast``, ``sideways``, or the method's own.
    """

    forward_m: float
    right_m: float
    turn_rad: float
    quality: float
    mono_ns: int
    reason: str = ""


#: (floor, full) of each method's evidence. Phase correlation's is 1 − second peak / top: 0.5 is a top twice
#: anything else in the surface, 0.8 five times; ECC's a correlation coefficient; ORB's inliers / 40 (12 and 24).
#: Chosen on the simulator's views (bench/odometry.py: wrong matches, blurred and no-overlap steps ≤ 0.4, matches
#: ≥ 0.85 for phase) — not yet on real ground frames.
_EVIDENCE: dict[str, tuple[float, float]] = {"phase": (0.5, 0.8), "phase-lk": (0.5, 0.8), "phase-ecc": (0.5, 0.8), "ecc": (0.5, 0.8), "orb": (0.3, 0.6)}


class VisualOdometrySettings(BaseModel):
    """How the ground is registered and which steps are trusted."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    method: Method = Field(default="phase-lk", description="phase: phase correlation with a turn search; phase-lk: refined by "
                           "Lucas-Kanade; phase-ecc: refined by ECC; ecc: findTransformECC; "
                           "orb: ORB features + RANSAC (docs/odometry.md measures them)")
    resolution_m: float = Field(default=0.0025, ge=0.0005, le=0.02, description="metres per pixel of the ground image")
    max_ground_px: int = Field(default=128 * 80, ge=1024, le=512 * 512, description="the ground image's pixels at most: "
                               "a camera seeing more ground gets a coarser resolution (the cost grows with the pixels)")
    detail_m: float = Field(default=0.01, gt=0, le=0.2, description="shading broader than this (1 σ) is taken off the ground "
                            "before registering: the robot's shadow, clouds and vignetting do not move with the ground")
    max_ahead_m: float = Field(default=1.0, gt=0.05, le=10, description="ground beyond this from the blade centre is left out")
    search_step_deg: float = Field(default=3.0, gt=0.1, le=20, description="the coarse turn search's step (phase)")
    max_speed_mps: float = Field(default=1.0, gt=0, le=5, description="faster than this the step is not the mower's (a bump, a "
                                 "wrong match): above every mower's 0.2-0.6 m/s with its tick jitter, as the pose checks' "
                                 "1.0 (at 0.6 a mower driving 0.6 m/s lost a third of its steps)")
    max_turn_deg_s: float = Field(default=150.0, gt=0, le=1000, description="turns faster than this are not the mower's; the "
                                  "phase method searches this turn either side of none")
    max_side_mps: float = Field(default=0.05, ge=0, le=5, description="sideways speed of the blade centre the mower can have "
                                "(slip; a differential drive has none): more is a bump or a wrong match")
    pivot_ahead_m: float = Field(default=0.0, ge=-1, le=1, description="the wheel axis' centre ahead of the blade centre: a "
                                 "turn on the spot moves the blade centre sideways by this × the turn")
    min_texture: float = Field(default=1.5, ge=0, le=100, description="spread of the ground detail (grey levels) below which "
                               "the view is blank (a lift, a lens in the grass): a blank view's detail is its sensor noise, "
                               "0.5-0.8 after the warp's averaging for 3 levels of noise; grass 4-15 (bench/odometry.py)")
    evidence_floor: float | None = Field(default=None, ge=0, le=1, description="evidence at or below which a step has "
                                         "quality 0 (None: the method's own, _EVIDENCE)")
    evidence_full: float | None = Field(default=None, gt=0, le=1, description="evidence from which a step has quality 1 "
                                        "(None: the method's own)")
    min_quality: float = Field(default=0.2, ge=0, le=1, description="quality below this is set to 0")
    axes: LawnAxes = Field(default="y-down", description="the lawn frame's handedness (shared.ground): sets turn_rad's sign")

    @model_validator(mode="after")
    def _evidence_ordered(self) -> VisualOdometrySettings:
        floor, full = self.evidence()
        if full <= floor:
            raise ValueError(f"evidence_full ({full}) must be above evidence_floor ({floor}) for method {self.method}")
        return self

    def evidence(self) -> tuple[float, float]:
        """(floor, full) of the evidence: as set, or the method's own."""
        floor, full = _EVIDENCE[self.method]
        return (floor if self.evidence_floor is None else self.evidence_floor,
                full if self.evidence_full is None else self.evidence_full)


class VisualOdometry:
    """Steps of the robot from consecutive frames of one camera.

    Args:
        model: the camera model; its ``frame_size`` (when set) is the only frame size taken.
        settings: method, resolution, which steps are trusted.
    Raises:
        ValueError: the model sees no ground within ``max_ahead_m`` (checked here when it names its frame size).
    """

    def __init__(self, model: ViewModel | HomographyModel, settings: VisualOdometrySettings = VisualOdometrySettings()) -> None:
        self._floor, self._full = settings.evidence()
        self.model = model
        self.settings = settings
        self._ground: GroundImage | None = None
        self._registrar: Registrar | None = None
        if model.frame_size is not None:
            self._build(tuple(model.frame_size))
        self.reset()

    def reset(self) -> None:
        """Forget the last frame: the next :meth:`step` gives None (after a pause, a lift, a change of camera)."""
        self._last: tuple[Prepared, float, int] | None = None
        self._motion = np.eye(2, 3)  # the last trusted step's pixel motion, the next prediction
        self._motion_dt = 0.0

    @property
    def ground(self) -> GroundImage | None:
        """The warp to the ground (made with the model when it names its frame size, else at the first frame)."""
        return self._ground

    def step(self, image_bgr: np.ndarray, mono_ns: int) -> VisualStep | None:
        """The motion since the last frame; None for the first frame (or the first after :meth:`reset`).

        Args:
            image_bgr: (height, width, 3) uint8 BGR, the size the model is for.
            mono_ns: its capture time, after the last frame's.
        Raises:
            ValueError: not an (h, w, 3) uint8 image, not the model's size, or a time not after the last.
        """
        ground = self._ground_for(image_bgr)
        if self._last is not None and mono_ns <= self._last[2]:
            msg = f"frame time {mono_ns} ns is not after the last frame's {self._last[2]} ns; reset() after a clock change"
            raise ValueError(msg)
        image, spread = ground.warp(image_bgr)
        assert self._registrar is not None
        prepared = self._registrar.prepare(image)
        last, self._last = self._last, (prepared, spread, mono_ns)
        if last is None:
            return None
        older, older_spread, older_ns = last
        dt = (mono_ns - older_ns) / 1e9
        if min(spread, older_spread) < self.settings.min_texture:
            return self._untrusted(mono_ns, "low texture")
        span = math.radians(self.settings.max_turn_deg_s) * dt
        registration = self._registrar.register(older, prepared, self._predicted(dt), span)
        if registration.reason:
            return self._untrusted(mono_ns, registration.reason)
        forward, right, turn = _rigid(ground.to_robot(registration.motion))
        why = self._impossible(forward, right, turn, dt)
        quality = self._quality(registration.evidence)
        if why or quality == 0:
            return self._untrusted(mono_ns, why or "weak match")
        self._motion, self._motion_dt = registration.motion, dt
        return VisualStep(forward, right, turn if self.settings.axes == "y-down" else -turn, quality, mono_ns)

    def _ground_for(self, image_bgr: np.ndarray) -> GroundImage:
        if not isinstance(image_bgr, np.ndarray) or image_bgr.dtype != np.uint8 or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
            what = f"{image_bgr.dtype} array of shape {image_bgr.shape}" if isinstance(image_bgr, np.ndarray) else type(image_bgr).__name__
            msg = f"visual odometry takes (height, width, 3) uint8 BGR frames, got a {what}"
            raise ValueError(msg)
        h, w = image_bgr.shape[:2]
        problem = self.model.size_problem(w, h)
        if problem is not None:
            raise ValueError(problem)
        if self._ground is not None and self._ground.size != (w, h):
            msg = f"frames changed size from {self._ground.size[0]}x{self._ground.size[1]} to {w}x{h}; give the camera's model for them"
            raise ValueError(msg)
        if self._ground is None:
            self._build((w, h))
        assert self._ground is not None
        return self._ground

    def _build(self, size: tuple[int, int]) -> None:
        s = self.settings
        self._ground = GroundImage(self.model, size, s.resolution_m, s.max_ahead_m, s.detail_m, s.max_ground_px)
        self._registrar = Registrar(s.method, self._ground.valid, math.radians(s.search_step_deg))

    def _predicted(self, dt: float) -> np.ndarray:
        """The last trusted step's pixel motion, its turn scaled to ``dt`` (ECC's seed)."""
        if self._motion_dt <= 0:
            return np.eye(2, 3)
        m = np.vstack([self._motion, [0, 0, 1]])
        angle = math.atan2(m[1, 0], m[0, 0]) * dt / self._motion_dt
        c, s = math.cos(angle), math.sin(angle)
        return np.array([[c, -s, m[0, 2] * dt / self._motion_dt], [s, c, m[1, 2] * dt / self._motion_dt]])

    def _impossible(self, forward: float, right: float, turn: float, dt: float) -> str:
        """Why the mower cannot have driven this step in ``dt`` seconds ("" if it can)."""
        s = self.settings
        if math.hypot(forward, right) > s.max_speed_mps * dt:
            return "too fast"
        if abs(turn) > math.radians(s.max_turn_deg_s) * dt:
            return "turns too fast"
        # on the spot the blade centre swings about the wheel axis (-pivot × turn to the right); a turn before the
        # travel sends the travel sideways by forward × sin(turn); 2 mm is a registration's noise
        if abs(right + s.pivot_ahead_m * turn) > s.max_side_mps * dt + abs(forward * math.sin(turn)) + 0.002:
            return "sideways"
        return ""

    def _quality(self, evidence: float) -> float:
        q = min(1.0, max(0.0, (evidence - self._floor) / (self._full - self._floor)))
        return q if q >= self.settings.min_quality else 0.0

    def _untrusted(self, mono_ns: int, reason: str) -> VisualStep:
        return VisualStep(0.0, 0.0, 0.0, 0.0, mono_ns, reason)


def _rigid(m: np.ndarray) -> tuple[float, float, float]:
    """A 3×3 map of the newer robot frame's (forward, right) → the older's → forward, right (m) and turn (rad, towards the right)."""
    return float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0])


def advance(pose: tuple[float, float, float], step: VisualStep, axes: LawnAxes = "y-down") -> tuple[float, float, float]:
    """The pose (x, y, heading) after ``step`` taken from ``pose``, in the lawn frame of ``axes``."""
    x, y = to_lawn(np.array([step.forward_m, step.right_m]), pose, axes)
    return float(x), float(y), pose[2] + step.turn_rad
