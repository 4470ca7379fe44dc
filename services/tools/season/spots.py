"""Sessions whose blade switches within a step: the ground-truth oracle, and the camera with spare spots.

Both cut each frame's step in stretches of ``switch_m`` (3 cm), the blade on or off per stretch:

* the **oracle** knows every plant in flower and is off exactly while the disc's sweep over the
  stretch would touch one — the best one disc of this size can do;
* **spots** runs the services' path without the bus: each view's embedding and patches go to the
  density core (its rarity map), the spared cells become spots on the ground through the view's
  camera model (``shared.ground``), the blade rule says whether the blade may run at all and the
  planner (``shared.spots``) where — with the sim's true pose, the camera's own visual pose
  (``pose_source = "visual"``: :mod:`services.tools.season.visual_pose`; a pose the spot guard's
  gate refuses makes the frame's spots time holds, as live), or, with ``pose = false``, as time
  holds from each spot's distance ahead.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from shared.backbones import Backbone
from shared.blade_rule import NS, OFF_THE_COVER, BladeRule
from shared.density import BankTooSmall, EmbeddingRejected, limit_threads
from shared.density.core import DensityCore
from shared.density.patches import RarityVerdict
from shared.density.places import view_point
from shared.density.store import BankStore
from shared.ground import cell_grid, spots_of_cells, to_lawn, view_on_lawn
from shared.ground_cover import GroundCover
from shared.lawn import Lawn, Pose, Robot, blade_sweep, camera_model
from shared.lawn.cutting import cut_along, stretches
from shared.lawn.lawn import CellState
from shared.messages import Decision, FrameRef
from shared.spot_overgrowth import SpotOvergrowth
from shared.spots import SpotPlanner

from services.tools.season.session import Progress, SessionReport, camera_stream, drive_chunk, looks, session_camera
from services.tools.season.settings import OracleStrategy, SeasonSettings, SpotsStrategy
from services.tools.season.strategies import CameraCounts, SessionCore
from services.tools.season.visual_pose import VisualTrack

log = logging.getLogger("biomow.season")


def oracle_stretch(lawn: Lawn, a: Pose, b: Pose, width: float, plants: np.ndarray, things: np.ndarray | None = None) -> bool:
    """The oracle over one stretch: cut a → b unless the disc's sweep touches an intact cell of ``plants`` or any cell of
    ``things`` (hedgehogs, toys...: None, none kept off); whether it ran."""
    sweep = blade_sweep([a, b], width)[0]
    rows, cols = lawn.cells_under(sweep)
    on = not bool((plants[rows, cols] & (lawn.state[rows, cols] == CellState.INTACT)).any())
    on = on and not (things is not None and bool(things[rows, cols].any()))
    lawn.drive_over(sweep, on)
    return on


def drive_oracle(lawn: Lawn, robot: Robot, season: SeasonSettings, strategy: OracleStrategy,
                 progress: Progress | None = None) -> SessionReport:
    """Blades on everywhere but where the disc would touch a plant in flower, or a thing that is no plant (the ground truth)."""
    t0 = time.perf_counter()
    width = strategy.blade_width_m or season.robot.blade_width_m
    flowering = (lawn.kind > 0) if lawn.life is None else (lawn.kind > 0) & lawn.life.flowering
    things = lawn.objects.cell_id > 0 if strategy.objects and lawn.objects is not None else None
    on_len = total = 0.0
    for i in range(1, season.frames):
        robot.step(season.dt_s)
        for a, b in stretches(robot.last_waypoints, strategy.switch_m):
            on = oracle_stretch(lawn, a, b, width, flowering, things)
            length = math.hypot(b.x - a.x, b.y - a.y)
            on_len, total = on_len + on * length, total + length
        if progress is not None and i % 100 == 0:
            progress(i)
    return SessionReport(frames=season.frames, blade_on_share=on_len / total if total else 0.0, wall_s=time.perf_counter() - t0)


class SpotBlades(SessionCore):
    """The density core with its rarity map, the blade rule and the spot planner for one session (a context manager)."""

    def __init__(self, strategy: SpotsStrategy, season: SeasonSettings, state_dir: Path, backbone: str, weights_hash: str) -> None:
        self.strategy = strategy
        self.state_dir = state_dir
        self.backbone, self.weights_hash = backbone, weights_hash
        self._dt_ns = round(season.dt_s * NS)
        self._threads = season.threads
        self._core = season.placed(strategy.core)
        self._model = camera_model(season.view)
        self._store: BankStore | None = None
        self.core: DensityCore | None = None
        self.rule: BladeRule | None = None
        self.planner = SpotPlanner(strategy.planner)
        p = strategy.planner  # the ground rule's footprint: the disc and the planner's margins (lock-step: no pose age)
        self.cover = None if strategy.ground is None else GroundCover(strategy.ground, p.blade_radius_m + p.slack_m, p.lead_m, 0.0)
        self._viewed = False  # the latest decision's view was placed with its map: the ground rule in force
        self._relied = False  # the ground rule has been in force this session: from then on it fails closed
        self.overgrowth = SpotOvergrowth(strategy.overgrowth)  # its ledger kept beside the bank, in ground-overgrowth.json
        self.lawn: Lawn | None = None  # the session's lawn, for the truth the overgrowth rule's check is tallied against
        self.counts = CameraCounts()

    def __enter__(self) -> SpotBlades:
        limit_threads(self._threads)
        self._store = BankStore(self.state_dir).__enter__()
        self.core = DensityCore(self._core, self._store)
        for problem in self.core.restore():
            log.error("%s", problem)
        safety = self.strategy.safety.model_copy(update={"spare_hold_s": 0.0})  # the planner lifts the blade, not a hold
        self.rule = BladeRule(safety)
        for service in safety.watch:
            self.rule.liveliness(service, True)
        ledger = self.state_dir / "ground-overgrowth.json"
        if self.overgrowth.on and ledger.is_file():
            self.overgrowth.load(json.loads(ledger.read_text()))
        return self

    def __exit__(self, *exc: object) -> None:
        if self.overgrowth.on and self._store is not None:  # the ground the disc cut this session stops its clock
            self.overgrowth.cut(lambda xy: self.planner.cut_ground.holds(xy, placed=False))  # as the pose believed it
            (self.state_dir / "ground-overgrowth.json").write_text(json.dumps(self.overgrowth.to_json()))
        super().__exit__(*exc)


    def decide(self, seq: int, vector: np.ndarray, patches: np.ndarray, pose: Pose, t_s: float, trusted: bool = True) -> None:
        """Frame ``seq`` (its embedding and patches, seen from ``pose`` at season time ``t_s``): the rule and the planner learn it.

        ``trusted``: whether the pose may place the frame (a visual pose the gate refused may not: its spots are time holds).
        """
        core, rule = self.core, self.rule
        assert core is not None and rule is not None
        now = seq * self._dt_ns
        for service in rule.settings.watch:
            rule.heartbeat(service, now)
        placed = self.strategy.pose and trusted
        where = view_point(pose.x, pose.y, pose.heading, core.settings.places.view_ahead_m) if placed else None
        cut = self._cut_cells(patches.shape[:2], pose) if placed else None
        try:
            verdict = core.accept(vector, self.backbone, self.weights_hash, vector.shape[0], where=where, t=t_s,
                                  patches=patches, cut=cut)
        except EmbeddingRejected as exc:
            self.counts.rejected += 1
            log.warning("frame %d: %s", seq, exc)
            return
        spotted = verdict.rarity is not None
        if spotted:
            self._plan(verdict.rarity, patches, pose if placed else None, now / NS, t_s)
        if self.cover is not None:  # as the actuator's take_view: a placed mow-stage view with its map covers its ground
            self._viewed = spotted and placed and verdict.stage == "mow"
            if self._viewed:
                self.cover.add(view_on_lawn(self._model, (pose.x, pose.y, pose.heading)), now / NS)
            elif verdict.stage == "mow" or not placed:  # a view without a map (overruled, spared whole) or an untrusted
                self.cover.clear()  # pose: nothing covered, and the rule out of force until the next placed view
        frame = FrameRef(robot_id="season", camera_id="sim", seq=seq, capture_ns=now, capture_mono_ns=now)
        rule.decision(Decision(frame=frame, stage=verdict.stage, density=verdict.density, tau=verdict.tau,
                               action=verdict.action, reason=verdict.reason), now, spotted=spotted)
        if verdict.stage == "patrol":
            self.counts.patrol += 1
        else:
            self.counts.mow += verdict.action == "mow"
            self.counts.spare += verdict.action == "spare"
        if core.patrol_done():
            try:
                core.start_mowing()
            except BankTooSmall as exc:
                log.warning("%s", exc)

    def drove(self, a: Pose, b: Pose, trusted: bool, on: bool) -> None:
        """The disc went from ``a`` to ``b`` as the pose believed, the blade ``on`` or off — as the actuator's take_pose: an
        untrusted pose breaks the cut ground's track, a trusted one ages it and, with the blade on, cuts."""
        ground = self.planner.cut_ground
        if not trusted:
            ground.distrust()
            return
        if on:
            self.planner.cut((a.x, a.y), (b.x, b.y))  # stamped with the way at a, as the actuator's
        ground.drove((a.x, a.y), (b.x, b.y))

    def _cut_cells(self, grid: tuple[int, int], pose: Pose) -> np.ndarray:
        """(gh, gw) bool: the view's cells on ground the disc cut this session."""
        ground = to_lawn(cell_grid(self._model, grid)[0], pose)
        return self.planner.cut_ground.holds(ground.reshape(-1, 2)).reshape(grid)

    def _plan(self, rarity: RarityVerdict, patches: np.ndarray, pose: Pose | None, t: float, season_t: float) -> None:
        spared = rarity.spared
        if not spared.any():
            return
        ahead, lawn = spots_of_cells(self._model, spared, pose)
        if lawn is not None:
            if self.overgrowth.on:
                assert self.core is not None and self.core.rarity is not None and self.core.rarity.memory is not None
                tail = self.core.rarity.memory.flower_like(patches, spared) if self.overgrowth.settings.flower == "patrol-tail" else None
                flower = self.overgrowth.flowers(rarity.density[spared] / rarity.tau, tail)
                kept = self.overgrowth.keep(lawn[:, :2], flower, season_t)
                if self.lawn is not None:  # the truth: how well the check told the due spots on a flower
                    self.overgrowth.tally(flower, in_flower(self.lawn, lawn[:, :2]))
                lawn = lawn[kept]
            self.planner.add_lawn(lawn, t)
            if self.strategy.pose_source == "visual":  # the guard's fallback windows, for when the pose goes untrusted
                self.planner.add_ahead(ahead, t, fallback=True)
        else:
            self.planner.add_ahead(ahead, t)

    def blade_on(self, at: Pose, seq: int, fraction: float, trusted: bool = True) -> bool:
        """The blade over the stretch starting at ``at`` (where the robot thinks it is), a ``fraction`` of the way from frame
        ``seq`` to the next; ``trusted``: whether that pose may place the disc (else the spots' time windows)."""
        assert self.rule is not None
        now_ns = round((seq + fraction) * self._dt_ns)
        verdict = self.rule.verdict(now_ns)
        on = verdict.on
        if on:
            t = now_ns / NS
            placed = self.strategy.pose and trusted
            on = self.planner.clear_ahead(t, fallback=not placed) and (not placed or self.planner.clear_at(at.x, at.y, t, at.heading))
            if on and self.cover is not None:  # as the actuator's SpotGuard.on_ground
                if placed and self._viewed:
                    self._relied = True
                    if self.cover.reach(at.x, at.y, at.heading, t) is None:
                        on, verdict = False, OFF_THE_COVER  # the disc on ground no fresh view covered (after a turn, at the edge)
                elif self._relied:  # fails closed: an untrusted pose is no reason to run over ground no view has shown
                    on, verdict = False, OFF_THE_COVER
        reason = verdict.reason if verdict.on == on else "spot"
        self.counts.reasons[reason] = self.counts.reasons.get(reason, 0) + 1
        return on

    def stats(self) -> tuple[float | None, float | None, int]:
        assert self.core is not None
        s = self.core.stats()
        return s.sigma_d, s.tau, s.n


def in_flower(lawn: Lawn, xy: np.ndarray) -> np.ndarray:
    """(n,) bool: a plant in flower, still standing, at each lawn point ``xy`` (n, 2) (its truth cell; none beyond the lawn)."""
    rows, cols, inside = lawn.cell_at(xy)
    flowering = lawn.life.flowering[rows, cols] if lawn.life is not None else True  # a lawn drawn without dynamics: all in flower
    return inside & (lawn.kind[rows, cols] > 0) & flowering & (lawn.state[rows, cols] == CellState.INTACT)


def drive_spots(
    lawn: Lawn, robot: Robot, season: SeasonSettings, backbone: Backbone, blades: SpotBlades,
    progress: Progress | None = None, start_s: float = 0.0,
) -> SessionReport:
    """A session of a spots strategy: chunks rendered and embedded (whole view, with patches), then decided and cut in order."""
    t0 = time.perf_counter()
    embed_s = 0.0
    width = season.robot.blade_width_m
    switch = blades.strategy.switch_m
    on_len = total = 0.0
    camera = session_camera(season, robot)
    blades.lawn = lawn
    track = None
    if blades.strategy.pose and blades.strategy.pose_source == "visual":  # the robot knows only what its camera registers
        track = VisualTrack(lawn, robot, season.view, camera_stream(season, robot), season.dt_s)
    for start in range(0, season.frames, season.chunk):
        t1 = time.perf_counter()
        seqs = range(start, min(start + season.chunk, season.frames))
        steps, poses = drive_chunk(robot, season, seqs)
        frames = looks(lawn, season, camera, seqs, steps, poses)
        vectors, patches = backbone.embed_with_patches(np.stack([backbone.preprocess(f, view="whole") for f in frames]))
        embed_s += time.perf_counter() - t1
        for seq, waypoints, pose, vector, grid in zip(seqs, steps, poses, vectors, patches):
            seen, trusted = (pose, True) if track is None else track.frame(seq, pose)
            if track is not None:
                blades.planner.cut_ground.drift(*track.drift)
            parts = stretches(waypoints, switch) if waypoints else []
            for i, (a, b) in enumerate(parts):
                (a_at, a_ok), (b_at, _) = ((a, True), (b, True)) if track is None else (
                    track.believed(a, i / len(parts)), track.believed(b, (i + 1) / len(parts)))
                on = blades.blade_on(a_at, seq - 1, i / len(parts), a_ok)
                cut_along(lawn, [a, b], width, on)
                if blades.strategy.pose:
                    blades.drove(a_at, b_at, a_ok, on)
                length = math.hypot(b.x - a.x, b.y - a.y)
                on_len, total = on_len + on * length, total + length
            blades.decide(seq, vector, grid, seen, start_s + seq * season.dt_s, trusted)
        if progress is not None:
            progress(seqs[-1] + 1)
    sigma, tau, n = blades.stats()
    assert blades.core is not None
    ground = blades.core.stats().rarity  # this session's share of the judged ground spared, beside the aim
    blades.counts.blade_on = round(on_len / switch)
    if track is not None:
        drift = track.log.summary()
        log.info("visual pose: %s", drift)
        history = blades.state_dir / "visual-drift.json"  # one entry a session, for the season's write-up
        history.write_text(json.dumps([*(json.loads(history.read_text()) if history.is_file() else []), drift]))
    return SessionReport(
        frames=season.frames, blade_on_share=on_len / total if total else 0.0, wall_s=time.perf_counter() - t0,
        embed_s=embed_s, counts=blades.counts, sigma_d=sigma, tau=tau, bank_size=n,
        ground_spared_share=ground.session_share if ground else None, ground_aim_share=ground.aim_share if ground else None,
    )
