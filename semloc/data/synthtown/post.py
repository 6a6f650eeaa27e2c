"""Camera response and image-space weather: streaks, flakes, glow, blur, exposure, noise.

These act on the finished colour image only; the labels describe the scene behind
the rain and snow, as a human annotator would label it. Pixel sizes are given at
160 px width and scale with the image.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from semloc.data.synthtown.conditions import Condition

F32 = np.float32


def _scale(image: np.ndarray) -> float:
    return image.shape[1] / 160.0


def _splat(image: np.ndarray, ys: np.ndarray, xs: np.ndarray, colour, alpha: float) -> np.ndarray:
    """Alpha-blend ``colour`` into the pixels at (ys, xs) (coordinates clipped to the image)."""
    H, W = image.shape[:2]
    mask = np.zeros((H, W), dtype=F32)
    ok = (ys >= 0) & (ys < H) & (xs >= 0) & (xs < W)
    np.add.at(mask, (ys[ok], xs[ok]), alpha)
    w = np.clip(mask, 0, 1)[..., None]
    return image * (1 - w) + np.asarray(colour, F32) * w


def rain_streaks(image: np.ndarray, density: float, rng: np.random.Generator) -> np.ndarray:
    """Slanted bright streaks of falling rain."""
    H, W = image.shape[:2]
    k = _scale(image)
    n = int(density * 160 * (H * W) / 19200)
    length = rng.uniform(4, 11, n) * k
    angle = rng.normal(np.radians(100), 0.05)
    x0, y0 = rng.uniform(0, W, n), rng.uniform(-10 * k, H, n)
    steps = np.linspace(0, 1, max(int(13 * k), 4))
    xs = (x0[:, None] + np.cos(angle) * length[:, None] * steps).astype(np.int64)
    ys = (y0[:, None] + np.sin(angle) * length[:, None] * steps).astype(np.int64)
    return _splat(image, ys.ravel(), xs.ravel(), (0.82, 0.84, 0.88), 0.16)


def snowflakes(image: np.ndarray, density: float, rng: np.random.Generator) -> np.ndarray:
    """Falling flakes: bright dots, a few of them larger (closer to the camera)."""
    H, W = image.shape[:2]
    n = int(density * 320 * (H * W) / 19200)
    ys, xs = rng.integers(0, H, n), rng.integers(0, W, n)
    big = rng.random(n) < 0.25
    ys = np.concatenate([ys, ys[big] + 1, ys[big], ys[big] + 1])
    xs = np.concatenate([xs, xs[big], xs[big] + 1, xs[big] + 1])
    return _splat(image, ys, xs, (0.97, 0.97, 0.99), 0.8)


def bloom(image: np.ndarray, strength: float) -> np.ndarray:
    """Glow around lights: the blurred over-bright part of the image is added back."""
    excess = np.clip(image - 0.8, 0, None)
    sigma = 2.0 * _scale(image)
    return image + strength * gaussian_filter(excess, sigma=(sigma, sigma, 0))


def camera_response(image: np.ndarray, cond: Condition, rng: np.random.Generator) -> np.ndarray:
    """Weather overlays, optics and sensor: float (H, W, 3) scene colour → uint8 image."""
    image = image.astype(F32)
    if cond.rain > 0:
        image = rain_streaks(image, cond.rain, rng)
    if cond.bloom > 0:
        image = bloom(image, cond.bloom)
    if cond.blur > 0:
        sigma = cond.blur * _scale(image)
        image = gaussian_filter(image, sigma=(sigma, sigma, 0))
    if cond.flakes > 0:
        image = snowflakes(image, cond.flakes, rng)
    gain = np.exp(rng.normal(0, cond.exposure_jitter) + rng.normal(0, cond.wb_jitter, 3))
    image = image * gain.astype(F32)
    grey = image.mean(axis=2, keepdims=True)
    image = grey + cond.saturation * (image - grey)
    image = 0.5 + cond.contrast * (image - 0.5)
    image = image + rng.normal(0, cond.noise, image.shape).astype(F32)
    return np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
