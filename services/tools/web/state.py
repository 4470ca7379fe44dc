"""What the page shows, kept up to date from the bus by an observer session.

:class:`BusState` subscribes frames, poses, decisions, rarity maps, blade state, every heartbeat
and liveliness, asks ``density/stats`` once a period (stage, τ and its share, σ_D, the place map),
and answers :meth:`BusState.snapshot` (the JSON of ``GET /api/state``), :meth:`BusState.frame`
(a JPEG, bytes as the camera sent them) and :meth:`BusState.rarity` (the latest rarity map, for
the overlay). Subscriber callbacks only copy bytes into bounded queues (ARCHITECTURE §2); one
worker thread decodes, keeps the latest of each, and queries. Frames, poses and rarity maps keep a
single slot each: the page is always shown the newest and never falls behind, nor can a fast
localiser crowd decisions out of the shared queue. The last few frames are held, so the page can
show the frame the latest rarity map is of (it comes a pipeline's latency after its frame). Every
value carries its arrival time, so a value older than its timeout is reported as stale, never as live.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import zenoh

from services.tools.web import refusals, rows
from services.tools.web.rows import Timed
from shared.bus import BusError, BusSettings, open_session
from shared.codec import DecodeError, decode, encode
from shared.inbox import Inbox
from shared.keys import SERVICES, Keys
from shared.lifecycle import Lifecycle
from shared.messages import BladeState, Command, Decision, DensityStats, Frame, Heartbeat, Pose, RarityMap, Reply, Stats
from shared.metrics import Counters
from shared.runtime import PayloadLimits

log = logging.getLogger("biomow.web")

#: what the page may ask of ``density/control``: end the patrol, start over, or set the share of the
#: lawn τ spares. Nothing else, and nothing that could turn a blade on (only the actuator does that,
#: for a fresh mow decision; the share only moves τ).
PAGE_OPS = ("mow", "reset", "tau-share")


def share_error(share: object) -> str | None:
    """Why ``share`` cannot be a ``tau-share`` (None when it can): a number strictly between 0 and 1."""
    if isinstance(share, bool) or not isinstance(share, (int, float)):
        return f'tau-share needs "share", a number between 0 and 1 (0.15 spares about 15 % of the lawn), got {share!r}'
    if not math.isfinite(share) or not 0 < share < 1:
        return f"the share must be between 0 and 1, both excluded (0.15 spares about 15 % of the lawn), got {share!r}"
    return None


@dataclass(frozen=True)
class ControlResult:
    """The outcome of a control request; ``status`` is the HTTP status the API answers with."""

    ok: bool
    message: str
    status: int
    detail: dict[str, Any] | None = None


class BusState(Lifecycle):
    """Latest bus values for the page, each with its age.

    Args:
        bus: how to join the bus (an observer or operator identity on a secure bus).
        robot_id: whose keys to watch.
        role: ``operator`` or ``observer`` on a secure bus, ``None`` on the plain loopback bus
            (where the router checks nobody). Only an operator (or the plain bus) may use controls.
        identity: the identity name, for messages.
        stale_s: a heartbeat, frame, decision or stats answer older than this is stale
            (default: the actuator's heartbeat timeout).
        patrol_n: patrol length the density switches after, for the progress n/N (None: unknown).
        history: decisions kept for the ρ/τ chart.
        stats_period_s: how often ``density/stats`` is asked.
        control_timeout_s: how long a control request waits for the density's answer.
        held_frames: the newest frames kept, so that the frame a lagging rarity map is of can be shown.
    """

    what = "the bus state"

    def __init__(
        self,
        bus: BusSettings,
        robot_id: str = "mower",
        role: str | None = None,
        identity: str | None = None,
        stale_s: float = 1.5,
        patrol_n: int | None = None,
        history: int = 240,
        stats_period_s: float = 0.5,
        control_timeout_s: float = 3.0,
        held_frames: int = 16,
    ) -> None:
        self.bus = bus
        self.keys = Keys(robot_id)
        self.robot_id = robot_id
        self.role = role
        self.identity = identity
        self.stale_s = stale_s
        self.patrol_n = patrol_n
        self.stats_period_s = stats_period_s
        self.control_timeout_s = control_timeout_s
        self.counters = Counters()
        self.limits = PayloadLimits()
        self._lock = threading.Lock()
        self._density_setter = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._frames = Inbox(1, "drop-oldest", Counters())
        self._poses = Inbox(1, "drop-oldest", Counters())
        self._maps = Inbox(1, "drop-oldest", Counters())
        self._inbox = Inbox(256, "drop-oldest", self.counters)
        self._frame: Timed | None = None
        self._held: deque[Frame] = deque(maxlen=held_frames)
        self._rarity: Timed | None = None
        self._decision: Timed | None = None
        self._blade: Timed | None = None
        self._density: Timed | None = None
        self._places_version = 0
        self._pose: Timed | None = None
        self._beats: dict[str, Timed] = {}
        self._alive: dict[str, bool] = {}
        self._chart: deque[tuple[float, float | None, float | None, str, str]] = deque(maxlen=history)
        self._bus_error: str | None = None
        self._connected = False
        self._refusals: list[dict[str, Any]] | None = None  # the router's, explained (services.tools.web.refusals)

    # -- lifecycle ---------------------------------------------------------------------
    def start(self) -> BusState:
        """Join the bus in the background: the page is served (offline) while the router is away."""
        return self.__enter__()

    def _open(self) -> None:
        self._thread = threading.Thread(target=self._run, name="web-bus", daemon=True)
        self._thread.start()

    def _close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)

    @property
    def connected(self) -> bool:
        return self._connected

    def wait_connected(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._connected:
                return True
            time.sleep(0.02)
        return self._connected

    # -- bus side ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            session = open_session(self.bus, self._stop)
        except BusError as exc:
            if not self._stop.is_set():
                self._bus_error = str(exc)
                log.error("%s", exc)
            return
        self._session = session
        try:
            self._declare(session)
            self._connected = True
            log.info("watching %s as %s", self.keys.everything, self.identity or "a plain loopback client")
            next_stats = 0.0
            while not self._stop.is_set():
                frame = self._frames.get(timeout=0.0)
                if frame is not None:
                    self._on_frame(*frame)
                pose = self._poses.get(timeout=0.0)
                if pose is not None:
                    self._on_pose(*pose)
                rarity = self._maps.get(timeout=0.0)
                if rarity is not None:
                    self._on_rarity(*rarity)
                for item in self._inbox.get_batch(64, timeout=0.02):
                    self._on_item(*item)
                if time.monotonic() >= next_stats:
                    next_stats = time.monotonic() + self.stats_period_s
                    self._ask_stats(session)
        finally:
            self._connected = False
            for entity in reversed(self._declared):
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            session.close()

    def _declare(self, session: zenoh.Session) -> None:
        root = self.keys.root

        def on_latest(slot: Inbox, limit: int):
            def handler(sample: zenoh.Sample) -> None:
                if len(sample.payload) > limit:
                    self.counters.inc("rejected")
                    return
                slot.put((sample.payload.to_bytes(), time.monotonic()))

            return handler

        def on_sample(kind: str, limit: int):
            def handler(sample: zenoh.Sample) -> None:
                if len(sample.payload) > limit:
                    self.counters.inc("rejected")
                    return
                self._inbox.put((kind, str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

            return handler

        def on_alive(sample: zenoh.Sample) -> None:
            self._inbox.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.monotonic()))

        self._declared += [
            session.declare_subscriber(self.keys.frame, on_latest(self._frames, self.limits.frame)),
            session.declare_subscriber(self.keys.pose, on_latest(self._poses, self.limits.pose)),
            # a map is smaller than the embedding it is made from (its patches)
            session.declare_subscriber(self.keys.rarity, on_latest(self._maps, self.limits.embedding)),
            session.declare_subscriber(self.keys.decision, on_sample("decision", self.limits.decision)),
            session.declare_subscriber(self.keys.blade_state, on_sample("blade", self.limits.other)),
            session.declare_subscriber(f"{root}/*/heartbeat", on_sample("heartbeat", self.limits.heartbeat)),
            session.liveliness().declare_subscriber(f"{root}/*/alive", on_alive, history=True),
        ]

    def _decoded(self, payload: bytes, expected: type) -> Any:
        try:
            return decode(payload, expected)
        except DecodeError as exc:
            self.counters.inc("rejected")
            log.debug("rejected: %s", exc)
            return None

    def _on_frame(self, payload: bytes, t: float) -> None:
        frame = self._decoded(payload, Frame)
        if frame is not None and frame.robot_id == self.robot_id:
            with self._lock:
                self._frame = Timed(frame, t)
                self._held.append(frame)

    def _on_pose(self, payload: bytes, t: float) -> None:
        pose = self._decoded(payload, Pose)
        if pose is not None and pose.robot_id == self.robot_id:
            with self._lock:
                self._pose = Timed(pose, t)

    def _on_rarity(self, payload: bytes, t: float) -> None:
        rarity = self._decoded(payload, RarityMap)
        if rarity is not None and rarity.frame.robot_id == self.robot_id:
            with self._lock:
                self._rarity = Timed(rarity, t)

    def _set_density(self, stats: DensityStats, t: float) -> None:
        """Keep the latest density stats; a changed place map gets a new version (the page redraws).

        Setters take turns (the worker's stats, a control's reply); the comparison of two maps of
        maybe thousands of places runs outside the lock :meth:`snapshot` takes.
        """
        with self._density_setter:
            previous = self._density
            changed = previous is None or previous.value.places != stats.places or previous.value.cell_m != stats.cell_m
            with self._lock:
                if changed:
                    self._places_version += 1
                self._density = Timed(stats, t)

    def _on_item(self, kind: str, key: str, payload: Any, t: float) -> None:
        if kind == "alive":
            service = key.split("/")[-2]
            with self._lock:
                self._alive[service] = bool(payload)
            return
        message = self._decoded(payload, {"decision": Decision, "blade": BladeState, "heartbeat": Heartbeat}[kind])
        if message is None:
            return
        with self._lock:
            if isinstance(message, Decision):
                self._decision = Timed(message, t)
                self._chart.append((time.time(), message.density, message.tau, message.action, message.stage))
            elif isinstance(message, BladeState):
                self._blade = Timed(message, t)
            elif message.robot_id == self.robot_id and key == self.keys.heartbeat(message.service):
                self._beats[message.service] = Timed(message, t)

    def _ask_stats(self, session: zenoh.Session) -> None:
        if refusals.refused(self._beats.get("router")):  # a normal run has none: asked only once there are some
            self._refusals = refusals.ask_router(session, self.keys, self.robot_id, timeout=min(1.0, self.stats_period_s * 2))
        try:
            replies = list(session.get(self.keys.density_stats, timeout=min(1.0, self.stats_period_s * 2)))
        except zenoh.ZError:
            return
        for reply in replies:
            if reply.ok is None:
                continue
            stats = self._decoded(reply.ok.payload.to_bytes(), Stats)
            if stats is not None and isinstance(stats.detail, DensityStats):
                self._set_density(stats.detail, time.monotonic())
                return

    # -- controls ------------------------------------------------------------------------
    @property
    def may_control(self) -> bool:
        return self.role in (None, "operator")

    def control(self, op: str, share: float | None = None) -> ControlResult:
        """Send ``op`` (one of :data:`PAGE_OPS`) to ``density/control``; refusals say why.

        Args:
            share: with ``tau-share`` only: spare about this share of the lawn (0 < share < 1).

        Blocking (up to ``control_timeout_s``): call it from a worker thread, not an event loop.
        """
        if op not in PAGE_OPS:
            return ControlResult(False, f"unknown control {op!r}; the page offers {', '.join(PAGE_OPS)}", 400)
        if op == "tau-share" and (why := share_error(share)) is not None:
            return ControlResult(False, why, 400)
        if op != "tau-share" and share is not None:
            return ControlResult(False, f"a share goes with tau-share only, not with {op}", 400)
        if not self.may_control:
            return ControlResult(
                False,
                f"this page runs as {self.identity!r}, an {self.role}: it may watch but not control. "
                f"Start `biomow web` with an operator identity (--identity {self.robot_id}.operator)",
                403,
            )
        session = self._session
        if session is None or not self._connected:
            return ControlResult(False, "not connected to the bus: is the router running?", 503)
        with self._lock:
            alive = self._alive.get("density")
        if alive is False:
            return ControlResult(False, "the density service is gone (its liveliness token was withdrawn)", 503)
        try:
            command = Command(op=op, share=float(share) if share is not None else None)
            replies = list(session.get(self.keys.density_control, payload=encode(command), timeout=self.control_timeout_s))
        except zenoh.ZError as exc:
            return ControlResult(False, f"the query failed: {exc}", 503)
        for reply in replies:
            if reply.ok is None:
                continue
            answer = self._decoded(reply.ok.payload.to_bytes(), Reply)
            if answer is None:
                continue
            detail = answer.detail.model_dump(mode="json") if answer.detail is not None else None
            if answer.detail is not None:
                self._set_density(answer.detail, time.monotonic())
            return ControlResult(answer.ok, answer.message or ("done" if answer.ok else "refused"), 200 if answer.ok else 409, detail)
        return ControlResult(
            False,
            f"no answer from {self.keys.density_control} within {self.control_timeout_s:g} s: the density service is gone"
            + ("" if self.role is None else ", or the router does not let this identity query it"),
            503,
        )

    # -- what the page reads -----------------------------------------------------------------
    def frame(self, seq: int | None = None) -> tuple[int, bytes] | None:
        """The latest frame's seq and its JPEG bytes, unchanged, or None before the first one.

        Args:
            seq: that frame instead, while it is one of the ``held_frames`` newest (else None).
        """
        with self._lock:
            if self._frame is None:
                return None
            if seq is None:
                return self._frame.value.seq, self._frame.value.data
            held = next((f for f in reversed(self._held) if f.seq == seq), None)
        return None if held is None else (held.seq, held.data)

    def rarity(self) -> dict[str, Any] | None:
        """The latest rarity map for the page's overlay (:func:`rows.rarity_grid`), or None before the first."""
        with self._lock:
            timed, held = self._rarity, [f.seq for f in self._held]
        if timed is None:
            return None
        return rows.rarity_grid(timed.value) | rows.rarity_row(timed.value, timed.age(time.monotonic()), self.stale_s, held)

    @property
    def places_version(self) -> int:
        """Goes up whenever the density's place map changes (so a stream sends the map only then)."""
        return self._places_version

    def snapshot(self, places: bool = True) -> dict[str, Any]:
        """Everything the page shows, with ages in seconds and ``live`` false once stale.

        Args:
            places: include the place map (``stage.places``); without it only ``stage.places_version``
                and ``stage.place_count`` tell that it changed (the event stream sends the map only then).
        """
        now = time.monotonic()
        stale = self.stale_s
        with self._lock:
            frame, decision, blade, density, pose = self._frame, self._decision, self._blade, self._density, self._pose
            rarity, held = self._rarity, [f.seq for f in self._held]
            places_version = self._places_version
            beats, alive, chart = dict(self._beats), dict(self._alive), list(self._chart)
        out: dict[str, Any] = {
            "robot_id": self.robot_id,
            "time_ns": time.time_ns(),
            "stale_s": stale,
            "bus": {
                "connected": self._connected,
                "connect": list(self.bus.connect),
                "secure": self.bus.secure,
                "identity": self.identity,
                "role": self.role or "plain",
                "controls": self.may_control,
                "error": self._bus_error,
                "rejected": self.counters.get("rejected"),
            },
            "frame": None,
            "decision": None,
            "blade": None,
            "pose": None,
            "rarity": None,
            "stage": None,
            "services": {},
            "chart": [],
            "refusals": self._refusals,
        }
        for name, timed, row in (("frame", frame, rows.frame_row), ("decision", decision, rows.decision_row),
                                  ("blade", blade, rows.blade_row), ("pose", pose, rows.pose_row)):
            if timed is not None:
                out[name] = row(timed.value, timed.age(now), stale)
        if rarity is not None:
            out["rarity"] = rows.rarity_row(rarity.value, rarity.age(now), stale, held)
        if density is not None:
            s: DensityStats = density.value
            out["stage"] = {"stage": s.stage, "patrol": s.patrol, "patrol_n": self.patrol_n, "bank": s.n, "sigma_d": s.sigma_d,
                            "tau": s.tau, "tau_rule": s.tau_rule, "tau_share": s.tau_share, "k": s.k, "metric": s.metric,
                            "mown": s.mown, "spared": s.spared, "cell_m": s.cell_m, "place_count": len(s.places),
                            "places_version": places_version, "ground": rows.ground_row(s.rarity),
                            "age_s": density.age(now), "live": density.age(now) <= max(stale, 3 * self.stats_period_s)}
            if places:
                out["stage"]["places"] = [f.model_dump(mode="json") for f in s.places]
        for service in [*SERVICES, *sorted(set(beats) - set(SERVICES))]:
            beat = beats.get(service)
            out["services"][service] = rows.health_row(beat and beat.value, beat and beat.age(now), alive.get(service), stale)
        t0 = time.time()
        out["chart"] = [[round(t - t0, 3), rho, tau, action, stage] for t, rho, tau, action, stage in chart]
        return out
