"""The pipeline's ``rerank`` stage: the named methods' lists re-ranked by local matches.

On the val and the test split alike, each query of the ``masks`` table is matched with
the first ``rerank.k`` candidates of every listed method (each pair once:
:func:`~semloc.evaluation.reranking.match_lists`), the map's local features and their
classes (the run's own segmenter's masks, the ``masks`` stage's label maps) kept in
``features/<split>.*`` and the matches' evidence in ``evidence/<split>.npz``, so an
interrupted stage resumes where it stopped. Whatever is fitted is fitted on val and
applied to test: the ``fitted`` class weights, or plain re-ranking where they do not
beat it on val (:func:`~semloc.retrieval.rerank.semantic.fit_semantic`), and, for the
``mixed`` rule, its ``w`` (:func:`~semloc.retrieval.rerank.rules.fit_w`). Lists are
saved as ``<split>/<method>+rerank-<matcher>[+sem-<mode>].npz`` (the search stage's
format) and described in ``rerank.json``.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.evaluation.reranking import MaskSource, match_lists, reranked_name
from semloc.io import write_json_atomic, write_with_atomic
from semloc.retrieval.metrics import is_positive_matrix, positives_from_table
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.rules import apply_rule, fit_w
from semloc.retrieval.rerank.semantic import (
    chosen_scores,
    fit_semantic,
    mode_weights,
    named_weights,
)
from semloc.retrieval.search import SearchResult, load_results, save_results

SPLITS = ("val", "test")


def rerank_options(block: dict, k: int) -> RerankOptions:
    """The options of the config's ``rerank`` block (already checked), with ``k``
    (at most the split's list width) and semantic matching when any mode is asked."""
    fields = {key: v for key, v in block.items() if key not in ("methods", "semantic", "size")}
    semantic = "filter" if block["semantic"] else "none"
    size = (int(block["size"][0]), int(block["size"][1]))
    return RerankOptions(**{**fields, "k": k}, size=size, semantic=semantic).check()


def _evidence(
    folder: Path, split: str, lists: list[SearchResult], tables: tuple, options: RerankOptions
) -> tuple[np.ndarray, np.ndarray]:
    """The split's ``(lists, m, k)`` plain inliers and ``(lists, m, k, classes)`` semantic
    ones (empty without semantic modes), read back from ``evidence/<split>.npz`` when there."""
    cache = folder / "evidence" / f"{split}.npz"
    if not cache.is_file():
        database, queries = tables
        store = folder / "features" / f"{split}.{options.matcher}"
        masks = MaskSource(None) if options.semantic != "none" else None
        found, _ = match_lists(lists, database, queries, options, store, masks)
        plain = np.stack([p for p, _ in found])
        semantic = [b for _, b in found if b is not None]
        by_class = np.stack(semantic) if semantic else np.zeros(0)
        cache.parent.mkdir(parents=True, exist_ok=True)
        write_with_atomic(cache, lambda tmp: np.savez(tmp, plain=plain, by_class=by_class))
    with np.load(cache) as saved:
        return saved["plain"], saved["by_class"]


def run_rerank(cfg: dict, table: str, results: str, folder: Path) -> dict[str, Any]:
    """The stage: re-rank, fit on val, save both splits' lists; returns its outputs."""
    block, radius = cfg["rerank"], cfg["evaluation"]["radius_m"]
    labelled = GeoImageTable.load(table)  # label_path: the run's predicted masks
    scores: dict[str, dict[str, np.ndarray]] = {}  # split -> name -> inliers (by class)
    found_lists: dict[str, dict[str, SearchResult]] = {}
    hits: dict[str, np.ndarray] = {}
    for split in SPLITS:
        tables = labelled.database_and_queries(split)
        ranked = load_results(Path(results) / split)
        lists = [ranked[method] for method in block["methods"]]
        options = rerank_options(block, min(block["k"], lists[0].indices.shape[1]))
        positives = positives_from_table(tables[1], tables[0], radius_m=radius)
        found_lists[split] = ranked
        plain, by_class = _evidence(folder, split, lists, tables, options)
        scores[split] = {}
        for j, method in enumerate(block["methods"]):
            hits[f"{split}/{method}"] = is_positive_matrix(
                ranked[method].indices[:, : options.k], positives
            )
            scores[split][reranked_name(method, options)] = plain[j]
            if block["semantic"]:
                scores[split][f"{method}/by_class"] = by_class[j]
    return _fitted_and_saved(cfg, folder, scores, found_lists, hits)


def _class_weights(
    mode: str, val_plain: np.ndarray, val_by_class: np.ndarray, val_hits: np.ndarray
) -> np.ndarray | None:
    """The weights of ``mode``: fixed, or ``fitted`` on every val query (None: plain
    re-ranking, where the fitted weights do not beat it there)."""
    if mode != "fitted":
        return mode_weights(mode)
    every = np.ones(len(val_hits), dtype=bool)
    return fit_semantic(val_plain, val_by_class, val_hits, every)[0]


def _fitted_and_saved(
    cfg: dict,
    folder: Path,
    scores: dict[str, dict[str, np.ndarray]],
    ranked: dict[str, dict[str, SearchResult]],
    hits: dict[str, np.ndarray],
) -> dict[str, Any]:
    """Class weights and ``w`` fitted on val, every list re-ranked and saved, records."""
    block = cfg["rerank"]
    options = rerank_options(block, block["k"])
    records: dict[str, dict[str, Any]] = {}
    for method in block["methods"]:
        val_hits = hits[f"val/{method}"]
        plain = reranked_name(method, options)
        variants: dict[str, tuple[str, dict[str, np.ndarray], np.ndarray | None]] = {
            plain: ("none", {s: scores[s][plain].astype(np.float64) for s in SPLITS}, None)
        }
        for mode in block["semantic"]:
            by_class = {s: scores[s][f"{method}/by_class"] for s in SPLITS}
            fitted = _class_weights(mode, scores["val"][plain], by_class["val"], val_hits)
            name = reranked_name(method, replace(options, semantic=mode), semantic=True)
            per_split = {s: chosen_scores(scores[s][plain], by_class[s], fitted) for s in SPLITS}
            variants[name] = (mode, per_split, fitted)
        for name, (mode, per_split, weights) in variants.items():
            w = None
            if block["rule"] == "mixed":
                every = np.ones(len(val_hits), dtype=bool)
                w, _ = fit_w(ranked["val"][method], per_split["val"], val_hits, every)
            for split in SPLITS:
                reranked = apply_rule(ranked[split][method], per_split[split], block["rule"], w)
                save_results({name: reranked}, folder / split)
            records[name] = {
                "reranks": method,
                "plain": None if mode == "none" else plain,
                "semantic": mode,
                # None for plain, and for a fitted mode that fell back to plain
                "class_weights": None if weights is None else named_weights(weights),
                "w": w,
                "options": {**asdict(options), "size": list(options.size), "semantic": mode},
            }
    write_json_atomic(folder / "rerank.json", records)
    return {"results": str(folder), "reranked": records}
