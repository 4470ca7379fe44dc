"""Steps in, a pose out: dead reckoning in the lawn frame from the patrol's start, with its covariance (issue 32).

A step is the robot's motion between two frames in its own frame at the first of them —
``forward_m`` along its heading, ``right_m`` to its right, ``turn_rad`` the heading's change
in the lawn frame's sense (``shared.ground``: in the sim's y-down frame a right turn raises it,
in a y-up one it lowers it; ``shared.visual_odometry.VisualStep`` signs it so) — with a
``quality`` 0…1. The camera's visual odometry makes them (shared.visual_odometry), wheel
odometry can too (:func:`wheel_step` from two of its poses). :func:`fuse` blends two steps over
the same interval by their variances (the Kalman update of a directly measured step: each
component weighted by the inverse of its variance), so either alone still works and both do
better. :class:`PoseIntegrator` adds steps up: the pose, and its covariance propagated through
the motion's Jacobians (an EKF's prediction), growing per metre driven and, more, for a step of
low quality: a step it could not see (a lift, a dropped frame, a blur) is as unsure as the way
the robot could have driven meanwhile. Beside it, the drift over the last ``drift_way_m``: the
same propagation from none, restarted every ``2 drift_way_m`` in two staggered copies, the older
of which is read (so it covers between one and two ``drift_way_m``): what a spot seen that far
back needs, which the covariance from the start cannot say (its heading uncertainty, which turns
the spot and the path alike, levers the position's without end). Pure: numpy, no bus, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.ground import LawnAxes

__all__ = ["IntegratorSettings", "PoseEstimate", "PoseIntegrator", "Step", "StepNoise", "StepLike", "fuse", "wheel_step"]


class StepLike(Protocol):
    """What a step has: the visual odometry's ``VisualStep`` is one."""

    forward_m: float
    right_m: float
    turn_rad: float
    quality: float
    mono_ns: int


@dataclass(frozen=True, slots=True)
class Step:
    """A step with the variances it is known to (m², m², rad²); :func:`fuse` makes them."""

    forward_m: float
    right_m: float
    turn_rad: float
    quality: float
    mono_ns: int
    variance: tuple[float, float, float]


class StepNoise(BaseModel):
    """How unsure one source's steps are: 1-σ per metre of the step, a floor per step, and the way a blind step may hide."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    travel_sd_per_m: float = Field(
        0.02, gt=0, le=1, allow_inf_nan=False,
        description="1-σ error of a step's forward and sideways travel, share of it (the issue's 2 % of the distance; "
        "docs/odometry.md measures the estimator against it)",
    )
    turn_sd_per_sqrt_m: float = Field(
        math.radians(1.0), gt=0, le=1, allow_inf_nan=False,
        description="1-σ heading error of a step, radians per √metre of it: a random walk, 1 deg after a metre (the issue's 1 deg/m)",
    )
    step_sd_m: float = Field(
        0.0002, ge=0, le=0.1, allow_inf_nan=False,
        description="1-σ of any step, standing or not (a registration's own noise), m: the issue's 0.2 mm of phase correlation "
        "on the sim's top-down view; a floor per step, so a faster camera gathers more of it (at 0.3 m/s the drift over "
        "0.4 m is 6.8 / 7.0 / 8.1 mm at 5 / 10 / 30 fps, under the gate's 1 cm)",
    )
    step_turn_sd_rad: float = Field(math.radians(0.05), ge=0, le=0.5, allow_inf_nan=False, description="likewise for the turn, radians")
    quality_floor: float = Field(0.05, gt=0, le=1, allow_inf_nan=False, description="a step's quality counts at least this (its sd / quality)")
    max_speed_mps: float = Field(
        0.6, gt=0, le=10, allow_inf_nan=False,
        description="how fast the robot may drive (0.3-0.6 m/s for a mower): a step below blind_below is unsure by a further "
        "share of the way it could have gone since the last one (all of it at quality 0)",
    )
    blind_below: float = Field(
        0.5, gt=0, le=1, allow_inf_nan=False,
        description="a step of quality q below this is (1 - q / blind_below) blind: the gate's min_quality (shared.pose), "
        "so a pose the gate would refuse leaves its trace in the covariance until the robot drove past its ground",
    )
    max_turn_rad_s: float = Field(math.radians(120), gt=0, le=50, allow_inf_nan=False, description="likewise for turning (the sim: 120 deg/s)")

    def variance(self, forward_m: float, right_m: float, quality: float, dt_s: float) -> tuple[float, float, float]:
        """(var forward, var right, var turn) of a step that went ``forward_m``, ``right_m`` at ``quality`` in ``dt_s``."""
        q = min(1.0, max(quality, self.quality_floor))
        blind = max(0.0, 1.0 - max(quality, 0.0) / self.blind_below) * max(dt_s, 0.0)
        way = math.hypot(forward_m, right_m)
        turn = (self.step_turn_sd_rad + self.turn_sd_per_sqrt_m * math.sqrt(way)) / q
        sd_f = (self.step_sd_m + self.travel_sd_per_m * abs(forward_m)) / q + blind * self.max_speed_mps
        # sideways: its own share, and the step driven along a heading off by the step's turn error
        sd_r = (self.step_sd_m + self.travel_sd_per_m * abs(right_m)) / q + turn * abs(forward_m) + blind * self.max_speed_mps
        sd_t = turn + blind * self.max_turn_rad_s
        return sd_f ** 2, sd_r ** 2, sd_t ** 2


class IntegratorSettings(BaseModel):
    """The visual steps' noise, the wheels', and the lawn frame's axes."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    visual: StepNoise = Field(default_factory=StepNoise, description="the camera's steps")
    wheel: StepNoise = Field(
        default_factory=lambda: StepNoise(travel_sd_per_m=0.02, turn_sd_per_sqrt_m=0.01, step_sd_m=0.0001, step_turn_sd_rad=0.0001),
        description="wheel odometry's steps (the sim's drifting Odometry: 2 % of each step's travel, 0.01 rad per √metre)",
    )
    lawn_axes: LawnAxes = Field("y-down", description="the lawn frame: y down (the sim's) or y up")
    drift_way_m: float = Field(
        0.4, gt=0, le=10, allow_inf_nan=False,
        description="the way the drift is gathered over: a spot's way from the view to the disc (shared.pose's placement_m)",
    )


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def noisy(step: StepLike, noise: StepNoise, dt_s: float) -> Step:
    """``step`` with the variances ``noise`` gives it."""
    return Step(step.forward_m, step.right_m, step.turn_rad, step.quality, step.mono_ns,
                noise.variance(step.forward_m, step.right_m, step.quality, dt_s))


def fuse(a: Step | None, b: Step | None) -> Step | None:
    """Two steps over the same interval → one, each component the inverse-variance mean; either alone is itself.

    The quality is the better one's: the pair is at least as sure as its surer half.
    """
    if a is None or b is None:
        return a if b is None else b
    comps, var = [], []
    for ua, ub, va, vb in zip((a.forward_m, a.right_m, a.turn_rad), (b.forward_m, b.right_m, b.turn_rad), a.variance, b.variance):
        wa, wb = 1.0 / max(va, 1e-18), 1.0 / max(vb, 1e-18)
        comps.append((wa * ua + wb * ub) / (wa + wb))
        var.append(1.0 / (wa + wb))
    return Step(comps[0], comps[1], comps[2], max(a.quality, b.quality), max(a.mono_ns, b.mono_ns), (var[0], var[1], var[2]))


def wheel_step(before: tuple[float, float, float], after: tuple[float, float, float], quality: float, mono_ns: int,
               axes: LawnAxes = "y-down") -> tuple[float, float, float, float, int]:
    """Wheel odometry's two poses (x, y, heading in its own frame) → (forward, right, turn, quality, mono_ns) between them."""
    x0, y0, h0 = before
    dx, dy = after[0] - x0, after[1] - y0
    forward = math.cos(h0) * dx + math.sin(h0) * dy
    right = -math.sin(h0) * dx + math.cos(h0) * dy
    turn = _wrap(after[2] - h0)
    if axes == "y-up":
        right = -right  # right of the heading is (sin h, -cos h) there
    return forward, right, turn, quality, mono_ns


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """The integrated pose: x, y (m) and heading (rad) in the lawn frame, its 3×3 covariance, the last step's quality."""

    x: float
    y: float
    heading: float
    covariance: np.ndarray  # (3, 3) over (x, y, heading)
    quality: float
    mono_ns: int
    way_m: float  # driven since the start, as integrated
    drift_sd_m: float = 0.0  # the position sd gathered over the last drift_way_m (drift_sd_way_m of it)
    drift_way_m: float = 0.0

    @property
    def variances(self) -> tuple[float, float, float]:
        """var x, var y (m²), var heading (rad²): what a Pose message carries."""
        c = self.covariance
        return float(c[0, 0]), float(c[1, 1]), float(c[2, 2])


class PoseIntegrator:
    """Adds steps up from ``start`` (x, y, heading; the patrol's start: 0, 0, 0 by default) with an EKF's covariance."""

    def __init__(self, settings: IntegratorSettings | None = None, start: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 start_ns: int = 0) -> None:
        self.settings = settings or IntegratorSettings()
        self.reset(start, start_ns)

    def reset(self, start: tuple[float, float, float] = (0.0, 0.0, 0.0), start_ns: int = 0) -> None:
        """Start again at ``start`` with no uncertainty (a new patrol)."""
        self._x, self._y, self._h = (float(v) for v in start)
        self._cov = np.zeros((3, 3))
        self._quality, self._ns, self._way = 1.0, start_ns, 0.0
        span = self.settings.drift_way_m
        # [covariance since, way at its restart, way of its next restart]: staggered by span, restarted every 2 span
        self._local = [[np.zeros((3, 3)), 0.0, 2 * span], [np.zeros((3, 3)), 0.0, span]]

    @property
    def pose(self) -> PoseEstimate:
        cov, since, _ = min(self._local, key=lambda local: local[1])
        way = self._way - since
        return PoseEstimate(self._x, self._y, self._h, self._cov.copy(), self._quality, self._ns, self._way,
                            math.sqrt(max(0.0, cov[0, 0] + cov[1, 1])), way)

    def dt_s(self, mono_ns: int) -> float:
        """Seconds from the last step to ``mono_ns`` (what a step's blind share is scaled by)."""
        return max(0.0, (mono_ns - self._ns) / 1e9)

    def visual(self, step: StepLike) -> Step:
        """A visual step with its variances (for :func:`fuse`)."""
        return noisy(step, self.settings.visual, self.dt_s(step.mono_ns))

    def wheel(self, step: StepLike) -> Step:
        """A wheel step with its variances."""
        return noisy(step, self.settings.wheel, self.dt_s(step.mono_ns))

    def add(self, step: Step) -> PoseEstimate:
        """Move by ``step`` (robot frame at the last pose) and grow the covariance by its variances."""
        h = self._h
        c, s = math.cos(h), math.sin(h)
        f, r = step.forward_m, step.right_m
        sign = 1.0 if self.settings.lawn_axes == "y-down" else -1.0  # right of heading h: (-s, c) y-down, (s, -c) y-up
        dx, dy = f * c - sign * r * s, f * s + sign * r * c
        jac_state = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
        jac_step = np.array([[c, -sign * s, 0.0], [s, sign * c, 0.0], [0.0, 0.0, 1.0]])
        noise = jac_step @ np.diag(step.variance) @ jac_step.T
        self._cov = jac_state @ self._cov @ jac_state.T + noise
        self._x, self._y = self._x + dx, self._y + dy
        self._h = _wrap(h + step.turn_rad)
        self._quality, self._ns = float(step.quality), max(self._ns, int(step.mono_ns))
        self._way += math.hypot(f, r)
        span = self.settings.drift_way_m
        for local in self._local:
            local[0] = jac_state @ local[0] @ jac_state.T + noise
            if self._way >= local[2]:  # on schedule, not from the last restart: steps would slide the stagger
                local[0], local[1], local[2] = np.zeros((3, 3)), self._way, local[2] + 2 * span
        return self.pose
