"""SynthTown presets and traversal definitions.

A preset fixes the main city and route (near Málaga), the source-domain city (near
Cambridge, the home of CamVid; another style, another camera pitch), image size,
frame spacings and the number of worker processes. The traversals mirror the
thesis's data: a dense overcast reference drive (the database), query drives
under other conditions and a sparse, wide-baseline "streetview" drive (Malaga
Streetview Challenge).
"""

from __future__ import annotations

from dataclasses import dataclass

from semloc.data.synthtown.layout import CitySpec
from semloc.data.synthtown.world import WorldSpec
from semloc.errors import SemlocInputError

MALAGA = (36.7213, -4.4214)
CAMBRIDGE = (52.2053, 0.1218)
REFERENCE = "overcast-reference"
SOURCE_CITY = "source-city"
QUERY_CONDITIONS = ("overcast", "sunny", "dusk", "night", "rain", "snow", "winter", "long-term")
STREETVIEW = "streetview"
# Fixed order: a traversal's index seeds its random streams, independent of the preset.
TRAVERSAL_NAMES = (REFERENCE, *QUERY_CONDITIONS, STREETVIEW, SOURCE_CITY)


@dataclass(frozen=True)
class TraversalSpec:
    """How one drive samples the route (metres, degrees; lanes: right of the driving direction)."""

    name: str
    role: str  # "database" | "query"
    conditions: tuple[str, ...]  # appearance per frame, drawn uniformly when several
    spacing_m: float
    offset_m: float = 0.0
    along_jitter_m: float = 0.0
    lane_m: float = 1.7
    lane_jitter_m: float = 0.25
    heading_jitter_deg: float = 1.5
    horizon_jitter: float = 0.012  # sigma of the horizon row, fraction of the image height
    fov_deg: float = 70.0
    reverse_prob: float = 0.0  # probability of driving the route the other way
    density: float = 1.0  # multiplier of parked cars, pedestrians, cyclists and traffic

    @property
    def index(self) -> int:
        return TRAVERSAL_NAMES.index(self.name)


@dataclass(frozen=True)
class Preset:
    """Everything that differs between ``tiny``, ``small`` and ``default``."""

    name: str
    world: WorldSpec
    source_world: WorldSpec
    size: tuple[int, int]  # default (W, H)
    db_spacing_m: float
    query_spacing_m: float
    streetview_spacing_m: float
    source_spacing_m: float
    horizon: float = 0.5  # horizon row as a fraction of the image height (main city)
    source_horizon: float = 0.35
    workers: int = 1

    def traversals(self) -> tuple[TraversalSpec, ...]:
        """The main city's traversals: the reference database, then the queries."""
        q = self.query_spacing_m
        queries = tuple(
            TraversalSpec(
                name, "query", (name,), q, offset_m=(0.9 + 0.61 * i) % q, along_jitter_m=0.8
            )
            for i, name in enumerate(QUERY_CONDITIONS)
        )
        reference = TraversalSpec(
            REFERENCE, "database", ("overcast",), self.db_spacing_m, along_jitter_m=0.1
        )
        streetview = TraversalSpec(
            STREETVIEW,
            "query",
            ("clear",),
            self.streetview_spacing_m,
            offset_m=3.3,
            along_jitter_m=2.0,
            lane_m=-1.7,
            heading_jitter_deg=7.0,
            horizon_jitter=0.03,
            fov_deg=90.0,
            reverse_prob=0.3,
        )
        return (reference, *queries, streetview)

    def source_traversal(self) -> TraversalSpec:
        """The source-domain city's single drive (segmentation pre-training data)."""
        return TraversalSpec(
            SOURCE_CITY,
            "database",
            ("overcast", "sunny", "clear"),
            self.source_spacing_m,
            along_jitter_m=0.5,
            heading_jitter_deg=4.0,
            fov_deg=65.0,
        )


_SOURCE_STYLES = (
    ("downtown", 0.35),
    ("residential", 0.4),
    ("park", 0.15),
    ("industrial", 0.1),
)


def _source_world(blocks: tuple[int, int], route, closed: bool) -> WorldSpec:
    city = CitySpec(blocks=blocks, styles=_SOURCE_STYLES, palette="brick", brick=1.5, palms=0.0)
    return WorldSpec(city, route, closed, CAMBRIDGE, seed_offset=1)


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset(
            "tiny",
            world=WorldSpec(
                CitySpec(blocks=(1, 1), block_m=(70.0, 80.0)),
                ((0, 0), (1, 0), (1, 1)),
                False,
                MALAGA,
            ),
            source_world=_source_world((1, 1), ((0, 0), (1, 0), (1, 1)), False),
            size=(96, 72),
            db_spacing_m=3.0,
            query_spacing_m=12.0,
            streetview_spacing_m=25.0,
            source_spacing_m=8.0,
        ),
        Preset(
            "small",
            world=WorldSpec(
                CitySpec(blocks=(3, 2)), ((0, 0), (3, 0), (3, 2), (0, 2)), True, MALAGA
            ),
            source_world=_source_world((2, 1), ((0, 0), (2, 0), (2, 1), (0, 1)), True),
            size=(160, 120),
            db_spacing_m=2.0,
            query_spacing_m=6.0,
            streetview_spacing_m=15.0,
            source_spacing_m=5.0,
            workers=2,
        ),
        Preset(
            "default",
            world=WorldSpec(
                CitySpec(blocks=(5, 3)),
                ((0, 0), (5, 0), (5, 3), (3, 3), (3, 1), (1, 1), (1, 3), (0, 3)),
                True,
                MALAGA,
            ),
            source_world=_source_world((3, 2), ((0, 0), (3, 0), (3, 2), (0, 2)), True),
            size=(160, 120),
            db_spacing_m=1.5,
            query_spacing_m=5.0,
            streetview_spacing_m=12.0,
            source_spacing_m=3.0,
            workers=2,
        ),
    )
}


def get_preset(name: str) -> Preset:
    """The preset called ``name``; raises :class:`SemlocInputError` naming the valid ones."""
    if name not in PRESETS:
        raise SemlocInputError(
            f"unknown SynthTown preset {name!r}; expected one of {', '.join(PRESETS)}"
        )
    return PRESETS[name]
