"""The simulated camera's optics and sensor: where it is mounted, what light falls on the lawn, what the sensor adds.

Two presets (``preset``): ``easy`` is the view the simulator always had — a top-down rectangle of
the texture, no light changes, no blur, no noise (fast tests, and the default until the lead has
measured ``real``); ``real`` turns every effect on (issue 31 item 3: a simulator as hard as a
real lawn). A preset sets the switches; a switch given beside it wins. The numbers below are the
physical ones each effect uses, whichever preset turns it on; where each comes from is said
beside it (docs/lawn-simulator.md, "Camera").

The mount (``perspective``): a pinhole camera ``mount_height_m`` above the ground,
``mount_ahead_m`` in front of the blade centre, looking ahead and ``tilt_deg`` below the horizon,
with a horizontal field of view ``hfov_deg`` and square pixels. The paper's camera sits ~20 cm
high on a Landroid M500 (58 × 44 × 20 cm body, §III-A); on its top cover, at its front third, a
bracket puts it at 0.22 m, 0.20 m ahead of the disc centre. A cheap USB or Pi camera module in its
16:9 mode sees ~60° across (so 36° down a 455 × 256 frame). Tilted 50° down, the bottom row meets
the ground 0.29 m ahead of the disc, just past the bumper (the body hides nothing), and the top
row 0.55 m ahead: 0.26 m wide at the near edge, 0.46 m at the far edge, the horizon 32° above the
top row.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["OPTICS_PRESETS", "OpticsPreset", "OpticsSettings", "pixel_to_ground", "view_footprint"]

OpticsPreset = Literal["easy", "real"]

#: the switches each preset sets (a switch given explicitly wins)
OPTICS_PRESETS: dict[str, dict[str, Any]] = {
    "easy": {"projection": "top-down", "sun": False, "cloud": False, "shadow": False, "drift": False, "noise": False,
             "motion_blur": False},
    "real": {"projection": "perspective", "sun": True, "cloud": True, "shadow": True, "drift": True, "noise": True,
             "motion_blur": True},
}

#: the camera's top row must stay this far below the horizon (a view of the sky has no ground to place)
_MIN_BELOW_HORIZON_DEG = 5.0


class OpticsSettings(BaseModel):
    """The simulated camera (``ViewSettings.optics``): its mount, the light, its sensor; seeded per run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: OpticsPreset = Field(default="easy", description="easy: today's top-down view, nothing else; real: every effect on")
    seed: int = Field(default=0, description="seed of the sun, the clouds, the drifts and the noise (the demo passes its --seed)")
    # -- geometry
    projection: Literal["top-down", "perspective"] = Field(
        default="top-down", description="top-down: ViewSettings' ground rectangle; perspective: the ground from the mount below")
    mount_height_m: float = Field(default=0.22, gt=0.02, le=3, description="lens above the ground (paper: ~0.2 m)")
    mount_ahead_m: float = Field(default=0.20, ge=-1, le=2, description="lens ahead of the blade centre, along the heading")
    tilt_deg: float = Field(default=50.0, gt=0, le=90, description="optical axis below the horizon")
    hfov_deg: float = Field(default=60.0, gt=5, lt=150, description="field of view across the frame (cheap camera modules: 55-65°)")
    supersample: int = Field(default=1, ge=1, le=4, description="render at this many times the frame size and average down "
                             "(the default mount magnifies the 400 px/m texture even in its far row: 1 suffices)")
    # -- light
    sun: bool = Field(default=False, description="sunlight from a seeded direction: brightness by elevation, a down-sun hot spot")
    sun_elevation_deg: tuple[float, float] = Field(default=(20.0, 60.0), description="range the run's sun elevation is drawn from")
    sky_share: float = Field(default=0.25, gt=0, le=1, description="diffuse sky light against direct normal sunlight "
                             "(clear-sky diffuse fraction ~15-25 % of global irradiance at 30-60° elevation)")
    hot_spot: float = Field(default=0.12, ge=0, le=1, description="± brightness of the canopy looking down-sun against up-sun "
                            "(grass bidirectional reflectance: ~±10-20 % at these view angles)")
    cloud: bool = Field(default=False, description="passing clouds dim the direct sun over tens of seconds")
    cloud_cover: float = Field(default=0.35, ge=0, le=1, description="share of the time the sun is behind a cloud")
    cloud_period_s: float = Field(default=90.0, gt=1, le=3600, description="typical time between clouds (cumulus ~0.5 km at 5 m/s)")
    cloud_depth: float = Field(default=0.85, ge=0, le=1, description="share of direct sunlight a cloud takes away")
    shadow: bool = Field(default=False, description="the mower's own shadow (needs sun)")
    body_m: tuple[float, float, float] = Field(default=(0.58, 0.44, 0.20), description="the body's length, width and "
                                               "height, centred on the blade (Landroid M500: 58 × 44 × 20 cm)")
    penumbra_m: float = Field(default=0.03, gt=0, le=0.5, description="width of the shadow's soft edge on the grass "
                              "(the rounded body and 3-5 cm of grass blades break the edge up)")
    sky_colour: tuple[float, float, float] = Field(default=(1.25, 1.0, 0.8), description="B, G, R of skylight against "
                                                   "sunlight: shade is bluer")
    # -- exposure and colour
    auto_exposure_s: float = Field(default=0.5, ge=0, le=10, description="time constant the auto-exposure follows the "
                                   "frame's mean brightness with (0: at once)")
    drift: bool = Field(default=False, description="exposure and white balance wander per frame (seeded random walk)")
    exposure_drift: float = Field(default=0.06, ge=0, le=1, description="stationary 1-σ of the log exposure error (AE hunting)")
    white_balance_drift: float = Field(default=0.03, ge=0, le=1, description="stationary 1-σ of each channel's log gain (AWB)")
    drift_time_s: float = Field(default=8.0, gt=0, le=600, description="correlation time of both drifts")
    # -- sensor
    noise: bool = Field(default=False, description="shot and read noise of the sensor")
    full_well_e: float = Field(default=4500.0, gt=10, le=1e6, description="electrons a native pixel holds (1.1-1.4 µm pixels)")
    read_noise_e: float = Field(default=2.5, ge=0, le=100, description="read noise per native pixel, electrons")
    binning: float = Field(default=4.22, ge=1, le=20, description="native pixels averaged per frame pixel along each axis "
                           "(the paper's 1920 × 1080 frames resized to 455 × 256)")
    motion_blur: bool = Field(default=False, description="blur along the travel: speed × exposure time")
    exposure_s: float = Field(default=1 / 3000, gt=0, le=1, description="exposure time under the reference light "
                              "(sunny-16 at f/2, ISO 100, grass ~1 stop below grey)")
    max_exposure_s: float = Field(default=1 / 60, gt=0, le=1, description="longest exposure before the sensor's gain rises")

    @model_validator(mode="after")
    def _sees_the_ground(self) -> OpticsSettings:
        # the preset sets each switch not given; those stay unset, so a layer naming another preset over
        # these settings (--set ...optics.preset=real) gets that preset's switches, not these
        for name, value in OPTICS_PRESETS[self.preset].items():
            if name not in self.model_fields_set:
                object.__setattr__(self, name, value)
        lo, hi = self.sun_elevation_deg
        if not 0 < lo <= hi < 90:
            raise ValueError(f"sun_elevation_deg must be (min, max) with 0 < min <= max < 90, got {self.sun_elevation_deg}")
        for effect in ("shadow", "cloud"):
            if getattr(self, effect) and not self.sun:
                raise ValueError(f"{effect} needs sun = true: without direct sunlight there is nothing for it to take away")
        return self

    def vfov_deg(self, width: int, height: int) -> float:
        """Field of view down a ``width`` × ``height`` frame (square pixels)."""
        return math.degrees(2 * math.atan(math.tan(math.radians(self.hfov_deg) / 2) * height / width))

    def check_frame(self, width: int, height: int) -> None:
        """Raise ValueError when the top row of a ``width`` × ``height`` frame would not reach the ground."""
        top = self.tilt_deg - self.vfov_deg(width, height) / 2
        if self.projection == "perspective" and top < _MIN_BELOW_HORIZON_DEG:
            msg = (f"the camera's top row looks {top:.1f}° below the horizon (tilt {self.tilt_deg}°, {self.vfov_deg(width, height):.1f}° "
                   f"down a {width}x{height} frame); it must see the ground: tilt it at least {_MIN_BELOW_HORIZON_DEG}° further down "
                   "or narrow hfov_deg")
            raise ValueError(msg)


def pixel_to_ground(optics: OpticsSettings, width: int, height: int) -> np.ndarray:
    """3×3 homography from pixel coordinates (x across, y down, 0…width × 0…height: a pixel's centre at +0.5) to the ground.

    The ground point is (forward, right) metres from the blade centre on the plane z = 0. A pinhole
    at C = (mount_ahead_m, 0, mount_height_m) looks along d = (cos t, 0, −sin t); a pixel's ray is
    f·d + (x − w/2)·(0, 1, 0) + (y − h/2)·(−sin t, 0, −cos t), f = (w/2) / tan(hfov/2), and meets the
    ground after s = height / (f sin t + (y − h/2) cos t).
    """
    optics.check_frame(width, height)
    t = math.radians(optics.tilt_deg)
    f = (width / 2) / math.tan(math.radians(optics.hfov_deg) / 2)
    cx, cy, hc, c = width / 2, height / 2, optics.mount_height_m, optics.mount_ahead_m
    st, ct = math.sin(t), math.cos(t)
    # homogeneous w = f sin t + (y − cy) cos t; forward = c + h (f cos t − (y − cy) sin t) / w; right = h (x − cx) / w
    w_row = np.array([0.0, ct, f * st - cy * ct])
    fwd_row = c * w_row + hc * np.array([0.0, -st, f * ct + cy * st])
    right_row = hc * np.array([1.0, 0.0, -cx])
    return np.stack([fwd_row, right_row, w_row])


def view_footprint(view: Any) -> tuple[float, float]:
    """(near, far) metres ahead of the blade centre of the ground a ``ViewSettings`` shows (along the image's middle column).

    Here, not beside the renderer, so that the settings (a spare hold) can ask without importing it.
    """
    if view.optics.projection == "top-down":
        return view.ahead_m - view.depth_m / 2, view.ahead_m + view.depth_m / 2
    w, h = view.out_w, view.out_h
    p = np.array([[w / 2, h, 1.0], [w / 2, 0.0, 1.0]]) @ pixel_to_ground(view.optics, w, h).T
    return float(p[0, 0] / p[0, 2]), float(p[1, 0] / p[1, 2])
