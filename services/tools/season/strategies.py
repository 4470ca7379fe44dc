"""What each strategy does with the blades: always on, on outside a fixed zone, or as the camera pipeline says.

* :class:`Zone` — the rewilding strip, and the blade's sweep clipped to the rest of the lawn;
* :class:`CameraBlades` — one session of the services' decision path without the bus: each
  embedding goes to :meth:`DensityCore.accept <shared.density.core.DensityCore.accept>` (its
  bank, τ and stage restored from and saved to the strategy's state directory, as the density
  service's ``state_dir``), the verdict becomes a ``Decision`` for :class:`~shared.blade_rule.BladeRule`
  on an explicit clock (frame index × dt), and the rule's verdict is the blade for the next step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from shared.blade_rule import NS, BladeRule
from shared.density import BankTooSmall, EmbeddingRejected, limit_threads
from shared.density.core import DensityCore
from shared.density.places import view_point
from shared.density.store import BankStore
from shared.lawn import Lawn, Pose, blade_sweep
from shared.messages import Decision, FrameRef

from services.tools.season.settings import DensityStrategy, RewildingZoneStrategy, SeasonSettings

log = logging.getLogger("biomow.season")

Edge = Literal["left", "right", "top", "bottom"]
EDGES: tuple[Edge, ...] = ("left", "right", "top", "bottom")


@dataclass(frozen=True)
class Zone:
    """A strip along one edge of the lawn that the blades never cut.

    Its inner border lies on a cell boundary, so it covers whole ground-truth cells: ``cells``
    columns (left/right) or rows (top/bottom), ``share`` of the area rounded to whole lines.

    Attributes:
        edge: which edge the strip lies along.
        border_m: the strip's inner border, metres (an x for left/right, a y for top/bottom).
        cells: the strip's width in cells.
    """

    edge: Edge
    border_m: float
    cells: int

    @classmethod
    def on(cls, lawn: Lawn, settings: RewildingZoneStrategy, seed: int) -> Zone:
        """The zone on ``lawn``: ``settings.share`` of its area along ``settings.edge`` (or a seeded edge)."""
        edge: Edge = EDGES[int(np.random.default_rng([seed, 10]).integers(4))] if settings.edge == "seeded" else settings.edge
        lines = lawn.cols if edge in ("left", "right") else lawn.rows
        cells = min(lines - 1, max(1, round(settings.share * lines)))
        far = lawn.width_m if edge in ("left", "right") else lawn.height_m
        border = cells * lawn.cell_m if edge in ("left", "top") else far - cells * lawn.cell_m
        return cls(edge, border, cells)

    def mask(self, lawn: Lawn) -> np.ndarray:
        """rows × cols bool: the cells of the zone."""
        m = np.zeros((lawn.rows, lawn.cols), bool)
        n = self.cells
        if self.edge == "left":
            m[:, :n] = True
        elif self.edge == "right":
            m[:, lawn.cols - n :] = True
        elif self.edge == "top":
            m[:n, :] = True
        else:
            m[lawn.rows - n :, :] = True
        return m

    def clip(self, polygon: np.ndarray) -> np.ndarray:
        """The part of a convex ``polygon`` (N×2 metres) outside the zone (Sutherland–Hodgman, one half-plane).

        Returns:
            M×2 metres; M < 3 when nothing is left.
        """
        axis = 0 if self.edge in ("left", "right") else 1
        sign = 1.0 if self.edge in ("left", "top") else -1.0  # keep sign·(p[axis] − border) ≥ 0
        pts = np.asarray(polygon, np.float64).reshape(-1, 2)
        side = sign * (pts[:, axis] - self.border_m)
        out: list[np.ndarray] = []
        for i in range(len(pts)):
            j = (i + 1) % len(pts)
            a, b, sa, sb = pts[i], pts[j], side[i], side[j]
            if sa >= 0:
                out.append(a)
            if (sa >= 0) != (sb >= 0):
                out.append(a + (b - a) * (sa / (sa - sb)))
        return np.asarray(out, np.float64).reshape(-1, 2)

    def cut_along(self, lawn: Lawn, waypoints: list[Pose], blade_width_m: float) -> None:
        """Drive the disc along ``waypoints`` with the blades on everywhere but in the zone."""
        for poly in blade_sweep(waypoints, blade_width_m):
            lawn.drive_over(poly, False)  # visited, as any pass
            kept = self.clip(poly)
            if len(kept) >= 3:
                lawn.drive_over(kept, True)


@dataclass
class CameraCounts:
    """One session's decisions and blade steps of a camera strategy."""

    patrol: int = 0
    mow: int = 0
    spare: int = 0
    rejected: int = 0
    blade_on: int = 0
    reasons: dict[str, int] = field(default_factory=dict)  # the blade rule's verdict reasons

    @property
    def spared_share(self) -> float | None:
        """Share of the mow-stage decisions that were spare (None: no mow-stage decision)."""
        n = self.mow + self.spare
        return self.spare / n if n else None


class SessionCore:
    """A session's density core over its state folder: snapshotted and closed on leaving, as the service does at a stop."""

    _store: BankStore | None = None
    core: DensityCore | None = None

    def __exit__(self, *exc: object) -> None:
        if self._store is None:
            return
        try:
            assert self.core is not None
            self.core.snapshot_if_due(force=True)
        finally:
            self._store.__exit__(None, None, None)
            self._store = None


class CameraBlades(SessionCore):
    """The density core and the blade rule for one session; a context manager that holds the state directory.

    The core is restored from ``state_dir`` on entry and snapshotted on exit, as the density
    service does at each start and stop; the blade rule starts fresh (the actuator restarts),
    its watched services alive and heartbeating on every frame.
    """

    def __init__(self, strategy: DensityStrategy, season: SeasonSettings, state_dir: Path, backbone: str, weights_hash: str) -> None:
        self.strategy = strategy
        self.state_dir = state_dir
        self.backbone, self.weights_hash = backbone, weights_hash
        self._dt_ns = round(season.dt_s * NS)
        self._safety = strategy.safety.model_copy(update={"spare_hold_s": season.spare_hold_s(strategy)})
        self._core = season.placed(strategy.core)
        self._threads = season.threads
        self._store: BankStore | None = None
        self.core: DensityCore | None = None
        self.rule: BladeRule | None = None
        self.counts = CameraCounts()

    def __enter__(self) -> CameraBlades:
        if self._store is not None:
            raise RuntimeError(f"the camera strategy on {self.state_dir} is already open")
        limit_threads(self._threads)
        self._store = BankStore(self.state_dir).__enter__()
        self.core = DensityCore(self._core, self._store)
        for problem in self.core.restore():
            log.error("%s", problem)
        self.rule = BladeRule(self._safety)
        for service in self._safety.watch:
            self.rule.liveliness(service, True)
        return self


    def decide(self, seq: int, vector: np.ndarray, pose: Pose | None = None, t_s: float | None = None) -> bool:
        """Frame ``seq`` of the session (its embedding ``vector``, seen from ``pose`` at ``t_s``) → the blade for the next step.

        ``pose`` is the robot's true pose (the sim knows it; the strategy's ``pose`` setting may
        withhold it), ``t_s`` the season's clock in seconds (the overgrowth rule's days).
        """
        core, rule = self.core, self.rule
        if core is None or rule is None:
            raise RuntimeError("open the camera strategy (with CameraBlades(...) as blades) before deciding")
        now = seq * self._dt_ns
        for service in self._safety.watch:
            rule.heartbeat(service, now)
        where = None
        if pose is not None and self.strategy.pose:
            where = view_point(pose.x, pose.y, pose.heading, core.settings.places.view_ahead_m)
        try:
            verdict = core.accept(vector, self.backbone, self.weights_hash, vector.shape[0], where=where, t=t_s)
        except EmbeddingRejected as exc:
            self.counts.rejected += 1
            log.warning("frame %d: %s", seq, exc)
        else:
            frame = FrameRef(robot_id="season", camera_id="sim", seq=seq, capture_ns=now, capture_mono_ns=now)
            rule.decision(
                Decision(frame=frame, stage=verdict.stage, density=verdict.density, tau=verdict.tau,
                         action=verdict.action, reason=verdict.reason),
                now,
            )
            if verdict.stage == "patrol":
                self.counts.patrol += 1
            elif verdict.action == "mow":
                self.counts.mow += 1
            else:
                self.counts.spare += 1
            if core.patrol_done():
                try:
                    core.start_mowing()
                except BankTooSmall as exc:
                    log.warning("%s", exc)
        blade = rule.verdict(now)
        self.counts.reasons[blade.reason] = self.counts.reasons.get(blade.reason, 0) + 1
        self.counts.blade_on += blade.on
        return blade.on

    def stats(self) -> tuple[float | None, float | None, int]:
        """(σ_D, τ, bank size) of the strategy's bank now."""
        assert self.core is not None
        s = self.core.stats()
        return s.sigma_d, s.tau, s.n
