"""Failure galleries (thesis Figs. 4.8-4.9): queries one method gets right and another wrong.

Each row shows a query and the top-1 database image of both methods, framed green
when it is a positive (within the radius, or an explicit positive) and red when not,
with its distance to the query's true position when both have positions.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from semloc.data.images import load_rgb
from semloc.data.table import GeoImageTable
from semloc.geo import haversine
from semloc.io import write_with_atomic
from semloc.retrieval.metrics import is_positive_matrix, positives_from_table

GOOD, BAD = "#1a9850", "#d73027"
GALLERY_DPI = 72


def top1_correct(
    ranked: np.ndarray, queries: GeoImageTable, database: GeoImageTable, radius_m: float
) -> np.ndarray:
    """(m,) bool: is each query's first retrieved image a positive?"""
    positives = positives_from_table(queries, database, radius_m)
    return is_positive_matrix(np.asarray(ranked)[:, :1], positives)[:, 0]


def disagreements(correct_a: np.ndarray, correct_b: np.ndarray, rows: int) -> np.ndarray:
    """Up to ``rows`` query indices where ``a`` fails and ``b`` succeeds, spread over the set."""
    where = np.flatnonzero(~correct_a & correct_b)
    if len(where) <= rows:
        return where
    return where[np.linspace(0, len(where) - 1, rows).round().astype(int)]


def _panel(ax, image: np.ndarray, title: str, colour: str | None) -> None:
    ax.imshow(image)
    ax.set_title(title, fontsize="small")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(colour is not None)
        if colour is not None:
            spine.set_edgecolor(colour)
            spine.set_linewidth(4)


def plot_gallery(
    picks: Sequence[int] | np.ndarray,
    queries: GeoImageTable,
    database: GeoImageTable,
    ranked: dict[str, np.ndarray],
    correct: dict[str, np.ndarray],
    target_png: str | os.PathLike,
    title: str,
) -> None:
    """A PNG with one row per picked query: query | top-1 of each method in ``ranked``."""
    names = list(ranked)
    rows = max(len(picks), 1)
    fig = Figure(figsize=(2.6 * (1 + len(names)), 2.1 * rows + 0.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1 + len(names), squeeze=False)
    fig.suptitle(title if len(picks) else f"{title}: no such query")
    positioned = queries.has_positions and database.has_positions
    for row, q in enumerate(picks):
        qrow = queries.row(q)
        label = f"query {qrow['traversal']} #{qrow['frame']}"
        _panel(axes[row, 0], load_rgb(queries.resolve(qrow["path"])), label, None)
        for col, name in enumerate(names, start=1):
            d = int(ranked[name][q, 0])
            drow = database.row(d)
            text = name
            if positioned:
                metres = haversine(qrow["lat"], qrow["lon"], drow["lat"], drow["lon"])
                text += f": {float(metres):.0f} m"
            colour = GOOD if correct[name][q] else BAD
            _panel(axes[row, col], load_rgb(database.resolve(drow["path"])), text, colour)
    if not len(picks):
        for ax in axes.ravel():
            ax.set_visible(False)
    write_with_atomic(target_png, lambda path: _save_quantised(fig, path))


def _save_quantised(fig: Figure, path) -> None:
    """Save as a 256-colour PNG: photographs in RGB PNG cost ~1 MB a gallery, this ~4x less."""
    fig.set_dpi(GALLERY_DPI)
    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)  # attached by plot_gallery
    canvas.draw()
    rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
    rgb.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(
        path, format="PNG", optimize=True
    )
