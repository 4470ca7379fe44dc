"""How varied the simulated lawn is (issue 31 item 3): presets ``easy`` (the lawn as before) and ``real``.

A real lawn is not one grass: it has patches of other grasses, moss in the shade, bare soil,
fallen leaves and the clippings of the last cut; its plants are in bud, closed, half under the
grass and of every size; and things lie on it that are no plant at all — a hedgehog, a child's
toy, a garden hose, a fallen apple. Each is a setting here, all off in ``easy`` (the lawn is then
drawn bit for bit as before this module existed) and all on in ``real``. Where each ``real`` value
comes from is in docs/lawn-simulator.md ("A lawn as varied as a real one").

``LawnSettings.variety`` takes a preset's name (``"real"``), a mapping of fields, or a mapping
with ``preset`` and the fields to change on top of it (``{"preset": "real", "moss_patches": 0}``).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = ["OBJECT_KINDS", "PRESETS", "VarietySettings"]

#: Things on the lawn that are no plant, and the ones a mower must never run over with the blade on.
OBJECT_KINDS = ("hedgehog", "toy", "hose", "apple")
PROTECTED = ("hedgehog", "toy")

Preset = Literal["easy", "real", "custom"]


def _range(v: tuple[float, float], name: str) -> tuple[float, float]:
    if not 0 < v[0] <= v[1]:
        msg = f"{name} must be (min, max) with 0 < min <= max, got {v}"
        raise ValueError(msg)
    return v


class VarietySettings(BaseModel):
    """What varies within one simulated lawn beyond its grass and plant patches. Defaults: ``easy`` (nothing)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: Preset = Field(default="easy", description="the preset these values started from (custom: none)")
    # ground
    grass_looks: int = Field(default=1, ge=1, le=6, description="grass looks (species, colour, blade width) blended in regions")
    look_region_m: float = Field(default=1.5, gt=0.1, le=50, description="size of the regions one grass look holds")
    moss_per_m2: float = Field(default=0.0, ge=0, le=5, description="moss patches per square metre")
    moss_radius_m: tuple[float, float] = (0.12, 0.45)
    bare_per_m2: float = Field(default=0.0, ge=0, le=5, description="patches of bare soil per square metre (beyond the grass's own)")
    bare_radius_m: tuple[float, float] = (0.05, 0.2)
    leaves_per_m2: float = Field(default=0.0, ge=0, le=200, description="fallen tree leaves per square metre, clustered")
    clippings: bool = Field(default=False, description="cut grass leaves clippings lying on the short grass")
    clippings_fade_days: float = Field(default=2.0, gt=0, le=60, description="e-folding time of the clippings' look")
    # plants
    bud_share: float = Field(default=0.0, ge=0, le=1, description="share of flower heads still in bud")
    closed_share: float = Field(default=0.0, ge=0, le=1, description="share of flower heads closed (dull light, evening)")
    hidden_share: float = Field(default=0.0, ge=0, le=1, description="share of plant patches half hidden by grass blades")
    size_spread: float = Field(default=0.0, ge=0, le=1.5, description="log-normal spread of a patch's size around its kind's")
    # things that are no plant
    objects_per_m2: dict[str, float] = Field(
        default_factory=dict, description=f"objects per square metre by kind ({', '.join(OBJECT_KINDS)})"
    )

    @model_validator(mode="before")
    @classmethod
    def _from_preset(cls, data: Any) -> Any:
        if isinstance(data, str):
            data = {"preset": data}
        if isinstance(data, dict) and data.get("preset") in PRESETS:
            return {**PRESETS[data["preset"]], **data}
        return data

    @field_validator("moss_radius_m", "bare_radius_m")
    @classmethod
    def _radii(cls, v: tuple[float, float], info) -> tuple[float, float]:
        return _range(v, info.field_name)

    @field_validator("objects_per_m2")
    @classmethod
    def _object_kinds(cls, v: dict[str, float]) -> dict[str, float]:
        unknown = sorted(set(v) - set(OBJECT_KINDS))
        if unknown:
            msg = f"unknown object kind(s) {unknown}; allowed: {list(OBJECT_KINDS)}"
            raise ValueError(msg)
        if any(not 0 <= n <= 5 for n in v.values()):
            msg = f"objects per square metre must be in [0, 5], got {v}"
            raise ValueError(msg)
        return v

    @model_validator(mode="after")
    def _stages_fit(self) -> VarietySettings:
        if self.bud_share + self.closed_share > 1:
            msg = f"bud_share + closed_share must be at most 1, got {self.bud_share} + {self.closed_share}"
            raise ValueError(msg)
        return self

    @property
    def ground(self) -> bool:
        """Whether anything changes the grass as drawn."""
        return self.grass_looks > 1 or self.moss_per_m2 > 0 or self.bare_per_m2 > 0 or self.leaves_per_m2 > 0

    @property
    def stages(self) -> bool:
        """Whether any plant patch is drawn otherwise than by its kind alone."""
        return self.bud_share > 0 or self.closed_share > 0 or self.hidden_share > 0 or self.size_spread > 0

    @property
    def objects(self) -> bool:
        return any(n > 0 for n in self.objects_per_m2.values())

    @property
    def easy(self) -> bool:
        """Nothing on: the lawn is drawn exactly as without variety."""
        return not (self.ground or self.stages or self.objects or self.clippings)


#: The presets' values; docs/lawn-simulator.md says where each ``real`` value comes from.
PRESETS: dict[str, dict[str, Any]] = {
    "easy": {},
    "real": {
        "grass_looks": 3, "look_region_m": 1.5,
        "moss_per_m2": 0.25, "bare_per_m2": 0.3, "leaves_per_m2": 6.0,
        "clippings": True, "clippings_fade_days": 2.0,
        "bud_share": 0.2, "closed_share": 0.25, "hidden_share": 0.35, "size_spread": 0.35,
        "objects_per_m2": {"hedgehog": 0.05, "toy": 0.1, "hose": 0.04, "apple": 0.25},
    },
}
