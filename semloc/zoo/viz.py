"""``semloc localize --viz``: each query beside its top matches (thumbnails from the bundle),
and, in a re-ranking bundle, lines joining the verified local matches of the query and
its chosen image."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import ConnectionPatch

from semloc.errors import SemlocInputError
from semloc.io import write_with_atomic
from semloc.zoo.localizer import Localization, Localizer
from semloc.zoo.reranking import Verified

PANEL_INCHES = 1.9
MAX_LINES = 60  # verified matches drawn per query (evenly spaced), so the lines stay legible


def draw_verified(
    verified: Verified, query: Axes, query_shape: tuple[int, ...], match: Axes, thumb: np.ndarray
) -> None:
    """Join each verified match (at most :data:`MAX_LINES`) of the query panel and the
    chosen image's thumbnail panel, the matching image's pixels scaled to each panel's."""
    height, width = verified.size
    picked = np.linspace(0, verified.inliers - 1, min(verified.inliers, MAX_LINES)).astype(int)
    to_query = np.array([query_shape[1] / width, query_shape[0] / height])
    to_thumb = np.array([thumb.shape[1] / width, thumb.shape[0] / height])
    for i in picked:
        a, b = verified.query_points[i] * to_query, verified.map_points[i] * to_thumb
        match.add_artist(
            ConnectionPatch(
                xyA=tuple(a),
                xyB=tuple(b),
                coordsA="data",
                coordsB="data",
                axesA=query,
                axesB=match,
                color="lime",
                linewidth=0.5,
            )
        )


def draw_localizations(
    localizer: Localizer,
    queries: Sequence[np.ndarray],
    results: Sequence[Localization],
    names: Sequence[str],
    target: str | os.PathLike,
) -> None:
    """Write a PNG: one row per query, ``query | match 1 | ... | match k`` (atomically)."""
    if not results or len(queries) != len(results):
        raise SemlocInputError(f"{target}: nothing to draw")
    cols = 1 + max(len(r.matches) for r in results)
    fig = Figure(figsize=(PANEL_INCHES * cols, PANEL_INCHES * 0.9 * len(results)))
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(len(results), cols, squeeze=False))
    for row, (query, result, name) in enumerate(zip(queries, results, names, strict=True)):
        axes[row, 0].imshow(query)
        axes[row, 0].set_title(f"{name}\n{result.lat:.6f}, {result.lon:.6f}", fontsize=7)
        for col, match in enumerate(result.matches, start=1):
            axes[row, col].imshow(localizer.thumbnail(match.index))
            evidence = f"d={match.distance:.3f}"
            if match.inliers is not None:
                evidence += f", {match.inliers} inliers"
            axes[row, col].set_title(
                f"#{col} {os.path.basename(match.path)}\n{evidence}", fontsize=7
            )
        if result.verified is not None and result.verified.inliers:
            thumb = localizer.thumbnail(result.matches[0].index)
            draw_verified(result.verified, axes[row, 0], query.shape, axes[row, 1], thumb)
        for ax in axes[row]:
            ax.set_axis_off()
    method = localizer.spec["fusion"]["method"]
    fig.suptitle(f"query | top matches ({method}-level fusion, fused distance d)", fontsize=9)
    fig.tight_layout()
    write_with_atomic(target, lambda path: fig.savefig(path, dpi=100))
