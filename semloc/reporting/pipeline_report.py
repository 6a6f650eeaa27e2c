"""The pipeline's report: every method on the test split, the hybrids' gains, W curves, galleries.

``report.json`` keeps the stable schema ``{"split": "test", "w_selected": W,
"methods": {name: {"recall@n": {...}, "top1_recall@d": {...}}}, "per_condition":
{condition: {"methods": {...}}}}`` (plus ``gains``, ``hybrids`` and the full curves).
A hybrid's gain is given in points (hundredths) of Recall@1 and Top-1 recall@5 m over
the better of its two inputs and over the best single method, as the thesis states
its headline (Section 4.6), with a paired bootstrap 95 % interval over the test queries
(:mod:`semloc.reporting.spread`): a gain whose interval holds 0 cannot be told from noise.
A re-ranked method (the ``rerank`` stage) is compared the same way with its global list
and, for semantic re-ranking, with plain re-ranking (:func:`rerank_gains`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.reporting.gallery import disagreements, plot_gallery, top1_correct
from semloc.reporting.report import MISSING, summary_schema, write_report
from semloc.reporting.spread import paired_bootstrap_ci
from semloc.reporting.w_ablation import plot_w_ablation
from semloc.retrieval.method_registry import SINGLE_METHODS
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import load_results

RULE_NAMES = {
    "eq3.6": "Eq. 3.6",
    "linear": "the linear fusion W·D_SD + (1−W)·D_LD",
    "adaptive": "the query-adaptive linear fusion (each query's W predicted from its two lists;"
    " W below is the best fixed W, used where the model did not beat it in cross-validation)",
}
HEADLINE = (("recall@n", "1", "Recall@1"), ("top1_recall@d", "5", "Top-1 recall@5m"))
TOP1_RADIUS_M = 5.0  # the radius of the headline Top-1 recall@D

#: per method, per headline label: (m,) bool, "the top-1 image is a positive"
Outcomes = dict[str, dict[str, np.ndarray]]


def headline_outcomes(
    ranked: Mapping, queries: GeoImageTable, database: GeoImageTable, radius_m: float
) -> Outcomes:
    """Each method's per-query outcome of the two headline metrics (Recall@1 within
    ``radius_m``; Top-1 recall@5 m where the table has positions)."""
    radii = {"Recall@1": radius_m}
    if queries.has_positions and database.has_positions:
        radii["Top-1 recall@5m"] = TOP1_RADIUS_M
    return {
        method: {label: top1_correct(r.indices, queries, database, d) for label, d in radii.items()}
        for method, r in ranked.items()
    }


def panel_masks(queries: GeoImageTable) -> dict[str, np.ndarray]:
    """The query rows of each report panel: ``all`` and every condition."""
    conditions = queries.column("condition")
    masks = {"all": np.ones(len(queries), dtype=bool)}
    return masks | {str(c): conditions == c for c in sorted(set(conditions))}


def _points(summary: Mapping[str, Mapping], method: str, group: str, key: str) -> float | None:
    value = summary.get(method, {}).get(group, {}).get(key)
    return None if value is None else 100.0 * value


def hybrid_gains(methods: Mapping[str, Mapping], name: str, inputs: list[str]) -> dict:
    """Points gained by hybrid ``name`` over its best input and over the best single method."""
    singles = [m for m in SINGLE_METHODS if m in methods]
    gains = {}
    for group, key, label in HEADLINE:
        value = _points(methods, name, group, key)
        if value is None:
            continue
        for over, pool in (("inputs", inputs), ("best_single", singles)):
            scored = {m: p for m in pool if (p := _points(methods, m, group, key)) is not None}
            best = max(scored, key=scored.__getitem__)
            gains[f"{label} over {over}"] = {"over": best, "points": round(value - scored[best], 2)}
    return gains


def add_intervals(
    gains: dict, outcomes: list[Outcomes], masks: list[dict[str, np.ndarray]]
) -> None:
    """Add ``ci95`` (points) to every gain of ``gains[hybrid][panel][label over ...]``:
    a paired bootstrap of the hybrid against the method it is compared with, over the
    panel's queries of every seed (one stratum per seed)."""
    for name, by_panel in gains.items():
        for panel, entries in by_panel.items():
            for text, gain in entries.items():
                label = text.split(" over ")[0]
                pairs = [
                    (o[name][label][m[panel]], o[gain["over"]][label][m[panel]])
                    for o, m in zip(outcomes, masks, strict=True)
                    if panel in m and m[panel].any()
                ]
                if pairs:
                    wins, base = zip(*pairs, strict=True)
                    gain["ci95"] = list(paired_bootstrap_ci(wins, base))


def gains_markdown(gains: Mapping, title: str, conditions: bool = False) -> str:
    """The gains table: points over the better input and the best single method, of all
    queries (the headline), or with ``conditions`` of each condition's queries."""
    labels = [label for _, _, label in HEADLINE]
    header = [f"{label} vs {over}" for over in ("better input", "best single") for label in labels]
    keys = [f"{label} over {over}" for over in ("inputs", "best_single") for label in labels]
    rows = [
        (name, panel, [g.get(key) for key in keys])
        for name, by_panel in gains.items()
        for panel, g in by_panel.items()
        if (panel != "all") == conditions
    ]
    intro = (
        "Points of the hybrid minus the named method; [95 % paired bootstrap interval "
        "over the test queries]. An interval that holds 0 is no evidence of a gain."
    )
    return interval_table(title, intro, "Hybrid", header, rows)


def interval_table(
    title: str,
    intro: str,
    first_column: str,
    header: Sequence[str],
    rows: Iterable[tuple[str, str, Sequence[Mapping | None]]],
) -> str:
    """A markdown table of differences in points with their intervals (:func:`gain_cell`).

    One row per ``(name, panel, cells)``; a cell of None is shown as missing.
    """
    lines = [
        f"## {title}",
        "",
        intro,
        "",
        f"| {first_column} | Queries | " + " | ".join(header) + " |",
        "|---" * (2 + len(header)) + "|",
    ]
    for name, panel, cells in rows:
        text = [MISSING if c is None else gain_cell(c) for c in cells]
        lines.append(f"| {name} | {panel} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def gain_cell(gain: Mapping) -> str:
    """``+1.2 [-0.5, +2.9] (method)``: the points, their interval, what they are over."""
    ci = gain.get("ci95")
    interval = "" if ci is None else f" [{ci[0]:+.1f}, {ci[1]:+.1f}]"
    return f"{gain['points']:+.1f}{interval} ({gain['over']})"


def rerank_gains(
    records: Mapping[str, Mapping], outcomes: Outcomes, masks: Mapping[str, np.ndarray]
) -> dict:
    """``{reranked: {panel: {"<label> over global"|"<label> over plain": {"over", "points",
    "ci95"}}}}``: each re-ranked method of ``records`` (``reranks``: its global list;
    ``plain``: its plain re-ranking, for a semantic one) minus what it is compared with."""
    gains: dict = {}
    for name, record in records.items():
        compared = {"global": record["reranks"]}
        if record.get("plain"):
            compared["plain"] = record["plain"]
        for panel, mask in masks.items():
            if not mask.any():
                continue
            entries = gains.setdefault(name, {}).setdefault(panel, {})
            for label, wins in outcomes[name].items():
                for what, other in compared.items():
                    base = outcomes[other][label][mask]
                    points = 100.0 * (float(wins[mask].mean()) - float(base.mean()))
                    entries[f"{label} over {what}"] = {"over": other, "points": round(points, 2)}
    add_intervals(gains, [outcomes], [dict(masks)])
    return gains


def panel_table(by_name: Mapping, title: str, intro: str, first_column: str) -> str:
    """:func:`interval_table` of ``{name: {panel: {column: difference}}}``: one row per
    name and panel, one column per column text found (sorted)."""
    labels = sorted(
        {text for panels in by_name.values() for entries in panels.values() for text in entries}
    )
    rows = [
        (name, panel, [entries.get(text) for text in labels])
        for name, panels in by_name.items()
        for panel, entries in panels.items()
    ]
    return interval_table(title, intro, first_column, labels, rows)


def rerank_gains_markdown(gains: Mapping, title: str) -> str:
    """The gains table: one row per re-ranked method and panel."""
    intro = (
        "Points of the re-ranked method minus its global list (and, for semantic re-ranking, "
        "minus plain re-ranking of the same list); [95 % paired bootstrap interval over the "
        "queries]. An interval that holds 0 is no evidence of a difference."
    )
    return panel_table(gains, title, intro, "Re-ranked")


def panel_gains(schema: Mapping, hybrids: Mapping[str, Mapping]) -> dict:
    """``{hybrid: {panel: hybrid_gains(...)}}`` of a report's summary schema."""
    panels = {"all": schema["methods"]} | {
        cond: entry["methods"] for cond, entry in schema["per_condition"].items()
    }
    return {
        name: {panel: hybrid_gains(methods, name, h["inputs"]) for panel, methods in panels.items()}
        for name, h in hybrids.items()
    }


def _galleries(
    table: GeoImageTable,
    ranked: Mapping,
    hybrids: Mapping[str, Mapping],
    out: Path,
    radius_m: float,
    rows: int,
) -> dict[str, Path]:
    """Per hybrid: queries its LD input fails and it gets right, and the reverse."""
    database, queries = table.database_and_queries("test")
    images = {}
    for name, h in hybrids.items():
        ld = h["inputs"][0]
        pair = {ld: ranked[ld].indices, name: ranked[name].indices}
        correct = {m: top1_correct(r, queries, database, radius_m) for m, r in pair.items()}
        for fails, wins in ((ld, name), (name, ld)):
            picks = disagreements(correct[fails], correct[wins], rows)
            target = out / "galleries" / f"{fails}_fails_{wins}_succeeds.png"
            title = f"{fails} fails, {wins} succeeds ({len(picks)} shown)"
            plot_gallery(picks, queries, database, pair, correct, target, title)
            images[f"{fails} fails, {wins} succeeds"] = target
    return images


def write_pipeline_report(
    cfg: Mapping, outputs: Mapping[str, Mapping], out: Path, resumed: Sequence[str] = ()
) -> Path:
    """Score every method's saved test lists and write ``out/report.{md,json}`` with figures.
    ``resumed`` names the stages that continued an interrupted run: the report says so."""
    ev = cfg["evaluation"]
    table = GeoImageTable.load(outputs["masks"]["table"])
    database, queries = table.database_and_queries("test")
    ranked = load_results(Path(outputs["search"]["results"]) / "test")
    hybrids = outputs["search"]["hybrids"]
    reranked = outputs.get("rerank", {}).get("reranked", {})
    if reranked:
        ranked |= load_results(Path(outputs["rerank"]["results"]) / "test")
    order = [m for m in (*SINGLE_METHODS, *hybrids, *reranked) if m in ranked]
    results = {
        m: evaluate(ranked[m].indices, queries, database, radius_m=ev["radius_m"]) for m in order
    }
    images = {}
    for name, h in hybrids.items():
        target = out / f"w_ablation_{name}.png"
        plot_w_ablation({float(w): c for w, c in h["curve"].items()}, target, chosen_w=h["w"])
        images[f"W ablation of {name} (val)"] = target
    images |= _galleries(table, ranked, hybrids, out, ev["radius_m"], ev["gallery_rows"])
    schema = summary_schema(results)
    gains = panel_gains(schema, hybrids)
    outcomes = headline_outcomes(ranked, queries, database, ev["radius_m"])
    add_intervals(gains, [outcomes], [panel_masks(queries)])
    headline = gains_markdown(gains, "Gains of the hybrids (points, test split)")
    per_condition = gains_markdown(gains, "Gains per condition (points, test split)", True)
    sections, details = [headline], [per_condition]
    reranking = rerank_gains(reranked, outcomes, panel_masks(queries)) if reranked else {}
    if reranking:
        title = "Re-ranking gains (points, test split)"
        sections.append(rerank_gains_markdown(reranking, title))
    primary = "hybrid_dl" if "hybrid_dl" in hybrids else next(iter(hybrids), None)
    notes = [
        f"Test split of {os.path.relpath(outputs['masks']['table'], out)}: {len(queries)} "
        f"queries against "
        f"{len(database)} database images; a positive lies within {ev['radius_m']:g} m.",
        *(
            f"{name} = {RULE_NAMES[h['rule']]} of {h['inputs'][0]} (LD) and {h['inputs'][1]} "
            f"(SD), W = {h['w']:g} chosen on the validation split (Recall@1), never on test."
            for name, h in hybrids.items()
        ),
        "sd_handcrafted is Eq. 3.1 on the retrained segmenter's masks; hybrid_fl is FusionNet "
        "on [sd_netvlad ‖ ld_netvlad] (Section 3.5.2).",
    ]
    if resumed:
        notes.append(
            f"Resumed after an interruption: {', '.join(resumed)}. A fit resumed from its "
            "last.ckpt continues with another data order and RNG state than an uninterrupted "
            "one, so these numbers can differ from an uninterrupted run's (`semloc pipeline "
            "--force STAGE` reruns a stage from the start)."
        )
    extra = {
        "split": "test",
        "w_selected": None if primary is None else hybrids[primary]["w"],
        "hybrids": {n: {k: h[k] for k in ("inputs", "rule", "w")} for n, h in hybrids.items()},
        "gains": gains,
        "resumed_stages": list(resumed),
    }
    if reranked:
        extra |= {"reranked": reranked, "rerank_gains": reranking}
    title = "semloc pipeline report"
    return write_report(
        results,
        out,
        title,
        images=images,
        notes=notes,
        sections=sections,
        extra=extra,
        detail_sections=details,
    )
