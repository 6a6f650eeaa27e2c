"""Scene primitives: vertical quads and camera-facing sprites, stored column-wise.

Everything SynthTown draws above the ground is a vertical rectangle standing on
(or above) the ground plane: facades, walls and car bodies are *quads* fixed in the
world (two end points); trees, poles, signs and people are *sprites*, quads that
turn to face the camera (a centre point and a width). Each row has a ``kind`` whose
shader decides per pixel whether the rectangle is opaque there and what colour it
has; the semantic class is a property of the kind alone, so a pixel's class is
exactly the class of the primitive the z-buffer chose for it.

Parameters live in a fixed-width float table; ``SLOTS`` names the kind-specific
columns so builders and shaders agree on them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from types import SimpleNamespace
from typing import Any

import numpy as np

from semloc.data import palette as P


class Kind(IntEnum):
    """Primitive kinds; each maps to one CamVid class and one shader."""

    FACADE = 0
    WALL = 1
    SHOP_SIGN = 2
    FENCE = 3
    HEDGE = 4
    TREE = 5
    POLE = 6
    SIGN = 7
    TRAFFIC_LIGHT = 8
    CAR = 9
    PEDESTRIAN = 10
    CYCLIST = 11


KIND_CLASS = np.array(
    [
        P.BUILDING,
        P.BUILDING,
        P.SIGN_SYMBOL,
        P.FENCE,
        P.TREE,
        P.TREE,
        P.POLE,
        P.SIGN_SYMBOL,
        P.SIGN_SYMBOL,
        P.CAR,
        P.PEDESTRIAN,
        P.BICYCLIST,
    ],
    dtype=np.uint8,
)

N_PARAMS = 12
COMMON_SLOTS = ("r", "g", "b", "seed")
SLOTS: dict[Kind, tuple[str, ...]] = {
    # floor_h: storey height; win_w / win_pitch: window width and spacing (m);
    # ground: 0 plain, 1 shop front, 2 house door; texture: 0 stucco, 1 brick, 2 panels;
    # s0: along-facade offset of the window grid; lit: fraction of windows lit at night.
    Kind.FACADE: ("floor_h", "win_w", "win_pitch", "ground", "texture", "s0", "lit"),
    Kind.WALL: ("texture",),
    Kind.SHOP_SIGN: ("text_seed",),
    Kind.FENCE: ("style",),  # 0 railing bars, 1 wooden panels, 2 chain link
    Kind.HEDGE: (),
    # species: 0 broadleaf (deciduous), 1 conifer, 2 palm; crown_z: crown bottom height.
    Kind.TREE: ("species", "crown_z", "trunk_w"),
    Kind.POLE: ("lamp",),  # lamp: 1 street light with a lantern on top, 0 bare pole
    Kind.SIGN: ("shape", "plate_z", "plate_size"),  # 0 prohibitory disc, 1 warning, 2 info
    Kind.TRAFFIC_LIGHT: ("box_z", "phase"),
    # face: 0 side, 1 front, 2 back; length: car length; front_at_s0: side faces only;
    # lights: headlights / tail lights on (moving cars).
    Kind.CAR: ("face", "length", "front_at_s0", "lights"),
    Kind.PEDESTRIAN: ("r2", "g2", "b2", "skin"),
    Kind.CYCLIST: ("r2", "g2", "b2", "facing"),
}


def slots(kind: Kind) -> SimpleNamespace:
    """Column index of every parameter of ``kind`` (common slots first)."""
    names = COMMON_SLOTS + SLOTS[kind]
    return SimpleNamespace(**{name: i for i, name in enumerate(names)})


@dataclass
class ObjectTable:
    """Column-wise primitives. Quads use ``a``→``b`` as end points; sprites use ``a`` as centre.

    ``two_sided`` quads are drawn from both sides; one-sided quads only when the
    camera is on the right-hand side of ``a``→``b`` (outward normal).
    """

    a: np.ndarray  # (n, 2) float64 metres (east, north)
    b: np.ndarray  # (n, 2) quad end point; unused (NaN) for sprites
    width: np.ndarray  # (n,) sprite width / quad length (m)
    z0: np.ndarray  # (n,) bottom height (m)
    z1: np.ndarray  # (n,) top height (m)
    kind: np.ndarray  # (n,) int16 Kind
    params: np.ndarray  # (n, N_PARAMS) float32
    sprite: np.ndarray  # (n,) bool
    two_sided: np.ndarray  # (n,) bool

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def centre(self) -> np.ndarray:
        """(n, 2) centre of every primitive (sprite centre or quad midpoint)."""
        return np.where(self.sprite[:, None], self.a, (self.a + np.nan_to_num(self.b)) / 2)

    def subset(self, mask: np.ndarray) -> ObjectTable:
        """Rows selected by a boolean mask or an index array."""
        return ObjectTable(**{name: getattr(self, name)[mask] for name in _COLUMNS})

    def copy(self) -> ObjectTable:
        """Deep copy (the columns are new arrays)."""
        return ObjectTable(**{name: getattr(self, name).copy() for name in _COLUMNS})

    @staticmethod
    def concat(tables: list[ObjectTable]) -> ObjectTable:
        """Rows of all ``tables`` in order."""
        return ObjectTable(
            **{name: np.concatenate([getattr(t, name) for t in tables]) for name in _COLUMNS}
        )


_COLUMNS = ("a", "b", "width", "z0", "z1", "kind", "params", "sprite", "two_sided")


@dataclass
class ObjectBuilder:
    """Accumulates primitives row by row, then :meth:`build` turns them into an ObjectTable."""

    rows: list[tuple] = field(default_factory=list)

    def _params(self, kind: Kind, colour, seed: float, values: dict) -> np.ndarray:
        prm = np.zeros(N_PARAMS, dtype=np.float32)
        prm[:3] = colour
        prm[3] = seed
        names = SLOTS[kind]
        for name, value in values.items():
            prm[len(COMMON_SLOTS) + names.index(name)] = value
        return prm

    def quad(
        self,
        kind: Kind,
        p0,
        p1,
        z0: float,
        z1: float,
        colour,
        seed: float = 0.0,
        two_sided: bool = False,
        **values: float,
    ) -> None:
        """Add a world-fixed vertical rectangle ``p0``→``p1`` (outward normal on the right)."""
        p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
        length = float(np.hypot(*(p1 - p0)))
        prm = self._params(kind, colour, seed, values)
        self.rows.append((p0, p1, length, z0, z1, int(kind), prm, False, two_sided))

    def sprite(
        self,
        kind: Kind,
        centre,
        width: float,
        z0: float,
        z1: float,
        colour,
        seed: float = 0.0,
        **values: float,
    ) -> None:
        """Add a camera-facing rectangle of ``width`` centred on ``centre``."""
        prm = self._params(kind, colour, seed, values)
        nan = np.full(2, np.nan)
        self.rows.append(
            (np.asarray(centre, dtype=np.float64), nan, width, z0, z1, int(kind), prm, True, True)
        )

    def build(self) -> ObjectTable:
        """The accumulated rows as column arrays."""
        n = len(self.rows)
        cols: list[Sequence[Any]] = [[]] * len(_COLUMNS)
        if n:
            cols = list(zip(*self.rows, strict=True))
        return ObjectTable(
            a=np.array(cols[0], dtype=np.float64).reshape(n, 2),
            b=np.array(cols[1], dtype=np.float64).reshape(n, 2),
            width=np.array(cols[2], dtype=np.float64),
            z0=np.array(cols[3], dtype=np.float64),
            z1=np.array(cols[4], dtype=np.float64),
            kind=np.array(cols[5], dtype=np.int16),
            params=np.array(cols[6], dtype=np.float32).reshape(n, N_PARAMS),
            sprite=np.array(cols[7], dtype=bool),
            two_sided=np.array(cols[8], dtype=bool),
        )


def right_normal(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Unit normal on the right-hand side of the direction ``p0``→``p1`` (rows or single)."""
    d = np.asarray(p1, dtype=np.float64) - np.asarray(p0, dtype=np.float64)
    n = np.stack([d[..., 1], -d[..., 0]], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def oriented(p0, p1, outward) -> tuple[np.ndarray, np.ndarray]:
    """End points ordered so that the quad's right-hand normal points along ``outward``."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    if np.dot(right_normal(p0, p1), outward) < 0:
        return p1, p0
    return p0, p1
