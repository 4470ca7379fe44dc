"""bench/safety.py's spot rows (issue 36): the robot's pose stream, and spare decisions with spots at the disc.

In each row this process publishes the robot's pose (20 Hz, along +x from x = 1 at y = 1) and a
spare decision whose spot lies ahead of the disc (see the rows' docstrings), into the rig of
:mod:`bench.safety`; in ground mode the rig's localiser process drives the robot instead.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np

from bench.safety_ground import view_decision, x_at
from shared.codec import encode
from shared.keys import Keys
from shared.messages import Decision, FrameRef, Pose
from shared.spots import PlannerSettings

KEYS = Keys()


class PoseStream(threading.Thread):
    """The robot's pose at 20 Hz, driving along +x at ``speed`` m/s from x = 1 (y = 1); every ``teleport_every``-th to (500, 500)."""

    def __init__(self, client, teleport_every: int | None = None, speed: float = 0.3) -> None:
        super().__init__(daemon=True)
        self.pub = client.declare_publisher(KEYS.pose)
        self.teleport_every, self.speed = teleport_every, speed
        self.t0 = time.monotonic()
        self.halt = threading.Event()

    def x_now(self) -> float:
        return 1.0 + self.speed * (time.monotonic() - self.t0)

    def run(self) -> None:
        seq = 0
        while not self.halt.is_set():
            teleport = self.teleport_every and seq % self.teleport_every == self.teleport_every - 1
            x, y = (500.0, 500.0) if teleport else (self.x_now(), 1.0)
            self.pub.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=time.monotonic_ns(),
                                     x=x, y=y, heading=0.0, source="localisation")))
            seq += 1
            self.halt.wait(0.05)

    def stop(self) -> None:
        self.halt.set()
        self.join()


def spare_with_spots(seq: int, ahead: np.ndarray, lawn: np.ndarray | None, view_x: float | None = None) -> bytes:
    """A spare decision with these spots; ``view_x``: with its view placed at (view_x, 1), as in ground mode."""
    if view_x is not None:
        return encode(view_decision(seq, view_x, "spare", ahead.astype(np.float32), lawn.astype(np.float32)))
    ref = FrameRef(robot_id="mower", camera_id="front", seq=seq, capture_ns=time.time_ns(), capture_mono_ns=time.monotonic_ns())
    return encode(Decision(frame=ref, stage="mow", density=0.5, tau=1.0, action="spare", reason="bench spots",
                           spots=ahead.astype(np.float32), lawn_spots=None if lawn is None else lawn.astype(np.float32)))


def spot_scenarios(client):
    """The spot rows: (name, cause(rig) → t0_ns); the rig runs the actuator with spots on."""
    pub = client.declare_publisher(KEYS.decision)

    def spot(radius: float = 0.03, count: int = 1, teleport_every: int | None = None, flood: int = 0):
        def cause(rig):
            if rig.ground:  # the localiser drives the robot; a stranger's poses are its
                x_now = lambda: x_at(rig.t0, time.monotonic_ns())  # noqa: E731
                if teleport_every:
                    rig.localiser.send_signal(signal.SIGUSR2)
            else:
                stream = PoseStream(client, teleport_every)
                stream.start()
                rig.after.append(stream.stop)
                x_now = stream.x_now
            time.sleep(0.6)  # poses flowing, the blade on under the stand-in's mow decisions
            elsewhere = np.column_stack([np.linspace(0, 1, 196), np.full(196, 2.0), np.full(196, 0.03)])
            for i in range(flood):  # spots the map could have made, two metres to the side of the path
                x = x_now()
                pub.put(spare_with_spots(10_000 + i, elsewhere, elsewhere + [x, 1.0, 0.0], x if rig.ground else None))
            x = x_now()
            ahead = np.tile([0.12, 0.0, radius], (count, 1))  # 12 cm ahead: within the disc's reach, on ground not yet cut
            t0 = time.monotonic_ns()
            pub.put(spare_with_spots(20_000, ahead, ahead + [x, 1.0, 0.0], x if rig.ground else None))
            return t0
        return cause

    return [
        ("spots: a spot at the disc, trusted pose", spot()),
        ("spots: the same, every third pose teleported to (500, 500)", spot(teleport_every=3)),
        ("spots: the same after 80 decisions × 196 spots beside the path", spot(flood=80)),
        ("spots: a decision of 650 spots (refused)", spot(count=650)),
        ("spots: a spot of radius 1e30 (refused)", spot(radius=1e30)),
        ("spots: a spot of radius −0.5 at the disc (refused)", spot(radius=-0.5)),
    ]


def late_pose_scenarios(client):
    """Today's mode only (its own pose stream): poses that stop while the disc drives on toward a spot."""
    pub = client.declare_publisher(KEYS.decision)

    def late_poses(rig):
        """Driving at the planner's speed_max_mps, a spot 30 cm ahead; the poses stop when 3 cm are left before the
        disc's checked lead reaches the spot's slack (the robot drives on; the pose stays fresh for 0.3 s)."""
        planner = PlannerSettings()
        stream = PoseStream(client, speed=planner.speed_max_mps)
        stream.start()
        rig.after.append(stream.stop)
        time.sleep(0.6)
        x, forward = stream.x_now(), 0.30
        spot = np.array([[forward, 0.0, 0.03]])
        pub.put(spare_with_spots(20_000, spot, spot + [x, 1.0, 0.0]))
        reach = planner.blade_radius_m + planner.slack_m + 0.03 + planner.lead_m
        time.sleep((forward - reach - 0.03) / planner.speed_max_mps)
        t0 = time.monotonic_ns()
        stream.stop()
        return t0

    return [("spots: poses stop 3 cm before the lead reaches a spot, at speed_max (the disc at its slack ~230 ms on)", late_poses)]
