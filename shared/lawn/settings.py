"""Typed settings of the lawn simulator, validated before anything is drawn (STYLE 2).

Geometry conventions used throughout ``shared.lawn``: the lawn is the rectangle
``[0, width_m] × [0, height_m]`` seen from above, x to the right and y *down* (image rows), so a
texture pixel ``(col, row)`` is at ``((col + 0.5) / resolution, (row + 0.5) / resolution)`` metres.
A heading is in radians from +x towards +y; the robot's right-hand side is heading + π/2.

Defaults follow the paper's mock-up experiment (§IV-C: a 6 m × 4 m lawn with plant patches
scattered at random) and its robot (a Landroid M500: ~0.2 m cutting disc, camera looking at the
ground in front of the blades, frames rescaled to 455 × 256).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.lawn.optics import OpticsSettings, view_footprint
from shared.lawn.variety import VarietySettings

__all__ = [
    "DEFAULT_MIX",
    "DEFAULT_TRAITS",
    "DriveMode",
    "DynamicsSettings",
    "GrassSettings",
    "KindTraits",
    "LawnSettings",
    "LifeForm",
    "PlantSettings",
    "RobotSettings",
    "SimSettings",
    "SimSourceSettings",
    "OdometrySettings",
    "ViewSettings",
]

# Relative weights of the built-in plant kinds (names: shared.lawn.plants.PLANT_KINDS).
# Flowering plants ~43 %, clover 20 %, broad-leaved herbs ~17 %, weeds ~20 %.
DEFAULT_MIX: dict[str, float] = {
    "daisy": 0.15,
    "dandelion": 0.12,
    "buttercup": 0.10,
    "selfheal": 0.06,
    "clover": 0.20,
    "plantain": 0.10,
    "yarrow": 0.07,
    "thistle": 0.06,
    "ground_ivy": 0.08,
    "dock": 0.06,
}

_MAX_TEXTURE_PX = 40_000_000  # ~120 MB per BGR texture; the lawn keeps two


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _check_range(value: tuple[float, float], name: str) -> tuple[float, float]:
    lo, hi = value
    if not 0 < lo <= hi:
        msg = f"{name} must be (min, max) with 0 < min <= max, got {value}"
        raise ValueError(msg)
    return value


class GrassSettings(_Model):
    """How the procedural grass is drawn (ignored where grass photos tile the lawn)."""

    blade_length_m: float = Field(default=0.022, gt=0.002, le=0.2, description="top-view length of an unmown blade stroke")
    density: float = Field(default=1.4, gt=0, le=5, description="texture pixels covered by blade strokes, per pixel")
    brightness_variation: float = Field(default=0.12, ge=0, le=0.5, description="± share of brightness across the lawn")
    bare_patches: int = Field(default=2, ge=0, le=100, description="patches of thin grass on bare soil (ground truth: grass)")
    bare_radius_m: tuple[float, float] = (0.06, 0.16)

    @field_validator("bare_radius_m")
    @classmethod
    def _bare_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _check_range(v, "bare_radius_m")


class PlantSettings(_Model):
    """Which plant patches are scattered over the grass, and how many.

    With ``count`` unset, patches are added until ``cover`` of the lawn's area is plant; with
    ``count=(lo, hi)`` a number of patches drawn uniformly from that range is placed instead.
    """

    cover: float = Field(default=0.15, ge=0, le=0.8, description="target share of the lawn area covered by plants")
    count: tuple[int, int] | None = Field(default=None, description="(min, max) number of patches; overrides cover")
    radius_m: tuple[float, float] | None = Field(default=None, description="patch radius range for every kind; None: each kind's own")
    size_scale: float = Field(default=1.0, gt=0, le=5, description="multiplies each kind's own radius range")
    mix: dict[str, float] = Field(default_factory=lambda: dict(DEFAULT_MIX), description="relative weight per plant kind")
    cell_min_fraction: float = Field(default=0.5, gt=0, le=1, description="a cell is plant when this share of its pixels is")

    @field_validator("count")
    @classmethod
    def _count_range(cls, v: tuple[int, int] | None) -> tuple[int, int] | None:
        if v is not None and not 0 <= v[0] <= v[1] <= 5000:
            msg = f"count must be (min, max) with 0 <= min <= max <= 5000, got {v}"
            raise ValueError(msg)
        return v

    @field_validator("radius_m")
    @classmethod
    def _radius_range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        return None if v is None else _check_range(v, "radius_m")

    @field_validator("mix")
    @classmethod
    def _mix_names(cls, v: dict[str, float]) -> dict[str, float]:
        from shared.lawn.plants import PLANT_KINDS  # late: plants.py imports nothing from here

        unknown = sorted(set(v) - set(PLANT_KINDS))
        if unknown:
            msg = f"unknown plant kind(s) {unknown} in mix; allowed: {sorted(PLANT_KINDS)}"
            raise ValueError(msg)
        if any(w < 0 or not math.isfinite(w) for w in v.values()) or sum(v.values()) <= 0:
            msg = f"mix weights must be finite, >= 0 and not all zero, got {v}"
            raise ValueError(msg)
        return v


class LawnSettings(_Model):
    """The virtual lawn: size, texture resolution, ground-truth grid, grass and plants.

    ``photos_dir`` composes the lawn from the user's own photos instead of drawing it: every image
    under it (recursively) whose file or folder name contains "grass" tiles the background, every
    other image is pasted as a plant patch (its kind: the subfolder name, else the file name
    without trailing digits). Without grass photos the grass is drawn; without plant photos the
    plants are. See docs/lawn-simulator.md.
    """

    width_m: float = Field(default=6.0, gt=0, le=100)
    height_m: float = Field(default=4.0, gt=0, le=100)
    resolution: int = Field(default=400, ge=20, le=2000, description="texture pixels per metre")
    cell_m: float = Field(default=0.05, gt=0, le=1, description="side of a ground-truth cell")
    seed: int = 0
    grass: GrassSettings = Field(default_factory=GrassSettings)
    plants: PlantSettings = Field(default_factory=PlantSettings)
    photos_dir: Path | None = None
    photo_tile_m: float = Field(default=0.5, gt=0.01, le=20, description="side of one grass photo tile on the lawn")
    variety: VarietySettings = Field(
        default_factory=VarietySettings,
        description="what varies within the lawn: 'easy' (nothing, the lawn as before), 'real' (every grass look, moss, soil, "
        "leaves, clippings, plant stages, hedgehogs, toys, hoses, apples) or fields (shared.lawn.variety)",
    )

    @field_validator("photos_dir")
    @classmethod
    def _photos_dir_exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_dir():
            msg = f"photos_dir {str(v)!r} is not a folder; give a folder of grass and plant photos or leave it unset"
            raise ValueError(msg)
        return v

    @model_validator(mode="after")
    def _grid_fits(self) -> LawnSettings:
        cell_px = self.cell_m * self.resolution
        if abs(cell_px - round(cell_px)) > 1e-6 or round(cell_px) < 1:
            msg = (
                f"cell_m × resolution must be a whole number of pixels, got {self.cell_m} × {self.resolution} = {cell_px:g}; "
                "e.g. cell_m=0.05 with resolution 200 or 400"
            )
            raise ValueError(msg)
        for name in ("width_m", "height_m"):
            n = getattr(self, name) / self.cell_m
            if abs(n - round(n)) > 1e-6:
                msg = f"{name}={getattr(self, name)} is not a whole number of cells of cell_m={self.cell_m}"
                raise ValueError(msg)
        w, h = self.shape_px[1], self.shape_px[0]
        if w * h > _MAX_TEXTURE_PX:
            msg = f"a {w}×{h} px texture is too large ({w * h / 1e6:.0f} Mpx > {_MAX_TEXTURE_PX / 1e6:.0f}); lower resolution"
            raise ValueError(msg)
        return self

    @property
    def shape_px(self) -> tuple[int, int]:
        """Texture (rows, cols)."""
        return round(self.height_m * self.resolution), round(self.width_m * self.resolution)

    @property
    def shape_cells(self) -> tuple[int, int]:
        """Ground-truth grid (rows, cols)."""
        return round(self.height_m / self.cell_m), round(self.width_m / self.cell_m)


class RobotSettings(_Model):
    """A random-bounce mower like the paper's Landroid (§III-A: "the robot randomly moves").

    The pose (x, y) is the centre of the cutting disc. The robot drives straight at ``speed_mps``
    until the disc would leave the lawn (its centre ``margin_m`` from the edge), then turns on the
    spot at ``turn_rate_deg_s`` to a random heading within ``turn_spread_deg`` of the inward normal.
    """

    speed_mps: float = Field(default=0.3, gt=0, le=5)
    blade_width_m: float = Field(default=0.2, gt=0.01, le=2, description="diameter of the cutting disc")
    turn_rate_deg_s: float = Field(default=120.0, ge=0, le=3600, description="0: turns are instantaneous")
    turn_spread_deg: float = Field(default=70.0, ge=0, lt=90, description="max deviation of the new heading from the inward normal")
    margin_m: float | None = Field(default=None, ge=0, description="disc centre's distance kept from the edge; None: blade radius")
    start: tuple[float, float, float] | None = Field(default=None, description="(x, y, heading rad); None: middle of the left edge")
    seed: int = 0

    @property
    def margin(self) -> float:
        return self.blade_width_m / 2 if self.margin_m is None else self.margin_m


class ViewSettings(_Model):
    """The camera's view: a ground rectangle ahead of the blades, rendered to an image.

    The rectangle is ``width_m`` across and ``depth_m`` along the heading, centred ``ahead_m``
    in front of the blade centre. The default 0.32 × 0.18 m has the 455 : 256 aspect of the
    paper's frames, so pixels stay square.
    """

    ahead_m: float = Field(default=0.3, ge=0, le=5, description="blade centre to view centre, along the heading")
    width_m: float = Field(default=0.32, gt=0.01, le=10)
    depth_m: float = Field(default=0.18, gt=0.01, le=10)
    out_w: int = Field(default=455, ge=8, le=4096)
    out_h: int = Field(default=256, ge=8, le=4096)
    outside: Literal["reflect", "paving"] = Field(
        default="reflect", description="what the camera sees beyond the lawn's edge: the lawn mirrored, or grey paving"
    )
    interpolation: Literal["nearest", "linear", "cubic"] = "linear"
    optics: OpticsSettings = Field(
        default_factory=OpticsSettings,
        description="the camera's mount, light and sensor (shared.lawn.optics); preset easy: the rectangle above, nothing else",
    )


class SimSettings(_Model):
    """Everything a simulated run needs: the lawn, the robot and its camera view."""

    lawn: LawnSettings = Field(default_factory=LawnSettings)
    robot: RobotSettings = Field(default_factory=RobotSettings)
    view: ViewSettings = Field(default_factory=ViewSettings)


class OdometrySettings(_Model):
    """Noise per step, as a share of the step's travel and in radians per metre travelled."""

    travel_noise: float = Field(default=0.02, ge=0, le=1, description="1-σ error of each step's travel, share of it (2 %)")
    heading_noise_per_m: float = Field(default=0.01, ge=0, le=1, description="1-σ heading error added per metre travelled, radians")
    seed: int = Field(default=0, description="seed of the noise")


#: How a simulated robot's time passes. ``lock-step``: one ``step_m`` per frame, so a run's result
#: does not depend on the machine (the demo, the season); ``real-time``: the wall-clock time
#: between reads × ``robot.speed_mps``, as a real mower drives while the camera captures;
#: ``standing``: not at all (a parked mower, for the standing benchmark).
DriveMode = Literal["lock-step", "real-time", "standing"]


class SimSourceSettings(_Model):
    """The camera's ``sim`` source: a robot driving this simulated lawn (the demo and the camera share it)."""

    type: Literal["sim"] = "sim"
    sim: SimSettings = Field(default_factory=SimSettings)
    drive: DriveMode = Field(default="lock-step", description="lock-step (one step_m per frame: the demo), real-time or standing")
    step_m: float = Field(default=0.15, gt=0, le=1.0, description="robot travel between frames in lock-step (keep below the view depth)")
    lockstep_timeout_s: float = Field(default=2.0, ge=0, le=30, description="longest wait for the blade's answer to a frame")
    out_dir: Path | None = Field(default=None, description="where map.png and lawn.json go at the end (None: nowhere)")
    pose: Literal["off", "truth", "odometry"] = Field(
        default="truth", description="publish the robot's pose on localisation/pose: the sim's truth, drifting odometry, or none",
    )
    odometry: OdometrySettings = Field(default_factory=OdometrySettings, description="the drift of pose = 'odometry'")
    substep_m: float | None = Field(
        default=None, gt=0.005, le=0.5,
        description="cut each step in stretches this long, each with the blade the actuator answers for a pose published at "
        "its start (the spot planner lifts the blade within a step; the actuator must answer each pose: spots.answer_poses, "
        "which biomow demo sets); None: one blade state per step, the frame's",
    )

    @model_validator(mode="after")
    def _substeps_are_lock_step(self) -> SimSourceSettings:
        if self.substep_m is not None and self.drive != "lock-step":
            msg = (f"substep_m waits for the blade's answer to each stretch, which only the lock-step drive does; "
                   f"unset it or set drive = 'lock-step' (got {self.drive!r})")
            raise ValueError(msg)
        return self

    def spare_hold_frames(self) -> float:
        """Frames until ground seen now has passed under the blades: (the view's far edge + radius) / step."""
        return (view_footprint(self.sim.view)[1] + self.sim.robot.blade_width_m / 2) / self.step_m


# ------------------------------------------------------------------ lawn dynamics (between sessions)

LifeForm = Literal["rosette", "creeping", "upright"]


class KindTraits(_Model):
    """How one plant kind lives in a mown lawn. Sources and assumptions: docs/lawn-simulator.md."""

    life_form: LifeForm = Field(
        description="rosette: leaves flat on the ground, growing point below the blades; creeping: stolons or "
        "runners under the blades; upright: leafy stems that the blades take off"
    )
    flower_after_days: int = Field(ge=1, le=365, description="uncut days an established plant needs before it flowers")
    height_cm: float = Field(gt=0, le=300, description="height of a flowering plant; shorter than meadow grass: shaded")
    shade_tolerant: bool = Field(default=False, description="survives under tall grass (woodland-edge plants)")
    seedlings_per_day: float = Field(
        ge=0, le=1, description="seedlings established per ripe flowering cell per day, all on open ground (gaps, short turf)"
    )
    dispersal_m: float = Field(gt=0, le=10, description="spread (Gaussian sigma) of where its seeds land")


# Per-kind traits of the built-in kinds. Life forms and flowering as in lawn-weed floras (docs: sources);
# seedling numbers are assumptions of the order field studies of lawn gaps report.
DEFAULT_TRAITS: dict[str, KindTraits] = {
    "daisy": KindTraits(life_form="rosette", flower_after_days=5, height_cm=8, seedlings_per_day=0.02, dispersal_m=0.15),
    "dandelion": KindTraits(life_form="rosette", flower_after_days=14, height_cm=30, seedlings_per_day=0.04, dispersal_m=0.6),
    "buttercup": KindTraits(life_form="upright", flower_after_days=28, height_cm=60, seedlings_per_day=0.02, dispersal_m=0.2),
    "selfheal": KindTraits(life_form="rosette", flower_after_days=21, height_cm=15, seedlings_per_day=0.02, dispersal_m=0.15),
    "clover": KindTraits(life_form="creeping", flower_after_days=14, height_cm=15, seedlings_per_day=0.015, dispersal_m=0.15),
    "plantain": KindTraits(life_form="rosette", flower_after_days=21, height_cm=30, seedlings_per_day=0.02, dispersal_m=0.15),
    "yarrow": KindTraits(life_form="upright", flower_after_days=42, height_cm=50, seedlings_per_day=0.015, dispersal_m=0.2),
    "thistle": KindTraits(life_form="upright", flower_after_days=49, height_cm=100, seedlings_per_day=0.02, dispersal_m=0.8),
    "ground_ivy": KindTraits(
        life_form="creeping", flower_after_days=14, height_cm=15, shade_tolerant=True, seedlings_per_day=0.01, dispersal_m=0.1
    ),
    "dock": KindTraits(life_form="rosette", flower_after_days=42, height_cm=80, seedlings_per_day=0.02, dispersal_m=0.2),
}

_DEFAULT_KIND = KindTraits(life_form="rosette", flower_after_days=21, height_cm=20, seedlings_per_day=0.02, dispersal_m=0.2)


class DynamicsSettings(_Model):
    """How the lawn changes between mowing sessions: growth, cut survival, flowering, seed, meadow, gaps.

    Rates are per day of the growing season (no weather, no seasons within it). Every value's source,
    or the reason for it where it is an assumption, is in docs/lawn-simulator.md ("Lawn dynamics").
    """

    cut_height_cm: float = Field(default=4.0, gt=0, le=20, description="grass height right after a cut (robot mowers: 2–6 cm)")
    growth_cm_per_day: float = Field(default=0.5, ge=0, le=5, description="grass growth in the growing season (~3.5 cm a week)")
    max_height_cm: float = Field(default=60.0, gt=0, le=200, description="height uncut grass levels off at (flowering culms)")
    initial_days_uncut: int = Field(default=7, ge=0, le=365, description="days since a fresh lawn's last cut (its look)")
    meadow_after_days: int = Field(default=42, ge=1, le=365, description="uncut days after which grass is tall meadow")
    seedbed_max_height_cm: float = Field(default=8.0, ge=0, le=200, description="seeds establish in gaps and grass this short")
    cut_survival: dict[LifeForm, float] = Field(
        default_factory=lambda: {"rosette": 0.97, "creeping": 0.98, "upright": 0.3},
        description="chance a plant survives one session's cut, by life form",
    )
    leaf_after_cut: dict[LifeForm, float] = Field(
        default_factory=lambda: {"rosette": 0.5, "creeping": 0.6, "upright": 0.1},
        description="share of its leaf cover a plant keeps through a cut, by life form",
    )
    leaf_regrowth_per_day: float = Field(default=1 / 14, ge=0, le=1, description="leaf cover regrown per day (full in ~2 weeks)")
    seedling_leaf: float = Field(default=0.1, gt=0, le=1, description="leaf cover of a new seedling")
    seedling_flower_days: int = Field(default=56, ge=0, le=365, description="age before a plant from seed can flower")
    seed_ripen_days: int = Field(default=10, ge=0, le=120, description="days a flower head needs to ripen seed")
    shade_mortality_per_day: float = Field(default=0.03, ge=0, le=1, description="daily death chance of a plant shaded by meadow")
    shade_neighbourhood: float = Field(default=0.5, ge=0, le=1, description="share of meadow around a plant that shades it")
    bare_greening_per_day: float = Field(
        default=0.1, ge=0, le=1, description="daily chance a gap fully surrounded by grass grows over (scaled by grass around)"
    )
    traits: dict[str, KindTraits] = Field(default_factory=lambda: dict(DEFAULT_TRAITS), description="per plant kind, by name")
    default_traits: KindTraits = Field(default=_DEFAULT_KIND, description="for kinds not in traits (e.g. from photos)")

    @field_validator("cut_survival", "leaf_after_cut")
    @classmethod
    def _every_life_form(cls, v: dict[str, float]) -> dict[str, float]:
        missing = sorted({"rosette", "creeping", "upright"} - set(v))
        if missing or any(not 0 <= p <= 1 for p in v.values()):
            msg = f"give a value in [0, 1] for every life form (rosette, creeping, upright), got {v}"
            raise ValueError(msg)
        return v

    def traits_of(self, name: str) -> KindTraits:
        """The traits of kind ``name``, or ``default_traits`` for a kind without its own."""
        return self.traits.get(name, self.default_traits)
