"""Appearance conditions: sky, light, weather, season and camera response of a traversal.

A condition changes how the (fixed) city looks, never what is where, except for
seasonal foliage (``bare_trees``) and ``long_term`` change; semantic labels are
therefore comparable across conditions while raw appearance is not, which is the
gap the thesis's semantic descriptors exploit. Colours are display-space RGB in
[0, 1]; ``ambient`` and ``sun`` multiply surface albedo.
"""

from __future__ import annotations

from dataclasses import dataclass

RGB = tuple[float, float, float]


@dataclass(frozen=True)
class Condition:
    """Everything about a drive's appearance (see module docstring)."""

    name: str
    sky_zenith: RGB
    sky_horizon: RGB
    clouds: float = 0.0  # cloud cover 0..1
    cloud_rgb: RGB = (1.0, 1.0, 1.0)
    ambient: RGB = (1.0, 1.0, 1.0)
    sun: RGB = (0.0, 0.0, 0.0)  # direct sunlight (0: no sun, no shadows)
    sun_azimuth_deg: float = 200.0  # compass bearing towards the sun
    sun_elevation_deg: float = 40.0
    fog_m: float = 600.0  # distance at which 63 % of a surface's colour is haze
    fog_rgb: RGB | None = None  # haze colour (default: sky at the horizon)
    lamps: float = 0.0  # street-light intensity
    windows: float = 0.0  # brightness of lit windows and shop fronts
    headlights: float = 0.0  # own and other cars' headlights
    wet: float = 0.0  # road wetness: darkening and mirror reflections
    rain: float = 0.0  # rain-streak density
    snow: float = 0.0  # snow cover of ground, walls and tree crowns
    flakes: float = 0.0  # falling-snow density
    bare_trees: bool = False  # deciduous trees without leaves
    long_term: bool = False  # months later: repainted facades, changed shops
    blur: float = 0.0  # Gaussian blur sigma in pixels at 160 px width
    bloom: float = 0.0  # glow around bright lights
    saturation: float = 1.0
    contrast: float = 1.0
    noise: float = 0.01  # sensor noise sigma
    exposure_jitter: float = 0.08  # per-frame log-exposure sigma
    wb_jitter: float = 0.03  # per-frame, per-channel log-gain sigma


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition(
            "overcast",
            sky_zenith=(0.70, 0.73, 0.78),
            sky_horizon=(0.86, 0.87, 0.88),
            clouds=1.0,
            cloud_rgb=(0.78, 0.79, 0.81),
            ambient=(0.97, 0.97, 0.99),
            fog_m=500.0,
            saturation=0.85,
            contrast=0.92,
        ),
        Condition(
            "sunny",
            sky_zenith=(0.22, 0.45, 0.85),
            sky_horizon=(0.68, 0.80, 0.94),
            clouds=0.25,
            ambient=(0.42, 0.45, 0.55),
            sun=(0.80, 0.74, 0.62),
            sun_elevation_deg=38.0,
            fog_m=900.0,
            saturation=1.2,
            contrast=1.25,
        ),
        Condition(
            "clear",
            sky_zenith=(0.40, 0.60, 0.88),
            sky_horizon=(0.78, 0.85, 0.93),
            clouds=0.45,
            ambient=(0.66, 0.68, 0.74),
            sun=(0.42, 0.40, 0.34),
            sun_azimuth_deg=130.0,
            sun_elevation_deg=50.0,
            fog_m=800.0,
            saturation=1.05,
            contrast=1.05,
        ),
        Condition(
            "dusk",
            sky_zenith=(0.16, 0.15, 0.36),
            sky_horizon=(0.92, 0.52, 0.30),
            clouds=0.4,
            cloud_rgb=(0.55, 0.32, 0.36),
            ambient=(0.36, 0.29, 0.30),
            fog_m=300.0,
            fog_rgb=(0.55, 0.38, 0.36),
            lamps=0.8,
            windows=0.7,
            headlights=0.5,
            bloom=0.6,
            noise=0.02,
        ),
        Condition(
            "night",
            sky_zenith=(0.005, 0.008, 0.025),
            sky_horizon=(0.04, 0.045, 0.08),
            ambient=(0.035, 0.04, 0.055),
            fog_m=260.0,
            fog_rgb=(0.03, 0.035, 0.06),
            lamps=1.6,
            windows=1.0,
            headlights=1.0,
            bloom=1.0,
            noise=0.03,
            exposure_jitter=0.15,
        ),
        Condition(
            "rain",
            sky_zenith=(0.42, 0.44, 0.47),
            sky_horizon=(0.55, 0.57, 0.59),
            clouds=1.0,
            cloud_rgb=(0.38, 0.40, 0.43),
            ambient=(0.55, 0.56, 0.60),
            fog_m=110.0,
            headlights=0.35,
            lamps=0.25,
            wet=1.0,
            rain=1.0,
            blur=0.9,
            saturation=0.65,
            contrast=0.85,
            noise=0.015,
        ),
        Condition(
            "snow",
            sky_zenith=(0.80, 0.82, 0.86),
            sky_horizon=(0.90, 0.91, 0.93),
            clouds=1.0,
            cloud_rgb=(0.84, 0.85, 0.88),
            ambient=(1.02, 1.03, 1.07),
            fog_m=160.0,
            snow=1.0,
            flakes=1.0,
            saturation=0.7,
            contrast=0.8,
        ),
        Condition(
            "winter",
            sky_zenith=(0.66, 0.71, 0.79),
            sky_horizon=(0.83, 0.85, 0.88),
            clouds=0.8,
            cloud_rgb=(0.75, 0.77, 0.80),
            ambient=(0.82, 0.86, 0.94),
            fog_m=350.0,
            bare_trees=True,
            saturation=0.7,
        ),
        Condition(
            "long-term",
            sky_zenith=(0.62, 0.68, 0.78),
            sky_horizon=(0.84, 0.86, 0.88),
            clouds=0.8,
            cloud_rgb=(0.80, 0.81, 0.83),
            ambient=(0.95, 0.94, 0.92),
            fog_m=500.0,
            long_term=True,
            saturation=0.95,
        ),
    )
}
