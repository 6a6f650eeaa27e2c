"""Street styles and colour palettes: what kind of street a block side is.

A style fixes the statistics of the lots along a block side (building heights,
widths, setbacks, shops, gaps, front boundaries, street trees, parking and
pedestrian density). Blocks draw different styles, so the semantic layout of a
street changes every hundred metres or so (places are distinguishable by
semantics), while lots of one style repeat (not perfectly so).
"""

from __future__ import annotations

from dataclasses import dataclass

COLOURS: dict[str, tuple[tuple[float, float, float], ...]] = {
    # Mediterranean stucco: whites, creams, ochres, terracotta, pastels (the main city).
    "andalusia": (
        (0.93, 0.92, 0.88),
        (0.95, 0.95, 0.93),
        (0.92, 0.86, 0.72),
        (0.86, 0.70, 0.44),
        (0.78, 0.50, 0.36),
        (0.95, 0.88, 0.62),
        (0.90, 0.76, 0.70),
        (0.72, 0.80, 0.86),
        (0.80, 0.76, 0.68),
    ),
    # Brick and render (the source-domain city, in the role of CamVid's Cambridge).
    "brick": (
        (0.56, 0.28, 0.21),
        (0.47, 0.31, 0.23),
        (0.62, 0.36, 0.26),
        (0.80, 0.72, 0.56),
        (0.62, 0.62, 0.60),
        (0.88, 0.88, 0.85),
    ),
    "industrial": (
        (0.56, 0.58, 0.61),
        (0.45, 0.52, 0.62),
        (0.76, 0.71, 0.61),
        (0.46, 0.56, 0.49),
        (0.66, 0.64, 0.60),
    ),
    "shop": (
        (0.80, 0.10, 0.10),
        (0.10, 0.25, 0.70),
        (0.10, 0.50, 0.20),
        (0.95, 0.80, 0.10),
        (0.95, 0.50, 0.05),
        (0.45, 0.15, 0.55),
        (0.08, 0.08, 0.08),
        (0.95, 0.95, 0.95),
    ),
    "car": (
        (0.92, 0.92, 0.92),
        (0.08, 0.08, 0.09),
        (0.62, 0.64, 0.66),
        (0.36, 0.37, 0.39),
        (0.68, 0.08, 0.08),
        (0.10, 0.22, 0.55),
        (0.08, 0.12, 0.30),
        (0.15, 0.35, 0.20),
        (0.90, 0.75, 0.10),
    ),
    "fence": (
        (0.12, 0.25, 0.15),
        (0.08, 0.08, 0.08),
        (0.45, 0.46, 0.47),
        (0.45, 0.30, 0.18),
        (0.90, 0.90, 0.88),
    ),
    "clothes": (
        (0.10, 0.10, 0.12),
        (0.15, 0.20, 0.45),
        (0.75, 0.10, 0.12),
        (0.85, 0.85, 0.82),
        (0.30, 0.45, 0.25),
        (0.55, 0.45, 0.30),
        (0.90, 0.70, 0.20),
        (0.40, 0.40, 0.42),
    ),
}


@dataclass(frozen=True)
class Style:
    """Lot and street-furniture statistics of one kind of street (lengths in metres)."""

    name: str
    buildings: bool = True
    height: tuple[float, float] = (6.0, 10.0)
    width: tuple[float, float] = (8.0, 14.0)
    depth: tuple[float, float] = (9.0, 14.0)
    setback: tuple[float, float] = (0.0, 0.0)
    shop: float = 0.0  # probability that a building has a shop front
    gap: float = 0.0  # probability of a side yard after a building
    gap_width: tuple[float, float] = (3.0, 8.0)
    boundary: tuple[float, float, float] = (0.0, 0.0, 0.0)  # fence, wall, hedge probabilities
    garden_tree: float = 0.0
    street_tree_spacing: float | None = None
    street_tree_prob: float = 0.0
    species: tuple[float, float, float] = (1.0, 0.0, 0.0)  # broadleaf, conifer, palm weights
    palette: str | None = None  # facade colours (None: the city's palette)
    textures: tuple[float, float, float] = (1.0, 0.0, 0.0)  # stucco, brick, panels weights
    lit: float = 0.35  # fraction of windows lit at night
    parking: float = 0.5  # share of parking spots that are usually taken
    pedestrians: float = 0.02  # per metre of pavement
    walls: bool = False  # industrial perimeter walls with gates


STYLES: dict[str, Style] = {
    s.name: s
    for s in (
        Style(
            "downtown",
            height=(12.0, 24.0),
            width=(7.0, 18.0),
            depth=(12.0, 16.0),
            shop=0.75,
            street_tree_spacing=14.0,
            street_tree_prob=0.35,
            species=(0.6, 0.0, 0.4),
            lit=0.45,
            parking=0.6,
            pedestrians=0.06,
        ),
        Style(
            "residential",
            height=(4.5, 8.5),
            width=(7.0, 12.0),
            depth=(8.0, 12.0),
            setback=(2.5, 6.0),
            shop=0.05,
            gap=0.4,
            boundary=(0.45, 0.3, 0.25),
            garden_tree=0.45,
            street_tree_spacing=18.0,
            street_tree_prob=0.3,
            species=(0.55, 0.3, 0.15),
            lit=0.3,
            parking=0.45,
            pedestrians=0.015,
        ),
        Style(
            "avenue",
            height=(9.0, 16.0),
            width=(10.0, 20.0),
            depth=(12.0, 15.0),
            setback=(0.0, 1.0),
            shop=0.4,
            gap=0.1,
            street_tree_spacing=8.0,
            street_tree_prob=0.95,
            species=(0.5, 0.0, 0.5),
            lit=0.4,
            parking=0.55,
            pedestrians=0.04,
        ),
        Style(
            "park",
            buildings=False,
            boundary=(0.7, 0.3, 0.0),
            street_tree_spacing=10.0,
            street_tree_prob=0.6,
            species=(0.55, 0.3, 0.15),
            parking=0.3,
            pedestrians=0.02,
        ),
        Style(
            "industrial",
            height=(5.0, 9.0),
            width=(20.0, 40.0),
            depth=(14.0, 16.0),
            setback=(6.0, 10.0),
            boundary=(0.35, 0.65, 0.0),
            street_tree_spacing=25.0,
            street_tree_prob=0.2,
            palette="industrial",
            textures=(0.2, 0.1, 0.7),
            lit=0.1,
            parking=0.3,
            pedestrians=0.004,
            walls=True,
        ),
    )
}
