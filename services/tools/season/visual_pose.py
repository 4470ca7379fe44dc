"""The season's visual pose (issue 32 item 5): the robot knows only what its camera's ground registration says.

``biomow-spots-visual`` has no external pose: a camera at ``fps`` (10 Hz, 3 cm at 0.3 m/s — what
the live camera registers, every tick) shoots the season's own rendered views, the same optics,
light and noise as the decisions' camera (a second :class:`~shared.lawn.SimCamera` of the same
seeds, so the decisions' frames are those of the other strategies), raw before their JPEG as in
the camera process; shared.visual_odometry registers each against the last, shared.pose_integrator
adds the steps up from the session's start. The start is the true one — a mower leaves its dock
— and nothing after it is: every place, spot and cut ground of the session is where the visual
pose says, and each pose passes the live spot guard's :class:`~shared.pose.PoseGate` (quality,
drift over a spot's way) or the frame's spots are time holds. Between ticks the disc is where
the last tick's pose error puts it (dead reckoning on the registered motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shared.lawn import Lawn, Pose, Robot, SimCamera, ViewSettings, camera_model
from shared.pose import PoseChecks, PoseGate, TimedPose
from shared.pose_integrator import IntegratorSettings, PoseIntegrator
from shared.visual_odometry import VisualOdometry, VisualOdometrySettings

__all__ = ["DriftLog", "VisualTrack"]

NS = 1_000_000_000


@dataclass
class DriftLog:
    """How far the visual pose was from the truth over a session (metres, degrees), and how often the gate refused it."""

    errors_m: list[float] = field(default_factory=list)  # at each decision frame
    heading_deg: list[float] = field(default_factory=list)
    way_m: float = 0.0
    untrusted: int = 0
    frames: int = 0
    ticks: int = 0
    zero_quality: int = 0
    spot_errors_m: list[float] = field(default_factory=list)  # a spot's misplacement over its way to the disc, per frame
    _track: list[tuple[float, Pose, Pose]] = field(default_factory=list)  # (way, true, believed) at each frame

    def add(self, way_m: float, true: Pose, believed: Pose, spot_way_m: float = 0.4) -> None:
        """A frame: its error, and the error of where a spot seen ``spot_way_m`` of way ago (at the view's far edge's reach)
        lies now relative to the disc: the displacement since then, believed against true, in the robot's frame then."""
        self.errors_m.append(math.hypot(believed.x - true.x, believed.y - true.y))
        self.heading_deg.append(math.degrees(_wrap(believed.heading - true.heading)))
        self.way_m = way_m
        track = self._track
        track.append((way_m, true, believed))
        while len(track) > 2 and way_m - track[1][0] >= spot_way_m:
            track.pop(0)
        way0, true0, believed0 = track[0]
        if way_m - way0 >= spot_way_m:
            self.spot_errors_m.append(float(np.hypot(*(_relative(believed0, believed) - _relative(true0, true)))))

    def summary(self) -> dict[str, float | int]:
        e = np.asarray(self.errors_m or [0.0])
        spot = np.asarray(self.spot_errors_m or [0.0])
        return {"way_m": round(self.way_m, 2), "end_m": round(float(e[-1]), 3), "max_m": round(float(e.max()), 3),
                "mean_m": round(float(e.mean()), 3), "per_metre": round(float(e[-1]) / max(self.way_m, 1e-9), 4),
                "end_heading_deg": round(self.heading_deg[-1] if self.heading_deg else 0.0, 2),
                "spot_p50_m": round(float(np.percentile(spot, 50)), 4), "spot_p95_m": round(float(np.percentile(spot, 95)), 4),
                "frames": self.frames, "untrusted_frames": self.untrusted, "ticks": self.ticks, "zero_quality_ticks": self.zero_quality}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _relative(a: Pose, b: Pose) -> np.ndarray:
    """Where ``b`` lies seen from ``a``: (forward, right) in a's robot frame (y-down lawn frame), metres."""
    dx, dy = b.x - a.x, b.y - a.y
    c, s = math.cos(a.heading), math.sin(a.heading)
    return np.array([c * dx + s * dy, -s * dx + c * dy])


class VisualTrack:
    """The visual pose of one session: a shadow of the robot's drive shot every tick, registered and integrated.

    Args:
        lawn, robot: the session's, before its first step (the shadow drives the same seeded path).
        view, stream: the decisions' camera's (``SimCamera(view, stream)``): this one is its twin.
        dt_s: robot time between decision frames; ``fps``: the registration's rate.
    """

    def __init__(self, lawn: Lawn, robot: Robot, view: ViewSettings, stream: tuple[int, ...], dt_s: float, fps: float = 10.0,
                 odometry: VisualOdometrySettings | None = None, integrator: IntegratorSettings | None = None,
                 checks: PoseChecks | None = None) -> None:
        self.lawn = lawn
        self._shadow = Robot(robot.settings, lawn.width_m, lawn.height_m)
        self._camera = SimCamera(view, stream)
        self._ticks = max(1, round(dt_s * fps))
        self._tick_s = dt_s / self._ticks
        self.odometry = VisualOdometry(camera_model(view), odometry or VisualOdometrySettings())
        start = self._shadow.pose
        self.integrator = PoseIntegrator(integrator, start=(start.x, start.y, start.heading))
        self.gate = PoseGate(checks or PoseChecks(max_speed_mps=None, max_turn_deg_s=None))  # the season's clock is not the wall's
        self.log = DriftLog()
        self._t = 0.0
        self._last_true = start
        self._offsets = [self.look(start)]  # true → believed at the step's start and after each of its ticks (turn, shift)

    def look(self, true: Pose) -> tuple[float, float, float, bool]:
        """A tick: shoot the view at ``true`` (the shadow's pose now), register it, integrate, judge the pose as the spot
        guard would → the rigid map true → believed now (turn, shift x, shift y) and whether the pose is trusted."""
        moving = math.hypot(true.x - self._last_true.x, true.y - self._last_true.y) > 1e-9
        image = self._camera.shoot(self.lawn, true, self._t, self._shadow.speed_mps if moving else 0.0)
        self._last_true = true
        t_ns = round(self._t * NS) + 1
        step = self.odometry.step(image, t_ns)
        integ = self.integrator
        if step is not None:
            self.log.zero_quality += step.quality == 0
            integ.add(integ.visual(step))
        self.log.ticks += 1
        b = integ.pose
        verdict = self.gate.judge(TimedPose(t_ns, b.x, b.y, b.heading), "visual", t_ns, b.quality, (b.drift_sd_m, b.drift_way_m))
        turn = b.heading - true.heading
        c, s = math.cos(turn), math.sin(turn)
        return turn, b.x - (c * true.x - s * true.y), b.y - (s * true.x + c * true.y), verdict.use

    def frame(self, seq: int, true: Pose) -> tuple[Pose, bool]:
        """Drive the shadow to frame ``seq`` (tick by tick: each shot, registered, judged) → the believed pose and whether it is trusted."""
        if seq:
            self._offsets = self._offsets[-1:]
            for _ in range(self._ticks):
                self._shadow.step(self._tick_s)
                self._t += self._tick_s
                self._offsets.append(self.look(self._shadow.pose))
        shadow = self._shadow.pose
        if math.hypot(shadow.x - true.x, shadow.y - true.y) > 1e-6:
            raise RuntimeError(f"the visual pose's shadow drive left the robot's at frame {seq}: {shadow} against {true}")
        p = self.integrator.pose
        trusted = self._offsets[-1][3]
        log = self.log
        log.frames += 1
        log.untrusted += not trusted
        believed = Pose(p.x, p.y, p.heading)
        log.add(self._shadow.odometer_m, true, believed)
        return believed, trusted

    @property
    def drift(self) -> tuple[float, float]:
        """The pose's drift now, as it publishes it: the position sd (m) gathered over the way (m) after it."""
        p = self.integrator.pose
        return p.drift_sd_m, p.drift_way_m

    def believed(self, true: Pose, fraction: float) -> tuple[Pose, bool]:
        """Where the robot thinks it is at ``true``, a ``fraction`` of the way through the last frame's step, and whether
        that pose is trusted: the last tick before it, its error carried along (dead reckoning on the registered motion)."""
        turn, tx, ty, trusted = self._offsets[min(len(self._offsets) - 1, max(0, int(fraction * self._ticks)))]
        c, s = math.cos(turn), math.sin(turn)
        return Pose(c * true.x - s * true.y + tx, s * true.x + c * true.y + ty, true.heading + turn), trusted
