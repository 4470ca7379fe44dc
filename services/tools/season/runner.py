"""The season: every compared strategy mows its copy of the same lawn once a week, and the lawn lives on.

For each strategy, week after week: the week's robot (same seed for every strategy) drives a
session (:mod:`.session`), :func:`~shared.lawn.season_metrics` judges the lawn as mown, a
thumbnail of it is kept for the map, and :func:`~shared.lawn.advance` lets the cuts take effect
and ``days_between`` days pass. The dynamics' generator is seeded the same for every strategy.

Each strategy's season depends only on the settings, so the camera strategies (the slow ones,
limited by the backbone) run side by side in ``jobs`` spawned processes, one core each, and the
rows come out the same as in one process.
"""

from __future__ import annotations

import copy
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from shared.backbones import Backbone, load_backbone
from shared.density.places import DAY_S
from shared.lawn import Lawn, SeasonMetrics, advance, season_metrics
from shared.lawn.variety import PROTECTED

from services.tools.season.session import SessionReport, drive_blind, drive_camera, week_robot
from services.tools.season.perfect_map import drive_perfect_map
from services.tools.season.settings import (
    DensityStrategy, OracleStrategy, PerfectMapStrategy, RewildingZoneStrategy, SeasonSettings, SpotsStrategy,
)
from services.tools.season.spots import SpotBlades, drive_oracle, drive_spots
from services.tools.season.strategies import CameraBlades, Zone

log = logging.getLogger("biomow.season")

#: tick(strategy, week, frames done in the session, whether the week is over)
Tick = Callable[[str, int, int, bool], None]


@dataclass(frozen=True)
class WeekRow:
    """One strategy's week: the lawn's metrics after the session, and what the session did."""

    strategy: str
    week: int
    richness: int
    shannon: float
    flowering_cover: float
    plant_cover: float
    mown_share: float
    jungle_share: float  # uncut six weeks or more, the spared plants included
    tall_grass_share: float  # grass uncut six weeks or more (what makes a lawn look abandoned)
    tall_grass_near_flower_share: float  # of it, within the disc's radius of a plant in flower (what sparing it leaves)
    tall_grass_near_object_share: float  # and of a hedgehog, toy, hose or apple, not beside a flower
    bare_share: float
    flowers_kept: float | None  # of the flowering plants passed over, share not cut
    blade_on_share: float
    spared_share: float | None  # share of mow-stage decisions that were spare (camera strategies)
    ground_spared_share: float | None  # spots: the rarity map's share of the ground it judged that it spared
    ground_aim_share: float | None  # spots: the share its τ aims at (spare-share only)
    sigma_d: float | None  # σ_D of the strategy's bank after the session (camera strategies)
    tau: float | None
    bank_size: int | None
    cover_by_kind: dict[str, float] = field(default_factory=dict)
    flowers_by_kind: dict[str, tuple[int, int]] = field(default_factory=dict)  # kind → (in flower passed over, of them kept)
    run_over: int | None = None  # blade-on passes over hedgehogs and toys this session (None: a lawn without objects)
    run_over_by_kind: dict[str, int] = field(default_factory=dict)  # blade-on passes over each kind of object this session

    CSV_COLUMNS = (
        "strategy", "week", "richness", "shannon", "flowering_cover", "plant_cover", "mown_share",
        "jungle_share", "tall_grass_share", "tall_grass_near_flower_share", "tall_grass_near_object_share", "bare_share", "flowers_kept", "blade_on_share", "spared_share",
        "ground_spared_share", "ground_aim_share", "sigma_d", "tau", "bank_size", "run_over",
    )

    @classmethod
    def of(cls, strategy: str, week: int, m: SeasonMetrics, s: SessionReport, run_over: dict[str, int] | None = None) -> WeekRow:
        return cls(
            strategy=strategy, week=week, richness=m.richness, shannon=m.shannon, flowering_cover=m.flowering_cover,
            plant_cover=m.plant_cover, mown_share=m.mown_share, jungle_share=m.jungle_share,
            tall_grass_share=m.tall_grass_share, tall_grass_near_flower_share=m.tall_grass_near_flower_share,
            tall_grass_near_object_share=m.tall_grass_near_object_share,
            bare_share=m.bare_share,
            flowers_kept=m.flowers_kept,
            blade_on_share=s.blade_on_share, spared_share=s.counts.spared_share if s.counts else None,
            ground_spared_share=s.ground_spared_share, ground_aim_share=s.ground_aim_share,
            sigma_d=s.sigma_d, tau=s.tau, bank_size=s.bank_size, cover_by_kind=dict(m.cover_by_kind),
            flowers_by_kind=dict(m.flowers_by_kind),
            run_over=None if run_over is None else sum(n for k, n in run_over.items() if k in PROTECTED),
            run_over_by_kind=dict(run_over or {}),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class StrategyTiming:
    """Where a strategy's time went over the season."""

    frames: int = 0
    session_s: float = 0.0  # driving, rendering, embedding, deciding, cutting
    embed_s: float = 0.0  # of which rendering, JPEG and the backbone
    dynamics_s: float = 0.0  # metrics, thumbnails and advance

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.session_s if self.session_s else 0.0


@dataclass
class SeasonResult:
    """Everything the outputs are made of."""

    settings: SeasonSettings
    start: SeasonMetrics
    rows: list[WeekRow]
    thumbs: dict[str, list[np.ndarray]]  # strategy → one BGR thumbnail per week
    timing: dict[str, StrategyTiming]
    zones: dict[str, str]  # rewilding strategy → where its zone is
    wall_s: float = 0.0
    backbone_load_s: float = 0.0


def thumbnail(lawn: Lawn, width: int) -> np.ndarray:
    """The lawn's texture as it looks now, ``width`` pixels wide (BGR uint8)."""
    h, w = lawn.texture.shape[:2]
    return cv2.resize(lawn.texture, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


def initial_lawn(settings: SeasonSettings) -> Lawn:
    """The lawn every strategy starts from."""
    return Lawn.generate(settings.lawn.model_copy(update={"seed": settings.seed}))


@dataclass
class StrategySeason:
    """One strategy's season: its rows, thumbnails and timing (what a worker process sends back)."""

    name: str
    rows: list[WeekRow]
    thumbs: list[np.ndarray]
    timing: StrategyTiming
    zone: str | None = None


def run_strategy(
    settings: SeasonSettings, name: str, out: Path, base: Lawn, backbone: Backbone | None, tick: Tick | None = None
) -> StrategySeason:
    """Strategy ``name``'s season on a copy of ``base``; a camera strategy keeps its bank in ``out/state/<name>``.

    The state directory is emptied first, so a season always starts from a patrol.
    """
    strategy = settings.strategies[name]
    lawn = copy.deepcopy(base)
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, 1]))  # the same for every strategy
    season = StrategySeason(name, [], [], StrategyTiming())
    timing = season.timing
    zone = Zone.on(lawn, strategy, settings.seed) if isinstance(strategy, RewildingZoneStrategy) else None
    if zone is not None:
        season.zone = f"{zone.cells} cells along the {zone.edge} edge ({100 * zone.mask(lawn).mean():.1f} % of the lawn)"
    state_dir = out / "state" / name
    if isinstance(strategy, (DensityStrategy, SpotsStrategy)):
        if backbone is None:
            raise ValueError(f"strategy {name!r} needs the camera: pass the loaded backbone")
        shutil.rmtree(state_dir, ignore_errors=True)
    for week in range(1, settings.weeks + 1):
        before = lawn.objects.passes_by_kind() if lawn.objects is not None else None
        robot = week_robot(settings, week, lawn)
        progress = (lambda n, w=week: tick(name, w, n, False)) if tick is not None else None
        start_s = (week - 1) * settings.days_between * DAY_S
        if isinstance(strategy, DensityStrategy):
            assert backbone is not None
            with CameraBlades(strategy, settings, state_dir, backbone.id, backbone.weights_hash) as blades:
                report = drive_camera(lawn, robot, settings, backbone, blades, progress, start_s)
        elif isinstance(strategy, SpotsStrategy):
            assert backbone is not None
            with SpotBlades(strategy, settings, state_dir, backbone.id, backbone.weights_hash) as spot_blades:
                report = drive_spots(lawn, robot, settings, backbone, spot_blades, progress, start_s)
        elif isinstance(strategy, OracleStrategy):
            report = drive_oracle(lawn, robot, settings, strategy, progress)
        elif isinstance(strategy, PerfectMapStrategy):
            report = drive_perfect_map(lawn, robot, settings, strategy, progress)
        else:
            report = drive_blind(lawn, robot, settings, zone, progress)
        t2 = time.perf_counter()
        metrics = season_metrics(lawn, settings.dynamics, near_m=settings.robot.blade_width_m / 2)
        run_over = None if before is None else {k: n - before[k] for k, n in lawn.objects.passes_by_kind().items()}
        season.rows.append(WeekRow.of(name, week, metrics, report, run_over))
        season.thumbs.append(thumbnail(lawn, settings.thumb_px))
        advance(lawn, settings.days_between, rng, settings.dynamics)
        timing.frames += report.frames
        timing.session_s += report.wall_s
        timing.embed_s += report.embed_s
        timing.dynamics_s += time.perf_counter() - t2
        if tick is not None:
            tick(name, week, report.frames, True)
    return season


def _worker(settings: SeasonSettings, names: list[str], out: Path, ticks: Any) -> list[StrategySeason]:
    """A worker process: its own lawn and backbone, its strategies in turn; ticks go back on a queue."""
    base = initial_lawn(settings)
    camera = any(isinstance(settings.strategies[n], (DensityStrategy, SpotsStrategy)) for n in names)
    backbone = load_backbone(settings.backbone) if camera else None
    tick = lambda *args: ticks.put(args)  # noqa: E731
    return [run_strategy(settings, n, out, base, backbone, tick) for n in names]


def _split(settings: SeasonSettings) -> list[list[str]]:
    """The compared strategies over ``jobs`` workers: camera strategies one each first, the quick ones with the last."""
    camera = [n for n in settings.compare if isinstance(settings.strategies[n], (DensityStrategy, SpotsStrategy))]
    blind = [n for n in settings.compare if n not in camera]
    groups: list[list[str]] = [[] for _ in range(min(settings.jobs, max(1, len(camera))))]
    for i, name in enumerate(camera):
        groups[i % len(groups)].append(name)
    groups[-1].extend(blind)
    return [g for g in groups if g]


def run_season(settings: SeasonSettings, out: Path, tick: Tick | None = None) -> SeasonResult:
    """Run every compared strategy's season (in ``settings.jobs`` processes when more than one is worth it).

    Each strategy's season is computed alone from the seed, so the rows do not depend on ``jobs``.
    """
    t0 = time.perf_counter()
    base = initial_lawn(settings)
    start = season_metrics(base, settings.dynamics)
    result = SeasonResult(settings, start, [], {}, {}, {})
    groups = _split(settings)
    if len(groups) == 1:
        backbone: Backbone | None = None
        if settings.camera():
            t1 = time.perf_counter()
            backbone = load_backbone(settings.backbone)
            result.backbone_load_s = time.perf_counter() - t1
        seasons = [run_strategy(settings, n, out, base, backbone, tick) for n in settings.compare]
    else:
        seasons = _in_processes(settings, out, groups, tick)
    by_name = {s.name: s for s in seasons}
    for name in settings.compare:
        s = by_name[name]
        result.rows.extend(s.rows)
        result.thumbs[name] = s.thumbs
        result.timing[name] = s.timing
        if s.zone is not None:
            result.zones[name] = s.zone
    result.wall_s = time.perf_counter() - t0
    return result


def _in_processes(settings: SeasonSettings, out: Path, groups: list[list[str]], tick: Tick | None) -> list[StrategySeason]:
    """One spawned process per group (spawn: no forked torch or OpenMP state); their ticks relayed to ``tick``."""
    import multiprocessing as mp
    import queue
    from concurrent.futures import ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager, ProcessPoolExecutor(len(groups), mp_context=ctx) as pool:
        ticks = manager.Queue()
        futures = [pool.submit(_worker, settings, g, out, ticks) for g in groups]
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.2)
            while True:
                try:
                    args = ticks.get_nowait()
                except queue.Empty:
                    break
                if tick is not None:
                    tick(*args)
        return [s for f in futures for s in f.result()]
