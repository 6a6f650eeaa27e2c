"""Geographically disjoint train/val/test splits along the route (thesis Sections 3.1, 3.4).

The reference traversal is cut into contiguous along-track sections by length
fractions (1/3 each in the thesis). Every other image (queries, other database
traversals) joins the section of its nearest reference image, so the database and
query rows of one place share a split. A guard gap then removes (split ``""``) every
image that lies within ``gap_m`` metres of an image of a higher-priority split
(test > val > train), so that — also where the route loops back on itself — no
image of one split has an image of another split within ``gap_m``. Choose ``gap_m``
at least the negative threshold (TNS: 25 m RobotCar, 70 m Malaga) so a training
negative can never be a test positive.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import haversine, nearest_neighbour, radius_neighbours

SPLIT_ORDER = ("train", "val", "test")
GOLDEN_FRACTION = 0.6180339887498949
SPLIT_BY = ("length", "images")
"""How the route is cut into sections: by along-track length (semloc's default, sections of
equal length however densely a part was photographed) or by reference image count (what
the thesis did: thirds of the images; it used no guard gap, ``gap_m=0``)."""


def along_track_distance(latlon: np.ndarray) -> np.ndarray:
    """Cumulative distance in metres along a sequence of positions (first point = 0)."""
    steps = haversine(latlon[:-1, 0], latlon[:-1, 1], latlon[1:, 0], latlon[1:, 1])
    return np.concatenate([[0.0], np.cumsum(steps)])


def _reference_traversal(table: GeoImageTable, reference: str | None) -> str:
    if reference is not None:
        if reference not in table.traversals:
            raise SemlocInputError(
                f"{table.source}: reference traversal {reference!r} not found; "
                f"have {table.traversals}"
            )
        return reference
    db = table.df[table.df["role"] == "database"]
    if db.empty:
        raise SemlocInputError(f"{table.source}: no database images to define the route")
    return str(db["traversal"].value_counts().idxmax())


def route_positions(table: GeoImageTable, reference: str | None = None) -> np.ndarray:
    """Each row's position along the route, in metres: the along-track distance of its
    nearest image of the reference traversal (``reference``, default: the database
    traversal with most images), as the sections of :func:`assign_geographic_splits` are
    cut. Where the route passes a place twice, a row takes the pass it is nearest to."""
    if not table.has_positions:
        raise SemlocInputError(f"{table.source}: positions along the route need lat/lon")
    ref_name = _reference_traversal(table, reference)
    ref = table.df[table.df["traversal"] == ref_name].sort_values("frame")
    ref_latlon = ref[["lat", "lon"]].to_numpy(dtype=np.float64)
    nearest, _ = nearest_neighbour(table.latlon(), ref_latlon)
    return along_track_distance(ref_latlon)[nearest]


def section_of(
    s: np.ndarray, length: float, fractions: Sequence[float], offset_m: float
) -> np.ndarray:
    """Index of the section (0..len(fractions)-1) of along-track positions ``s``.

    Sections are consecutive intervals of the route, starting at ``offset_m`` and
    wrapping around, with lengths proportional to ``fractions``.
    """
    bounds = np.cumsum(fractions) / np.sum(fractions) * length
    pos = np.mod(s - offset_m, length)
    return np.minimum(np.searchsorted(bounds, pos, side="right"), len(fractions) - 1)


def assign_geographic_splits(
    table: GeoImageTable,
    fractions: Sequence[float] = (1 / 3, 1 / 3, 1 / 3),
    gap_m: float = 25.0,
    variant: int = 0,
    reference: str | None = None,
    by: str = "length",
) -> GeoImageTable:
    """Return a copy of ``table`` with ``split`` set to train/val/test or ``""`` (guard gap).

    ``variant`` v rotates the section boundaries by v × 0.618 (golden ratio) of the
    route, giving distinct, well-spread split variants for averaging (the thesis
    evaluates at least two). ``reference`` names the traversal that defines the route
    (default: the database traversal with most images). ``by`` (:data:`SPLIT_BY`) cuts
    the sections by route length or by reference image count.
    """
    if by not in SPLIT_BY:
        raise SemlocInputError(f"split by {by!r}: expected one of {', '.join(SPLIT_BY)}")
    if len(fractions) != 3 or any(f < 0 for f in fractions) or sum(fractions) <= 0:
        raise SemlocInputError(
            f"fractions must be three non-negative numbers, got {list(fractions)}"
        )
    if gap_m < 0:
        raise SemlocInputError(f"gap_m must be >= 0, got {gap_m}")
    if not table.has_positions:
        raise SemlocInputError(
            f"{table.source}: geographic splits need lat/lon for every image "
            "(this dataset has explicit positives only)"
        )
    ref_name = _reference_traversal(table, reference)
    df = table.df.copy()
    ref = df[(df["traversal"] == ref_name)].sort_values("frame")
    ref_latlon = ref[["lat", "lon"]].to_numpy(dtype=np.float64)
    metres = along_track_distance(ref_latlon)
    route = float(metres[-1]) if len(metres) > 1 else 0.0
    if route <= 3 * gap_m:
        raise SemlocInputError(
            f"{table.source}: route of {ref_name!r} is {route:.0f} m long, too short for three "
            f"sections with a {gap_m:g} m guard gap"
        )
    # the along-track coordinate the sections are cut on: metres, or the image's rank
    s, length = (metres, route) if by == "length" else (np.arange(len(ref)), float(len(ref)))
    ref_section = section_of(s, length, fractions, (variant * GOLDEN_FRACTION % 1.0) * length)
    nearest, _ = nearest_neighbour(table.latlon(), ref_latlon)
    section = ref_section[nearest]
    conflicted = np.zeros(len(df), dtype=bool)
    for i, near in enumerate(radius_neighbours(table.latlon(), table.latlon(), gap_m, sort=False)):
        conflicted[i] = bool(np.any(section[near] > section[i]))
    df["split"] = np.where(conflicted, "", np.asarray(SPLIT_ORDER)[section])
    for k, name in enumerate(SPLIT_ORDER):
        if fractions[k] > 0 and not (df["split"] == name).any():
            raise SemlocInputError(
                f"{table.source}: split {name!r} is empty after the {gap_m:g} m guard gap "
                "(the route passes within the gap of other sections); "
                "use a smaller gap_m or another variant"
            )
    return GeoImageTable(df, root=table.root, positives=table.positives, source=table.source)


def split_summary(table: GeoImageTable) -> dict[str, dict[str, int]]:
    """Counts ``{split: {role: n}}`` including the guard-gap rows under ``"gap"``."""
    out: dict[str, dict[str, int]] = {}
    for (split, role), n in table.df.groupby(["split", "role"]).size().items():
        out.setdefault(split or "gap", {})[role] = int(n)
    return out
