"""Evaluation reports: JSON numbers, a Markdown table per condition, and the Section 4.1 plots.

``results`` maps a method name (``LD-VL``, ``SD-VL``, ``Hybrid-VL``...) to the output
of :func:`semloc.retrieval.metrics.evaluate`. The plots mirror the thesis figures: Recall@N
against N (e.g. Fig. 4.7) and Top-1 recall@D against D in metres (e.g. Fig. 4.6),
one panel for all queries and one per query condition.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic, write_text_atomic, write_with_atomic

ALL = "all"
TABLE_NS = (1, 5, 10)
TABLE_DS = (5, 25)  # Top-1 recall@D columns of the tables: localization precision, then the radius
SUMMARY_DS = (5, 10, 25, 50)
MISSING = "–"
RECALL_N_PNG = "recall_at_n.png"
TOP1_D_PNG = "top1_recall_at_d.png"
_MARKERS = "os^xDv*+"

Curves = Mapping[str, Mapping[str, Mapping[float, float]]]  # panel -> method -> {x: recall}


def _plain(obj):
    """``obj`` with numpy scalars/arrays turned into Python numbers/lists (for JSON)."""
    if isinstance(obj, Mapping):
        return {_plain(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | np.ndarray):
        return [_plain(v) for v in obj]
    return obj.item() if isinstance(obj, np.generic) else obj


def _panels(results: Mapping[str, Mapping]) -> dict[str, dict[str, Mapping]]:
    """``{panel: {method: summary}}``: ``"all"`` first, then conditions in first-seen order."""
    panels: dict[str, dict[str, Mapping]] = {ALL: dict(results)}
    for method, r in results.items():
        for condition, summary in r.get("per_condition", {}).items():
            panels.setdefault(condition, {})[method] = summary
    return panels


def _curve(points: Mapping) -> dict[float, float]:
    """``{x: y}`` with numeric x, also for results read back from JSON (string keys)."""
    return {float(x): float(y) for x, y in points.items()}


def _curves(panels: Mapping[str, Mapping[str, Mapping]], key: str) -> dict:
    """``{panel: {method: curve}}`` of one metric, leaving out panels where no method has it."""
    curves = {
        panel: {m: s[key] for m, s in methods.items() if key in s}
        for panel, methods in panels.items()
    }
    return {panel: methods for panel, methods in curves.items() if methods}


def plot_curves(curves: Curves, target: str | os.PathLike, xlabel: str, ylabel: str) -> None:
    """Write a PNG with one subplot per panel and one line per method.

    ``curves`` is ``{panel: {method: {x: y}}}``; x may be a number or its string form (JSON).
    The panels share their axes and one legend above them (the methods are the same in
    every panel; a legend per panel was also most of the drawing time).
    """
    if not curves:
        raise SemlocInputError(f"{target}: nothing to plot (no curves)")
    n = len(curves)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = Figure(figsize=(4.2 * cols, 3.4 * rows + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True, sharey=True).ravel()
    labels: dict[str, Line2D] = {}
    for ax, (panel, methods) in zip(axes, curves.items(), strict=False):
        for i, (method, points) in enumerate(methods.items()):
            curve = _curve(points)
            xs = sorted(curve)
            (line,) = ax.plot(xs, [curve[x] for x in xs], marker=_MARKERS[i % len(_MARKERS)])
            labels.setdefault(method, line)
        ax.set(title=panel, ylim=(0.0, 1.02))
        ax.grid(alpha=0.3)
        ax.xaxis.set_tick_params(labelbottom=True)  # sharex hides them off the last row
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.supxlabel(xlabel)
    fig.supylabel(ylabel)
    columns = min(len(labels), 4)
    fig.legend(list(labels.values()), list(labels), loc="outside upper center", ncols=columns)
    write_with_atomic(target, lambda path: fig.savefig(path, dpi=100))


def _fmt(value: float | None) -> str:
    return MISSING if value is None else f"{value:.3f}"


def _table(methods: Mapping[str, Mapping]) -> list[str]:
    header = [f"Recall@{n}" for n in TABLE_NS] + [f"Top-1 recall@{d}m" for d in TABLE_DS]
    lines = [
        "| Method | " + " | ".join(header) + " | Queries | Without positive |",
        "|---" * (len(header) + 3) + "|",
    ]
    for method, s in methods.items():
        recall, top1 = _curve(s["recall@N"]), _curve(s.get("top1_recall@D", {}))
        values = [recall.get(n) for n in TABLE_NS] + [top1.get(d) for d in TABLE_DS]
        cells = [_fmt(v) for v in values] + [str(s["n_queries"]), str(s["n_without_positive"])]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def _markdown(
    title: str,
    panels: Mapping[str, Mapping[str, Mapping]],
    plots: list[str],
    images: Mapping[str, str],
    notes: list[str],
    sections: Sequence[str],
    detail_sections: Sequence[str],
) -> str:
    """The summary table of all queries first, then the notes and ``sections`` (the
    headline findings), then each condition's table and ``detail_sections``, then plots."""
    lines = [f"# {title}", "", "## All queries", "", *_table(panels[ALL]), ""]
    lines += [f"- {note}" for note in notes] + ([""] if notes else [])
    for section in sections:
        lines += [section.rstrip(), ""]
    for panel, methods in panels.items():
        if panel != ALL:
            lines += [f"## Condition: {panel}", "", *_table(methods), ""]
    for section in detail_sections:
        lines += [section.rstrip(), ""]
    lines += ["## Plots", ""]
    for caption, link in [(p, p) for p in plots] + list(images.items()):
        lines += [f"![{caption}]({link})", ""]
    return "\n".join(lines)


def compact_summary(summary: Mapping) -> dict:
    """The headline numbers of one :func:`semloc.retrieval.metrics.evaluate` summary: Recall@1/5/10
    and Top-1 recall@5/10/25/50 m, keyed by strings (the stable report.json schema)."""
    recall, top1 = _curve(summary["recall@N"]), _curve(summary.get("top1_recall@D", {}))
    out = {"recall@n": {str(n): recall[n] for n in TABLE_NS if n in recall}}
    out["top1_recall@d"] = {f"{d:g}": top1[d] for d in SUMMARY_DS if d in top1}
    return out


def summary_schema(results: Mapping[str, Mapping]) -> dict:
    """``{"methods": {name: compact}, "per_condition": {cond: {"methods": {...}}}}``."""
    panels = _panels(results)
    return {
        "methods": {m: compact_summary(s) for m, s in panels.pop(ALL).items()},
        "per_condition": {
            cond: {"methods": {m: compact_summary(s) for m, s in methods.items()}}
            for cond, methods in panels.items()
        },
    }


def write_report(
    results: Mapping[str, Mapping],
    out_dir: str | os.PathLike,
    title: str,
    images: Mapping[str, str | os.PathLike] | None = None,
    notes: list[str] | None = None,
    sections: Sequence[str] = (),
    extra: Mapping | None = None,
    detail_sections: Sequence[str] = (),
) -> Path:
    """Write ``report.json``, ``report.md`` and the Recall@N / Top-1 recall@D PNGs to ``out_dir``.

    ``results`` is ``{method: semloc.retrieval.metrics.evaluate(...) output}``. The Markdown has
    one table per panel (all queries first, then each condition): method x Recall@1/5/10
    and Top-1 recall@5m / @25m (thesis Section 4.1), with the query counts, followed by
    links to the plots and to the extra ``images`` (``{caption: path}``, linked relative
    to ``out_dir``). ``top1_recall_at_d.png`` is drawn only when some method has
    positions. ``sections`` are Markdown blocks placed after the all-queries table and the
    notes, ``detail_sections`` after the per-condition tables; ``extra`` is
    merged into ``report.json``, which also holds :func:`summary_schema` (``methods``,
    ``per_condition``) and the full ``results``. Every file is written atomically.
    Returns the path of ``report.md``.
    """
    if not results:
        raise SemlocInputError(f"{out_dir}: no results to report")
    out_dir = Path(out_dir)
    notes = list(notes or [])
    links = {
        name: os.path.relpath(Path(p).resolve(), out_dir.resolve())
        for name, p in (images or {}).items()
    }
    panels = _panels(results)
    plots = [RECALL_N_PNG]
    plot_curves(
        _curves(panels, "recall@N"), out_dir / RECALL_N_PNG, "N (retrieved images)", "Recall@N"
    )
    top1 = _curves(panels, "top1_recall@D")
    if top1:
        plots.append(TOP1_D_PNG)
        plot_curves(top1, out_dir / TOP1_D_PNG, "D (metres)", "Top-1 recall@D")
    report = {
        "title": title,
        **_plain(dict(extra or {})),
        **_plain(summary_schema(results)),
        "notes": notes,
        "images": links,
        "plots": plots,
        "results": _plain(results),
    }
    write_json_atomic(out_dir / "report.json", report)
    md_path = out_dir / "report.md"
    markdown = _markdown(title, panels, plots, links, notes, sections, detail_sections)
    write_text_atomic(md_path, markdown)
    return md_path
