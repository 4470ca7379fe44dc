"""The typed messages of the bus (ARCHITECTURE §3).

Every model names its ``SCHEMA`` and ``VERSION``; the codec (:mod:`shared.codec`) wraps the
body in an envelope carrying both, so a receiver can refuse what it does not understand.
Everything downstream of a frame carries a :class:`FrameRef` (seq + capture times), which is
how the actuator measures camera→blade latency and refuses stale decisions.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.actions import Action, BladeReason, Stage  # noqa: F401 - BladeReason is the contract's, importable from here
from shared.details import (  # noqa: F401 - the stats details travel inside Stats and Reply; importable from here
    ActuatorStats,
    CameraStats,
    DensityStats,
    Detail,
    EmbedderStats,
    PlaceFigure,
    RecorderStats,
    RouterRefusal,
    RouterStats,
    ServiceStats,
)
from shared.ground import CameraModel
from shared.keys import IDENT
from shared.ndarray import NdArray



class Message(BaseModel):
    """Base of every bus message: frozen, strict about unknown fields."""

    model_config = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)
    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int]

    def __eq__(self, other: object) -> bool:
        # Compare serialised forms: arrays have no single truth value under ==.
        return type(other) is type(self) and self.model_dump() == other.model_dump()  # type: ignore[union-attr]

    __hash__ = None  # type: ignore[assignment]

    def summary(self) -> str:
        """One human line, for ``biomow tap``."""
        return " ".join(f"{k}={_short(v)}" for k, v in self.__dict__.items())


def _short(value: Any) -> str:
    if isinstance(value, bytes):
        return f"<{len(value)} B>"
    if isinstance(value, np.ndarray):
        return f"<{value.dtype}{list(value.shape)}>"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, FrameRef):
        return f"#{value.seq}"
    if isinstance(value, BaseModel):
        value = value.__dict__
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{_short(v)}" for k, v in value.items()) + "}"
    if isinstance(value, tuple):
        return "(" + ",".join(_short(v) for v in value) + ")"
    return str(value)


class FrameRef(BaseModel):
    """Which frame a downstream message is about, and when it was captured."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    robot_id: str = Field(pattern=IDENT)
    camera_id: str = Field(pattern=IDENT)
    seq: int = Field(ge=0)
    capture_ns: int = Field(ge=0, description="wall clock (time.time_ns) at capture, for records")
    capture_mono_ns: int = Field(ge=0, description="CLOCK_MONOTONIC at capture, for age on the board")

    def age_ms(self, now_mono_ns: int | None = None) -> float:
        """Milliseconds since capture on this board's monotonic clock."""
        now = time.monotonic_ns() if now_mono_ns is None else now_mono_ns
        return (now - self.capture_mono_ns) / 1e6


class Frame(Message):
    """One encoded camera image."""

    SCHEMA: ClassVar[str] = "biomow.Frame"
    VERSION: ClassVar[int] = 1
    robot_id: str = Field(pattern=IDENT)
    camera_id: str = Field(pattern=IDENT)
    seq: int = Field(ge=0)
    capture_ns: int = Field(ge=0)
    capture_mono_ns: int = Field(ge=0)
    encoding: Literal["jpeg"] = "jpeg"
    width: int = Field(gt=0, le=16384)
    height: int = Field(gt=0, le=16384)
    data: bytes = Field(min_length=1)

    @property
    def ref(self) -> FrameRef:
        return FrameRef(
            robot_id=self.robot_id,
            camera_id=self.camera_id,
            seq=self.seq,
            capture_ns=self.capture_ns,
            capture_mono_ns=self.capture_mono_ns,
        )


#: which network input a frame became (shared.backbones.preprocess): the paper's centre 224 x 224
#: of the short side resized to 256, or the whole frame squashed to 224 x 224.
View = Literal["centre-crop", "whole"]

#: the smallest patch grid an Embedding may carry (the backbones' 14 x 14 at 224 input).
MIN_PATCH_GRID = 14


class CameraInfo(Message):
    """What a camera says about itself on ``camera/model`` (ARCHITECTURE §4c): its frames and where they lie on the ground.

    ``model`` is the camera model (shared.ground: the simulator's view rectangle, or a real
    camera's homography from ``biomow calibrate --save``), whose ground points are metres from the
    blade centre: the camera's mounting (height, tilt, offset) is in it. None: the camera has no
    model (a real camera not yet calibrated); a density then cannot place spots and the blade
    stays off while mowing. Published after the first frame and about once a second after, so a
    service that starts later hears it within a second.
    """

    SCHEMA: ClassVar[str] = "biomow.CameraInfo"
    VERSION: ClassVar[int] = 1
    robot_id: str = Field(pattern=IDENT)
    camera_id: str = Field(pattern=IDENT)
    time_ns: int = Field(ge=0)
    width: int = Field(gt=0, le=16384, description="the frames' width in pixels, as published")
    height: int = Field(gt=0, le=16384, description="the frames' height in pixels")
    model: CameraModel | None = Field(default=None, description="where the image lies on the ground; None: not calibrated")
    origin: str = Field(max_length=300, description="where the model comes from: the source's own view, a calibration file")


class Embedding(Message):
    """A frame's backbone embedding, and its patch features where the embedder makes them.

    ``weights_hash`` keeps banks from mixing backbones, ``view`` from mixing inputs: a bank
    built from one view is never queried with the other. Version 1 had neither ``view`` nor
    ``patches``; a v1 payload decodes as this model with their defaults (shared.codec).

    ``patches`` (issue 21, ARCHITECTURE §4b): gh x gw x C float16, one locally aware feature
    vector per cell of a grid over the network input ``view`` names (shared.backbones.patches);
    row 0 is the top of the image (the far edge of the ground ahead), columns run left to
    right. float16 halves the payload (14 x 14 x 152 x 2 B ≈ 60 kB for Lite0) at a relative
    rounding of 5e-4, far below the distances between patches.
    """

    SCHEMA: ClassVar[str] = "biomow.Embedding"
    VERSION: ClassVar[int] = 2  # 2: view and patches
    frame: FrameRef
    backbone: str = Field(min_length=1, max_length=64)
    weights_hash: str = Field(min_length=1, max_length=128)
    dim: int = Field(gt=0, le=65536)
    vector: NdArray
    inference_ms: float = Field(ge=0, allow_inf_nan=False)
    view: View = "centre-crop"
    patches: NdArray | None = None

    @model_validator(mode="after")
    def _vector_matches_dim(self) -> Embedding:
        if self.vector.dtype != np.float32 or self.vector.shape != (self.dim,):
            raise ValueError(f"vector must be float32 of shape ({self.dim},), got {self.vector.dtype}{list(self.vector.shape)}")
        p = self.patches
        if p is not None:
            if p.dtype != np.float16 or p.ndim != 3:
                raise ValueError(f"patches must be float16 of shape (rows, cols, channels), got {p.dtype}{list(p.shape)}")
            if min(p.shape[:2]) < MIN_PATCH_GRID or p.shape[2] < 1:
                raise ValueError(f"patches must be a grid of at least {MIN_PATCH_GRID} x {MIN_PATCH_GRID} cells with channels, got {list(p.shape)}")
            if not np.isfinite(p).all():
                raise ValueError("patches hold NaN or inf")
        return self


class Decision(Message):
    """Mow or spare for one frame, with the density and threshold behind it (ARCHITECTURE §4)."""

    SCHEMA: ClassVar[str] = "biomow.Decision"
    VERSION: ClassVar[int] = 3  # 2: spots (a v1 body reads as a frame-level decision); 3: view
    frame: FrameRef
    stage: Stage
    density: float | None = Field(default=None, description="kNN density ρ; None during patrol")
    tau: float | None = Field(default=None, description="threshold τ; None during patrol")
    action: Action
    reason: str = Field(max_length=200)
    spots: NdArray | None = Field(
        default=None,
        description="the spared cells of the frame's rarity map as spots (n × 3 float32: forward, right, radius metres "
        "from the blade at capture): a spare means spare these and mow the rest; None: the whole frame",
    )
    lawn_spots: NdArray | None = Field(default=None, description="the same spots in the lawn frame (x, y, radius), when a pose was joined")
    view: NdArray | None = Field(
        default=None,
        description="the ground the view shows in the lawn frame (4 x 2 float32 corners, in order round it), with lawn "
        "spots: the actuator's ground rule lets the disc run on ground such views covered (issue 34)",
    )

    @model_validator(mode="after")
    def _finite(self) -> Decision:
        for name in ("density", "tau"):
            value = getattr(self, name)
            if value is not None and math.isnan(value):
                raise ValueError(f"{name} is NaN")
        _check_spots(self.spots, self.lawn_spots)
        if self.view is not None and (self.lawn_spots is None or self.view.shape != (4, 2) or self.view.dtype != np.float32
                                      or not np.all(np.isfinite(self.view))):
            raise ValueError(f"view must be finite float32 of shape (4, 2) beside lawn_spots, got {self.view.dtype}{list(self.view.shape)}"
                             + ("" if self.lawn_spots is not None else " without lawn_spots"))
        if self.view is not None and np.abs(self.view).max() > POSE_LIMIT_M:  # a view that huge would cover any ground
            raise ValueError(f"view corners must lie within {POSE_LIMIT_M:g} m of the lawn's origin (a pose's bound)")
        return self


def _check_spots(spots: np.ndarray | None, lawn_spots: np.ndarray | None, n: int | None = None) -> None:
    """Spots are finite float32 (n, 3), a position and a radius each; lawn spots go with spots one for one.

    The one check of a Decision's and a RarityMap's spots; ``n``: how many there must be (a map's spared cells).
    """
    for name, array in (("spots", spots), ("lawn_spots", lawn_spots)):
        if array is None:
            continue
        if array.ndim != 2 or array.shape[1] != 3 or array.dtype != np.float32 or not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be finite float32 of shape (n, 3), got {array.dtype}{list(array.shape)}")
        if n is not None and len(array) != n:
            raise ValueError(f"{name} must hold one spot per spared cell ({n}), got {len(array)}")
    if lawn_spots is not None and (spots is None or len(lawn_spots) != len(spots)):
        raise ValueError("lawn_spots go with spots, one for one")


class BladeState(Message):
    """The relay's actual state, published on every change and at ≥ 1 Hz."""

    SCHEMA: ClassVar[str] = "biomow.BladeState"
    VERSION: ClassVar[int] = 3  # 2: pose_seq; 3: ground
    robot_id: str = Field(pattern=IDENT)
    on: bool
    reason: BladeReason
    time_ns: int = Field(ge=0)
    frame: FrameRef | None = None
    latency_ms: float | None = Field(default=None, allow_inf_nan=False)
    pose_seq: int | None = Field(default=None, ge=0, description="the latest pose the blade was judged at (spare spots)")
    ground: bool = Field(
        default=False,
        description="judged by the ground rule (a trusted pose, views on the lawn: issue 34); the camera may then take "
        "its floor frames at ground_floor_hz instead of floor_hz",
    )


class RarityMap(Message):
    """A view's rarity map, just before its Decision (ARCHITECTURE §3, §4b): where the blade must not run.

    ``density`` is ρ per cell against the grass-only patch memory (rows from the far edge of the
    view to the near one, columns left to right), ``spared`` the cells with ρ ≤ τ. ``spots`` are
    the spared cells on the ground relative to the blade at capture — forward and right of the
    blade centre and a radius, metres — from the density's camera model; ``lawn_spots`` the same
    in the lawn frame (x, y, radius) when a pose was joined to the frame. The frame's Decision
    carries the same spots, so the blade never waits on this message: it is for the people who
    look (the web page, Foxglove, recordings).
    """

    SCHEMA: ClassVar[str] = "biomow.RarityMap"
    VERSION: ClassVar[int] = 1
    frame: FrameRef
    density: NdArray
    spared: NdArray
    tau: float = Field(gt=0, allow_inf_nan=False)
    action: Action
    spots: NdArray
    lawn_spots: NdArray | None = None

    @model_validator(mode="after")
    def _shapes(self) -> RarityMap:
        if self.density.ndim != 2 or self.density.dtype != np.float32 or not np.all(np.isfinite(self.density)):
            raise ValueError(f"density must be a finite 2-d float32 grid, got {self.density.dtype}{list(self.density.shape)}")
        if self.spared.shape != self.density.shape or self.spared.dtype != np.bool_:
            raise ValueError(f"spared must be a bool grid of the density's shape {list(self.density.shape)}")
        _check_spots(self.spots, self.lawn_spots, int(self.spared.sum()))
        return self


class Heartbeat(Message):
    """A service's pulse (≥ 2 Hz): counters, queue depth and latency percentiles."""

    SCHEMA: ClassVar[str] = "biomow.Heartbeat"
    VERSION: ClassVar[int] = 1
    service: str = Field(pattern=IDENT)
    robot_id: str = Field(pattern=IDENT)
    time_ns: int = Field(ge=0)
    uptime_s: float = Field(ge=0)
    state: str = Field(max_length=64)
    counters: dict[str, int]
    queue_depth: int = Field(ge=0)
    latency_ms: dict[str, float] = Field(default_factory=dict, description="p50/p90/p99 of work latency")


#: how far from the lawn's origin a pose may lie; beyond it a pose is a fault, not a place (metres).
POSE_LIMIT_M = 100_000.0

#: where a pose comes from: the simulator's truth, wheel odometry, a localiser (RTK, SLAM), a recording, or the
#: camera's own visual odometry on the ground it sees (issue 32).
PoseSource = Literal["truth", "odometry", "localisation", "recording", "visual"]

#: the largest variance a pose may carry (m², rad²): beyond it a pose says nothing about where the robot is.
POSE_VARIANCE_LIMIT = 1e8

PoseVariance = Annotated[float, Field(ge=0, le=POSE_VARIANCE_LIMIT, allow_inf_nan=False)]


class Pose(Message):
    """Where the robot is, in the lawn's frame (ARCHITECTURE §3, optional).

    x, y in metres and heading in radians (0 = +x, counter-clockwise), at ``time_ns`` /
    ``mono_ns`` — the clocks a Frame's capture times use, so the density service joins a frame to
    the pose of its capture time. Published by whatever localises the robot (the sim camera source
    publishes its true pose, or drifting odometry; a camera its visual odometry); nothing
    downstream needs it to work.

    ``covariance`` (v2) is the variance of x, y (m²) and heading (rad²) as the localiser knows
    it — for a dead-reckoned pose (visual, odometry) it grows from the patrol's start without
    end, the heading's uncertainty levering the position's. What placing a spot needs is how far
    the pose may have drifted since the spot was seen: ``drift_sd_m``, the position sd the pose
    gathered over its last ``drift_way_m`` of way (relative to the pose then, so an old heading
    error, which turns the spot and the path alike, does not count; shared.pose judges it).
    ``quality`` (v2), 0…1, is how far the localiser trusts its latest step (visual: the image
    registration's figure: low texture, blur, a bump, a lift bring it down). None: not said; a
    v1 pose decodes with all None.
    """

    SCHEMA: ClassVar[str] = "biomow.Pose"
    VERSION: ClassVar[int] = 2  # 2: source visual, covariance and quality
    robot_id: str = Field(pattern=IDENT)
    seq: int = Field(ge=0)
    time_ns: int = Field(ge=0, description="wall clock (time.time_ns) of the pose, for records")
    mono_ns: int = Field(ge=0, description="CLOCK_MONOTONIC of the pose, joined with frames' capture_mono_ns")
    x: float = Field(ge=-POSE_LIMIT_M, le=POSE_LIMIT_M, allow_inf_nan=False, description="metres, lawn frame")
    y: float = Field(ge=-POSE_LIMIT_M, le=POSE_LIMIT_M, allow_inf_nan=False, description="metres, lawn frame")
    heading: float = Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False, description="radians, 0 = +x, CCW")
    source: PoseSource = "truth"
    covariance: tuple[PoseVariance, PoseVariance, PoseVariance] | None = Field(
        default=None, description="variances of x, y (m²) and heading (rad²); None: not given",
    )
    quality: float | None = Field(default=None, ge=0, le=1, allow_inf_nan=False, description="the localiser's trust in its latest step, 0-1")
    drift_sd_m: float | None = Field(default=None, ge=0, le=POSE_LIMIT_M, allow_inf_nan=False,
                                     description="position sd gathered over the last drift_way_m of way, relative to the pose then")
    drift_way_m: float | None = Field(default=None, ge=0, le=POSE_LIMIT_M, allow_inf_nan=False, description="the way drift_sd_m is over, m")

    @model_validator(mode="after")
    def _drift_with_its_way(self) -> Pose:
        if (self.drift_sd_m is None) != (self.drift_way_m is None):
            raise ValueError("drift_sd_m and drift_way_m go together (the drift, and the way it is over)")
        return self


class MowerState(Message):
    """What the mower's own controller says about the blade, from a bridge (``mower/state``).

    A robot mower's stack (OpenMower, Mowgli) knows when its mow motor must not run: docked,
    charging, in an emergency stop, or simply not mowing. A bridge publishes that here at ≥ 2 Hz
    (the last word it has, with its age), so the actuator can keep the blade off in those states
    (``safety.mower_state = "require"``) and off when the word goes stale or the link is down.
    The bridge decides ``blade_allowed`` from the stack's own fields, so the actuator needs no
    stack-specific names.
    """

    SCHEMA: ClassVar[str] = "biomow.MowerState"
    VERSION: ClassVar[int] = 1
    robot_id: str = Field(pattern=IDENT)
    time_ns: int = Field(ge=0, description="wall clock (time.time_ns) when the bridge published this")
    stack: str = Field(max_length=32, description="whose state this is, e.g. openmower")
    link: bool = Field(description="whether the bridge is connected to the mower's broker now")
    age_ms: float | None = Field(default=None, ge=0, allow_inf_nan=False,
                                 description="how old the mower's last state is; None: never heard from it")
    state: str = Field(default="", max_length=64, description="the stack's state name (OpenMower: IDLE, MOWING, DOCKING, ...)")
    sub_state: str = Field(default="", max_length=128)
    emergency: bool = False
    charging: bool = Field(default=False, description="on the charger, i.e. docked")
    rain: bool | None = Field(default=None, description="the stack's rain sensor; None where it does not say")
    battery: float | None = Field(default=None, ge=0, le=1, allow_inf_nan=False, description="battery, 0–1")
    blade_allowed: bool = Field(description="the stack may run its mow motor now: fresh, linked, mowing, no emergency, not charging")
    why: str = Field(max_length=200, description="why the blade is not allowed (empty when it is)")


class Stats(Message):
    """Reply of a ``<service>/stats`` queryable: the heartbeat plus service-specific detail."""

    SCHEMA: ClassVar[str] = "biomow.Stats"
    VERSION: ClassVar[int] = 6  # 3: the density's place map; 4: the router's stats; 5: the density's camera model; 6: its map's session share
    heartbeat: Heartbeat
    detail: ServiceStats | None = Field(default=None, description="None for a service without one")


#: what a control queryable understands (``density/control``); ``tau-share`` takes ``share``.
ControlOp = Literal["mow", "reset", "snapshot", "status", "tau-share"]


class Command(Message):
    """A request to a control queryable, e.g. ``{"op": "mow"}`` on ``density/control``.

    An op outside :data:`ControlOp` fails decoding, so the runtime answers it with a refusal
    naming the ops there are.
    """

    SCHEMA: ClassVar[str] = "biomow.Command"
    VERSION: ClassVar[int] = 3  # 3: tau-share and its share
    op: ControlOp
    share: float | None = Field(
        default=None, gt=0, lt=1, allow_inf_nan=False,
        description="tau-share: spare about this share of the lawn (τ set again on the bank as it is now)",
    )

    @model_validator(mode="after")
    def _share_with_its_op(self) -> Command:
        if (self.op == "tau-share") != (self.share is not None):
            raise ValueError("share goes with op 'tau-share' (0 < share < 1), and only with it")
        return self


class Reply(Message):
    """Answer to a :class:`Command`; the density's control replies carry its stats."""

    SCHEMA: ClassVar[str] = "biomow.Reply"
    VERSION: ClassVar[int] = 4  # 3: DensityStats carries the place map; 4: its camera model
    ok: bool
    message: str = ""
    detail: DensityStats | None = None


ALL_MESSAGES: tuple[type[Message], ...] = (
    Frame, CameraInfo, Embedding, Decision, BladeState, RarityMap, Pose, Heartbeat, Stats, Command, Reply, MowerState,
)
