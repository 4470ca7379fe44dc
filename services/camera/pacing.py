"""Which ticks of the camera's clock take a frame: the travel rule (shared/capture.py) fed with the robot's pose.

The camera's loop ticks at ``fps`` (the ceiling) and asks :class:`Pacer` at every tick. The pose
comes from the source's own drive where it has one (the simulated lawn: a pose costs no render),
else from the camera's own visual pose, handed over in process, else from ``localisation/pose``
(a mower's odometry or localiser, the OpenMower bridge); each is checked by
:class:`shared.pose.PoseGate` (a refused pose counts as none); one older than
``pose_timeout_s`` counts as none, and without a pose every tick is a frame, as a
clock camera's ("clock (no pose)" in the stats, ``frames_by_clock`` in the heartbeat). The floor
applies while the blade may be on: its last ``blade/state`` said on, or is older than
``blade_timeout_s`` (no actuator heard: unknown, so assume on). While that fresh state says the
actuator judges by ground (``ground``, issue 34) the floor is ``ground_floor_hz``: the blade then
needs fresh views of the ground ahead, which travel frames give, and a decision within the
ground's deadman, which the lower floor gives; any other state, or none, keeps ``floor_hz``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from shared.capture import CaptureReason, TravelRule
from shared.codec import DecodeError, decode
from shared.messages import BladeState, Pose
from shared.pose import PoseGate

if TYPE_CHECKING:
    from services.camera.settings import CameraSettings
    from services.camera.sources import Source
    from shared.runtime import Runtime

_NS = 1e-9


class Pacer:
    """Decides tick by tick whether the camera takes a frame; ``capture`` says how it decides now."""

    def __init__(self, settings: CameraSettings, source: Source, rt: Runtime, own_pose: str | None = None) -> None:
        """``own_pose``: the source of the pose this camera itself publishes (``visual``), if any: unless its settings
        name another, the pacer paces by that pose alone, handed over in process (:meth:`take_own`, every registered
        frame's, published or not), and hears nothing on ``localisation/pose``."""
        self.settings, self.source, self.rt = settings, source, rt
        floor_hz = min(settings.floor_hz, settings.fps) if settings.fps > 0 else settings.floor_hz  # fps 0: clock only
        self.rule = TravelRule(step_m=settings.step_m(source.view_depth_m()), floor_s=1.0 / floor_hz,
                               turn_rad=math.radians(settings.turn_deg))
        if settings.capture == "travel" and settings.floor_hz > settings.fps:
            rt.log.warning("floor_hz %g is above fps %g, the ceiling: the floor is %g Hz; check it still feeds the actuator's "
                           "deadman (docs/robot-guide.md)", settings.floor_hz, settings.fps, settings.fps)
        self._paced = source.frame_paced  # a source's settings fix it: read once, not every tick
        self._fixed: str | None = None
        if settings.capture == "clock":
            self._fixed = "clock"
        elif self._paced:
            self._fixed = "clock (lock-step drive)"
        self._own = not self._paced and source.drive_pose() is not None
        checks = settings.pose
        if own_pose is not None and checks.source not in (None, own_pose):
            rt.log.warning("pose.source = %r, but this camera publishes the %r pose: it paces by the other's", checks.source, own_pose)
            own_pose = None
        self._in_process = own_pose is not None and not self._own
        listen = not (self._paced or self._own or self._in_process)
        self._poses = rt.inbox(rt.keys.pose, maxsize=8, overflow="drop-oldest") if listen else None
        self._blades = None if self._fixed else rt.inbox(rt.keys.blade_state, maxsize=4, overflow="drop-oldest")
        self._pose: tuple[float, float, float] | None = None
        self._pose_rx_s = -math.inf
        self._gate = PoseGate(checks)
        self._blade_on = False
        self._blade_ground = False
        self._blade_rx_s = -math.inf
        self._ground_floor_s = 1.0 / (min(settings.ground_floor_hz, settings.fps) if settings.fps > 0 else settings.ground_floor_hz)
        self._tick_pose: tuple[float, float, float] | None = None
        self.capture = self._fixed or ("travel" if self._own else "clock (no pose)")
        rt.log.info("capture: %s (step %.3f m, floor %g Hz while the blade may be on, ceiling %g fps, pose from %s)",
                    self.capture, self.rule.step_m, settings.floor_hz, settings.fps,
                    "—" if self._fixed else "the source" if self._own else f"its own {own_pose} pose" if self._in_process
                    else "localisation/pose")

    def due(self, now_s: float) -> CaptureReason | None:
        """Whether this tick (at monotonic ``now_s``) takes a frame, and why."""
        if self._paced:
            return "clock"
        pose = self.source.drive_pose() if self._own else self._bus_pose(now_s)
        if self._fixed is not None:  # capture = clock: the way is still measured, for CPU per metre
            if pose is not None:
                self.rule.observe(pose)
            return "clock"
        capture = "travel" if pose is not None else "clock (no pose)"
        if capture != self.capture:
            log = self.rt.log.info if pose is not None else self.rt.log.warning
            why = "pose is back" if pose is not None else (
                f"no trusted pose for {self.settings.pose_timeout_s:g} s: a frame every tick at {self.settings.fps:g} fps")
            log("capture: %s (%s)", capture, why)
            self.capture = capture
        self._tick_pose = pose
        may_be_on = self.blade_may_be_on(now_s)
        return self.rule.due(pose, now_s, may_be_on, self._ground_floor_s if self._by_ground(now_s) else None)

    def took(self, reason: CaptureReason, now_s: float) -> None:
        """The frame this tick asked for was published."""
        self.rule.took(reason, self._tick_pose, now_s)
        self.rt.counters.inc(f"frames_by_{reason}")

    def take_own(self, pose: Pose, mono_ns: int) -> None:
        """This camera's own pose at a frame it registered (``own_pose``), checked as a pose from the bus would be; a
        source with a drive of its own paces by that instead (nothing taken)."""
        if self._in_process:
            self._take(pose, mono_ns)

    def _bus_pose(self, now_s: float) -> tuple[float, float, float] | None:
        for item in self._poses.get_batch(self._poses.maxsize, timeout=0) if self._poses is not None else ():
            pose = self._decoded(item, Pose)
            if pose is not None and pose.robot_id == self.settings.robot_id:
                self._take(pose, item.recv_mono_ns)
        return self._pose if now_s - self._pose_rx_s <= self.settings.pose_timeout_s else None

    def _take(self, pose: Pose, rx_ns: int) -> None:
        verdict = self._gate.judge_pose(pose, rx_ns)
        if verdict.refused is not None:
            self.rt.reject(verdict.refused, f"pose {pose.seq} refused: {verdict.why}")
        if verdict.ignored:  # another publisher's pose: the one this camera paces by stands
            return
        if not verdict.use:
            # a stranger's jump, or a step the odometry could not trust, is no travel: none until one is trusted
            self._pose, self._pose_rx_s = None, -math.inf
            return
        self._pose, self._pose_rx_s = (pose.x, pose.y, pose.heading), rx_ns * _NS

    @property
    def rests(self) -> bool:
        """Whether ticks may go unread while parked (:mod:`services.camera.rest`): travel capture only, where a tick with
        nothing driven takes no frame; a clock's or a lock-step drive's every tick is a frame."""
        return self._fixed is None

    def resting_allowed(self, now_s: float) -> bool:
        """This tick may go unread as far as the frames go: frames by travel (a pose heard) and the blade off."""
        return self.capture == "travel" and not self.blade_may_be_on(now_s)

    def blade_may_be_on(self, now_s: float) -> bool:
        """Its last ``blade/state`` said on, or none was heard for ``blade_timeout_s``."""
        assert self._blades is not None
        for item in self._blades.get_batch(self._blades.maxsize, timeout=0):
            state = self._decoded(item, BladeState)
            if state is not None:
                self._blade_on, self._blade_ground, self._blade_rx_s = state.on, state.ground, item.recv_mono_ns * _NS
        return self._blade_on or now_s - self._blade_rx_s > self.settings.blade_timeout_s

    def _by_ground(self, now_s: float) -> bool:
        """The latest blade state, still fresh, says the actuator judges by ground (after :meth:`blade_may_be_on`)."""
        return self._blade_ground and now_s - self._blade_rx_s <= self.settings.blade_timeout_s

    def _decoded(self, item, model):
        try:
            return decode(item.payload, model)
        except DecodeError as exc:
            self.rt.reject(exc.reason, f"{item.key}: {exc}")
            return None
