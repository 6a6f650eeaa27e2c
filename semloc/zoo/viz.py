"""``semloc localize --viz``: each query beside its top matches (thumbnails from the bundle)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from semloc.errors import SemlocInputError
from semloc.io import write_with_atomic
from semloc.zoo.localizer import Localization, Localizer

PANEL_INCHES = 1.9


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
            axes[row, col].set_title(
                f"#{col} {os.path.basename(match.path)}\nd={match.distance:.3f}", fontsize=7
            )
        for ax in axes[row]:
            ax.set_axis_off()
    method = localizer.spec["fusion"]["method"]
    fig.suptitle(f"query | top matches ({method}-level fusion, fused distance d)", fontsize=9)
    fig.tight_layout()
    write_with_atomic(target, lambda path: fig.savefig(path, dpi=100))
