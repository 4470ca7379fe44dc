"""What the pipeline bench sees on the bus: heartbeats, liveliness, the first mow decision, the blade's latencies and states, the poses."""

from __future__ import annotations

import bisect
import contextlib
import threading
import time

import zenoh

from shared.codec import DecodeError, decode
from shared.keys import Keys
from shared.messages import BladeState, Decision, Heartbeat, Pose

KEYS = Keys()


class Watch:
    """Latest heartbeat per service, whether a mow-stage decision came, the blade's latencies by frame, its states and the poses in time."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.beats: dict[str, Heartbeat] = {}
        self.alive: set[str] = set()
        self.mowing = threading.Event()
        self.latency_by_seq: dict[int, float] = {}
        self.blade: list[tuple[float, bool, bool]] = []  # (monotonic s received, on, judged by ground) of every blade/state
        self.pose_rx: list[float] = []  # monotonic s each pose was received
        self._subs = [
            session.declare_subscriber(f"{KEYS.root}/*/heartbeat", self._on_beat),
            session.declare_subscriber(KEYS.decision, self._on_decision),
            session.declare_subscriber(KEYS.blade_state, self._on_blade),
            session.declare_subscriber(KEYS.pose, self._on_pose),
            session.liveliness().declare_subscriber(f"{KEYS.root}/*/alive", self._on_alive, history=True),
        ]

    def _on_beat(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(DecodeError):
            beat = decode(sample.payload.to_bytes(), Heartbeat)
            with self.lock:
                self.beats[beat.service] = beat

    def _on_decision(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(DecodeError):
            if decode(sample.payload.to_bytes(), Decision).stage == "mow":
                self.mowing.set()

    def _on_blade(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(DecodeError):
            state = decode(sample.payload.to_bytes(), BladeState)
            with self.lock:
                self.blade.append((time.monotonic(), state.on, state.ground))
                if state.frame is not None and state.latency_ms is not None:
                    self.latency_by_seq.setdefault(state.frame.seq, state.latency_ms)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(DecodeError):
            decode(sample.payload.to_bytes(), Pose)
            with self.lock:
                self.pose_rx.append(time.monotonic())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        service = str(sample.key_expr).split("/")[-2]
        with self.lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(service)

    def counter(self, service: str, name: str) -> int:
        with self.lock:
            beat = self.beats.get(service)
        return beat.counters.get(name, 0) if beat else 0

    def latencies_after(self, seq: int) -> list[float]:
        with self.lock:
            return [ms for s, ms in self.latency_by_seq.items() if s > seq]

    def blade_shares(self, t0: float, t1: float) -> tuple[float, float]:
        """Of the monotonic span [t0, t1], the shares the blade was on and judged by the ground rule (states held until the next)."""
        on = ground = 0.0
        with self.lock:
            states = list(self.blade)
        start = max(bisect.bisect_right(states, (t0, True, True)) - 1, 0)  # the state in force at t0, then those after
        for (t, is_on, by_ground), nxt in zip(states[start:], [*(s[0] for s in states[start + 1:]), t1]):
            span = max(min(nxt, t1) - max(t, t0), 0.0)
            on, ground = on + span * is_on, ground + span * by_ground
        return on / (t1 - t0), ground / (t1 - t0)

    def poses_between(self, t0: float, t1: float) -> int:
        with self.lock:
            return sum(t0 <= t <= t1 for t in self.pose_rx)

    def newest_seq(self) -> int:
        with self.lock:
            return max(self.latency_by_seq, default=-1)
