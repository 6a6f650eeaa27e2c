"""The W ablation curve of a list fusion (Section 4.6, Figs. 4.13-4.14): recall@1 and
recall@5 against SD-VL's weight ``W``, as :func:`semloc.retrieval.list_fusion.rules.select_w`
measured it on the validation queries."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError
from semloc.io import write_with_atomic

PLOTTED = ("recall@1", "recall@5")


def plot_w_ablation(
    curve: Mapping[float, Mapping[str, float]],
    target_png: str | os.PathLike,
    chosen_w: float | None = None,
) -> None:
    """Write the W ablation curve (Figs. 4.13-4.14): recall@1 and recall@5 against ``W``.

    ``curve`` is :func:`select_w`'s output (keys may be strings, as read back from JSON);
    ``chosen_w``, when given, is marked with a dashed vertical line. Written atomically.
    """
    if not curve:
        raise SemlocInputError(f"{target_png}: nothing to plot (empty W curve)")
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # only when plotting
    from matplotlib.figure import Figure

    ws = sorted(curve, key=float)
    fig = Figure(figsize=(5.0, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for key, marker in zip(PLOTTED, "os", strict=True):
        pts = [(float(w), float(curve[w][key])) for w in ws if key in curve[w]]
        if pts:
            ax.plot(*zip(*pts, strict=True), marker=marker, label=key)
    if chosen_w is not None:
        ax.axvline(float(chosen_w), color="grey", linestyle="--", label=f"chosen W = {chosen_w:g}")
    ax.set(
        title="Hybrid-VL_DL: W ablation",
        xlabel="W (SD-VL weight)",
        ylabel="recall",
        xlim=(-0.02, 1.02),
        ylim=(0.0, 1.02),
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    write_with_atomic(target_png, lambda path: fig.savefig(path, dpi=100))


def w_ablation_plots(records: Mapping[str, Mapping[str, Any]], out: Path) -> dict[str, Path]:
    """A W ablation plot (validation Recall@1/5 per W) of each hybrid whose W was swept,
    as the pipeline draws them: ``{caption: path}`` for the report."""
    images = {}
    for i, (name, record) in enumerate(records.items()):
        if len(record["curve"]) > 1:
            target = out / f"w_ablation_{i}.png"
            curve = {float(w): c for w, c in record["curve"].items()}
            plot_w_ablation(curve, target, chosen_w=record["w_selected"])
            images[f"W ablation of {name} (validation queries)"] = target
    return images
