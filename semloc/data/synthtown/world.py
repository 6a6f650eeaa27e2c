"""A SynthTown world: a generated city, the route driven through it and its geo-reference.

The route is a polyline through street-grid intersections (a loop or an open path
with turns). Corners are rounded by smoothing the centreline, as a car turns; a
camera pose is a position along the route (arc length ``s``) plus a lateral offset
(positive to the right of the driving direction: Spain drives on the right).
Local metres (east, north) are converted to WGS84 around ``origin`` with
:func:`semloc.geo.enu_to_wgs84`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semloc.data.synthtown.layout import City, CitySpec, build_city
from semloc.geo import enu_to_wgs84

ROUTE_STEP_M = 0.5


@dataclass(frozen=True)
class WorldSpec:
    """City parameters, the route as route-grid node indices, and where on Earth it lies."""

    city: CitySpec
    route: tuple[tuple[int, int], ...]  # (i, j) intersections, 0..blocks, without margin
    closed: bool
    origin: tuple[float, float]  # (lat, lon) degrees of the route's bounding-box centre
    seed_offset: int = 0  # distinguishes independent cities generated from one seed
    turn_radius_m: float = 7.0


class Route:
    """Arc-length parametrised, corner-smoothed route centreline."""

    def __init__(self, nodes: np.ndarray, closed: bool, turn_radius_m: float = 7.0):
        nodes = np.asarray(nodes, dtype=np.float64)
        if closed:
            nodes = np.vstack([nodes, nodes[:1]])
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(nodes, axis=0).T))])
        self.length, self.closed = float(cum[-1]), closed
        n = max(int(round(self.length / ROUTE_STEP_M)), 1)
        self._step = self.length / n
        s = np.arange(n if closed else n + 1) * self._step
        raw = np.stack([np.interp(s, cum, nodes[:, k]) for k in range(2)], axis=1)
        from scipy.ndimage import uniform_filter1d  # here: presets import this module

        size = 2 * int(turn_radius_m / ROUTE_STEP_M) + 1
        xy = uniform_filter1d(raw, size=size, axis=0, mode="wrap" if closed else "nearest")
        tangent = (
            np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0) if closed else np.gradient(xy, axis=0)
        )
        self._xy = xy
        self._tangent = tangent / np.linalg.norm(tangent, axis=1, keepdims=True)

    def _index(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample indices bracketing arc lengths ``s`` and the interpolation weight."""
        pos = np.asarray(s, dtype=np.float64) / self._step
        n = len(self._xy)
        pos = np.mod(pos, n) if self.closed else np.clip(pos, 0, n - 1)
        i0 = np.floor(pos).astype(np.int64)
        i1 = (i0 + 1) % n if self.closed else np.minimum(i0 + 1, n - 1)
        return i0, i1, (pos - i0)[..., None]

    def pose(self, s, lateral=0.0) -> tuple[np.ndarray, np.ndarray]:
        """Position(s) (…, 2) and yaw (…, radians counter-clockwise from east) at arc length ``s``.

        ``lateral`` metres shift the position to the right of the driving direction.
        """
        i0, i1, f = self._index(s)
        xy = self._xy[i0] * (1 - f) + self._xy[i1] * f
        t = self._tangent[i0] * (1 - f) + self._tangent[i1] * f
        t = t / np.linalg.norm(t, axis=-1, keepdims=True)
        right = np.stack([t[..., 1], -t[..., 0]], axis=-1)
        xy = xy + np.asarray(lateral, dtype=np.float64)[..., None] * right
        return xy, np.arctan2(t[..., 1], t[..., 0])


@dataclass
class World:
    """A city, the route through it, and the geo-reference of its local metric frame."""

    spec: WorldSpec
    city: City
    route: Route
    centre: np.ndarray  # local (x, y) of ``spec.origin``

    def latlon(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) WGS84 lat/lon degrees of local (n, 2) east/north metres."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lat0, lon0 = self.spec.origin
        return enu_to_wgs84(xy[:, 0] - self.centre[0], xy[:, 1] - self.centre[1], lat0, lon0)


def build_world(spec: WorldSpec, seed: int) -> World:
    """Generate the city and route of ``spec``; the same (spec, seed) gives the same world."""
    rng = np.random.default_rng([seed, spec.seed_offset])
    city = build_city(spec.city, rng)
    m = spec.city.margin
    xs, ys = city.streets.xs, city.streets.ys
    nodes = np.array([(xs[i + m], ys[j + m]) for i, j in spec.route], dtype=np.float64)
    route = Route(nodes, spec.closed, spec.turn_radius_m)
    centre = (nodes.min(axis=0) + nodes.max(axis=0)) / 2
    return World(spec=spec, city=city, route=route, centre=centre)
