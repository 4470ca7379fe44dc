"""Every settings file shipped in configs/ validates."""

from pathlib import Path

import pytest

from services.camera.settings import CameraSettings
from shared.config import load_settings

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("camera*.toml")), ids=lambda p: p.name)
def test_camera_configs_validate(path):
    load_settings(CameraSettings, path)


def test_actuator_config_validates():
    from services.actuator.settings import ActuatorSettings

    s = load_settings(ActuatorSettings, CONFIGS / "actuator.toml")
    assert s.spots is not None and s.spots.ground is not None  # spots and the ground rule ship on (docs/safety.md)
    assert not s.spots.answer_poses  # a blade state per change and at state_hz, not one per pose (only the demo asks)


def test_density_config_validates():
    from services.density.settings import DensityServiceSettings

    s = load_settings(DensityServiceSettings, CONFIGS / "density.toml")
    assert s.density.tau.rule == "spare-share" and s.density.index.type == "flat"
    defaults = DensityServiceSettings()  # the shipped file says what the defaults are
    assert (s.density, s.recalibrate, s.places) == (defaults.density, defaults.recalibrate, defaults.places)
    # the defaults decide per frame, with the place overgrowth; the file turns the rarity map on, and the place rule off under it
    assert defaults.patches is None and defaults.overgrowth.max_unmown_days == 28
    assert s.patches is not None and s.overgrowth == defaults.overgrowth.model_copy(update={"max_unmown_days": None})


def test_embedder_config_validates():
    from services.embedder.settings import EmbedderSettings

    s = load_settings(EmbedderSettings, CONFIGS / "embedder.toml")
    assert s.backbone.type == "efficientnet-lite0" and s.backbone.max_batch == 4


def test_bridge_config_validates_and_says_what_the_defaults_are():
    from services.bridge.settings import BridgeSettings

    s = load_settings(BridgeSettings, CONFIGS / "bridge.toml")
    defaults = BridgeSettings()
    assert (s.openmower, s.homeassistant) == (defaults.openmower, defaults.homeassistant)


def test_the_shipped_configs_spare_spots_and_per_frame_stays_selectable():
    """Spots by default (issue 33): the embedder's patches, the density's map with the camera's own model, the actuator's spot guard."""
    from services.actuator.settings import ActuatorSettings
    from services.density.settings import DensityServiceSettings
    from services.embedder.settings import EmbedderSettings

    embedder = load_settings(EmbedderSettings, CONFIGS / "embedder.toml")
    density = load_settings(DensityServiceSettings, CONFIGS / "density.toml")
    assert embedder.view == "whole" and embedder.patches
    assert density.patches is not None and density.camera is None  # the camera describes itself on camera/model
    assert load_settings(ActuatorSettings, CONFIGS / "actuator.toml").spots is not None
    per_frame = load_settings(DensityServiceSettings, CONFIGS / "density.toml", env_prefix="BIOMOW_DENSITY",
                              environ={"BIOMOW_DENSITY__PATCHES": "false"})
    assert per_frame.patches is None
