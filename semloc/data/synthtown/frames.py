"""Frames of a traversal: where the camera is, and rendering any one frame on its own.

Every random choice of a frame is drawn from generators seeded by
``(seed, traversal index, frame, stream)``, and every choice of a traversal by
``(seed, traversal index, TRAVERSAL_STREAM)``, never from global state. So a frame
renders to the same bytes whichever process renders it, in whatever order, and
any frame can be re-rendered alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semloc.data.synthtown.conditions import CONDITIONS
from semloc.data.synthtown.dynamic import frame_traffic, long_term_changes, traversal_objects
from semloc.data.synthtown.lighting import ShadowField, build_shadow_field
from semloc.data.synthtown.objects import ObjectTable
from semloc.data.synthtown.presets import TraversalSpec
from semloc.data.synthtown.render import Camera, Frame, Scene, render
from semloc.data.synthtown.world import World

POSE_STREAM, TRAFFIC_STREAM, CAMERA_STREAM = 0, 1, 2
TRAVERSAL_STREAM = 2**31 - 1
LONG_TERM_STREAM = 2**31 - 2
CAMERA_HEIGHT_M = 1.5


@dataclass(frozen=True)
class FramePlan:
    """One frame: its traversal, route position, driving direction, camera and condition."""

    traversal: TraversalSpec
    frame: int
    s: float  # arc length along the route (m)
    direction: float  # +1 along the route, -1 against it
    camera: Camera
    condition: str


def _rng(seed: int, traversal: TraversalSpec, *stream: int) -> np.random.Generator:
    return np.random.default_rng([seed, traversal.index, *stream])


def _plan_frame(
    world: World, trav: TraversalSpec, seed: int, frame: int, size: tuple[int, int], horizon: float
) -> FramePlan:
    """The camera of one frame: nominal route position plus along-track, lane, heading,
    height and pitch (horizon row) jitter; streetview-like drives may face the other way."""
    route = world.route
    rng = _rng(seed, trav, frame, POSE_STREAM)
    s = trav.offset_m + frame * trav.spacing_m + rng.uniform(-1, 1) * trav.along_jitter_m
    s = float(s % route.length if route.closed else np.clip(s, 0.0, route.length))
    direction = -1.0 if rng.random() < trav.reverse_prob else 1.0
    lane = trav.lane_m + rng.normal(0, trav.lane_jitter_m)
    xy, route_yaw = route.pose(s, direction * lane)
    yaw = float(route_yaw) + (np.pi if direction < 0 else 0.0)
    width, rows = size
    camera = Camera(
        x=float(xy[0]),
        y=float(xy[1]),
        yaw=yaw + np.radians(rng.normal(0, trav.heading_jitter_deg)),
        height=CAMERA_HEIGHT_M + rng.normal(0, 0.03),
        width=width,
        rows=rows,
        fov_deg=trav.fov_deg,
        horizon=rows * (horizon + rng.normal(0, trav.horizon_jitter)),
    )
    condition = trav.conditions[int(rng.integers(len(trav.conditions)))]
    return FramePlan(trav, frame, s, direction, camera, condition)


def plan_traversal(
    world: World, trav: TraversalSpec, seed: int, size: tuple[int, int], horizon: float
) -> list[FramePlan]:
    """Camera poses of all frames of ``trav`` (``horizon``: horizon row / image height)."""
    route = world.route
    usable = route.length if route.closed else route.length - 1.0
    n = int(np.floor((usable - trav.offset_m) / trav.spacing_m)) + (0 if route.closed else 1)
    return [_plan_frame(world, trav, seed, frame, size, horizon) for frame in range(max(n, 0))]


@dataclass
class SceneCache:
    """Per-process cache of what frames of one world share: traversal objects, sun shadows."""

    world: World
    seed: int
    _traversals: dict[str, ObjectTable] = field(default_factory=dict)
    _shadows: dict[str, ShadowField] = field(default_factory=dict)
    _long_term: ObjectTable | None = None

    def static(self, long_term: bool) -> ObjectTable:
        """The city's static primitives, months later when ``long_term``."""
        if not long_term:
            return self.world.city.objects
        if self._long_term is None:
            rng = np.random.default_rng([self.seed, self.world.spec.seed_offset, LONG_TERM_STREAM])
            self._long_term = long_term_changes(self.world.city.objects, rng)
        return self._long_term

    def dynamic(self, trav: TraversalSpec) -> ObjectTable:
        """Parked cars, pedestrians and cyclists of ``trav``."""
        if trav.name not in self._traversals:
            rng = _rng(self.seed, trav, TRAVERSAL_STREAM)
            self._traversals[trav.name] = traversal_objects(self.world, rng, trav.density)
        return self._traversals[trav.name]

    def shadows(self, condition: str) -> ShadowField | None:
        """Sun-shadow raster of the static city under ``condition`` (None without sun)."""
        cond = CONDITIONS[condition]
        if max(cond.sun) <= 0:
            return None
        if condition not in self._shadows:
            self._shadows[condition] = build_shadow_field(self.static(cond.long_term), cond)
        return self._shadows[condition]

    def scene(self, plan: FramePlan) -> Scene:
        """Everything visible in ``plan``'s frame, including its moving traffic."""
        cond = CONDITIONS[plan.condition]
        traffic = frame_traffic(
            self.world,
            plan.s,
            plan.direction,
            _rng(self.seed, plan.traversal, plan.frame, TRAFFIC_STREAM),
            plan.traversal.density,
        )
        objects = ObjectTable.concat(
            [self.static(cond.long_term), self.dynamic(plan.traversal), traffic]
        )
        city = self.world.city
        return Scene(objects, city.streets, city.lamps, self.shadows(plan.condition))

    def render(self, plan: FramePlan) -> Frame:
        """Render ``plan``'s frame (the same pixels every time)."""
        rng = _rng(self.seed, plan.traversal, plan.frame, CAMERA_STREAM)
        return render(self.scene(plan), plan.camera, CONDITIONS[plan.condition], rng)
