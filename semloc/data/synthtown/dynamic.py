"""Objects that differ between traversals: parked cars, pedestrians, cyclists, traffic, change.

Static structure (buildings, trees, furniture) is fixed by the city seed. What a
second drive through the same streets sees differently is drawn here:
- per traversal (from the traversal's generator): which parking spots are taken and
  by which cars, where pedestrians walk, where cyclists ride;
- per frame (from the frame's generator): moving traffic ahead and oncoming;
- long-term change (months later): repainted facades, changed, removed and new
  shop signs, a few felled trees.
"""

from __future__ import annotations

import numpy as np

from semloc.data.synthtown.objects import Kind, ObjectBuilder, ObjectTable, oriented, slots
from semloc.data.synthtown.styles import COLOURS
from semloc.data.synthtown.world import World

LANE_OFFSET_M = 1.7  # lane centre from the road centreline
CYCLIST_OFFSET_M = 2.9
CYCLISTS_PER_M = 1 / 250


def _colour(rng: np.random.Generator, palette: str) -> np.ndarray:
    options = COLOURS[palette]
    base = np.asarray(options[int(rng.integers(len(options)))])
    return np.clip(base + rng.uniform(-0.03, 0.03, 3), 0, 1)


def add_car(b: ObjectBuilder, centre, yaw: float, rng: np.random.Generator, lights: bool) -> None:
    """A car: four vertical faces (sides, front, back) around ``centre``, facing ``yaw``."""
    length, width = rng.uniform(3.9, 4.7), rng.uniform(1.72, 1.86)
    height = rng.uniform(1.38, 1.55)
    f = np.array([np.cos(yaw), np.sin(yaw)])
    r = np.array([f[1], -f[0]])
    c = np.asarray(centre, dtype=np.float64)
    fr, fl = c + f * length / 2 + r * width / 2, c + f * length / 2 - r * width / 2
    br, bl = c - f * length / 2 + r * width / 2, c - f * length / 2 - r * width / 2
    colour, seed = _colour(rng, "car"), float(rng.integers(1, 1 << 24))
    faces = ((br, fr, r, 0), (bl, fl, -r, 0), (fl, fr, f, 1), (bl, br, -f, 2))
    for p, q, outward, face in faces:
        p0, p1 = oriented(p, q, outward)
        front_at_s0 = float(face == 0 and np.allclose(p0, fr if outward @ r > 0 else fl))
        b.quad(
            Kind.CAR,
            p0,
            p1,
            0.0,
            height,
            colour,
            seed,
            face=face,
            length=length,
            front_at_s0=front_at_s0,
            lights=float(lights),
        )


def traversal_objects(world: World, rng: np.random.Generator, density: float = 1.0) -> ObjectTable:
    """Parked cars, pedestrians and cyclists of one traversal."""
    b = ObjectBuilder()
    for x, y, yaw, occupancy in world.city.parking:
        if rng.random() < occupancy * density:
            shift = rng.normal(0, 0.3)  # along the kerb
            centre = (x + shift * np.cos(yaw), y + shift * np.sin(yaw))
            flip = np.pi if rng.random() < 0.3 else 0.0
            add_car(b, centre, yaw + flip + rng.normal(0, 0.02), rng, False)
    for x0, y0, x1, y1, per_m in world.city.walkways:
        d = np.array([x1 - x0, y1 - y0])
        length = float(np.hypot(*d))
        inward = np.array([-d[1], d[0]]) / length
        for a in rng.uniform(0, 1, rng.poisson(length * per_m * density)):
            pos = np.array([x0, y0]) + a * d + rng.uniform(-1.3, 1.3) * inward
            _pedestrian(b, pos, rng)
    route = world.route
    for s in rng.uniform(0, route.length, rng.poisson(route.length * CYCLISTS_PER_M * density)):
        direction = 1.0 if rng.random() < 0.6 else -1.0
        xy, _ = route.pose(s, direction * CYCLIST_OFFSET_M)
        _cyclist(b, xy, direction, rng)
    return b.build()


def _pedestrian(b: ObjectBuilder, pos, rng: np.random.Generator) -> None:
    height = rng.uniform(1.55, 1.92)
    top, bottom = _colour(rng, "clothes"), _colour(rng, "clothes")
    b.sprite(
        Kind.PEDESTRIAN,
        pos,
        0.62 * height / 1.75,
        0.0,
        height,
        top,
        float(rng.integers(1, 1 << 24)),
        r2=bottom[0],
        g2=bottom[1],
        b2=bottom[2],
        skin=rng.uniform(0.35, 0.9),
    )


def _cyclist(b: ObjectBuilder, pos, direction: float, rng: np.random.Generator) -> None:
    top, bike = _colour(rng, "clothes"), _colour(rng, "car")
    b.sprite(
        Kind.CYCLIST,
        pos,
        1.75,
        0.0,
        1.75,
        top,
        float(rng.integers(1, 1 << 24)),
        r2=bike[0],
        g2=bike[1],
        b2=bike[2],
        facing=direction,
    )


def frame_traffic(
    world: World, s: float, direction: float, rng: np.random.Generator, density: float = 1.0
) -> ObjectTable:
    """Moving cars near a camera at route position ``s`` driving along ``direction`` (±1)."""
    b = ObjectBuilder()
    route = world.route
    for lane, p, dist in ((1.0, 0.45, (11.0, 60.0)), (-1.0, 0.6, (8.0, 90.0))):
        for _ in range(2):
            if rng.random() >= p * density:
                continue
            s_car = s + direction * rng.uniform(*dist)
            if not route.closed and not 0 <= s_car <= route.length:
                continue
            xy, yaw = route.pose(s_car, lane * direction * LANE_OFFSET_M + rng.normal(0, 0.15))
            heading = yaw + (0.0 if lane * direction > 0 else np.pi)
            add_car(b, xy, float(heading), rng, True)
    return b.build()


def long_term_changes(
    objects: ObjectTable, rng: np.random.Generator, palette: str = "andalusia"
) -> ObjectTable:
    """The city months later: ~30 % of buildings repainted, shop signs changed, removed or
    recoloured, some fences repainted and a few trees felled."""
    out = objects.copy()
    rgb = slice(0, 3)
    seed = slots(Kind.FACADE).seed
    facades = out.kind == Kind.FACADE
    buildings = np.unique(out.params[facades, seed])
    repaint = buildings[rng.random(len(buildings)) < 0.3]
    for bseed in repaint:
        rows = facades & (out.params[:, seed] == bseed)
        out.params[rows, rgb] = _colour(rng, palette)
    signs = np.flatnonzero(out.kind == Kind.SHOP_SIGN)
    changed = signs[rng.random(len(signs)) < 0.4]
    for row in changed:
        out.params[row, rgb] = _colour(rng, "shop")
        out.params[row, slots(Kind.SHOP_SIGN).text_seed] = rng.integers(1, 1 << 24)
    fences = np.flatnonzero(out.kind == Kind.FENCE)
    for row in fences[rng.random(len(fences)) < 0.15]:
        out.params[row, rgb] = _colour(rng, "fence")
    keep = np.ones(len(out), dtype=bool)
    keep[signs[rng.random(len(signs)) < 0.2]] = False
    trees = np.flatnonzero(out.kind == Kind.TREE)
    keep[trees[rng.random(len(trees)) < 0.05]] = False
    return out.subset(keep)
