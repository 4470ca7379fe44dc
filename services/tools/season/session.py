"""One week's mowing session: the robot drives ``frames`` frames, and the strategy's blades cut behind it.

Frame i is the camera's view at pose i; the step from pose i to i + 1 is cut with the blade that
frame i's decision left (as the ``sim`` camera source does in closed loop with the actuator).

The camera strategies render and embed ``chunk`` frames ahead, in one batch, and decide them in
order. That is exact as long as the robot does not come back within a chunk to ground it cut in
that chunk — the path does not depend on the blades, only the look of cut ground does. A spot
revisited within a chunk (16 frames, 8 s of driving by default) is seen uncut: the one
approximation of the season against the live pipeline.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from shared.backbones import Backbone, decode_jpeg
from shared.lawn import Lawn, Pose, Robot, SimCamera, cut_along, render_view

from services.tools.season.settings import SeasonSettings
from services.tools.season.strategies import CameraBlades, CameraCounts, Zone

#: progress(frames done in this session)
Progress = Callable[[int], None]


@dataclass(frozen=True)
class SessionReport:
    """What one session did: frames, blade-on steps, and for camera strategies the decisions and the bank."""

    frames: int
    blade_on_share: float  # share of the steps driven with the blades on
    wall_s: float
    embed_s: float = 0.0  # rendering, JPEG and backbone (camera strategies)
    counts: CameraCounts | None = None
    sigma_d: float | None = None
    tau: float | None = None
    bank_size: int | None = None
    ground_spared_share: float | None = None  # the rarity map's share of the ground it judged this session that it spared
    ground_aim_share: float | None = None  # the share its τ aims at (spare-share); None: another rule


def week_robot(season: SeasonSettings, week: int, lawn: Lawn) -> Robot:
    """Week ``week``'s robot: the same seeded drive for every strategy."""
    seed = int(np.random.SeedSequence([season.seed, week]).generate_state(1)[0])
    return Robot(season.robot.model_copy(update={"seed": seed}), lawn.width_m, lawn.height_m)


def drive_blind(
    lawn: Lawn, robot: Robot, season: SeasonSettings, zone: Zone | None = None, progress: Progress | None = None
) -> SessionReport:
    """A session without a camera: blades on everywhere (``zone`` None) or everywhere outside ``zone``."""
    t0 = time.perf_counter()
    width = season.robot.blade_width_m
    for i in range(1, season.frames):
        robot.step(season.dt_s)
        if zone is None:
            cut_along(lawn, robot.last_waypoints, width, True)
        else:
            zone.cut_along(lawn, robot.last_waypoints, width)
        if progress is not None and i % 100 == 0:
            progress(i)
    return SessionReport(frames=season.frames, blade_on_share=1.0, wall_s=time.perf_counter() - t0)


def camera_stream(season: SeasonSettings, robot: Robot) -> tuple[int, int]:
    """The session camera's seed stream beside the view's own: the season's and the week's robot."""
    return season.seed & 0xFFFFFFFF, robot.settings.seed & 0xFFFFFFFF


def session_camera(season: SeasonSettings, robot: Robot) -> SimCamera:
    """The session's camera: its light and noise seeded by the view's seed, the season's and the week's robot."""
    return SimCamera(season.view, camera_stream(season, robot))


def look(lawn: Lawn, pose: Pose, season: SeasonSettings, camera: SimCamera | None = None, t_s: float = 0.0,
         speed_mps: float = 0.0) -> np.ndarray:
    """The frame the embedder gets at ``pose``: rendered (by ``camera`` at ``t_s`` when given: light, blur, noise),
    and through the camera's JPEG round trip."""
    image = render_view(lawn, pose, season.view) if camera is None else camera.shoot(lawn, pose, t_s, speed_mps)
    if season.jpeg_quality is None:
        return image
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, season.jpeg_quality])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise RuntimeError("JPEG encoding of a rendered frame failed")
    return decode_jpeg(data.tobytes())


def looks(lawn: Lawn, season: SeasonSettings, camera: SimCamera, seqs: range, steps: list[list[Pose]],
          poses: list[Pose]) -> list[np.ndarray]:
    """The frames of a chunk from :func:`drive_chunk`, in order (frame seq at seq · dt; still while its step ended turning)."""
    frames = []
    for seq, way, pose in zip(seqs, steps, poses):
        moving = len(way) >= 2 and (way[-1].x, way[-1].y) != (way[-2].x, way[-2].y)
        frames.append(look(lawn, pose, season, camera, seq * season.dt_s, season.robot.speed_mps if moving else 0.0))
    return frames


def drive_chunk(robot: Robot, season: SeasonSettings, seqs: range) -> tuple[list[list[Pose]], list[Pose]]:
    """Drive frames ``seqs`` ahead of their decisions: each one's waypoints (none for the session's first) and pose."""
    steps: list[list[Pose]] = []
    poses: list[Pose] = []
    for seq in seqs:
        if seq:
            robot.step(season.dt_s)
            steps.append(robot.last_waypoints)
        else:
            steps.append([])
        poses.append(robot.pose)
    return steps, poses


def drive_camera(
    lawn: Lawn, robot: Robot, season: SeasonSettings, backbone: Backbone, blades: CameraBlades,
    progress: Progress | None = None, start_s: float = 0.0,
) -> SessionReport:
    """A session of a camera strategy (``blades`` open): chunks of frames rendered and embedded, then decided in order.

    ``start_s`` is the season's clock at the session's first frame (seconds; frame i at
    ``start_s + i · dt``), which the density core's overgrowth rule counts days on.
    """
    t0 = time.perf_counter()
    embed_s = 0.0
    width = season.robot.blade_width_m
    on = False  # the blade before the first decision: off (start-up)
    steps_on = 0
    camera = session_camera(season, robot)
    for start in range(0, season.frames, season.chunk):
        t1 = time.perf_counter()
        seqs = range(start, min(start + season.chunk, season.frames))
        steps, poses = drive_chunk(robot, season, seqs)
        vectors = backbone.embed(np.stack([backbone.preprocess(f) for f in looks(lawn, season, camera, seqs, steps, poses)]))
        embed_s += time.perf_counter() - t1
        for seq, waypoints, pose, vector in zip(seqs, steps, poses, vectors):
            if waypoints:
                cut_along(lawn, waypoints, width, on)
                steps_on += on
            on = blades.decide(seq, vector, pose, start_s + seq * season.dt_s)
        if progress is not None:
            progress(seqs[-1] + 1)
    sigma, tau, n = blades.stats()
    return SessionReport(
        frames=season.frames, blade_on_share=steps_on / max(1, season.frames - 1), wall_s=time.perf_counter() - t0,
        embed_s=embed_s, counts=blades.counts, sigma_d=sigma, tau=tau, bank_size=n,
    )
