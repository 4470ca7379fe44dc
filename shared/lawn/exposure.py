"""What a real camera adds to the rendered ground: light that changes, auto-exposure, colour drift, motion blur, noise.

:class:`SimCamera` is one run's camera (seeded by ``optics.seed`` and the caller's ``stream``):
the sun's direction is drawn once, clouds pass as a smooth seeded signal of time, exposure and
white-balance errors are Ornstein-Uhlenbeck walks advanced frame by frame, the noise is drawn per
frame. So the same seed, poses and times give the same frames, bit for bit. With the ``easy``
preset it returns :func:`~shared.lawn.camera_view.render_view`'s frame untouched.

The light model, per pixel, in linear RGB (sRGB ≈ gamma 2.2): irradiance E = sky · sky_colour +
direct · (1 − shadow) · (1 + hot_spot · cos(ray azimuth − anti-sun azimuth)), direct =
sin(elevation) · (1 − cloud · cloud_depth), against a reference of the same sky with the sun at
45° (the texture's own look). The auto-exposure meters the frame's mean and follows it with a
lag, so a frame darkened by the mower's shadow brightens its sunlit part; it gets its gain by a
longer exposure (hence more motion blur) up to ``max_exposure_s``, then by sensor gain (more
noise). Noise: Poisson shot noise and Gaussian read noise per native pixel, averaged over the
``binning``² native pixels one frame pixel stands for.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import cv2
import numpy as np

from shared.lawn.camera_view import ground_of_pixels, render_view
from shared.lawn.lawn import Lawn
from shared.lawn.optics import OpticsSettings
from shared.lawn.robot import Pose
from shared.lawn.settings import ViewSettings

__all__ = ["SimCamera", "Shot"]

_GAMMA = 2.2
_TO_LINEAR = ((np.arange(256, dtype=np.float64) / 255.0) ** _GAMMA).astype(np.float32)
#: linear → sRGB, fine enough that no two neighbouring linear levels skip an 8-bit code (4096 levels: ≤ 1 code apart)
_TO_SRGB = np.clip(np.power(np.arange(4096) / 4095.0, 1 / _GAMMA) * 255.0 + 0.5, 0, 255).astype(np.uint8)
_REFERENCE_ELEVATION = math.radians(45.0)
_LIGHT_STEP = 4
_CLOUD_EDGE = 0.35  # width of a cloud's edge in units of the cloud signal's σ (a few seconds of dimming)


class _Walk:
    """A stationary Ornstein-Uhlenbeck process (σ, correlation time τ) advanced to each new time, exactly."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau_s: float, dims: int) -> None:
        self._rng, self._sigma, self._tau = rng, sigma, tau_s
        self.x = rng.normal(0.0, sigma, dims)
        self._t: float | None = None

    def at(self, t_s: float) -> np.ndarray:
        if self._t is not None and t_s > self._t:
            a = math.exp(-(t_s - self._t) / self._tau)
            self.x = a * self.x + self._sigma * math.sqrt(1 - a * a) * self._rng.normal(0.0, 1.0, self.x.shape)
        self._t = t_s if self._t is None else max(self._t, t_s)
        return self.x


class Shot:
    """What the camera did for its last frame (for tests and benches): light level, gains, exposure, blur."""

    __slots__ = ("cloud", "level", "gain", "exposure_s", "sensor_gain", "blur_px", "shadow_share")

    def __init__(self) -> None:
        self.cloud = self.level = self.gain = self.exposure_s = self.sensor_gain = self.blur_px = self.shadow_share = 0.0


class SimCamera:
    """One run's simulated camera over ``view``.

    Args:
        view: the view; ``view.optics`` says what the camera adds.
        stream: more seed (e.g. the season's week), so runs that share ``optics.seed`` can differ.
    """

    def __init__(self, view: ViewSettings, stream: tuple[int, ...] = ()) -> None:
        self.view = view
        o: OpticsSettings = view.optics
        self.optics = o
        seed = [o.seed & 0xFFFFFFFF, *stream]
        rng = np.random.default_rng([*seed, 1])
        lo, hi = o.sun_elevation_deg
        self.sun_elevation = math.radians(rng.uniform(lo, hi))
        self.sun_azimuth = rng.uniform(-math.pi, math.pi)  # lawn frame, from +x towards +y
        periods = o.cloud_period_s * rng.uniform(0.6, 1.6, 4)
        self._cloud_waves = (2 * math.pi / periods, rng.uniform(0, 2 * math.pi, 4))
        # the signal is about normal: clouded while it is above its (1 − cover) quantile
        self._cloud_threshold = NormalDist().inv_cdf(1.0 - o.cloud_cover) if 0 < o.cloud_cover < 1 else (
            -math.inf if o.cloud_cover >= 1 else math.inf)
        self._exposure = _Walk(np.random.default_rng([*seed, 2]), o.exposure_drift, o.drift_time_s, 1)
        self._balance = _Walk(np.random.default_rng([*seed, 3]), o.white_balance_drift, o.drift_time_s, 3)
        self._noise_seed = [*seed, 4]
        self._log_gain: float | None = None
        self._t: float | None = None
        self._target: float | None = None
        self.frames = 0
        self.last = Shot()
        self._lit = o.sun or o.drift or o.noise or o.motion_blur
        if self._lit:
            w, h = view.out_w, view.out_h
            # the light varies smoothly over the frame: it is computed on a grid _LIGHT_STEP times coarser, then resized
            ground = ground_of_pixels(view, max(2, w // _LIGHT_STEP), max(2, h // _LIGHT_STEP))
            self._ground = ground.astype(np.float32)
            # azimuth (robot frame) of each pixel's ray from the lens; top-down: from the view's centre
            origin = o.mount_ahead_m if o.projection == "perspective" else view.ahead_m
            self._ray_azimuth = np.arctan2(ground[..., 1], ground[..., 0] - origin).astype(np.float32)
            column = ground_of_pixels(view, 1, h)[:, 0, 0]  # forward metres of each image row, along the middle column
            self._rows_per_m = float(1.0 / max(1e-9, np.abs(np.diff(column)).min()))

    # -- light --------------------------------------------------------------------------------
    def cloud(self, t_s: float) -> float:
        """Share of the sun a cloud hides at ``t_s`` (0 clear … 1 fully behind a cloud), smooth in time."""
        if not self.optics.cloud:
            return 0.0
        omega, phase = self._cloud_waves
        signal = float(np.sum(np.sin(omega * t_s + phase))) / math.sqrt(2.0)  # unit variance
        return float(np.clip((signal - self._cloud_threshold) / _CLOUD_EDGE + 0.5, 0.0, 1.0))

    def _shadow(self, heading: float) -> np.ndarray:
        """(h, w) share of each pixel's ground in the body's shadow (a soft edge ``penumbra_m`` wide)."""
        o = self.optics
        length, width, height = o.body_m
        rel = self.sun_azimuth - heading
        reach = height / math.tan(self.sun_elevation)
        shift = -reach * np.array([math.cos(rel), math.sin(rel)])  # away from the sun, robot frame (forward, right)
        box = np.array([[length / 2, -width / 2], [length / 2, width / 2], [-length / 2, width / 2], [-length / 2, -width / 2]])
        hull = cv2.convexHull(np.vstack([box, box + shift]).astype(np.float32)).reshape(-1, 2).astype(np.float64)
        if float(np.max(hull[:, 0])) < float(self._ground[..., 0].min()) - o.penumbra_m:
            return np.zeros(self._ground.shape[:2], np.float32)
        area2 = float(np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - hull[:, 1] * np.roll(hull[:, 0], -1)))
        edges = np.roll(hull, -1, axis=0) - hull
        normals = np.stack([-edges[:, 1], edges[:, 0]], -1) * (1.0 if area2 > 0 else -1.0)  # pointing inside
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        inside = np.einsum("hwkc,kc->hwk", self._ground[:, :, None, :] - hull.astype(np.float32), normals.astype(np.float32)).min(-1)
        return np.clip(0.5 + inside / o.penumbra_m, 0.0, 1.0).astype(np.float32)

    def _irradiance(self, heading: float, cloud: float) -> tuple[np.ndarray, float]:
        """(h, w, 3) irradiance against the reference light, BGR; and the shadowed share of the frame."""
        o = self.optics
        sky = o.sky_share * np.asarray(o.sky_colour, np.float32)
        reference = o.sky_share * float(np.mean(o.sky_colour)) + math.sin(_REFERENCE_ELEVATION)
        direct = math.sin(self.sun_elevation) * (1.0 - cloud * o.cloud_depth)
        anti_sun = self.sun_azimuth - heading + math.pi
        lit = direct * (1.0 + o.hot_spot * np.cos(self._ray_azimuth - anti_sun))
        shade = self._shadow(heading) if o.shadow else None
        if shade is not None:
            lit = lit * (1.0 - shade)
        e = ((sky[None, None, :] + lit[..., None]) / reference).astype(np.float32)
        e = cv2.resize(e, (self.view.out_w, self.view.out_h), interpolation=cv2.INTER_LINEAR)
        return e, 0.0 if shade is None else float(shade.mean())

    # -- the frame ----------------------------------------------------------------------------
    def _render(self, lawn: Lawn, pose: Pose, blur_m: float) -> tuple[np.ndarray | None, float]:
        """The geometry's frame averaged over the exposure's ``blur_m`` of travel along the heading (None: under half a
        pixel, no blur to draw), and the blur's length in image rows at the near edge."""
        blur_px = blur_m * self._rows_per_m
        if blur_px < 0.5:
            return None, blur_px
        n = int(math.ceil(blur_px)) + 1
        acc = np.zeros((self.view.out_h, self.view.out_w, 3), np.float32)
        for d in np.linspace(-blur_m / 2, blur_m / 2, n):
            p = Pose(pose.x + d * math.cos(pose.heading), pose.y + d * math.sin(pose.heading), pose.heading)
            acc += render_view(lawn, p, self.view)
        return np.clip(acc / n + 0.5, 0, 255).astype(np.uint8), blur_px

    def shoot(self, lawn: Lawn, pose: Pose, t_s: float, speed_mps: float = 0.0) -> np.ndarray:
        """The frame at ``pose`` and time ``t_s`` (seconds of the run), the robot driving forward at ``speed_mps``.

        Returns:
            out_h × out_w × 3 uint8 BGR; ``self.last`` says what the camera did.
        """
        o, shot = self.optics, Shot()
        self.last, self.frames = shot, self.frames + 1
        if not self._lit:
            return render_view(lawn, pose, self.view)
        if self._target is None:  # the AE is set so the lawn's typical view under the reference light needs no gain
            self._target = float(_TO_LINEAR[lawn.texture[::7, ::7]].mean())
        shot.cloud = self.cloud(t_s) if o.sun else 0.0
        e = None
        if o.sun:
            e, shot.shadow_share = self._irradiance(pose.heading, shot.cloud)
        # the auto-exposure meters the scene continuously (at the sensor's own rate, between the frames taken too) and
        # follows it with a lag: this frame's scene stands for the time since the last one (first frame: at once)
        image = render_view(lawn, pose, self.view)
        linear = _TO_LINEAR[image] if e is None else _TO_LINEAR[image] * e
        want = math.log(self._target / max(1e-6, float(linear.mean())))
        if self._log_gain is None or self._t is None or o.auto_exposure_s == 0:
            self._log_gain = want
        else:
            a = 1.0 - math.exp(-max(0.0, t_s - self._t) / o.auto_exposure_s)
            self._log_gain += a * (want - self._log_gain)
        self._t = t_s
        gain = math.exp(self._log_gain)
        exposure = min(o.exposure_s * gain, o.max_exposure_s)  # the gain comes from a longer exposure first, then the sensor
        shot.level, shot.exposure_s = float(np.exp(-want)), exposure
        shot.sensor_gain = max(1.0, o.exposure_s * gain / o.max_exposure_s)
        if o.motion_blur and speed_mps > 0:
            blurred, shot.blur_px = self._render(lawn, pose, speed_mps * exposure)
            if blurred is not None:
                linear = _TO_LINEAR[blurred] if e is None else _TO_LINEAR[blurred] * e
        total = gain
        colour = np.ones(3, np.float32)
        if o.drift:
            total *= math.exp(float(self._exposure.at(t_s)[0]))
            b = self._balance.at(t_s)
            colour = np.exp(b - b.mean()).astype(np.float32)
        shot.gain = total
        linear = linear * (colour * total)
        if o.noise:
            rng = np.random.default_rng([*self._noise_seed, self.frames])
            electrons = np.clip(linear, 0.0, 1.0) * (o.full_well_e / shot.sensor_gain)
            sigma = np.sqrt(electrons + o.read_noise_e**2) * (shot.sensor_gain / o.full_well_e) / o.binning
            linear = linear + sigma * rng.standard_normal(linear.shape, np.float32)
        levels = np.clip(linear * (len(_TO_SRGB) - 1) + 0.5, 0, len(_TO_SRGB) - 1).astype(np.int32)
        return _TO_SRGB[levels]

