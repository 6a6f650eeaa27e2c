"""Procedural city layout: a street grid, blocks of lots, buildings and street furniture.

The city is a grid of streets (east-west and north-south lines at random block
spacings). Every block draws a :class:`~semloc.data.synthtown.styles.Style`; along
each of its four sides the lots (buildings with setbacks, side yards, front fences,
walls and hedges, garden trees, or park land) follow that style, and the pavement
carries street trees, street lights, traffic signs and traffic lights. Parking
spots along the kerbs and pavement walkways are recorded for the per-traversal
dynamic objects. Everything is drawn from one seeded generator, so a seed fixes
the city.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semloc.data.synthtown.objects import Kind, ObjectBuilder, ObjectTable, oriented
from semloc.data.synthtown.styles import COLOURS, STYLES, Style

SHOP_GROUND_H = 4.0  # storey height of a shop ground floor (m); shop signs sit below it
CORNER_CLEARANCE = 16.0  # lots of north-south sides keep clear of the corner buildings
REGULAR_OCCUPANCY, CASUAL_OCCUPANCY = 0.88, 0.08  # chance a parking spot is taken on a drive


@dataclass(frozen=True)
class CitySpec:
    """Size and character of a city (lengths in metres)."""

    blocks: tuple[int, int] = (3, 2)  # blocks (east-west, north-south) enclosed by the route grid
    margin: int = 1  # extra blocks around the route grid, so every street has two sides
    block_m: tuple[float, float] = (70.0, 105.0)
    styles: tuple[tuple[str, float], ...] = (
        ("downtown", 0.25),
        ("residential", 0.3),
        ("avenue", 0.2),
        ("park", 0.12),
        ("industrial", 0.13),
    )
    palette: str = "andalusia"  # facade colours of styles without their own palette
    brick: float = 0.1  # extra weight of brick texture on facades
    side_mix: float = 0.3  # probability that a block side takes another style than its block
    palms: float = 1.0  # weight of palms among tree species (0: no palms)
    road_half: float = 5.5
    pavement: float = 3.5


@dataclass(frozen=True)
class Streets:
    """The street grid: road where a point is within ``road_half`` of a street line."""

    xs: np.ndarray  # x of the north-south streets
    ys: np.ndarray  # y of the east-west streets
    road_half: float
    pavement: float


@dataclass
class City:
    """A generated city: streets, static primitives and anchors for dynamic objects."""

    streets: Streets
    objects: ObjectTable
    lamps: np.ndarray  # (n, 3) street-light heads (x, y, z)
    parking: np.ndarray  # (n, 4) spot x, y, yaw (rad), probability it is taken on a drive
    walkways: np.ndarray  # (n, 5) pavement segment x0, y0, x1, y1, pedestrians per metre


@dataclass(frozen=True)
class Side:
    """One side of a block: ``origin`` + a·``along`` + d·``inward`` (d < 0 is the street side)."""

    origin: np.ndarray
    along: np.ndarray
    inward: np.ndarray
    length: float
    lots: tuple[float, float]  # the along-side range where lots are placed

    def point(self, a, d) -> np.ndarray:
        """World point(s) at along-side ``a`` and depth ``d`` (arrays broadcast)."""
        a, d = np.asarray(a, dtype=np.float64), np.asarray(d, dtype=np.float64)
        return self.origin + a[..., None] * self.along + d[..., None] * self.inward


@dataclass
class _Collector:
    """Everything a city generator accumulates besides the primitives."""

    builder: ObjectBuilder = field(default_factory=ObjectBuilder)
    lamps: list = field(default_factory=list)
    parking: list = field(default_factory=list)
    walkways: list = field(default_factory=list)


def _choice(rng: np.random.Generator, options, weights=None):
    weights = None if weights is None else np.asarray(weights, dtype=np.float64)
    idx = rng.choice(len(options), p=None if weights is None else weights / weights.sum())
    return options[int(idx)]


def _jitter(rng: np.random.Generator, colour, amount: float = 0.04) -> np.ndarray:
    return np.clip(np.asarray(colour) + rng.uniform(-amount, amount, 3), 0.0, 1.0)


def _seed(rng: np.random.Generator) -> float:
    return float(rng.integers(1, 1 << 24))


def build_city(spec: CitySpec, rng: np.random.Generator) -> City:
    """Generate the whole city of ``spec`` from ``rng``."""
    n_x = spec.blocks[0] + 2 * spec.margin
    n_y = spec.blocks[1] + 2 * spec.margin
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*spec.block_m, n_x))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*spec.block_m, n_y))])
    streets = Streets(xs, ys, spec.road_half, spec.pavement)
    out = _Collector()
    inset = spec.road_half + spec.pavement
    for i in range(n_x):
        for j in range(n_y):
            rect = (xs[i] + inset, xs[i + 1] - inset, ys[j] + inset, ys[j + 1] - inset)
            _block(out, rect, spec, rng)
    return City(
        streets=streets,
        objects=out.builder.build(),
        lamps=np.array(out.lamps, dtype=np.float64).reshape(-1, 3),
        parking=np.array(out.parking, dtype=np.float64).reshape(-1, 4),
        walkways=np.array(out.walkways, dtype=np.float64).reshape(-1, 5),
    )


def block_sides(rect: tuple[float, float, float, float]) -> list[Side]:
    """The four sides of a block rectangle (x0, x1, y0, y1), street side at negative depth."""
    x0, x1, y0, y1 = rect
    w, h = x1 - x0, y1 - y0
    c = min(CORNER_CLEARANCE, h / 3)
    e, n = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    return [
        Side(np.array([x0, y0]), e, n, w, (0.0, w)),
        Side(np.array([x1, y1]), -e, -n, w, (0.0, w)),
        Side(np.array([x0, y1]), -n, e, h, (c, h - c)),
        Side(np.array([x1, y0]), n, -e, h, (c, h - c)),
    ]


def _style(spec: CitySpec, rng, buildings_only: bool = False) -> Style:
    """A style drawn with the city's weights (optionally only styles with buildings)."""
    options = [(n, w) for n, w in spec.styles if STYLES[n].buildings or not buildings_only]
    names, weights = zip(*options, strict=True)
    return STYLES[_choice(rng, names, weights)]


def _block(out: _Collector, rect, spec: CitySpec, rng) -> None:
    """One block: a style, sometimes another one for a side, lots, furniture, backdrop."""
    style = _style(spec, rng)
    for side in block_sides(rect):
        side_style = style
        if style.buildings and rng.random() < spec.side_mix:
            side_style = _style(spec, rng, buildings_only=True)
        if side_style.buildings:
            _lots(out.builder, side, side_style, spec, rng)
        else:
            _park(out.builder, side, side_style, spec, rng)
        _street_furniture(out, side, side_style, spec, rng)
    if style.buildings:
        _backdrop(out.builder, rect, style, spec, rng)


# ------------------------------------------------------------------------ buildings
def _palette(style: Style, spec: CitySpec) -> tuple:
    return COLOURS[style.palette or spec.palette]


def _facade_look(style: Style, spec: CitySpec, rng) -> dict:
    textures = np.asarray(style.textures) + np.array([0.0, spec.brick, 0.0])
    texture = _choice(rng, (0, 1, 2), textures)
    colour = _choice(rng, COLOURS["brick"] if texture == 1 else _palette(style, spec))
    return {
        "colour": _jitter(rng, colour),
        "seed": _seed(rng),
        "floor_h": rng.uniform(2.9, 3.6),
        "win_w": rng.uniform(0.9, 1.6),
        "win_pitch": rng.uniform(2.4, 4.0),
        "texture": texture,
        "lit": float(np.clip(style.lit + rng.normal(0, 0.12), 0.02, 0.9)),
    }


def _box(b: ObjectBuilder, corners: np.ndarray, height: float, look: dict, ground: int) -> None:
    """A building box from 4 footprint corners (front-left, front-right, back-right, back-left)."""
    centre = corners.mean(axis=0)
    for k in range(4):
        p0, p1 = corners[k], corners[(k + 1) % 4]
        mid = (p0 + p1) / 2
        q0, q1 = oriented(p0, p1, mid - centre)
        b.quad(
            Kind.FACADE,
            q0,
            q1,
            0.0,
            height,
            look["colour"],
            look["seed"],
            floor_h=look["floor_h"],
            win_w=look["win_w"],
            win_pitch=look["win_pitch"],
            ground=ground if k == 0 else 0,
            texture=look["texture"],
            s0=_grid_offset(look["seed"], k),
            lit=look["lit"],
        )


def _grid_offset(seed: float, face: int) -> float:
    """Window-grid offset of a face, derived from the building seed (no extra random draws)."""
    return (seed * 0.618 + face * 1.3) % 2.0


def _building(
    b: ObjectBuilder, side: Side, a0: float, a1: float, style: Style, spec: CitySpec, rng
) -> float:
    """Place one building on lot [a0, a1]; returns its setback."""
    setback = rng.uniform(*style.setback)
    depth = rng.uniform(*style.depth)
    height = rng.uniform(*style.height)
    look = _facade_look(style, spec, rng)
    shop = rng.random() < style.shop
    ground = 1 if shop else (2 if rng.random() < 0.6 else 0)
    corners = np.stack(
        [
            side.point(a0, setback),
            side.point(a1, setback),
            side.point(a1, setback + depth),
            side.point(a0, setback + depth),
        ]
    )
    _box(b, corners, max(height, SHOP_GROUND_H + 1.5 if shop else 3.0), look, ground)
    if shop:
        _shop_signs(b, side, a0, a1, setback, rng)
    return setback


def _shop_signs(b: ObjectBuilder, side: Side, a0: float, a1: float, setback: float, rng) -> None:
    n_shops = 1 if a1 - a0 < 11 else 2
    edges = np.linspace(a0, a1, n_shops + 1)
    for s0, s1 in zip(edges[:-1], edges[1:], strict=True):
        margin = rng.uniform(0.4, 1.2)
        if s1 - s0 - 2 * margin < 1.5 or rng.random() < 0.15:
            continue
        p0 = side.point(s0 + margin, setback - 0.15)
        p1 = side.point(s1 - margin, setback - 0.15)
        q0, q1 = oriented(p0, p1, -side.inward)
        z0 = SHOP_GROUND_H - rng.uniform(1.2, 1.4)
        colour = _choice(rng, COLOURS["shop"])
        b.quad(
            Kind.SHOP_SIGN,
            q0,
            q1,
            z0,
            z0 + rng.uniform(0.5, 0.8),
            colour,
            _seed(rng),
            text_seed=_seed(rng),
        )


def _boundary(
    b: ObjectBuilder, side: Side, a0: float, a1: float, style: Style, spec: CitySpec, rng
) -> None:
    """A front fence, wall or hedge along [a0, a1] with a gate gap in the middle."""
    kind = _choice(rng, (Kind.FENCE, Kind.WALL, Kind.HEDGE), np.asarray(style.boundary) + 1e-9)
    gate = 1.2 if a1 - a0 > 4 else 0.0
    mid = (a0 + a1) / 2
    if kind == Kind.FENCE:
        height, colour = rng.uniform(1.0, 1.7), _choice(rng, COLOURS["fence"])
        extra = {"style": _choice(rng, (0, 1, 2), (0.55, 0.25, 0.2))}
    elif kind == Kind.WALL:
        height, colour = rng.uniform(0.9, 2.1), _choice(rng, _palette(style, spec))
        extra = {"texture": _choice(rng, (0, 1), (0.7, 0.3))}
    else:
        height, colour, extra = rng.uniform(1.0, 1.8), (0.16, 0.34, 0.14), {}
    seed = _seed(rng)
    for s0, s1 in ((a0, mid - gate / 2), (mid + gate / 2, a1)):
        if s1 - s0 > 0.2:
            b.quad(
                kind,
                side.point(s0, 0.2),
                side.point(s1, 0.2),
                0.0,
                height,
                _jitter(rng, colour),
                seed,
                True,
                **extra,
            )


def _lots(b: ObjectBuilder, side: Side, style: Style, spec: CitySpec, rng) -> None:
    """Fill the lot range of a side with buildings, side yards and front boundaries."""
    if style.walls:
        _industrial(b, side, style, spec, rng)
        return
    a, end = side.lots
    while end - a > 4.0:
        w = min(rng.uniform(*style.width), end - a)
        if end - a - w < style.width[0] * 0.6:
            w = end - a
        setback = _building(b, side, a, a + w, style, spec, rng)
        if setback > 1.5 and rng.random() < sum(style.boundary):
            _boundary(b, side, a, a + w, style, spec, rng)
        if setback > 3.0 and rng.random() < style.garden_tree:
            _tree(b, side.point(a + rng.uniform(1, w - 1), setback / 2), style, spec, rng)
        a += w
        if rng.random() < style.gap and end - a > 10:
            g = rng.uniform(*style.gap_width)
            if rng.random() < sum(style.boundary):
                _boundary(b, side, a, a + g, style, spec, rng)
            a += g


def _industrial(b: ObjectBuilder, side: Side, style: Style, spec: CitySpec, rng) -> None:
    """Perimeter walls with fenced gates, warehouses behind them."""
    a, end = side.lots
    while end - a > 6.0:
        w = min(rng.uniform(*style.width), end - a)
        _building(b, side, a, a + w, style, spec, rng)
        a += w + rng.uniform(0, 6)
    a, end = 0.0, side.length
    height = rng.uniform(2.2, 3.4)
    colour = _jitter(rng, _choice(rng, COLOURS["industrial"]))
    seed = _seed(rng)
    while a < end:
        w = min(rng.uniform(25, 50), end - a)
        gate = min(6.0, w / 3)
        b.quad(
            Kind.WALL,
            side.point(a, 0.2),
            side.point(a + w - gate, 0.2),
            0.0,
            height,
            colour,
            seed,
            True,
            texture=0,
        )
        b.quad(
            Kind.FENCE,
            side.point(a + w - gate, 0.2),
            side.point(a + w, 0.2),
            0.0,
            2.0,
            (0.45, 0.46, 0.47),
            seed,
            True,
            style=2,
        )
        a += w


def _backdrop(b: ObjectBuilder, rect, style: Style, spec: CitySpec, rng) -> None:
    """A large block-interior building, seen through gaps and above low houses."""
    x0, x1, y0, y1 = rect
    inset = 18.0
    if x1 - x0 < 2 * inset + 10 or y1 - y0 < 2 * inset + 10:
        return
    corners = np.array(
        [
            [x0 + inset, y0 + inset],
            [x1 - inset, y0 + inset],
            [x1 - inset, y1 - inset],
            [x0 + inset, y1 - inset],
        ]
    )
    height = rng.uniform(style.height[1], style.height[1] + 12.0)
    _box(b, corners, height, _facade_look(style, spec, rng), 0)


# ------------------------------------------------------------------- green & furniture
def _tree(b: ObjectBuilder, centre, style: Style, spec: CitySpec, rng) -> None:
    weights = np.asarray(style.species) * (1.0, 1.0, spec.palms)
    species = _choice(rng, (0, 1, 2), weights if weights.sum() > 0 else (1.0, 0.0, 0.0))
    if species == 0:  # broadleaf
        r, height = rng.uniform(1.6, 3.0), rng.uniform(6.0, 11.0)
        crown_z, trunk, colour = rng.uniform(2.2, 3.4), rng.uniform(0.25, 0.4), (0.30, 0.48, 0.18)
    elif species == 1:  # conifer
        r, height = rng.uniform(1.3, 2.2), rng.uniform(7.0, 13.0)
        crown_z, trunk, colour = rng.uniform(1.0, 1.8), 0.3, (0.13, 0.30, 0.16)
    else:  # palm
        r, height = rng.uniform(2.2, 3.0), rng.uniform(7.0, 12.0)
        crown_z, trunk, colour = height - rng.uniform(2.2, 2.8), 0.35, (0.32, 0.50, 0.20)
    b.sprite(
        Kind.TREE,
        centre,
        2 * r,
        0.0,
        height,
        _jitter(rng, colour, 0.05),
        _seed(rng),
        species=species,
        crown_z=crown_z,
        trunk_w=trunk,
    )


def _park(b: ObjectBuilder, side: Side, style: Style, spec: CitySpec, rng) -> None:
    """Park land: a boundary along the whole side and trees scattered behind it."""
    _boundary(b, side, 0.0, side.length, style, spec, rng)
    n = rng.poisson(side.length / 9.0)
    for a, d in zip(rng.uniform(3, side.length - 3, n), rng.uniform(3.0, 24.0, n), strict=True):
        _tree(b, side.point(a, d), style, spec, rng)


def _street_furniture(out: _Collector, side: Side, style: Style, spec: CitySpec, rng) -> None:
    """Street lights, street trees, signs, traffic lights, parking spots and walkways."""
    b, kerb = out.builder, -spec.pavement
    lamps = np.arange(rng.uniform(4, 14), side.length - 2, rng.uniform(24, 32))
    for a in lamps:
        top = rng.uniform(5.5, 7.5)
        b.sprite(
            Kind.POLE,
            side.point(a, kerb + 0.5),
            0.7,
            0.0,
            top,
            (0.22, 0.23, 0.25),
            _seed(rng),
            lamp=1,
        )
        out.lamps.append((*side.point(a, kerb + 0.5), top - 0.3))
    if style.street_tree_spacing:
        for a in np.arange(rng.uniform(2, 8), side.length - 2, style.street_tree_spacing):
            if (
                rng.random() < style.street_tree_prob
                and np.min(np.abs(lamps - a), initial=99) > 2.5
            ):
                _tree(b, side.point(a + rng.normal(0, 0.3), kerb + 1.0), style, spec, rng)
    for a in rng.uniform(4, side.length - 4, rng.poisson(0.9)):
        _sign(b, side, a, kerb, rng)
    if rng.random() < 0.3:
        _sign(b, side, 1.5, kerb, rng)
    if style.shop > 0.3 and rng.random() < 0.5:
        centre = side.point(0.8, kerb + 0.4)
        b.sprite(Kind.POLE, centre, 0.14, 0.0, 3.6, (0.20, 0.20, 0.20), _seed(rng), lamp=0)
        b.sprite(
            Kind.TRAFFIC_LIGHT,
            side.point(0.8, kerb + 0.32),
            0.36,
            2.5,
            3.5,
            (0.12, 0.12, 0.12),
            _seed(rng),
            box_z=2.5,
            phase=rng.integers(0, 3),
        )
    yaw = float(np.arctan2(side.along[1], side.along[0]))
    for a in np.arange(8.0, side.length - 8.0, 5.6):
        # Most spots are either usually taken (residents) or usually free.
        usual = REGULAR_OCCUPANCY if rng.random() < style.parking else CASUAL_OCCUPANCY
        out.parking.append((*side.point(a, kerb - 1.1), yaw, usual))
    p0, p1 = side.point(0.0, kerb / 2), side.point(side.length, kerb / 2)
    out.walkways.append((*p0, *p1, style.pedestrians))


def _sign(b: ObjectBuilder, side: Side, a: float, kerb: float, rng) -> None:
    """A traffic sign: a grey pole (Pole) and a plate (SignSymbol) just in front of it."""
    shape = _choice(rng, (0, 1, 2), (0.45, 0.3, 0.25))
    size = rng.uniform(0.6, 0.8)
    plate_z = rng.uniform(2.2, 2.7)
    seed = _seed(rng)
    b.sprite(
        Kind.POLE,
        side.point(a, kerb + 0.35),
        0.09,
        0.0,
        plate_z + size / 2,
        (0.55, 0.56, 0.58),
        seed,
        lamp=0,
    )
    b.sprite(
        Kind.SIGN,
        side.point(a, kerb + 0.28),
        size,
        plate_z - size / 2,
        plate_z + size / 2,
        (0.8, 0.1, 0.1),
        seed,
        shape=shape,
        plate_z=plate_z,
        plate_size=size,
    )
