"""The camera service: read a source, JPEG-encode, publish Frames on ``camera/frame``.

The loop ticks at ``fps``; with ``capture = "travel"`` (the default) :class:`~services.camera.pacing.Pacer`
lets only the ticks through at which the mower has driven a step, turned onto new ground, or the
blade needs a fresh decision (shared/capture.py), so CPU follows metres driven, not seconds.
A source that knows the robot's pose (the simulated lawn) has it published on
``localisation/pose`` with the frame's capture times, so the density service can join them; or
the camera publishes its own, the visual odometry's on the raw frames (``publish_pose``,
:mod:`services.camera.visual`, issue 32). A camera with a visual pose registers every tick's
frame (10 Hz: 3 cm at 0.3 m/s), not only the frames it publishes: frames by travel come a step
of up to 11 cm apart (9 cm, rounded up to a tick), too little overlap with a 18 cm deep view to
register, and none at all while standing with the blade off; the pacer takes that pose in
process, not from the bus (the simulated lawn's own drive still paces its frames). Driving slower than
0.32 m/s it registers a tick in two, the step still registrable (:mod:`services.camera.stride`); parked with the
blade off, every 0.4 s only, publishing about once a second (:mod:`services.camera.rest`).
"""

from __future__ import annotations

import threading
import time

import cv2

from services.camera.model import CameraDescription
from services.camera.pacing import Pacer
from services.camera.rest import Rest
from services.camera.stride import Stride
from services.camera.settings import CameraSettings
from services.camera.sources import SourceError, SourceExhausted, make_source
from services.camera.visual import VisualPose, publishing
from shared.messages import CameraStats, Frame, Pose
from shared.runtime import Runtime


class RateClock:
    """Ticks at a fixed rate without drift; rate 0 means never wait."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz if hz > 0 else 0.0
        self._next = time.monotonic()

    def wait(self, stop: threading.Event) -> bool:
        """Sleep until the next tick; False if ``stop`` was set meanwhile."""
        if self.period:
            self._next += self.period
            delay = self._next - time.monotonic()
            if delay < -self.period:  # fell far behind: re-anchor instead of bursting
                self._next = time.monotonic()
            elif delay > 0 and stop.wait(delay):
                return False
        return not stop.is_set()


def encode_jpeg(image, quality: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise SourceError("JPEG encoding failed")
    return buf.tobytes()


def main(settings: CameraSettings, stop: threading.Event | None = None) -> int:
    """Publish frames until ``stop`` is set, the source ends or ``max_frames`` is reached.

    Returns:
        The number of frames published.
    """
    stop = stop or threading.Event()
    cv2.setNumThreads(settings.threads)  # process-wide; before the source renders or decodes anything
    seq = 0
    pacer: Pacer | None = None

    def detail() -> CameraStats:
        if pacer is None:
            return CameraStats(seq=seq, source=settings.source.type, fps=settings.fps, capture="starting")
        n = pacer.rt.counters  # the heartbeat's counts: each capture is counted once, by Pacer.took
        return CameraStats(seq=seq, source=settings.source.type, fps=settings.fps, capture=pacer.capture,
                           travelled_m=pacer.rule.travelled_m, frames_by_travel=n.get("frames_by_travel"),
                           frames_by_turn=n.get("frames_by_turn"), frames_by_floor=n.get("frames_by_floor"),
                           frames_by_clock=n.get("frames_by_clock"))

    with Runtime("camera", settings, stop, detail=detail) as rt, make_source(settings.source) as source:
        publish = rt.publisher(rt.keys.frame)
        publish_pose = rt.publisher(rt.keys.pose)
        describe = CameraDescription(settings, source, rt.publisher(rt.keys.camera_model), rt.log)
        source.attach(rt)  # a closed-loop source (sim) subscribes to what it needs here
        visual = _visual(settings, describe, rt)
        pacer = Pacer(settings, source, rt, own_pose="visual" if visual is not None else None)
        every_tick = visual is not None and not source.frame_paced  # a frame by travel is too far from the last to register
        rest = Rest(settings.visual.rest) if every_tick and pacer.rests and settings.visual.rest.on else None
        stride = Stride(settings.visual.stride, 1.0 / settings.fps) if every_tick and pacer.rests and settings.fps > 0 else None
        clock = RateClock(settings.fps)
        while clock.wait(stop):
            rt.beat()
            tick_s = time.monotonic()
            if rest is not None and rest.skip(tick_s, not pacer.resting_allowed(tick_s)):
                rt.counters.inc("rest_ticks")  # parked, the blade off: this tick unread (services/camera/rest.py)
                continue
            if stride is not None and stride.skip(tick_s, visual.depth_m) and pacer.due(tick_s) is None:
                rt.counters.inc("stride_ticks")  # driving: the step to the next tick still registers (services/camera/stride.py)
                continue
            reason = None if every_tick else pacer.due(tick_s)
            if reason is None and not every_tick:
                continue
            try:
                image = source.read()
                capture_ns, capture_mono_ns = time.time_ns(), time.monotonic_ns()
                own = _register(visual, image, capture_mono_ns, capture_ns, source.pose(), rt) if visual is not None else None
                if own is not None:
                    pacer.take_own(own, capture_mono_ns)
                    step = visual.last
                    moved = None if step is None else (step.forward_m, step.right_m, step.turn_rad)
                    quality = 0.0 if step is None else step.quality
                    if rest is not None:
                        rest.step(moved, quality, tick_s, not pacer.resting_allowed(tick_s))
                    if stride is not None:
                        stride.step(moved, quality, tick_s)
                elif stride is not None:
                    stride.wake()  # a frame the odometry could not take: every tick until a step is trusted
                if every_tick:
                    reason = pacer.due(tick_s)
                if own is not None:  # a frame that goes out takes its pose with it (and wakes a resting camera)
                    if rest is None or rest.publish_due(tick_s, frame_due=reason is not None):
                        publish_pose(own)
                    else:
                        rt.counters.inc("rest_poses_held")
                if reason is None:
                    continue
                t0 = time.perf_counter()
                data = encode_jpeg(image, settings.jpeg_quality)
            except SourceExhausted as exc:
                rt.log.info("%s; stopping", exc)
                break
            except SourceError as exc:
                rt.counters.inc("source_errors")
                rt.log.warning("%s", exc)
                stop.wait(settings.retry_s)
                continue
            height, width = image.shape[:2]
            pose = source.pose() if visual is None and publishing(settings.publish_pose, settings.source.type, describe.model) == "source" else None
            if pose is not None:
                x, y, heading, kind = pose
                publish_pose(Pose(
                    robot_id=settings.robot_id, seq=seq, time_ns=capture_ns, mono_ns=capture_mono_ns,
                    x=x, y=y, heading=heading, source=kind,
                ))
            publish(
                Frame(
                    robot_id=settings.robot_id,
                    camera_id=settings.camera_id,
                    seq=seq,
                    capture_ns=capture_ns,
                    capture_mono_ns=capture_mono_ns,
                    width=width,
                    height=height,
                    data=data,
                )
            )
            describe.frame(width, height)
            rt.counters.inc("processed")
            pacer.took(reason, tick_s)
            if rest is not None:  # a frame by travel or turn: the pacer's pose moved, whatever the registration said
                rest.wake()
            rt.observe_latency((time.perf_counter() - t0) * 1e3)
            seq += 1
            if settings.max_frames is not None and seq >= settings.max_frames:
                rt.log.info("published max_frames=%d; stopping", seq)
                break
    return seq


def _visual(settings: CameraSettings, describe: CameraDescription, rt: Runtime) -> VisualPose | None:
    """The camera's visual pose, when ``publish_pose`` comes to ``visual`` here; None otherwise (said in the log)."""
    mode = publishing(settings.publish_pose, settings.source.type, describe.model)
    if mode != "visual":
        if settings.publish_pose == "auto" and describe.model is None:
            rt.log.warning("no visual pose: the camera has no model to register the ground with (%s)", describe.origin)
        return None
    if describe.model is None:
        rt.log.error("publish_pose = 'visual' needs the camera's model, and there is none (%s): no pose", describe.origin)
        return None
    rt.log.info("pose: visual odometry (%s) on the raw frames, on localisation/pose", settings.visual.odometry.method)
    return VisualPose(describe.model, settings.visual, settings.robot_id)


def _register(visual: VisualPose, image, mono_ns: int, time_ns: int, source_pose, rt: Runtime) -> Pose | None:
    """Register the frame: its pose, to publish and pace by; a frame it cannot take is counted (None) and the camera goes on."""
    wheels = source_pose[:3] if source_pose is not None and source_pose[3] == "odometry" else None
    try:
        pose, why = visual.frame(image, mono_ns, time_ns, wheels)
    except ValueError as exc:
        rt.reject("visual_frame", f"visual odometry: {exc}")
        return None
    if why:
        rt.counters.inc("visual_untrusted")
        rt.counters.inc(f"visual_untrusted_{why.replace(' ', '_')}")
    return pose
