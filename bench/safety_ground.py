"""bench/safety.py's ground mode (issue 34): a robot that localises, and a density that places its views.

In this mode the rig runs the actuator with spots and the ground rule on (``spots.ground``), and
besides the density and embedder stand-ins a third real process, the localiser: it publishes the
robot's pose at 20 Hz, driving along +x from x = 1 at 0.3 m/s (SIGUSR1: it stops where it is;
SIGUSR2: every third pose is teleported to (500, 500), a stranger's). The density stand-in paces
its decisions as the camera does with the ground floor: one each 0.09 m driven (the shipped travel
step), else one each 1/1.5 s (``ground_floor_hz``), and a frame every 0.1 s (the camera's clock at
10 fps) once it has heard no pose for 1 s (``pose_timeout_s``). Each decision is a mow with no spot
spared and its view (the shipped 0.32 x 0.18 m rectangle 0.3 m ahead) placed at the latest pose.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import numpy as np

from shared.codec import DecodeError, decode, encode
from shared.ground import ViewModel, view_on_lawn
from shared.keys import Keys
from shared.messages import Decision, FrameRef, Pose

KEYS = Keys()
SPEED_MPS = 0.3
STEP_M = 0.09
GROUND_FLOOR_S = 1 / 1.5
CLOCK_S = 0.1
POSE_TIMEOUT_S = 1.0
NO_SPOTS = np.zeros((0, 3), np.float32)
#: the actuator's settings in ground mode: spots on, the ground rule on, every other setting shipped.
ACTUATOR = {"spots": {"ground": {}}}


def x_at(t0_ns: int, now_ns: int) -> float:
    """Where the driving robot is (x, m) at ``now_ns``: 0.3 m/s from x = 1 at ``t0_ns`` (CLOCK_MONOTONIC, every process's)."""
    return 1.0 + SPEED_MPS * (now_ns - t0_ns) / 1e9


def localise(session, t0_ns: int) -> None:
    """Be the robot's localiser until killed (see the module doc for its signals)."""
    standing = threading.Event()
    stranger = threading.Event()
    signal.signal(signal.SIGUSR1, lambda *_: standing.set())
    signal.signal(signal.SIGUSR2, lambda *_: stranger.set())
    pub = session.declare_publisher(KEYS.pose)
    seq, x = 0, 1.0
    while True:
        now = time.monotonic_ns()
        if not standing.is_set():
            x = x_at(t0_ns, now)
        far = stranger.is_set() and seq % 3 == 2
        pub.put(encode(Pose(robot_id="mower", seq=seq, time_ns=time.time_ns(), mono_ns=now, x=500.0 if far else x,
                            y=500.0 if far else 1.0, heading=0.0, source="localisation")))
        seq += 1
        time.sleep(0.05)


def view_decision(seq: int, x: float | None, action: str = "mow", spots: np.ndarray = NO_SPOTS,
                  lawn_spots: np.ndarray = NO_SPOTS) -> Decision:
    """A decision about a frame captured now, its view placed at (x, 1) heading +x (no view without a pose)."""
    ref = FrameRef(robot_id="mower", camera_id="front", seq=seq, capture_ns=time.time_ns(), capture_mono_ns=time.monotonic_ns())
    placed = x is not None
    return Decision(frame=ref, stage="mow", density=2.0 if action == "mow" else 0.5, tau=1.0, action=action, reason="bench ground",
                    spots=spots, lawn_spots=lawn_spots if placed else None,
                    view=view_on_lawn(ViewModel(), (x, 1.0, 0.0)) if placed else None)


class GroundDensity:
    """The density stand-in's decisions in ground mode, paced as the camera paces its frames (see the module doc)."""

    def __init__(self, session) -> None:
        self._pose: tuple[int, float] | None = None  # (received, x) of the latest pose near the path
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(KEYS.pose, self._heard)
        self._last_x: float | None = None
        self._last_t = -math.inf

    def _heard(self, sample) -> None:
        try:
            pose = decode(sample.payload.to_bytes(), Pose)
        except DecodeError:
            return
        if abs(pose.x) < 100:  # a stranger's teleported pose is no travel (the camera's gate refuses it)
            with self._lock:
                self._pose = (time.monotonic_ns(), pose.x)

    def decision(self, seq: int) -> Decision | None:
        """The decision due now, if one is."""
        now = time.monotonic()
        with self._lock:
            pose = self._pose
        fresh = pose is not None and now - pose[0] / 1e9 <= POSE_TIMEOUT_S
        x = pose[1] if fresh else None
        if not fresh:
            due = now - self._last_t >= CLOCK_S
        else:
            due = self._last_x is None or abs(x - self._last_x) >= STEP_M or now - self._last_t >= GROUND_FLOOR_S
        if not due:
            return None
        self._last_x, self._last_t = x, now
        return view_decision(seq, x)


def ground_scenarios():
    """The rows only ground mode has: (name, cause(rig) → t0_ns); the rig's localiser and density stand-in are real processes."""

    def robot_stops(then_decisions_stop: bool):
        def cause(rig):
            t0 = time.monotonic_ns()
            rig.localiser.send_signal(signal.SIGUSR1)
            if then_decisions_stop:
                rig.density.send_signal(signal.SIGUSR1)
            return t0
        return cause

    def poses_stop(rig):
        t0 = time.monotonic_ns()
        rig.localiser.kill()
        return t0

    def stranger(rig):
        t0 = time.monotonic_ns()
        rig.localiser.send_signal(signal.SIGUSR2)
        return t0

    return [
        ("ground: the robot stops, decisions go on (the cover's 3 s bound)", robot_stops(False)),
        ("ground: the robot stops and decisions stop (a hung pipeline, standing)", robot_stops(True)),
        ("ground: the poses stop (SIGKILL the localiser)", poses_stop),
        ("ground: every third pose a stranger's (teleported to (500, 500))", stranger),
    ]
