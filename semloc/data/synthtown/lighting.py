"""Light and atmosphere: sun with cast shadows, street lights, headlights, sky, haze, wet mirrors.

Lighting works on the world position of every visible pixel, which the ray caster
knows exactly: direct sun is blocked by building walls and tree crowns between the
pixel and the sun (a shadow raster of the static city, built once per sun), street
lights fall off with distance, and the camera car's headlights light the road ahead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semloc.data.synthtown.conditions import Condition
from semloc.data.synthtown.noise import fractal_noise, value_noise
from semloc.data.synthtown.objects import Kind, ObjectTable, slots

F32 = np.float32
LAMP_RGB = np.array([1.0, 0.78, 0.45], dtype=F32)
LAMP_RADIUS_M = 70.0
CHUNK = 4096


def _sun_vector(cond: Condition) -> tuple[np.ndarray, float]:
    az, el = np.radians(cond.sun_azimuth_deg), np.radians(cond.sun_elevation_deg)
    return np.array([np.sin(az), np.cos(az)]), float(el)


@dataclass
class ShadowField:
    """Sun shadows of the static city as a ground raster (cell centres at origin + (i + 0.5) res).

    A point (x, y, z) is in shadow when ``z`` is below the field at (x, y): the
    field holds, per ground cell, the highest point of the sun ray that some wall
    blocks (tree crowns shade the ground only). Built once per city and sun.
    """

    origin: np.ndarray  # (2,) x, y of cell (0, 0)
    res: float
    height: np.ndarray  # (ny, nx) float32

    def shade(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Fraction in [0, 1] of sun blocked at points (n, 2) at heights z (n,).

        The four nearest cells vote with bilinear weights, which anti-aliases the
        shadow edges; points outside the raster are sunlit.
        """
        g = (xy - self.origin) / self.res - 0.5
        i0 = np.floor(g).astype(np.int64)
        f = (g - i0).astype(F32)
        ny, nx = self.height.shape
        out = np.zeros(len(xy), dtype=F32)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            ix, iy = i0[:, 0] + dx, i0[:, 1] + dy
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
            out[ok] += w[ok] * (self.height[iy[ok], ix[ok]] > z[ok])
        return out


def _cells(field: ShadowField, corners: np.ndarray) -> tuple[tuple[slice, slice], np.ndarray]:
    """Grid window covering ``corners`` (m, 2) and the (h, w, 2) centres of its cells."""
    ny, nx = field.height.shape
    lo = np.clip(
        np.floor((corners.min(axis=0) - field.origin) / field.res).astype(int), 0, [nx, ny]
    )
    hi = np.clip(
        np.ceil((corners.max(axis=0) - field.origin) / field.res).astype(int) + 1, 0, [nx, ny]
    )
    xs = field.origin[0] + (np.arange(lo[0], hi[0]) + 0.5) * field.res
    ys = field.origin[1] + (np.arange(lo[1], hi[1]) + 0.5) * field.res
    centres = np.stack(np.meshgrid(xs, ys), axis=-1)
    return (slice(lo[1], hi[1]), slice(lo[0], hi[0])), centres


def _cast_wall(field: ShadowField, p0, p1, top: float, d: np.ndarray, tan_el: float) -> None:
    """Raise the field where the wall p0→p1 of height ``top`` blocks the sun (direction ``d``)."""
    e = p1 - p0
    den = d[0] * e[1] - d[1] * e[0]
    if abs(den) < 1e-9:  # the sun shines along the wall
        return
    length = top / tan_el
    window, q = _cells(field, np.stack([p0, p1, p0 - length * d, p1 - length * d]))
    w = p0 - q
    r = (w[..., 0] * e[1] - w[..., 1] * e[0]) / den  # distance to the wall towards the sun
    a = (w[..., 0] * d[1] - w[..., 1] * d[0]) / den  # where along the wall the ray passes
    h = np.where((a >= 0) & (a <= 1) & (r > 0), top - r * tan_el, 0.0)
    np.maximum(field.height[window], h.astype(F32), out=field.height[window])


def _cast_crown(field: ShadowField, c, radius: float, z0: float, z1: float, d, tan_el) -> None:
    """Mark the dappled ground shadow of a tree crown (``z0``..``z1`` high) at ``c``."""
    near, far = c - z0 / tan_el * d, c - z1 / tan_el * d
    window, q = _cells(field, np.stack([near - radius, near + radius, far - radius, far + radius]))
    rel = c - q
    along = rel @ d
    perp = np.abs(rel[..., 0] * d[1] - rel[..., 1] * d[0])
    dapple = 0.55 + 0.4 * value_noise(q[..., 0] * 1.7, q[..., 1] * 1.7, 13)
    hit = (along * tan_el > z0) & (along * tan_el < z1) & (perp < radius * dapple)
    np.maximum(field.height[window], np.where(hit, F32(0.02), F32(0)), out=field.height[window])


def build_shadow_field(objects: ObjectTable, cond: Condition, res: float = 0.2) -> ShadowField:
    """Rasterise the shadows that walls and tree crowns of ``objects`` cast under ``cond``'s sun."""
    d, el = _sun_vector(cond)
    tan_el = np.tan(el)
    pts = np.vstack([objects.a, objects.b[~objects.sprite]])
    reach = objects.z1.max(initial=1.0) / tan_el
    origin = pts.min(axis=0) - reach
    shape = np.ceil((pts.max(axis=0) + reach - origin) / res).astype(int)
    field = ShadowField(origin, res, np.zeros((shape[1], shape[0]), dtype=F32))
    walls = ~objects.sprite & np.isin(objects.kind, (Kind.FACADE, Kind.WALL, Kind.HEDGE))
    for p0, p1, top in zip(objects.a[walls], objects.b[walls], objects.z1[walls], strict=True):
        _cast_wall(field, p0, p1, top, d, tan_el)
    trees = objects.kind == Kind.TREE
    if cond.bare_trees:
        trees &= objects.params[:, slots(Kind.TREE).species] != 0
    crowns = zip(
        objects.a[trees],
        objects.width[trees] / 2,
        objects.params[trees, slots(Kind.TREE).crown_z],
        objects.z1[trees],
        strict=True,
    )
    for c, radius, z0, z1 in crowns:
        _cast_crown(field, c, radius, z0, z1, d, tan_el)
    return field


class Lighting:
    """Light arriving at surface points of one frame (sun, shadows, lamps, headlights)."""

    def __init__(self, lamps: np.ndarray, cam, cond: Condition, shadows: ShadowField | None):
        self.cond, self.shadows = cond, shadows
        self.sun_dir, self.sun_el = _sun_vector(cond)
        lamp_d = np.hypot(*(lamps[:, :2] - cam.position).T) if len(lamps) else np.zeros(0)
        self.lamps = lamps[lamp_d < LAMP_RADIUS_M]

    def shadow(self, xy: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(n,) fraction of the sun hidden at surface points."""
        if self.shadows is None:
            return np.zeros(len(z), dtype=F32)
        return self.shadows.shade(xy, z)

    def illuminate(
        self,
        albedo: np.ndarray,
        xy: np.ndarray,
        z: np.ndarray,
        normal: np.ndarray,
        is_floor: np.ndarray,
        is_sprite: np.ndarray,
        depth: np.ndarray,
        slope: np.ndarray,
    ) -> np.ndarray:
        """Reflected colour of surface points with ``albedo`` (emission is added by the caller)."""
        cond = self.cond
        light = np.broadcast_to(np.asarray(cond.ambient, dtype=F32), albedo.shape).copy()
        if max(cond.sun) > 0:
            cos_el, sin_el = np.cos(self.sun_el), np.sin(self.sun_el)
            facing = np.clip(normal @ self.sun_dir, 0, None) * cos_el
            lambert = np.where(
                is_floor, sin_el, np.where(is_sprite, 0.35 * cos_el + 0.3 * sin_el, facing)
            )
            lit = lambert * (1 - self.shadow(xy, z))
            light += lit[:, None].astype(F32) * np.asarray(cond.sun, dtype=F32)
        if cond.lamps > 0 and len(self.lamps):
            gain = np.zeros(len(z), dtype=F32)
            for lo in range(0, len(z), CHUNK):
                sl = slice(lo, lo + CHUNK)
                d2 = ((xy[sl, None, :] - self.lamps[None, :, :2]) ** 2).sum(-1) + (
                    z[sl, None] - self.lamps[None, :, 2]
                ) ** 2
                gain[sl] = (14.0 / (14.0 + d2)).sum(axis=1)
            light += (cond.lamps * gain)[:, None] * LAMP_RGB
        if cond.headlights > 0:
            beam = (
                np.exp(-depth / 22.0) * np.exp(-((slope / 0.32) ** 2)) * np.where(z < 1.6, 1.0, 0.3)
            )
            light += (1.3 * cond.headlights * beam)[:, None].astype(F32) * np.array(
                [1.0, 0.97, 0.9], F32
            )
        return (albedo * light).astype(F32)


def fog(colour: np.ndarray, depth: np.ndarray, cond: Condition) -> np.ndarray:
    """Blend towards the haze colour with distance (exponential extinction)."""
    haze = np.asarray(cond.fog_rgb if cond.fog_rgb is not None else cond.sky_horizon, dtype=F32)
    w = (1 - np.exp(-depth / cond.fog_m)).astype(F32)[:, None]
    return colour * (1 - w) + haze * w


def sky(cam, v: np.ndarray, slope: np.ndarray, cond: Condition) -> np.ndarray:
    """Sky colour of pixels: horizon-to-zenith gradient and clouds fixed in world directions."""
    up = (cam.horizon_row - v) / cam.focal
    elevation = np.arctan2(up, np.sqrt(1 + slope**2))
    azimuth = cam.yaw - np.arctan(slope)
    g = (np.clip(elevation / 0.7, 0, 1) ** 0.6)[:, None]
    colour = np.asarray(cond.sky_horizon, F32) * (1 - g) + np.asarray(cond.sky_zenith, F32) * g
    if cond.clouds > 0:
        k = 1.0 / np.tan(np.maximum(elevation, 0.0) + 0.08)
        cx, cy = np.cos(azimuth) * k, np.sin(azimuth) * k
        n = fractal_noise(cx * 1.2, cy * 1.2, 71, 3)
        threshold = 1.0 - 0.95 * cond.clouds
        cover = np.clip((n - threshold) / 0.18, 0, 1)[:, None]
        shade = (0.85 + 0.3 * fractal_noise(cx * 3.0, cy * 3.0, 73, 2))[:, None]
        colour = colour * (1 - cover) + np.asarray(cond.cloud_rgb, F32) * shade * cover
    return colour.astype(F32)


def wet_reflections(
    image: np.ndarray, floor: np.ndarray, gloss: np.ndarray, horizon: float
) -> np.ndarray:
    """Mirror what stands on a wet ground into it (per column, about the object's base row)."""
    H, W = floor.shape
    rows = np.arange(H)[:, None]
    base = np.maximum.accumulate(np.where(~floor, rows, -1), axis=0)
    src = np.where(base >= 0, 2 * base - rows, np.round(2 * horizon) - rows)
    src = np.clip(src, 0, H - 1).astype(np.int64)
    mirrored = image[src, np.arange(W)[None, :]]
    fresnel = 0.35 + 0.65 * np.exp(-np.clip(rows - horizon, 0, None) / (0.12 * H))
    w = (gloss * fresnel * floor)[..., None].astype(F32)
    return image * (1 - w) + mirrored * 0.85 * w
