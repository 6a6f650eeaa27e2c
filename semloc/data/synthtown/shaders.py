"""Materials: per-pixel opacity, albedo and emission of every primitive kind and the ground.

A shader receives the pixels where the z-buffer found a primitive of its kind
(surface coordinates in metres: ``s`` along the rectangle from its left/start
edge, ``z`` above ground) and decides whether the primitive is opaque there
(``alpha``; transparent pixels fall through to the next primitive behind), its
albedo and its light emission (lit windows, lamps, headlights). Thin parts (poles,
fence bars, branches) are widened to at least about one pixel (``px``: metres per
pixel at that depth) so they do not flicker between frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from semloc.data import palette as P
from semloc.data.synthtown.conditions import Condition
from semloc.data.synthtown.layout import SHOP_GROUND_H, Streets
from semloc.data.synthtown.noise import fractal_noise, hash01, value_noise
from semloc.data.synthtown.objects import Kind, slots

F32 = np.float32
SNOW_RGB = np.array([0.93, 0.94, 0.96], dtype=F32)
GLASS_RGB = np.array([0.20, 0.24, 0.30], dtype=F32)
WARM_LIGHT = np.array([1.0, 0.82, 0.5], dtype=F32)
LANE_TRACK = 1.7  # wheel tracks in snow follow the lane centres (m from the centre line)


@dataclass
class Surface:
    """Pixels on primitives of one kind: parameters and surface coordinates (all length n)."""

    prm: np.ndarray  # (n, N_PARAMS)
    s: np.ndarray  # metres along the primitive from its start edge
    z: np.ndarray  # metres above ground
    width: np.ndarray  # primitive width (m)
    z0: np.ndarray
    z1: np.ndarray
    px: np.ndarray  # metres per pixel at the pixel's depth

    def col(self, kind: Kind, name: str) -> np.ndarray:
        """Parameter column ``name`` of ``kind`` for every pixel."""
        return self.prm[:, getattr(slots(kind), name)]

    @property
    def colour(self) -> np.ndarray:
        return self.prm[:, :3]

    @property
    def seed(self) -> np.ndarray:
        return self.prm[:, 3]

    def take(self, mask: np.ndarray) -> Surface:
        """The pixels selected by ``mask``."""
        return Surface(
            *(getattr(self, f)[mask] for f in ("prm", "s", "z", "width", "z0", "z1", "px"))
        )


def _cases(sf: Surface, case: np.ndarray, functions) -> Iterator[tuple[np.ndarray, Any]]:
    """``(mask, functions[c](pixels))`` for every value c of ``case`` that occurs."""
    for value, fn in enumerate(functions):
        mask = case == value
        if mask.any():
            yield mask, fn(sf.take(mask))


@dataclass
class Shade:
    """Shader output for n pixels."""

    alpha: np.ndarray  # (n,) bool
    albedo: np.ndarray  # (n, 3) float32
    emission: np.ndarray  # (n, 3) float32


def _shade(alpha, albedo, emission=None) -> Shade:
    albedo = np.asarray(albedo, dtype=F32)
    if emission is None:
        emission = np.zeros_like(albedo)
    return Shade(np.asarray(alpha, dtype=bool), albedo, np.asarray(emission, dtype=F32))


def _per_case(sf: Surface, cond: Condition, case: np.ndarray, shaders) -> Shade:
    """Run ``shaders[c]`` on the pixels whose ``case`` is c (variants of one kind)."""
    n = len(sf.s)
    out = Shade(np.zeros(n, bool), np.zeros((n, 3), F32), np.zeros((n, 3), F32))
    for m, part in _cases(sf, case, [partial(shader, cond=cond) for shader in shaders]):
        out.alpha[m], out.albedo[m], out.emission[m] = part.alpha, part.albedo, part.emission
    return out


def _mix(a, b, w) -> np.ndarray:
    w = np.asarray(w, dtype=F32)[..., None] if np.ndim(w) else F32(w)
    return a * (1 - w) + b * w


def _thin(half_width: float | np.ndarray, px: np.ndarray) -> np.ndarray:
    """Half-width of a thin feature, at least ~0.6 pixel."""
    return np.maximum(half_width, 0.6 * px)


def _snow_cap(sf: Surface, cond: Condition, albedo: np.ndarray, depth: float = 0.15) -> np.ndarray:
    if cond.snow <= 0:
        return albedo
    cap = sf.z > sf.z1 - np.maximum(depth, sf.px)
    return np.where(cap[:, None], _mix(albedo, SNOW_RGB, cond.snow), albedo)


def _stucco(sf: Surface) -> np.ndarray:
    return 0.9 + 0.2 * fractal_noise(sf.s * 1.3, sf.z * 1.3, sf.seed, 2)


def _brick(sf: Surface) -> np.ndarray:
    row = np.floor(sf.z / 0.25)
    course = sf.s / 0.5 + 0.5 * (row % 2)
    mortar = (np.mod(sf.z, 0.25) < 0.03) | (np.mod(course, 1.0) < 0.06)
    return np.where(
        mortar & (sf.px < 0.05), 1.25, 0.82 + 0.3 * hash01(np.floor(course), row, sf.seed)
    )


def _panels(sf: Surface) -> np.ndarray:
    seam = (np.mod(sf.s, 1.2) < np.maximum(0.04, 0.5 * sf.px)) | (np.mod(sf.z, 3.0) < 0.05)
    return np.where(seam, 0.7, 0.9 + 0.15 * hash01(np.floor(sf.s / 1.2), 7, sf.seed))


def _texture(texture: np.ndarray, sf: Surface) -> np.ndarray:
    """Brightness factor of stucco (0), brick (1) or panel (2) walls."""
    out = np.empty(len(sf.s), dtype=F32)
    for m, factor in _cases(sf, texture, (_stucco, _brick, _panels)):
        out[m] = factor
    return out


# ------------------------------------------------------------------------- buildings
def facade(sf: Surface, cond: Condition) -> Shade:
    """Building walls: texture, window grid per storey, shop fronts, doors, lit windows."""
    k = Kind.FACADE
    ground = sf.col(k, "ground")
    floor_h, pitch, win_w = sf.col(k, "floor_h"), sf.col(k, "win_pitch"), sf.col(k, "win_w")
    ground_h = np.where(ground == 1, SHOP_GROUND_H, floor_h)
    albedo = sf.colour * _texture(sf.col(k, "texture"), sf)[:, None]
    albedo = np.where((sf.z > sf.z1 - 0.45)[:, None], albedo * 0.78, albedo)  # cornice
    albedo = np.where((sf.z < 0.45)[:, None], albedo * 0.8, albedo)  # plinth
    emission = np.zeros_like(albedo)

    # Upper storeys: a window grid; ground floors of houses use the same grid.
    storey = np.floor((sf.z - ground_h) / floor_h)
    zz = np.where(sf.z >= ground_h, np.mod(sf.z - ground_h, floor_h), sf.z)
    storey = np.where(sf.z >= ground_h, storey, -1)
    col_pos = sf.s - sf.col(k, "s0")
    column = np.floor(col_pos / pitch)
    cc = np.mod(col_pos, pitch) - pitch / 2
    in_grid = (sf.s > 0.7) & (sf.s < sf.width - 0.7) & (sf.z < sf.z1 - 0.8)
    window = in_grid & (np.abs(cc) < win_w / 2) & (zz > 0.85) & (zz < 2.25)
    window &= (sf.z >= ground_h) | (ground != 1)
    w_col, w_storey, w_seed = column[window], storey[window], sf.seed[window]
    shutter = hash01(w_col, w_storey + 17, w_seed) > 0.82
    variation = hash01(w_col, w_storey, w_seed + 5) * 0.6
    glass = _mix(GLASS_RGB, np.array([0.42, 0.50, 0.58], F32), variation)
    albedo[window] = np.where(shutter[:, None], sf.colour[window] * 0.35 + F32(0.12), glass)
    if cond.windows > 0:
        lit = ~shutter & (hash01(w_col, w_storey, w_seed + 9) < sf.col(k, "lit")[window])
        emission[window] = np.where(lit[:, None], WARM_LIGHT * F32(0.75 * cond.windows), F32(0))

    # Shop fronts: wide glazing between pillars, lit at night.
    shop = (ground == 1) & (sf.z > 0.35) & (sf.z < SHOP_GROUND_H - 1.45)
    shop &= np.mod(sf.s, 4.0) > 0.45
    albedo = np.where(shop[:, None], GLASS_RGB * 0.8 + F32(0.05), albedo)
    if cond.windows > 0:
        shop_lit = shop & (hash01(np.floor(sf.s / 4.0), 3, sf.seed) < 0.7)
        emission[shop_lit] = np.array([1.0, 0.95, 0.85], F32) * F32(0.6 * cond.windows)

    # House doors.
    door_c = 1.0 + hash01(0, 1, sf.seed) * np.maximum(sf.width - 2.0, 0.0)
    door = (ground == 2) & (np.abs(sf.s - door_c) < 0.55) & (sf.z < 2.2)
    albedo = np.where(door[:, None], np.array([0.33, 0.21, 0.12], F32), albedo)
    return _shade(np.ones(len(sf.s), bool), _snow_cap(sf, cond, albedo), emission)


def wall(sf: Surface, cond: Condition) -> Shade:
    """Garden and perimeter walls (class Building) with a coping on top."""
    albedo = sf.colour * _texture(sf.col(Kind.WALL, "texture"), sf)[:, None]
    albedo = np.where((sf.z > sf.z1 - 0.12)[:, None], albedo * 0.75, albedo)
    return _shade(np.ones(len(sf.s), bool), _snow_cap(sf, cond, albedo))


def shop_sign(sf: Surface, cond: Condition) -> Shade:
    """Shop fascia boards (SignSymbol) with glyph-like lettering; back-lit at night."""
    seed = sf.col(Kind.SHOP_SIGN, "text_seed")
    v = (sf.z - sf.z0) / (sf.z1 - sf.z0)
    char = np.floor((sf.s - 0.3) / 0.42)
    cx = np.mod(sf.s - 0.3, 0.42)
    cell = hash01(char * 8 + np.floor(cx / 0.1), np.floor(v * 5), seed)
    in_text = (v > 0.22) & (v < 0.78) & (cx < 0.32) & (sf.s > 0.3) & (sf.s < sf.width - 0.3)
    glyph = in_text & (hash01(char, 1, seed) > 0.15) & (cell > 0.4)
    dark = sf.colour.mean(axis=1) < 0.45
    ink = np.where(dark[:, None], F32(0.95), F32(0.07)) * np.ones(3, F32)
    albedo = np.where(glyph[:, None], ink, sf.colour)
    return _shade(np.ones(len(sf.s), bool), albedo, albedo * F32(0.55 * cond.windows))


def fence(sf: Surface, cond: Condition) -> Shade:
    """Fences: iron railings (see-through bars), wooden panels or chain link."""
    style = sf.col(Kind.FENCE, "style")
    rails = (sf.z > sf.z1 - 0.07) | (np.abs(sf.z - 0.15) < 0.04)
    post = np.mod(sf.s, 2.4) < _thin(0.05, sf.px) * 2
    bars = np.mod(sf.s, 0.15) < np.clip(0.05 + 0.5 * sf.px, 0, 0.15)
    wires = (np.mod(sf.s + sf.z, 0.12) < 0.02 + 0.4 * sf.px) | (
        np.mod(sf.s - sf.z, 0.12) < 0.02 + 0.4 * sf.px
    )
    alpha = np.select(
        [style == 0, style == 1], [bars | rails, np.ones_like(rails)], wires | rails | post
    )
    boards = 0.85 + 0.25 * hash01(np.floor(sf.s / 0.14), 0, sf.seed)
    shade = np.where(style == 1, boards, 0.9 + 0.15 * value_noise(sf.s * 3, sf.z * 3, sf.seed))
    return _shade(alpha, _snow_cap(sf, cond, sf.colour * shade[:, None], 0.06))


def hedge(sf: Surface, cond: Condition) -> Shade:
    """Clipped hedges (class Tree): leafy texture and an uneven top."""
    top = sf.z1 - 0.25 * value_noise(sf.s * 1.5, 0, sf.seed)
    leaf = 0.65 + 0.6 * fractal_noise(sf.s * 6, sf.z * 6, sf.seed, 2)
    albedo = sf.colour * leaf[:, None]
    if cond.snow > 0:
        albedo = _mix(
            albedo, SNOW_RGB, cond.snow * (value_noise(sf.s * 4, sf.z * 4, sf.seed) > 0.45)
        )
    return _shade(sf.z < top, albedo)


# ---------------------------------------------------------------------------- trees
def _crown_colour(sf: Surface, cond: Condition, crown_z: np.ndarray) -> np.ndarray:
    v = (sf.z - crown_z) / np.maximum(sf.z1 - crown_z, 0.1)
    leaf = 0.55 + 0.65 * fractal_noise(sf.s * 5, v * 5, sf.seed + 3, 2) + 0.18 * v
    albedo = sf.colour * leaf[:, None]
    if cond.snow > 0:
        snowy = fractal_noise(sf.s * 4, v * 4, sf.seed + 8, 2) + 0.35 * v > 0.55
        albedo = _mix(albedo, SNOW_RGB, cond.snow * snowy)
    return albedo


def _branches(
    sf: Surface, dx: np.ndarray, dz: np.ndarray, radius: np.ndarray, n: int
) -> np.ndarray:
    """Boughs radiating upwards from the crown base, thinning outwards, plus twigs."""
    r = np.hypot(dx, dz)
    theta = np.arctan2(dz, dx)  # 0 = right, pi/2 = up
    sector = np.clip(np.floor((theta - 0.25) / (np.pi - 0.5) * n), 0, n - 1)
    centre = 0.25 + (sector + 0.2 + 0.6 * hash01(sector, 5, sf.seed)) * (np.pi - 0.5) / n
    off = np.abs(theta - centre) * r
    bough = off < _thin(0.09 * np.clip(1 - r / radius, 0.15, 1), sf.px)
    twigs = (fractal_noise(dx * 7, dz * 7, sf.seed + 11, 2) > 0.66) & (r > 0.35 * radius)
    return (bough | twigs) & (r < radius) & (theta > 0.1) & (theta < np.pi - 0.1)


BARK_RGB = np.array([0.30, 0.25, 0.19], F32)


def _tree_shade(sf: Surface, crown: np.ndarray, trunk: np.ndarray, crown_rgb) -> Shade:
    """Combine crown and trunk masks; ``crown_rgb(sub)`` colours the crown pixels only."""
    albedo = np.zeros((len(sf.s), 3), dtype=F32)
    if crown.any():
        albedo[crown] = crown_rgb(sf.take(crown))
    bark = trunk & ~crown
    if bark.any():
        albedo[bark] = (
            BARK_RGB * (0.85 + 0.3 * value_noise(0, sf.z[bark] * 2, sf.seed[bark]))[:, None]
        )
    return _shade(crown | trunk, albedo)


def _broadleaf(sf: Surface, cond: Condition) -> Shade:
    """An irregular elliptic crown with see-through holes, or bare boughs in winter."""
    k = Kind.TREE
    crown_z = sf.col(k, "crown_z")
    dx, half = sf.s - sf.width / 2, sf.width / 2
    zc, rz = (crown_z + sf.z1) / 2, (sf.z1 - crown_z) / 2
    trunk = (np.abs(dx) < _thin(sf.col(k, "trunk_w") / 2, sf.px)) & (sf.z < crown_z + 0.8)
    if cond.bare_trees:
        crown = _branches(sf, dx, sf.z - crown_z + 0.8, np.maximum(half, rz) * 1.25, 7)
        return _tree_shade(sf, crown, trunk, _bough_colour)
    d = (dx / half) ** 2 + ((sf.z - zc) / rz) ** 2
    crown = d < 1.05  # the largest the noisy outline gets; refined below
    if crown.any():
        sub = sf.take(crown)
        edge = 1.05 - 0.4 * fractal_noise(sub.s * 1.1, sub.z * 1.1, sub.seed, 2)
        holes = (value_noise(sub.s * 2.2, sub.z * 2.2, sub.seed + 1) > 0.8) & (d[crown] > 0.25)
        crown[crown] = (d[crown] < edge) & ~holes
    return _tree_shade(
        sf, crown, trunk, lambda sub: _crown_colour(sub, cond, sub.col(k, "crown_z"))
    )


def _bough_colour(sf: Surface) -> np.ndarray:
    return BARK_RGB * (0.8 + 0.3 * hash01(np.floor(sf.s / sf.width * 9), 0, sf.seed))[:, None]


def _conifer(sf: Surface, cond: Condition) -> Shade:
    """A jagged cone on a short trunk (evergreen)."""
    crown_z = sf.col(Kind.TREE, "crown_z")
    dx = sf.s - sf.width / 2
    frac = np.clip((sf.z1 - sf.z) / np.maximum(sf.z1 - crown_z, 0.1), 0, 1)
    jag = 0.8 + 0.35 * value_noise(sf.z * 3, 0, sf.seed)
    crown = (np.abs(dx) < sf.width / 2 * frac * jag) & (sf.z > crown_z)
    trunk = (np.abs(dx) < _thin(0.15, sf.px)) & (sf.z < crown_z + 0.3)
    return _tree_shade(
        sf, crown, trunk, lambda sub: _crown_colour(sub, cond, sub.col(Kind.TREE, "crown_z"))
    )


def _palm(sf: Surface, cond: Condition) -> Shade:
    """A slim trunk to the top and a star of drooping fronds (evergreen)."""
    dx, half = sf.s - sf.width / 2, sf.width / 2
    top_z = sf.z1 - 1.0
    dz = sf.z - top_z
    r = np.hypot(dx, dz)
    theta = np.mod(np.arctan2(dz, dx) + 2 * np.pi, 2 * np.pi)
    n_fronds = 9
    mid = (np.floor(theta / (2 * np.pi) * n_fronds) + 0.5) * 2 * np.pi / n_fronds
    crown = (np.abs(theta - mid) * r < _thin(0.2 * np.clip(1 - r / half, 0.1, 1), sf.px)) & (
        r < half
    )
    crown &= dz > -1.6
    trunk = (np.abs(dx) < _thin(0.18 - 0.004 * sf.z, sf.px)) & (sf.z < top_z)
    return _tree_shade(sf, crown, trunk, lambda sub: _crown_colour(sub, cond, sub.z1 - 2.6))


def tree(sf: Surface, cond: Condition) -> Shade:
    """Broadleaf (bare in winter), conifer and palm trees; trunks and crowns are all Tree."""
    return _per_case(sf, cond, sf.col(Kind.TREE, "species"), (_broadleaf, _conifer, _palm))


# ------------------------------------------------------------------------ furniture
def pole(sf: Surface, cond: Condition) -> Shade:
    """Street-light poles with a lantern (lit at night) and bare sign poles (class Pole)."""
    lamp = sf.col(Kind.POLE, "lamp") > 0
    dx = np.abs(sf.s - sf.width / 2)
    head_z = np.where(lamp, sf.z1 - 0.55, sf.z1)
    shaft = (dx < _thin(np.where(lamp, 0.08, sf.width / 2), sf.px)) & (sf.z < head_z)
    hz = np.clip((sf.z - head_z) / 0.55, 0, 1)
    head = lamp & (sf.z >= head_z) & (dx < _thin(0.3 - 0.12 * hz, sf.px))
    glass = head & (hz > 0.2) & (hz < 0.75)
    albedo = np.where(glass[:, None], np.array([0.85, 0.82, 0.7], F32), sf.colour)
    emission = np.where(glass[:, None], WARM_LIGHT * F32(2.2 * cond.lamps), F32(0))
    return _shade(shaft | head, albedo, emission * np.ones((1, 3), F32))


RED = np.array([0.80, 0.08, 0.08], F32)
WHITE = np.array([0.94, 0.94, 0.92], F32)
BLUE = np.array([0.08, 0.25, 0.65], F32)


def _plate(sf: Surface) -> tuple[np.ndarray, np.ndarray]:
    """Plate coordinates in [-1, 1]² (x right, y up)."""
    x = (sf.s - sf.width / 2) / (sf.width / 2)
    y = (sf.z - (sf.z0 + sf.z1) / 2) / ((sf.z1 - sf.z0) / 2)
    return x, y


def _prohibitory(sf: Surface, cond: Condition) -> Shade:
    x, y = _plate(sf)
    r = np.hypot(x, y)
    bar = (np.abs(y) < 0.18) & (np.abs(x) < 0.55)
    albedo = np.where((r > 0.72)[:, None], RED, np.where(bar[:, None], F32(0.1), WHITE))
    return _shade(r < 1.0, albedo)


def _warning(sf: Surface, cond: Condition) -> Shade:
    x, y = _plate(sf)
    outline = (y > -0.8) & (np.abs(x) < (0.95 - y) * 0.55)
    inside = (y > -0.55) & (np.abs(x) < (0.62 - y) * 0.5)
    return _shade(outline, np.where(inside[:, None], WHITE, RED))


def _info(sf: Surface, cond: Condition) -> Shade:
    x, y = _plate(sf)
    symbol = (np.abs(x) < 0.25) & (np.abs(y) < 0.6)
    return _shade((np.abs(x) < 0.95) & (np.abs(y) < 0.95), np.where(symbol[:, None], WHITE, BLUE))


def sign(sf: Surface, cond: Condition) -> Shade:
    """Traffic-sign plates (retro-reflective in headlights): prohibitory, warning, info."""
    shade = _per_case(sf, cond, sf.col(Kind.SIGN, "shape"), (_prohibitory, _warning, _info))
    shade.emission = shade.albedo * F32(0.3 * cond.headlights)
    return shade


def traffic_light(sf: Surface, cond: Condition) -> Shade:
    """Traffic-light heads (SignSymbol): a dark box with one of three lamps on."""
    x = sf.s - sf.width / 2
    y = (sf.z - sf.z0) / (sf.z1 - sf.z0)
    slot = np.clip(np.floor(y * 3), 0, 2)
    lens = np.hypot(x, (np.mod(y * 3, 1.0) - 0.5) * (sf.z1 - sf.z0) / 3) < 0.11
    on = lens & (slot == 2 - sf.col(Kind.TRAFFIC_LIGHT, "phase"))
    colours = np.array([[0.1, 0.9, 0.3], [1.0, 0.7, 0.1], [1.0, 0.12, 0.1]], F32)
    lamp_rgb = colours[slot.astype(int)]
    albedo = np.where(lens[:, None], np.where(on[:, None], lamp_rgb, F32(0.15)), sf.colour)
    emission = np.where(on[:, None], lamp_rgb * F32(0.6 + 1.2 * cond.lamps), F32(0))
    return _shade(np.ones(len(sf.s), bool), albedo, emission * np.ones((1, 3), F32))


# ------------------------------------------------------------------ vehicles, people
TYRE_RGB = np.array([0.05, 0.05, 0.05], F32)


def _car_body(sf: Surface) -> np.ndarray:
    """Paint, a little lighter towards the top where it reflects the sky."""
    return sf.colour * (0.85 + 0.25 * np.clip(sf.z - 0.5, 0, 1))[:, None]


def _car_side(sf: Surface, cond: Condition) -> Shade:
    """Side profile: body, glasshouse, wheels with hubs."""
    k = Kind.CAR
    length, roof = sf.col(k, "length"), sf.z1
    xb = np.where(sf.col(k, "front_at_s0") > 0, sf.width - sf.s, sf.s)  # from the back
    body = (sf.z > 0.28) & (sf.z < 0.98) & (xb > 0.03) & (xb < length - 0.03)
    hz = np.clip((sf.z - 0.98) / (roof - 0.98), 0, 1)
    cabin = (sf.z >= 0.98) & (xb > (0.2 + 0.1 * hz) * length) & (xb < (0.78 - 0.2 * hz) * length)
    glass = cabin & (sf.z < roof - 0.07) & (sf.z > 1.03)
    wheel = np.minimum(
        np.hypot(xb - 0.19 * length, sf.z - 0.33), np.hypot(xb - 0.81 * length, sf.z - 0.33)
    )
    albedo = np.where(glass[:, None], GLASS_RGB * 0.6, _car_body(sf))
    albedo = np.where((wheel < 0.33)[:, None], TYRE_RGB, albedo)
    albedo = np.where((wheel < 0.15)[:, None], F32(0.55), albedo)
    return _shade(body | cabin | (wheel < 0.33), albedo)


def _car_end(sf: Surface, cond: Condition, front: bool) -> Shade:
    """Front or back view: body, windscreen, tyres, plate, head or tail lights."""
    x = sf.s / sf.width
    hz = np.clip((sf.z - 0.98) / (sf.z1 - 0.98), 0, 1)
    body = (sf.z > 0.26) & (sf.z < 0.98) & (np.abs(x - 0.5) < 0.5 - 0.04 * (sf.z > 0.9))
    cabin = (sf.z >= 0.98) & (np.abs(x - 0.5) < 0.42 - 0.1 * hz)
    tyre = (sf.z <= 0.26) & ((x < 0.2) | (x > 0.8))
    lamp = (np.abs(sf.z - 0.72) < 0.09) & (np.abs(np.abs(x - 0.5) - 0.36) < 0.09)
    plate = (np.abs(sf.z - 0.45) < 0.06) & (np.abs(x - 0.5) < 0.12)
    lamp_rgb, glow = (
        (np.array([0.9, 0.9, 0.85], F32), np.array([3.0, 2.85, 2.4], F32))
        if front
        else (np.array([0.65, 0.05, 0.05], F32), np.array([1.2, 0.12, 0.06], F32))
    )
    albedo = np.where((cabin & (sf.z < sf.z1 - 0.07))[:, None], GLASS_RGB * 0.6, _car_body(sf))
    albedo = np.where(tyre[:, None], TYRE_RGB, albedo)
    albedo = np.where(lamp[:, None], lamp_rgb, albedo)
    albedo = np.where(plate[:, None], F32(0.92), albedo)
    on = lamp & (sf.col(Kind.CAR, "lights") > 0)
    emission = np.where(on[:, None], glow * F32(cond.headlights), F32(0))
    return _shade(body | cabin | tyre, albedo, emission)


def car(sf: Surface, cond: Condition) -> Shade:
    """Cars as boxes: side faces with a profile, front/back faces with lights."""
    front = partial(_car_end, front=True)
    back = partial(_car_end, front=False)
    return _per_case(sf, cond, sf.col(Kind.CAR, "face"), (_car_side, front, back))


def _segment_distance(x, y, a, b) -> np.ndarray:
    """Distance of points (x, y) to the segment a→b (2-tuples of scalars)."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    t = np.clip(((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy), 0, 1)
    return np.hypot(x - ax - t * dx, y - ay - t * dy)


def pedestrian(sf: Surface, cond: Condition) -> Shade:
    """A standing or walking person: head, torso and arms, legs (class Pedestrian)."""
    k = Kind.PEDESTRIAN
    h = sf.z1
    x = (sf.s - sf.width / 2) / (sf.width / 2)
    y = sf.z / h
    head = np.hypot(x * sf.width / 2, (y - 0.925) * h) < 0.115
    torso = (y > 0.5) & (y < 0.86) & (np.abs(x) < 0.46 + 0.1 * (y - 0.5) / 0.36)
    arms = (y > 0.47) & (y < 0.84) & (np.abs(x) > 0.5) & (np.abs(x) < 0.78)
    stride = 0.45 * hash01(1, 2, sf.seed)
    legs = (y <= 0.5) & (np.abs(np.abs(x) - 0.2 - stride * (0.5 - y)) < 0.17)
    trousers = np.stack([sf.col(k, "r2"), sf.col(k, "g2"), sf.col(k, "b2")], axis=1)
    skin = sf.col(k, "skin")[:, None] * np.array([0.95, 0.75, 0.62], F32)
    albedo = np.where(head[:, None], skin, np.where(legs[:, None], trousers, sf.colour))
    albedo = np.where((head & (y > 0.955))[:, None], F32(0.12), albedo)  # hair
    albedo = np.where((arms & (y < 0.52))[:, None], skin, albedo)  # hands
    albedo = np.where((legs & (y < 0.035))[:, None], F32(0.08), albedo)  # shoes
    return _shade(head | torso | arms | legs, albedo)


_BIKE_FRAME = (
    ((-0.52, 0.34), (-0.12, 0.92)),
    ((-0.12, 0.92), (0.0, 0.36)),
    ((0.0, 0.36), (-0.52, 0.34)),
    ((0.0, 0.36), (0.38, 0.92)),
    ((-0.12, 0.92), (0.38, 0.92)),
    ((0.38, 0.92), (0.52, 0.34)),
)
_RIDER = (
    ((-0.12, 1.0), (0.16, 1.45), 0.15),
    ((0.16, 1.42), (0.38, 0.98), 0.05),
    ((-0.1, 1.0), (0.12, 0.68), 0.08),
    ((0.12, 0.68), (0.02, 0.38), 0.07),
)


def cyclist(sf: Surface, cond: Condition) -> Shade:
    """A rider on a bicycle seen from the side (rider and bicycle are both Bicyclist)."""
    k = Kind.CYCLIST
    x = (sf.s - sf.width / 2) * sf.col(k, "facing")
    z = sf.z
    thin = _thin(0.03, sf.px)
    wheel = np.minimum(
        np.abs(np.hypot(x + 0.52, z - 0.34) - 0.32), np.abs(np.hypot(x - 0.52, z - 0.34) - 0.32)
    )
    tyres = wheel < _thin(0.035, sf.px)
    frame = np.min([_segment_distance(x, z, a, b) for a, b in _BIKE_FRAME], axis=0) < thin
    body = np.min([_segment_distance(x, z, a, b) - r for a, b, r in _RIDER], axis=0) < 0
    head = np.hypot(x - 0.24, z - 1.6) < 0.12
    bike_rgb = np.stack([sf.col(k, "r2"), sf.col(k, "g2"), sf.col(k, "b2")], axis=1)
    albedo = np.where(tyres[:, None], F32(0.06), bike_rgb)
    albedo = np.where(body[:, None], sf.colour, albedo)
    albedo = np.where(head[:, None], np.array([0.85, 0.85, 0.2], F32), albedo)  # helmet
    return _shade(tyres | frame | body | head, albedo)


SHADERS: dict[Kind, Callable[[Surface, Condition], Shade]] = {
    Kind.FACADE: facade,
    Kind.WALL: wall,
    Kind.SHOP_SIGN: shop_sign,
    Kind.FENCE: fence,
    Kind.HEDGE: hedge,
    Kind.TREE: tree,
    Kind.POLE: pole,
    Kind.SIGN: sign,
    Kind.TRAFFIC_LIGHT: traffic_light,
    Kind.CAR: car,
    Kind.PEDESTRIAN: pedestrian,
    Kind.CYCLIST: cyclist,
}


# ---------------------------------------------------------------------------- ground
@dataclass
class GroundShade:
    """Ground pixels: class (Road or Pavement), albedo and how mirror-like they are when wet."""

    labels: np.ndarray
    albedo: np.ndarray
    gloss: np.ndarray


def _nearest_line(v: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """Signed offset of coordinates ``v`` from the nearest of the street ``lines``."""
    d = v[:, None] - lines[None, :]
    return np.take_along_axis(d, np.abs(d).argmin(axis=1)[:, None], axis=1)[:, 0]


def _markings(
    along: np.ndarray, across: np.ndarray, cross: np.ndarray, rh: float, px: np.ndarray
) -> np.ndarray:
    """Paint on a street: dashed centre line, parking-lane lines and zebra crossings."""
    centre = (np.abs(across) < _thin(0.07, px)) & (np.mod(along, 6.0) < 3.0)
    lane = np.abs(np.abs(across) - 3.3) < _thin(0.06, px)
    zebra = (np.abs(cross) - rh > 1.0) & (np.abs(cross) - rh < 4.0) & (np.abs(across) < rh - 1.2)
    zebra &= np.mod(across, 1.0) < 0.5
    return (centre | lane) & (np.abs(cross) > rh + 4.0) | zebra


def _asphalt(x: np.ndarray, y: np.ndarray, paint: np.ndarray) -> np.ndarray:
    grain = 0.85 + 0.3 * fractal_noise(x * 0.35, y * 0.35, 41, 3)
    return np.where(paint[:, None], F32(0.86), np.array([0.36, 0.36, 0.38], F32) * grain[:, None])


def _pavement(x: np.ndarray, y: np.ndarray, px: np.ndarray, kerb_d: np.ndarray) -> np.ndarray:
    """Paving slabs with joints (visible close up) and a lighter kerb stone."""
    joints = ((np.mod(x, 0.6) < 0.05) | (np.mod(y, 0.6) < 0.05)) & (px < 0.06)
    shade = np.where(joints, 0.85, 0.95 + 0.1 * value_noise(x, y, 43))
    slabs = np.array([0.62, 0.59, 0.55], F32) * shade[:, None]
    return np.where((kerb_d < 0.25)[:, None], np.array([0.72, 0.72, 0.70], F32), slabs)


def _snow_cover(x: np.ndarray, y: np.ndarray, road: np.ndarray, across: np.ndarray) -> np.ndarray:
    """White ground with grey slush where the wheels of each lane run."""
    track = road & (np.abs(np.abs(np.abs(across) - LANE_TRACK) - 0.75) < 0.2)
    slush = np.array([0.6, 0.6, 0.62], F32) * (0.8 + 0.3 * value_noise(x * 2, y * 2, 47))[:, None]
    white = SNOW_RGB * (0.96 + 0.06 * value_noise(x * 1.5, y * 1.5, 45))[:, None]
    return np.where(track[:, None], slush, white)


def ground(
    x: np.ndarray, y: np.ndarray, px: np.ndarray, streets: Streets, cond: Condition
) -> GroundShade:
    """Road (asphalt, markings) inside ``road_half`` of a street line, pavement elsewhere."""
    rh = streets.road_half
    dx, dy = _nearest_line(x, streets.xs), _nearest_line(y, streets.ys)
    on_ns, on_ew = np.abs(dx) < rh, np.abs(dy) < rh
    road = on_ns | on_ew
    paint = (on_ew & ~on_ns & _markings(x, dy, dx, rh, px)) | (
        on_ns & ~on_ew & _markings(y, dx, dy, rh, px)
    )
    kerb_d = np.minimum(np.abs(dx), np.abs(dy)) - rh
    albedo = np.where(road[:, None], _asphalt(x, y, paint), _pavement(x, y, px, kerb_d))
    if cond.snow > 0:
        cover = _snow_cover(x, y, road, np.where(on_ew & ~on_ns, dy, dx))
        albedo = _mix(albedo, cover, cond.snow)
    puddles = value_noise(x * 0.3, y * 0.3, 49) > 0.6
    gloss = np.where(road, 0.35 + 0.5 * puddles, 0.18) * cond.wet
    albedo = albedo * (1 - 0.4 * cond.wet * np.where(road, 1.0, 0.4))[:, None]
    labels = np.where(road, P.ROAD, P.PAVEMENT).astype(np.uint8)
    return GroundShade(labels, albedo.astype(F32), gloss.astype(F32))
