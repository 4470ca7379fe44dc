"""The density service: Embeddings in, one Decision per Embedding out, in order.

Load config, restore the bank, wire ``embedder/embedding`` to :class:`DensityCore`, answer
``density/control`` (``mow``, ``reset``, ``snapshot``, ``status``) and ``density/stats``.
Poses (``localisation/pose``), when something publishes them, give each embedding its place
(joined by the frame's capture time); without them the service decides exactly as before.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from services.density.camera import CameraChoice
from services.density.rarity import rarity_message, spots_of, view_of
from services.density.settings import CaptureTimeSettings, DensityServiceSettings
from shared.density import BankTooSmall, EmbeddingRejected, limit_threads
from shared.density.core import DensityCore
from shared.density.store import BankStore
from shared.density.places import view_point
from shared.messages import CameraInfo, Command, ControlOp, Decision, Embedding, FrameRef, Pose, Reply
from shared.pose import PoseGate, PoseTrack, TimedPose
from shared.inbox import Received
from shared.runtime import Runtime

log = logging.getLogger("biomow.density")


def main(settings: DensityServiceSettings, stop: threading.Event | None = None) -> None:
    """Decide until ``stop`` is set; the bank is snapshotted on the way out."""
    stop = stop or threading.Event()
    limit_threads(settings.threads)
    with BankStore(settings.state_dir) as store:
        core = DensityCore(settings, store)
        for problem in core.restore():
            log.error("%s", problem)
        camera = CameraChoice(settings.camera)
        with Runtime("density", settings, stop, detail=lambda: core.stats().model_copy(update={"camera_model": camera.describe()})) as rt:
            rt.log.info("%s", camera.describe())
            rt.counters.inc("quarantined", core.quarantined)  # journal records set aside at start-up
            rt.serve(rt.keys.density_control, lambda cmd: control(core, cmd))
            embeddings = rt.inbox(rt.keys.embedding, maxsize=settings.queue_size, overflow="drop-oldest")
            poses = rt.inbox(rt.keys.pose, maxsize=256, overflow="drop-oldest")
            infos = rt.inbox(rt.keys.camera_model, maxsize=4, overflow="drop-oldest")
            track = PoseTrack()
            gate = PoseGate(settings.pose)
            publish = rt.publisher(rt.keys.decision, express=True)
            publish_map = rt.publisher(rt.keys.rarity, express=True)
            try:
                while not stop.is_set():
                    rt.beat()
                    for item in embeddings.get_batch(64, timeout=rt.idle_wait_s):
                        take_poses(rt, settings, poses.get_batch(256, timeout=0), track, gate)
                        take_camera(rt, settings, infos.get_batch(4, timeout=0), camera)
                        embedding = rt.decode(item, Embedding)
                        if embedding is None:
                            continue
                        if embedding.frame.robot_id != settings.robot_id:
                            rt.reject("identity", f"embedding of robot {embedding.frame.robot_id!r}, not {settings.robot_id!r}")
                            continue
                        untimely = capture_time_problem(embedding.frame, settings.capture, time.time_ns(), time.monotonic_ns())
                        if untimely is not None:
                            rt.reject(untimely[0], f"embedding of frame #{embedding.frame.seq}: {untimely[1]}")
                            continue
                        t0 = time.perf_counter()
                        pose = pose_of(rt, settings, track, embedding)
                        where = None if pose is None else view_point(pose.x, pose.y, pose.heading, settings.places.view_ahead_m)
                        try:
                            verdict = core.accept(
                                embedding.vector, embedding.backbone, bank_identity(embedding), embedding.dim,
                                where=where, t=embedding.frame.capture_ns / 1e9,
                                patches=None if embedding.patches is None else embedding.patches.astype("float32"),
                            )
                        except EmbeddingRejected as exc:
                            rt.reject(exc.reason, f"embedding of frame #{embedding.frame.seq}: {exc}")
                            continue
                        spots = lawn_spots = view = None
                        action, reason = verdict.action, verdict.reason
                        if verdict.rarity is not None:
                            model, why = camera.current()
                            if model is None:  # no spot can be placed: the whole view is spared, the blade stays off
                                rt.reject("camera_model", f"embedding of frame #{embedding.frame.seq}: {why}; spared whole")
                                action, reason = "spare", f"camera model {why}"[:200]
                            else:
                                spots, lawn_spots = spots_of(verdict.rarity, model, settings.lawn_axes, pose)
                                view = view_of(model, settings.lawn_axes, pose)
                                publish_map(rarity_message(embedding, verdict.rarity, spots, lawn_spots))
                        publish(
                            Decision(
                                frame=embedding.frame, stage=verdict.stage, density=verdict.density, tau=verdict.tau,
                                action=action, reason=reason, spots=spots, lawn_spots=lawn_spots, view=view,
                            )
                        )
                        rt.observe_latency((time.perf_counter() - t0) * 1e3)
                        rt.counters.inc("processed")
                        if core.places.refused > rt.counters.get("places_full"):  # a view at a new place beyond places.max_places
                            rt.counters.inc("places_full", core.places.refused - rt.counters.get("places_full"))
                    take_poses(rt, settings, poses.get_batch(256, timeout=0), track, gate)
                    take_camera(rt, settings, infos.get_batch(4, timeout=0), camera)
                    if core.patrol_done():
                        try:
                            tau = core.start_mowing()
                            rt.log.info("automatic switch to mowing (τ=%.4g)", tau)
                        except BankTooSmall as exc:
                            rt.log.warning("%s", exc)
                    core.snapshot_if_due()
            finally:
                core.snapshot_if_due(force=True)


def capture_time_problem(frame: FrameRef, limits: CaptureTimeSettings, now_ns: int, now_mono_ns: int) -> tuple[str, str] | None:
    """Why ``frame``'s capture time rules its embedding out, as (reason, text); None when it is plausible.

    Both stamps are checked against this board's clocks read now (``now_ns`` wall clock,
    ``now_mono_ns`` CLOCK_MONOTONIC): the monotonic one is what the actuator ages decisions by,
    the wall clock one becomes the session clock and the places' times.
    """
    for clock, captured, now in (("monotonic", frame.capture_mono_ns, now_mono_ns), ("wall", frame.capture_ns, now_ns)):
        ahead_s = (captured - now) / 1e9
        if ahead_s > limits.max_future_s:
            return "future", (
                f"captured {ahead_s:.6g} s ahead of this board's {clock} clock (capture.max_future_s = {limits.max_future_s:g}): "
                "not this board's camera now (a replayed recording needs --restamp)"
            )
        if -ahead_s > limits.max_age_s:
            return "stale", (
                f"captured {-ahead_s:.6g} s ago by this board's {clock} clock (capture.max_age_s = {limits.max_age_s:g}): "
                "not a frame of this drive (a replayed recording needs --restamp)"
            )
    return None


def take_poses(rt: Runtime, settings: DensityServiceSettings, items: list[Received], track: PoseTrack, gate: PoseGate) -> None:
    """Decode and keep the poses that arrived; another robot's, one off the lawn or one the gate refuses is counted.

    A pose the gate does not let through (a jump, another source, one in doubt) is not kept: the
    frames around it are decided without a place rather than placed where a stranger said.
    """
    for item in items:
        pose = rt.decode(item, Pose)
        if pose is None:
            continue  # NaN, ±inf or beyond ±100 km fail validation: counted as rejected_invalid
        if pose.robot_id != settings.robot_id:
            rt.reject("identity", f"pose of robot {pose.robot_id!r}, not {settings.robot_id!r}")
            continue
        if not settings.places.inside(pose.x, pose.y):
            rt.reject("pose_bounds", f"pose ({pose.x:.2f}, {pose.y:.2f}) m lies outside the lawn {settings.places.bounds_m}")
            continue
        if not gate.check(pose, item.recv_mono_ns, rt.reject):
            continue
        track.add(TimedPose(pose.mono_ns, pose.x, pose.y, pose.heading))
        rt.counters.inc("poses")


def take_camera(rt: Runtime, settings: DensityServiceSettings, items: list[Received], camera: CameraChoice) -> None:
    """Hand the camera's descriptions to ``camera``; a change of model is logged (an error when no spot can be placed)."""
    for item in items:
        info = rt.decode(item, CameraInfo)
        if info is None:
            continue
        if info.robot_id != settings.robot_id:
            rt.reject("identity", f"camera model of robot {info.robot_id!r}, not {settings.robot_id!r}")
            continue
        line = camera.hear(info)
        if line is not None:
            rt.log.log(logging.INFO if camera.current()[0] is not None else logging.ERROR, "%s", line)


def pose_of(rt: Runtime, settings: DensityServiceSettings, track: PoseTrack, embedding: Embedding) -> TimedPose | None:
    """The pose at the embedding's frame's capture time; None (counted) without one.

    No pose ever seen means no localiser on this robot: nothing is counted then.
    """
    if not len(track):
        return None
    joined = track.at(embedding.frame.capture_mono_ns, round(settings.places.max_pose_gap_s * 1e9))
    rt.counters.inc(f"pose_{joined.why}")
    return joined.pose


def bank_identity(embedding: Embedding) -> str:
    """What a bank built from this embedding is keyed on besides its backbone: the weights, and the view if not the paper's.

    A bank of centre-crop embeddings is never queried with whole-view ones (nor the other way).
    """
    return embedding.weights_hash if embedding.view == "centre-crop" else f"{embedding.weights_hash}/{embedding.view}"


def control(core: DensityCore, command: Command | None) -> Reply:
    """``density/control``: ``mow`` ends the patrol, ``reset`` starts over, ``snapshot``, ``status``,
    ``tau-share`` (with ``share``) spares about that share of the lawn from now on.

    No command (a bare query) asks for the status. An unknown op never gets here: it fails
    decoding, and the runtime's refusal names the ops there are.
    """
    command = command or Command(op="status")
    return CONTROL[command.op](core, command)


def _mow(core: DensityCore, command: Command) -> Reply:
    try:
        tau = core.start_mowing()
    except BankTooSmall as exc:
        return Reply(ok=False, message=str(exc), detail=core.stats())
    return Reply(ok=True, message=f"mowing, τ={tau:.6g}", detail=core.stats())


def _reset(core: DensityCore, command: Command) -> Reply:
    moved = core.reset()
    return Reply(ok=True, message=f"new patrol; old bank files moved aside: {moved or 'none'}", detail=core.stats())


def _snapshot(core: DensityCore, command: Command) -> Reply:
    written = core.snapshot_if_due(force=True)
    return Reply(ok=True, message="snapshot written" if written else "nothing to snapshot", detail=core.stats())


def _status(core: DensityCore, command: Command) -> Reply:
    return Reply(ok=True, message=core.stage, detail=core.stats())


def _tau_share(core: DensityCore, command: Command) -> Reply:
    share = command.share
    assert share is not None  # Command's validator requires it with this op
    try:
        tau = core.set_spare_share(share)
    except (ValueError, BankTooSmall) as exc:
        return Reply(ok=False, message=str(exc), detail=core.stats())
    if tau is None:
        return Reply(ok=True, message=f"spare share {share:g} kept for the end of the patrol", detail=core.stats())
    return Reply(ok=True, message=f"spare share {share:g}: τ={tau:.6g} on the bank as it is now", detail=core.stats())


#: one handler per op of :data:`~shared.messages.ControlOp`.
CONTROL: dict[ControlOp, Callable[[DensityCore, Command], Reply]] = {
    "mow": _mow, "reset": _reset, "snapshot": _snapshot, "status": _status, "tau-share": _tau_share,
}
