"""The 2.5D ray caster: one ray per image column, a z-buffer per pixel, exact labels.

For a pinhole camera at height ``h`` whose optical axis is horizontal, a point at
forward depth ``t`` and height ``z`` lies on row ``v = horizon - f (z - h) / t``
(pitch shifts ``horizon``). So per column the ray meets every vertical rectangle
(quad or camera-facing sprite) at one depth, covering one interval of rows, and
the ground plane is found per row (floor casting, ``t = f h / (v - horizon)``).
Each pixel takes the nearest primitive whose shader is opaque there (transparent
pixels fall through to the next one behind), else the ground or the sky. The same
decision writes the colour, the class (the class of the primitive's kind) and the
object id, so labels are pixel-exact by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semloc.data.synthtown.conditions import Condition
from semloc.data.synthtown.layout import Streets
from semloc.data.synthtown.lighting import Lighting, ShadowField, fog, sky, wet_reflections
from semloc.data.synthtown.objects import KIND_CLASS, Kind, ObjectTable, right_normal
from semloc.data.synthtown.post import camera_response
from semloc.data.synthtown.shaders import SHADERS, Surface, ground

NEAR_M = 0.3
FAR_M = 220.0
SKY_ID, GROUND_ID = -1, 0
MIN_PX = 1.0  # primitives projecting smaller than this (in height) are not drawn
SOLID_KINDS = (Kind.FACADE, Kind.WALL)  # opaque everywhere and standing on the ground


@dataclass(frozen=True)
class Camera:
    """Forward-looking pinhole camera; ``yaw`` counter-clockwise from east (radians)."""

    x: float
    y: float
    yaw: float
    height: float = 1.5
    width: int = 160
    rows: int = 120
    fov_deg: float = 70.0
    horizon: float | None = None  # image row of the horizon (default: the middle)

    @property
    def focal(self) -> float:
        """Focal length in pixels (square pixels)."""
        return self.width / 2 / np.tan(np.radians(self.fov_deg) / 2)

    @property
    def horizon_row(self) -> float:
        return self.rows / 2 if self.horizon is None else self.horizon

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def forward(self) -> np.ndarray:
        return np.array([np.cos(self.yaw), np.sin(self.yaw)])

    @property
    def right(self) -> np.ndarray:
        return np.array([np.sin(self.yaw), -np.cos(self.yaw)])

    def slopes(self) -> np.ndarray:
        """(W,) lateral slope of each column's ray (right per metre forward)."""
        return (np.arange(self.width) + 0.5 - self.width / 2) / self.focal

    def rays(self) -> np.ndarray:
        """(W, 2) ray directions with unit forward component (so ray parameter = depth)."""
        return self.forward[None, :] + self.slopes()[:, None] * self.right[None, :]


@dataclass
class Scene:
    """What a frame shows: primitives, the street grid and street-light positions."""

    objects: ObjectTable
    streets: Streets
    lamps: np.ndarray  # (n, 3)
    shadows: ShadowField | None = None  # sun shadows of the static city (sunny conditions)


@dataclass
class Frame:
    """A rendered image with its exact annotations.

    ``object_ids`` is row + 1 of the drawn primitive in ``scene.objects``,
    ``GROUND_ID`` (0) for the ground and ``SKY_ID`` (-1) for the sky.
    """

    rgb: np.ndarray  # (H, W, 3) uint8
    labels: np.ndarray  # (H, W) uint8 CamVid class ids
    object_ids: np.ndarray  # (H, W) int32
    depth: np.ndarray  # (H, W) float32 metres (forward depth; inf for sky)


@dataclass
class _Hits:
    """Per column, the primitives its ray meets, nearest first (``K`` = most hits of a column)."""

    row: np.ndarray  # (W, K) index into the culled primitive arrays (0 where no hit)
    t: np.ndarray  # (W, K) depth, inf where no hit
    s: np.ndarray  # (W, K) metres along the primitive
    top: np.ndarray  # (W, K) first covered image row (continuous)
    bottom: np.ndarray  # (W, K) end of the covered rows


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _end_points(obj: ObjectTable, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Quad end points; sprites become quads perpendicular to the view direction."""
    half = (obj.width / 2)[:, None] * cam.right[None, :]
    p0 = np.where(obj.sprite[:, None], obj.a - half, obj.a)
    p1 = np.where(obj.sprite[:, None], obj.a + half, obj.b)
    return p0, p1


def _cull(obj: ObjectTable, cam: Camera, radius: float) -> np.ndarray:
    """Rows of primitives that may be visible: near enough, at least ``MIN_PX`` pixels tall,
    facing the camera (one-sided quads) and not entirely outside the field of view."""
    rel = obj.centre - cam.position
    dist = np.hypot(rel[:, 0], rel[:, 1])
    near = (dist < radius + obj.width / 2) & (
        (obj.z1 - obj.z0) * cam.focal > MIN_PX * (dist - obj.width / 2)
    )
    p0, p1 = _end_points(obj, cam)
    facing = obj.two_sided | (((cam.position - p0) * right_normal(p0, p1)).sum(axis=1) > 0)
    limit = cam.width / 2 / cam.focal
    sides = []
    for p in (p0, p1):
        fwd, lat = (p - cam.position) @ cam.forward, (p - cam.position) @ cam.right
        sides.append((fwd > NEAR_M, lat > limit * fwd, -lat > limit * fwd))
    (in0, r0, l0), (in1, r1, l1) = sides
    # Outside if both ends are behind, or both beyond the same edge of the view.
    visible = (in0 | in1) & ~(r0 & r1) & ~(l0 & l1)
    return np.flatnonzero(near & facing & visible)


def _intersect(p0: np.ndarray, p1: np.ndarray, obj: ObjectTable, cam: Camera) -> _Hits:
    """Ray/rectangle intersections of every column, nearest first, hidden ones dropped."""
    rays = cam.rays()
    e = p1 - p0
    w = p0 - cam.position
    den = _cross(rays[:, None, 0], rays[:, None, 1], e[None, :, 0], e[None, :, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(w[:, 0], w[:, 1], e[:, 0], e[:, 1])[None, :] / den
        frac = _cross(w[None, :, 0], w[None, :, 1], rays[:, None, 0], rays[:, None, 1]) / den
    facing = ((cam.position - p0) * right_normal(p0, p1)).sum(axis=1) > 0
    valid = (
        (frac >= 0) & (frac <= 1) & (t > NEAR_M) & (t < FAR_M) & (facing | obj.two_sided)[None, :]
    )
    t = np.where(valid, t, np.inf)
    f, h, vh = cam.focal, cam.height, cam.horizon_row
    order = np.argsort(t, axis=1, kind="stable")
    t = np.take_along_axis(t, order, axis=1)
    with np.errstate(invalid="ignore"):
        top = vh - f * (obj.z1[order] - h) / t
    # A hit is hidden when nearer solid walls reach as high in the image: walls stand on
    # the ground, so together they cover every row from their lowest top downwards.
    solid = np.isin(obj.kind, SOLID_KINDS)[order] & np.isfinite(t)
    cover = np.minimum.accumulate(np.where(solid, top, np.inf), axis=1)
    hidden = np.hstack([np.zeros((t.shape[0], 1), bool), cover[:, :-1] <= top[:, 1:]])
    t = np.where(hidden, np.inf, t)
    k_max = max(int(np.isfinite(t).sum(axis=1).max(initial=0)), 1)
    keep = np.argsort(t, axis=1, kind="stable")[:, :k_max]
    order, t = np.take_along_axis(order, keep, axis=1), np.take_along_axis(t, keep, axis=1)
    s_hit = np.take_along_axis(np.where(valid, frac, 0.0), order, axis=1) * obj.width[order]
    with np.errstate(invalid="ignore"):
        top = vh - f * (obj.z1[order] - h) / t
        bottom = vh - f * (obj.z0[order] - h) / t
    none = ~np.isfinite(t)
    top = np.where(none, np.inf, top).astype(np.float32)
    return _Hits(order, t, s_hit, top, np.where(none, -np.inf, bottom).astype(np.float32))


@dataclass
class _Buffers:
    """Per-pixel results of visibility and shading (flattened, row-major)."""

    row: np.ndarray  # culled primitive row, -1 for ground/sky
    t: np.ndarray
    albedo: np.ndarray
    emission: np.ndarray


def _resolve(hits: _Hits, obj: ObjectTable, cam: Camera, cond: Condition) -> _Buffers:
    """Layered z-buffer: nearest opaque primitive per pixel, shading each layer by kind."""
    H, W = cam.rows, cam.width
    n = H * W
    v = (np.arange(n) // W + 0.5).astype(np.float32)
    u = np.arange(n) % W
    out = _Buffers(
        np.full(n, -1),
        np.full(n, np.inf),
        np.zeros((n, 3), np.float32),
        np.zeros((n, 3), np.float32),
    )
    layer = np.full(n, -1)
    pending = np.arange(n)
    levels = np.arange(hits.t.shape[1])[None, :]
    f, h, vh = cam.focal, cam.height, cam.horizon_row
    while pending.size:
        pv, pu = v[pending, None], u[pending]
        cand = (hits.top[pu] <= pv) & (pv < hits.bottom[pu]) & (levels > layer[pending, None])
        has = cand.any(axis=1)
        pending, pv, pu = pending[has], pv[has, 0], pu[has]
        if not pending.size:
            break
        level = cand[has].argmax(axis=1)
        rows, t, s = hits.row[pu, level], hits.t[pu, level], hits.s[pu, level]
        z = h + (vh - pv.astype(np.float64)) * t / f
        alpha = np.zeros(pending.size, dtype=bool)
        kinds = obj.kind[rows]
        for kind in np.unique(kinds):
            m = kinds == kind
            r = rows[m]
            sf = Surface(obj.params[r], s[m], z[m], obj.width[r], obj.z0[r], obj.z1[r], t[m] / f)
            shade = SHADERS[Kind(kind)](sf, cond)
            alpha[m] = shade.alpha
            done = pending[m][shade.alpha]
            out.row[done], out.t[done] = r[shade.alpha], t[m][shade.alpha]
            out.albedo[done], out.emission[done] = (
                shade.albedo[shade.alpha],
                shade.emission[shade.alpha],
            )
        layer[pending] = level
        pending = pending[~alpha]
    return out


def _normals(p0: np.ndarray, p1: np.ndarray, obj: ObjectTable, cam: Camera) -> np.ndarray:
    """(K, 2) horizontal normal of each primitive, turned towards the camera (0 for sprites)."""
    n = right_normal(p0, p1)
    side = np.sign(((cam.position - p0) * n).sum(axis=1, keepdims=True))
    return np.where(obj.sprite[:, None], 0.0, n * side)


@dataclass
class _Pixels:
    """Where every pixel's ray ends: on a primitive, on the ground, or in the sky."""

    v: np.ndarray  # row centre
    slope: np.ndarray  # lateral slope of the pixel's column
    hit: np.ndarray  # on a primitive
    floor: np.ndarray  # on the ground
    t: np.ndarray  # forward depth (inf for the sky)
    xy: np.ndarray  # (n, 2) world position
    z: np.ndarray  # height above ground

    @property
    def solid(self) -> np.ndarray:
        return self.hit | self.floor


def _pixels(buf: _Buffers, cam: Camera) -> _Pixels:
    """Floor casting for pixels below the horizon that no primitive covers."""
    n = cam.rows * cam.width
    v = np.arange(n) // cam.width + 0.5
    slope = cam.slopes()[np.arange(n) % cam.width]
    hit = buf.row >= 0
    floor = ~hit & (v > cam.horizon_row)
    t = buf.t.copy()
    t[floor] = cam.focal * cam.height / (v[floor] - cam.horizon_row)
    xy = cam.position + t[:, None] * (cam.forward + slope[:, None] * cam.right)
    z = np.where(floor, 0.0, cam.height + (cam.horizon_row - v) * t / cam.focal)
    return _Pixels(v, slope, hit, floor, t, xy, z)


def _light(
    scene: Scene,
    cam: Camera,
    cond: Condition,
    px: _Pixels,
    albedo: np.ndarray,
    emission: np.ndarray,
    normals: np.ndarray,
    sprite: np.ndarray,
) -> np.ndarray:
    """Lit, hazy colour of solid pixels and sky colour of the others: (n, 3) float32."""
    solid = px.solid
    lighting = Lighting(scene.lamps, cam, cond, scene.shadows)
    colour = np.zeros((len(solid), 3), dtype=np.float32)
    lit = lighting.illuminate(
        albedo[solid],
        px.xy[solid],
        px.z[solid],
        normals[solid],
        px.floor[solid],
        sprite[solid],
        px.t[solid],
        px.slope[solid],
    )
    colour[solid] = fog(lit + emission[solid], px.t[solid], cond)
    colour[~solid] = sky(cam, px.v[~solid], px.slope[~solid], cond)
    return colour


def render(scene: Scene, cam: Camera, cond: Condition, rng: np.random.Generator) -> Frame:
    """Render ``scene`` from ``cam`` under ``cond``; ``rng`` drives the camera noise only."""
    H, W = cam.rows, cam.width
    rows = _cull(scene.objects, cam, FAR_M)
    obj = scene.objects.subset(rows)
    p0, p1 = _end_points(obj, cam)
    buf = _resolve(_intersect(p0, p1, obj, cam), obj, cam, cond)
    px = _pixels(buf, cam)
    hit, floor = px.hit, px.floor
    drawn = buf.row[hit]

    labels = np.zeros(H * W, dtype=np.uint8)
    labels[hit] = KIND_CLASS[obj.kind[drawn]]
    gnd = ground(px.xy[floor, 0], px.xy[floor, 1], px.t[floor] / cam.focal, scene.streets, cond)
    labels[floor] = gnd.labels
    buf.albedo[floor] = gnd.albedo
    normals = np.zeros((H * W, 2))
    normals[hit] = _normals(p0, p1, obj, cam)[drawn]
    sprite = np.zeros(H * W, dtype=bool)
    sprite[hit] = obj.sprite[drawn]
    image = _light(scene, cam, cond, px, buf.albedo, buf.emission, normals, sprite).reshape(H, W, 3)
    if cond.wet > 0:
        gloss = np.zeros(H * W, dtype=np.float32)
        gloss[floor] = gnd.gloss
        image = wet_reflections(image, floor.reshape(H, W), gloss.reshape(H, W), cam.horizon_row)

    ids = np.full(H * W, SKY_ID, dtype=np.int32)
    ids[floor] = GROUND_ID
    ids[hit] = rows[drawn] + 1
    return Frame(
        rgb=camera_response(image, cond, rng),
        labels=labels.reshape(H, W),
        object_ids=ids.reshape(H, W),
        depth=np.where(px.solid, px.t, np.inf).astype(np.float32).reshape(H, W),
    )
