"""The season's settings and its strategies, one pydantic model each, validated before anything runs.

A strategy is chosen by a ``type`` tag (STYLE §5):

* ``mow-all`` — a conventional robot mower: blades on wherever it drives;
* ``rewilding-zone`` — Husqvarna's Rewilding Mode: a fixed share of the lawn (10 %) is never
  mown, the rest always;
* ``density`` — the camera pipeline per frame: the density core (:class:`DensityCoreSettings`)
  decides mow or spare per frame and the blade rule with its spare hold follows;
* ``spots`` — the camera pipeline with the rarity map: the blade lifts over the spare spots only;
* ``oracle`` — the ground truth: off exactly while the disc would touch a plant in flower.

Built in (:data:`BUILT_IN`): ``mow-all``, ``rewilding-zone``, ``paper`` (the authors' settings:
one patrol, τ = patrol mean, their evolving bank, k = 10, cosine as in their code), ``biomow``
(what ``biomow up`` ships: spots, with the pose), ``biomow-nopose`` (spots as time holds),
``biomow-spots-visual`` (spots with the camera's visual pose only, issue 32), ``biomow-frame`` (the per-frame decision of ``DensityCoreSettings()``), ``biomow-v1``, ``oracle``
and ``oracle-10cm``. A TOML file may tweak a built-in (its table is merged over the built-in's
settings) or add strategies of its own::

    weeks = 12
    [strategies.paper.core.patrol]
    switch_after_n = 300
    [strategies.spare-15]
    type = "density"
    core.density.tau = { rule = "spare-share", share = 0.15 }
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from shared.backbones import EfficientNetLite0Settings
from shared.blade_rule import SafetySettings
from shared.config import FALSE_IS_NONE, ConfigError, deep_merge, format_validation_error, read_file
from shared.density.settings import DensityCoreSettings, DensitySettings, PatchSettings, PatrolMeanRule
from shared.ground_cover import GroundSettings
from shared.lawn import DynamicsSettings, LawnSettings, OpticsSettings, RobotSettings, ViewSettings, view_footprint
from shared.spot_overgrowth import SpotOvergrowthSettings
from shared.spots import PlannerSettings

__all__ = [
    "BUILT_IN",
    "DEFAULT_COMPARISON",
    "DensityStrategy",
    "MowAllStrategy",
    "OracleStrategy",
    "PerfectMapStrategy",
    "RENAMED",
    "RewildingZoneStrategy",
    "SeasonSettings",
    "SpotsStrategy",
    "Strategy",
    "load_season_settings",
]

NAME_PATTERN = r"^[a-z0-9][a-z0-9_-]{0,39}$"  # a strategy's name is also a folder and a file name


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MowAllStrategy(_Model):
    """A conventional robot mower: blades always on."""

    type: Literal["mow-all"] = "mow-all"


class RewildingZoneStrategy(_Model):
    """A fixed zone along one edge of the lawn is never mown; everywhere else the blades are on.

    The zone is a strip the full length of one edge, ``share`` of the lawn's area rounded to
    whole ground-truth cells; ``edge = "seeded"`` picks the edge from the season's seed.
    """

    type: Literal["rewilding-zone"] = "rewilding-zone"
    share: float = Field(default=0.10, gt=0, lt=1, description="share of the lawn never mown (Husqvarna: 10 %)")
    edge: Literal["seeded", "left", "right", "top", "bottom"] = Field(default="seeded", description="where the strip lies")


class DensityStrategy(_Model):
    """The camera pipeline: backbone → density core → blade rule, as the services run it.

    Attributes:
        core: the density core's settings (the service's defaults unless changed).
        safety: the actuator's blade rule; its ``spare_hold_s`` is replaced as ``spare_hold_s`` says.
        spare_hold_s: blades stay off this long after a spare; None: from the view geometry, as
            ``biomow demo`` does — (look-ahead + view depth/2 + blade radius) / step + 1 frames.
        pose: whether the density core gets the robot's pose (the sim's truth), as it does when
            a localiser publishes one; without it there are no places (no per-place memory,
            overgrowth or map).
    """

    type: Literal["density"] = "density"
    core: DensityCoreSettings = Field(default_factory=DensityCoreSettings)
    safety: SafetySettings = Field(default_factory=SafetySettings)
    spare_hold_s: float | None = Field(default=None, ge=0, le=60)
    pose: bool = True


def sim_planner() -> PlannerSettings:
    """The spot planner of the sim's robot: its pose exact and its relay instant, so the margin is the step between checks
    and a centimetre (a real robot adds its pose age, relay and spin-down)."""
    return PlannerSettings(latency_s=0.0, relay_s=0.0, slack_m=0.01)


class OracleStrategy(_Model):
    """The physical limit of one disc: it knows the ground truth and is off exactly while it would touch a plant in flower,
    or a thing that is no plant (``objects``: a hedgehog, a toy, the hose, an apple, which no strategy may run over).

    The blade switches every ``switch_m`` of travel (3 cm: 0.1 s at 0.3 m/s), judged on the disc's
    sweep over that stretch; everything else is mown. No camera: the best a strategy can do
    with a disc of this size, not a strategy anyone can run.
    """

    type: Literal["oracle"] = "oracle"
    blade_width_m: float | None = Field(default=None, gt=0, le=1, description="the disc's diameter; None: the robot's")
    switch_m: float = Field(default=0.03, gt=0, le=0.5, description="travel between two switches")
    objects: bool = Field(
        default=True,
        description="keep off the things that are no plant too (the real look's hedgehogs, toys, hose, apples), as every "
        "strategy must: the tall grass beside them is then the oracle's as well; false: plants only (the oracle before 2026-12-24)",
    )


class PerfectMapStrategy(_Model):
    """Spots from a perfect rarity map: each view's cells touching a plant in flower (or, with ``objects``, a thing) are
    spared, through the same planner, margins and ground rule as ``biomow`` (:mod:`services.tools.season.perfect_map`).

    No camera, no τ: what spots can do at best with the map's grid, the spots' radii and the
    planner's margins, between the oracle and any map (issue 33's targets against the oracle).
    """

    type: Literal["perfect-map"] = "perfect-map"
    planner: PlannerSettings = Field(default_factory=sim_planner, description="the spot planner, as the spots strategy's default")
    ground: Annotated[GroundSettings | None, FALSE_IS_NONE] = Field(
        default_factory=GroundSettings, description="the actuator's ground rule, as the spots strategy's default; false: off",
    )
    switch_m: float = Field(default=0.03, gt=0, le=0.5, description="travel between two checks of the planner")
    grid: tuple[int, int] = Field(default=(14, 14), description="the map's cells, rows × columns (the default backbone's patch grid)")
    objects: bool = Field(default=True, description="spare the things that are no plant as well (hedgehog, toy, hose, apple)")


class SpotsStrategy(_Model):
    """The camera pipeline with the rarity map: the blade lifts only over the spare spots (issue 21).

    The density core judges each view's patches against its grass-only patch memory; the spared
    cells become spots on the ground through the view's camera model; the blade rule (no spare
    hold) says whether the blade may run at all, the planner where. With ``pose`` the spots are
    placed in the lawn frame with the sim's true pose (``pose_source = "truth"``) or with the
    camera's own visual pose (``"visual"``: no external pose at all,
    :mod:`services.tools.season.visual_pose`); without, each is a time hold from its distance
    ahead (the robot assumed to drive straight on).
    """

    type: Literal["spots"] = "spots"
    core: DensityCoreSettings = Field(
        default_factory=lambda: DensityCoreSettings(patches=PatchSettings(), overgrowth={"max_unmown_days": None}),
        description="the density core, as configs/density.toml ships it: the rarity map on, the place overgrowth off (it "
        "would mow a place's whole view with the map set aside); a core given whole takes DensityCoreSettings' defaults",
    )
    safety: SafetySettings = Field(default_factory=SafetySettings)
    planner: PlannerSettings = Field(
        default_factory=sim_planner,
        description="the spot planner; by default the sim's robot: the pose exact and the relay instant, so the margin is the "
        "step between checks and a centimetre (a real robot adds its pose age, relay and spin-down)",
    )
    pose: bool = True
    pose_source: Literal["truth", "visual"] = Field(
        default="truth",
        description="with pose: the sim's truth, or visual odometry on the session's own views from its start (issue 32)",
    )
    switch_m: float = Field(default=0.03, gt=0, le=0.5, description="travel between two checks of the planner")
    overgrowth: SpotOvergrowthSettings = Field(
        default_factory=SpotOvergrowthSettings,
        description="ground spared for weeks, no flower on it now, is cut once (with a pose; off by default: not yet judged)",
    )
    ground: Annotated[GroundSettings | None, FALSE_IS_NONE] = Field(
        default_factory=GroundSettings,
        description="the actuator's ground rule, as configs/actuator.toml ships it: with a trusted pose the blade runs only on "
        "ground that mow decisions' views covered in the last cover_s (after a turn on the spot, not on the ground ahead no "
        "view has shown yet); without a pose it is not in force; false: off",
    )
    @model_validator(mode="after")
    def _has_patches(self) -> SpotsStrategy:
        if self.core.patches is None:
            raise ValueError("a spots strategy needs core.patches (the rarity map's settings)")
        return self


#: strategies that see the lawn through the camera (and so need the backbone).
CameraStrategy = DensityStrategy | SpotsStrategy

Strategy = Annotated[
    MowAllStrategy | RewildingZoneStrategy | DensityStrategy | OracleStrategy | PerfectMapStrategy | SpotsStrategy,
    Field(discriminator="type"),
]

#: The density service's defaults before place-aware memory (issue 13): every decided embedding
#: enters the bank replacing the oldest (no learn margin), τ = patrol mean set once, no overgrowth rule.
BIOMOW_V1 = DensityStrategy(
    core=DensityCoreSettings(
        density=DensitySettings(k=10, metric="l2", tau=PatrolMeanRule(), update="replace-oldest", learn_margin=None),
        recalibrate="never", overgrowth={"max_unmown_days": None},
    )
)

#: The paper's settings from the authors' code (ARCHITECTURE §4): τ = mean patrol density, on a
#: mow the new point and its nearest neighbour leave the bank, on a spare the point is kept.
PAPER = DensityStrategy(
    core=DensityCoreSettings(
        density=DensitySettings(k=10, metric="cosine", tau=PatrolMeanRule(), update="mow-removes-nearest"),
        recalibrate="never", overgrowth={"max_unmown_days": None},  # τ set once, no overgrowth rule: as they had
    )
)

BUILT_IN: dict[str, Strategy] = {
    "mow-all": MowAllStrategy(),
    "rewilding-zone": RewildingZoneStrategy(),
    "paper": PAPER,
    "biomow": SpotsStrategy(),
    "biomow-nopose": SpotsStrategy(pose=False),
    "biomow-spots-visual": SpotsStrategy(pose_source="visual"),
    "biomow-frame": DensityStrategy(),
    "biomow-v1": BIOMOW_V1,
    "oracle": OracleStrategy(),
    "oracle-10cm": OracleStrategy(blade_width_m=0.1),
    "perfect-map": PerfectMapStrategy(),
}

#: Names given up (issue 33: ``biomow`` is what ``biomow up`` ships, the spots) → what they are called now.
RENAMED = {"biomow-spots": "biomow", "biomow-spots-nopose": "biomow-nopose", "biomow-ground": "biomow"}

DEFAULT_COMPARISON = ("mow-all", "rewilding-zone", "paper", "biomow", "oracle")


class SeasonSettings(_Model):
    """One season: the lawn, the weekly session, the camera, and the strategies compared.

    Every strategy mows a copy of the same initial lawn (``lawn`` with ``seed``), and in week w
    its robot drives the same path (robot seed from ``seed`` and w), so strategies differ only
    in where their blades were on.
    """

    weeks: int = Field(default=12, ge=1, le=520, description="sessions, one per week")
    seed: int = Field(default=0, ge=0, description="lawn, robot drives and lawn dynamics")
    days_between: int = Field(default=7, ge=1, le=365, description="days from one session to the next")
    frames: int = Field(default=1500, ge=2, le=1_000_000, description="camera frames per session (the demo's 150 + 1350)")
    step_m: float = Field(default=0.15, gt=0, le=1.0, description="robot travel between frames (the demo's)")
    chunk: int = Field(default=16, ge=1, le=1024, description="frames rendered and embedded ahead in one batch")
    jpeg_quality: int | None = Field(default=90, ge=1, le=100, description="the camera's JPEG round trip (None: raw frames)")
    threads: int = Field(default=1, ge=1, le=64, description="BLAS/OpenMP threads of the density search")
    jobs: int = Field(
        default=2, ge=1, le=64,
        description="processes: the camera strategies run side by side (one core each with 1 thread); 1: all in this process",
    )
    lawn: LawnSettings = Field(default_factory=lambda: LawnSettings(variety="real"),
                               description="the lawn; its seed is replaced by `seed`; its variety real unless given")
    robot: RobotSettings = Field(default_factory=RobotSettings, description="the robot; its seed is set per week")
    view: ViewSettings = Field(default_factory=lambda: ViewSettings(optics=OpticsSettings(preset="real")),
                               description="the camera; its optics real unless given")
    dynamics: DynamicsSettings = Field(default_factory=DynamicsSettings)
    backbone: EfficientNetLite0Settings = Field(
        default_factory=lambda: EfficientNetLite0Settings(threads=1),
        description="the embedder's backbone (1 thread: robust on a shared 2-core board)",
    )
    strategies: dict[str, Strategy] = Field(default_factory=lambda: dict(BUILT_IN))
    compare: list[str] = Field(default_factory=lambda: list(DEFAULT_COMPARISON), min_length=1)
    thumb_px: int = Field(default=240, ge=32, le=2000, description="width of one week's map thumbnail")

    @model_validator(mode="before")
    @classmethod
    def _real_look_unless_given(cls, data: Any) -> Any:
        """A ``[lawn]`` or ``[view]`` table whose variety or optics names no preset gets the real look, as no table does
        (the lawn as hard as a real one within a view, docs/lawn-simulator.md; ``easy`` stays for fast runs): a
        ``[view.optics]`` giving only its seed, or a ``[lawn.variety]`` turning one feature off, starts from ``real``.
        A ``LawnSettings`` or ``ViewSettings`` passed as an object is taken as it is (the library's default: easy)."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for table, key in (("lawn", "variety"), ("view", "optics")):
            given = data.get(table)
            if not isinstance(given, dict):
                continue
            look = given.get(key)
            if look is None:
                data[table] = {**given, key: {"preset": "real"}}
            elif isinstance(look, dict) and "preset" not in look:
                data[table] = {**given, key: {"preset": "real", **look}}
        return data

    @field_validator("strategies")
    @classmethod
    def _names(cls, value: dict[str, Strategy]) -> dict[str, Strategy]:
        import re

        for name in value:
            if not re.match(NAME_PATTERN, name):
                msg = f"strategy name {name!r} must be lower-case letters, digits, '-' or '_' (≤ 40), e.g. 'spare-15'"
                raise ValueError(msg)
        return value

    @field_validator("compare")
    @classmethod
    def _known(cls, value: list[str], info: ValidationInfo) -> list[str]:
        """Each name compared is a strategy (the built-in ones and the file's); the error names the field (``compare``)."""
        known = info.data.get("strategies")
        if known is None:  # the strategies themselves were refused: that error says why
            return value
        unknown = [n for n in value if n not in known]
        if renamed := [n for n in unknown if n in RENAMED]:
            raise ValueError(_renamed(renamed))
        if unknown:
            names = ", ".join(repr(n) for n in unknown)
            msg = (f"unknown {'strategy' if len(unknown) == 1 else 'strategies'} {names} (--strategies, or compare in "
                   f"the settings file); known: {', '.join(sorted(known))}")
            raise ValueError(msg)
        if len(set(value)) != len(value):
            msg = f"a strategy is listed twice in {value}"
            raise ValueError(msg)
        return value

    @property
    def dt_s(self) -> float:
        """Robot time between two frames (the clock of the blade rule)."""
        return self.step_m / self.robot.speed_mps

    def spare_hold_s(self, strategy: DensityStrategy) -> float:
        """The strategy's spare hold, from the view geometry unless it sets one."""
        if strategy.spare_hold_s is not None:
            return strategy.spare_hold_s
        frames = (view_footprint(self.view)[1] + self.robot.blade_width_m / 2) / self.step_m
        return (frames + 1) * self.dt_s

    def placed(self, core: DensityCoreSettings) -> DensityCoreSettings:
        """A camera strategy's core with its frame-bank place at the middle of the ground the view shows, as the demo's.

        The top-down view's middle is the places' default 0.3 m ahead; a perspective view's lies further (0.42 m for
        the real mount), and a place 0.12 m short of the ground seen would file each view under a neighbour. A
        ``view_ahead_m`` the strategy's own settings give is kept.
        """
        if "view_ahead_m" in core.places.model_fields_set:
            return core
        near, far = view_footprint(self.view)
        return core.model_copy(update={"places": core.places.model_copy(update={"view_ahead_m": round((near + far) / 2, 4)})})

    def camera(self) -> bool:
        """Whether a compared strategy needs the camera (and so the backbone)."""
        return any(isinstance(self.strategies[n], (DensityStrategy, SpotsStrategy)) for n in self.compare)


def _renamed(names: list[str]) -> str:
    """Why an old strategy name is refused, and what to write instead."""
    now = "; ".join(f"{n!r} is now {RENAMED[n]!r}" for n in names)
    return (f"{now} ('biomow' is what biomow up ships: the spots since issue 33, the ground rule since 2026-12-24 "
            "(`ground = false` turns it off); the per-frame strategy is 'biomow-frame')")


def _merge_strategies(given: Any) -> dict[str, Any]:
    """The file's ``[strategies]`` over the built-ins: a built-in's table is merged, unless it changes ``type``."""
    if not isinstance(given, dict):
        raise ConfigError(f"[strategies] must be a table of strategy tables, got {given!r}")
    merged: dict[str, Any] = {name: s.model_dump(mode="json") for name, s in BUILT_IN.items()}
    for name, table in given.items():
        if not isinstance(table, dict):
            raise ConfigError(f"strategies.{name} must be a table, got {table!r}")
        if name in RENAMED and "type" not in table:  # a tweak of a built-in that has a new name
            raise ConfigError(f"[strategies.{name}]: {_renamed([name])}")
        base = merged.get(name)
        if base is not None and table.get("type", base["type"]) == base["type"]:
            merged[name] = deep_merge(base, table)
        else:
            merged[name] = table
    return merged


def load_season_settings(
    config: Path | None = None, *, weeks: int | None = None, seed: int | None = None, compare: list[str] | None = None,
    photos: Path | None = None, lawn: str | None = None, camera: str | None = None,
) -> SeasonSettings:
    """Defaults ← ``config`` (TOML or JSON) ← the command line's ``--weeks``, ``--seed``, ``--strategies``, ``--photos``, ``--lawn``,
    ``--camera``.

    Raises:
        ConfigError: an unreadable file or an invalid value, naming the field and what it takes.
    """
    data: dict[str, Any] = read_file(config) if config is not None else {}
    if "strategies" in data:
        data["strategies"] = _merge_strategies(data["strategies"])
    data.update({k: v for k, v in {"weeks": weeks, "seed": seed, "compare": compare}.items() if v is not None})
    if photos is not None:  # the lawn's photos_dir, over the file's own lawn settings
        data["lawn"] = {**data.get("lawn", {}), "photos_dir": photos}
    if lawn is not None:  # the lawn's variety preset (shared.lawn.variety), over the file's
        data["lawn"] = {**data.get("lawn", {}), "variety": lawn}
    if camera is not None:  # the camera's optics preset (shared.lawn.optics), over the file's
        view = data.get("view", {})
        data["view"] = {**view, "optics": {**view.get("optics", {}), "preset": camera}}
    try:
        return SeasonSettings.model_validate(data)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        from pydantic import ValidationError

        if isinstance(exc, ValidationError):
            source = str(config) if config is not None else "built-in defaults"
            raise ConfigError(format_validation_error(exc, source=f"{source} + command line", model=SeasonSettings)) from None
        raise ConfigError(str(exc)) from None
