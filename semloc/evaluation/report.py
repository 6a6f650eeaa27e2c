"""The report of ``semloc evaluate``: score methods on a dataset and write it.

Hybrids of any two methods (:mod:`semloc.evaluation.hybrids`) are chosen on
validation queries that are not scored, and scored beside their inputs.

With two or more methods the report says whether their differences are real: each method
against the best other one, per panel (all queries, each condition), in points of
Recall@1 (and Top-1 recall@5 m where the dataset has positions) with a 95 % paired
bootstrap interval over the queries — the same intervals as the pipeline's hybrid gains.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from semloc.data.readers import read_dataset
from semloc.data.synthtown import save_contact_sheets
from semloc.evaluation.hybrids import (
    HybridRequest,
    add_hybrids,
    hybrids_markdown,
    keep_scored,
    validation_queries,
)
from semloc.evaluation.reranking import MaskSource, add_reranked
from semloc.reporting.pipeline_report import (
    Outcomes,
    headline_outcomes,
    panel_masks,
    panel_table,
    rerank_gains,
    rerank_gains_markdown,
)
from semloc.reporting.report import write_report
from semloc.reporting.spread import paired_bootstrap_ci
from semloc.reporting.w_ablation import w_ablation_plots
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.scoring import TableDescriber, rank_methods, score_methods

RADIUS_M = 25.0
OVER = "best other"


def method_comparisons(outcomes: Outcomes, masks: Mapping[str, np.ndarray]) -> dict:
    """``{method: {panel: {"<label> over best other": {"over", "points", "ci95"}}}}``: the
    points of each method minus the best other method of the panel on that metric, with a
    paired bootstrap interval over the panel's queries. Empty for fewer than two methods."""
    if len(outcomes) < 2:
        return {}
    comparisons: dict = {}
    for method, by_label in outcomes.items():
        for panel, mask in masks.items():
            if not mask.any():
                continue
            entries = comparisons.setdefault(method, {}).setdefault(panel, {})
            for label, wins in by_label.items():
                others = {
                    m: float(o[label][mask].mean()) for m, o in outcomes.items() if m != method
                }
                best = max(others, key=others.__getitem__)
                low, high = paired_bootstrap_ci([wins[mask]], [outcomes[best][label][mask]])
                entries[f"{label} over {OVER}"] = {
                    "over": best,
                    "points": round(100.0 * (float(wins[mask].mean()) - others[best]), 2),
                    "ci95": [low, high],
                }
    return comparisons


def comparisons_markdown(comparisons: Mapping) -> str:
    """The comparisons table, one row per method and panel."""
    intro = (
        "Points of the method minus the best other method of the panel; [95 % paired "
        "bootstrap interval over the queries]. An interval that holds 0 is no evidence of a "
        "difference."
    )
    return panel_table(comparisons, "Differences between the methods", intro, "Method")


def evaluate_and_report(
    data: Path,
    methods: Sequence[str],
    out: Path,
    split: str | None = None,
    format: str | None = None,
    describers: Mapping[str, TableDescriber] | None = None,
    hybrids: Sequence[HybridRequest] = (),
    seed: int = 0,
    reranking: RerankOptions | None = None,
    masks: MaskSource | None = None,
) -> Path:
    """Evaluate ``methods`` on the dataset at ``data`` (any reader: ``format``, detected
    when None) and write the report into ``out``; ``describers`` describe the methods that
    are not baselines (zoo models: :func:`semloc.evaluation.describers.zoo_describers`).
    ``hybrids`` fuse two of the methods, W chosen on validation queries (``seed``: of the
    random half used when the dataset has no val split to choose on). ``reranking`` adds
    each method re-ranked by local matches beside it
    (:func:`~semloc.evaluation.reranking.add_reranked`; ``masks`` label the images for
    semantic re-ranking), with the points it gains over its global list."""
    table = read_dataset(data, format=format)
    if masks is not None:
        masks.check(table)
    database, queries = table.database_and_queries(split)
    ranked = rank_methods(database, queries, methods, describers=describers)
    extra: dict = {}
    if reranking is not None:
        extra["reranked"] = add_reranked(ranked, database, queries, methods, reranking, masks)
    records: dict = {}
    if hybrids:
        inputs = sorted({m for h in hybrids for m in (h.ld, h.sd)})
        validation = validation_queries(
            table, split, ranked, database, queries, inputs, describers, seed
        )
        records = add_hybrids(ranked, validation, hybrids, RADIUS_M)
        ranked, queries = keep_scored(ranked, queries, validation.scored)
    results = score_methods(ranked, database, queries, radius_m=RADIUS_M)
    outcomes = headline_outcomes(ranked, queries, database, RADIUS_M)
    comparisons = method_comparisons(outcomes, panel_masks(queries))
    title = f"semloc evaluation of {data}" + (f" ({split} split)" if split else "")
    images = {}
    if table.has_labels():
        images = {p.stem: p for p in save_contact_sheets(table, out / "contact_sheets")}
    sections = [comparisons_markdown(comparisons)] if comparisons else []
    if "reranked" in extra:
        extra["rerank_gains"] = rerank_gains(extra["reranked"], outcomes, panel_masks(queries))
        sections.append(rerank_gains_markdown(extra["rerank_gains"], "Re-ranking gains"))
    extra |= {"comparisons": comparisons, "scored_queries": len(queries)}
    if records:
        sections.insert(0, hybrids_markdown(records))
        extra["hybrids"] = records
        images |= w_ablation_plots(records, out)
    return write_report(results, out, title=title, images=images, sections=sections, extra=extra)
