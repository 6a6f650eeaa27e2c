"""Re-ranked twins of the evaluated methods: ``semloc evaluate --rerank MATCHER``.

Each method's top ``k`` is re-ranked by local matches (:mod:`semloc.retrieval.rerank`,
the inlier rule: no parameter to fit) and reported beside it as
``<method>+rerank-<matcher>``, on the same queries. The map's local features are
extracted once into a store in a temporary folder, shared by every method.

With ``--rerank-semantic MODE`` each is also re-ranked semantically
(:mod:`semloc.retrieval.rerank.semantic`), as ``<method>+rerank-<matcher>+sem-<MODE>``,
from the same matches. The masks are the ``--segmenter``'s (the path the SD methods
use: :meth:`~semloc.zoo.model.SegmentationModel.segment`), or, without one, the
dataset's own label maps. ``fitted`` weights (or plain re-ranking, where they do not beat
it) are cross-fitted on two seeded halves of the queries (each half scored by the choice
made on the other), so no query is scored by a choice made on it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from semloc.data.images import load_label, load_rgb
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.metrics import is_positive_matrix, positives_from_table
from semloc.retrieval.rerank.map_features import build_map_features, open_map_features
from semloc.retrieval.rerank.options import RerankOptions, cli_options
from semloc.retrieval.rerank.reranker import Reranker, make_extractor, make_matcher
from semloc.retrieval.rerank.rules import apply_rule
from semloc.retrieval.rerank.semantic import (
    SemanticMatcher,
    cross_fitted_scores,
    mode_weights,
    named_weights,
    semantic_scores,
)
from semloc.retrieval.search import SearchResult


def rerank_options(
    matcher: str | None, k: int | None, width: int, semantic: str | None = None
) -> RerankOptions | None:
    """The checked options of ``--rerank MATCHER --rerank-k K --rerank-semantic MODE``
    (None without ``--rerank``); ``k`` (10 by default) may not exceed the ranked lists'
    ``width``."""
    if matcher is None and semantic is not None:
        raise SemlocInputError("--rerank-semantic: give --rerank MATCHER too")
    options = cli_options(matcher, k, width, 10, "the candidates ranked")
    return None if options is None else replace(options, semantic=semantic or "none").check()


def reranked_name(method: str, options: RerankOptions, semantic: bool = False) -> str:
    """``<method>+rerank-<matcher>``, with ``+sem-<mode>`` for its semantic re-ranking."""
    plain = f"{method}+rerank-{options.matcher}"
    return f"{plain}+sem-{options.semantic}" if semantic else plain


class MaskSource:
    """The label masks of a table's images: a segmentation bundle's predictions, or the
    table's own label maps (``label_path``) without one."""

    def __init__(self, segmenter: Any | None) -> None:
        self.segmenter = segmenter

    def identity(self) -> dict[str, str]:
        """What labelled the masks (stored beside the map's keypoint classes)."""
        if self.segmenter is None:
            return {"masks": "ground truth (label_path)"}
        return {"masks": str(self.segmenter.path)}

    def check(self, table: GeoImageTable) -> None:
        """Refuse ground-truth masks of a table without label maps (before any work)."""
        if self.segmenter is None and not table.has_labels():
            raise SemlocInputError(
                f"{table.source}: --rerank-semantic needs masks: give --segmenter "
                "CARD|BUNDLE, or a dataset whose every image has a label map"
            )

    def __call__(self, table: GeoImageTable) -> Iterator[np.ndarray]:
        """One ``(H, W)`` uint8 mask per row, in row order."""
        self.check(table)
        if self.segmenter is None:
            for path in table.column("label_path"):
                yield load_label(table.resolve(path))
            return
        for path in table.paths():
            yield self.segmenter.segment([table.resolve(path)])[0]


def _images(table: GeoImageTable, what: str) -> Iterator[np.ndarray]:
    """The table's images in row order, with a progress bar."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeRemainingColumn(), transient=True) as progress:
        task = progress.add_task(what, total=len(table))
        for path in table.paths():
            yield load_rgb(table.resolve(path))
            progress.advance(task)


def mask_source(segmenter: str | os.PathLike | None) -> MaskSource:
    """The masks of ``--segmenter`` (a segmentation card or bundle, loaded and checked
    here), or of the dataset's label maps without one."""
    if segmenter is None:
        return MaskSource(None)
    from semloc.zoo.model import SegmentationModel, load

    model = load(segmenter)
    if not isinstance(model, SegmentationModel):
        raise SemlocInputError(f"--segmenter: {segmenter} is not a segmentation model")
    return MaskSource(model)


def match_lists(
    lists: Sequence[SearchResult],
    database: GeoImageTable,
    queries: GeoImageTable,
    options: RerankOptions,
    store_path: Path,
    masks: MaskSource | None = None,
) -> tuple[list[tuple[np.ndarray, np.ndarray | None]], dict[str, float]]:
    """Match each query with the first ``k`` candidates of every one of ``lists`` (each
    pair once) against the map's local features at ``store_path`` (extracted there unless
    a store of these settings and images is there already, as after an interruption).
    Returns per list ``(plain (m, k) inliers, by_class (m, k, N_CLASSES) semantic inliers
    or None when options.semantic is none)`` and the stage times (ms)."""
    extractor = make_extractor(options)
    try:
        store = open_map_features(store_path, extractor, database.paths())
    except SemlocInputError:
        images = _images(database, f"local features ({options.matcher}): map")
        store = build_map_features(database.paths(), images, extractor, store_path)
    reranker = Reranker(options, store, extractor, make_matcher(options))
    found: list[tuple[np.ndarray, np.ndarray | None]]
    if options.semantic == "none":
        inliers = reranker.shared_inliers(lists, _images(queries, "re-ranking"))
        found = [(counts, None) for counts in inliers]
    else:
        source = MaskSource(None) if masks is None else masks
        try:
            matcher = SemanticMatcher.open(reranker, source.identity())
        except SemlocInputError:
            matcher = SemanticMatcher.label_map(reranker, source(database), source.identity())
        labelled = zip(_images(queries, "re-ranking"), source(queries), strict=True)
        found = [(plain, by_class) for plain, by_class in matcher.evidence(lists, labelled)]
    return found, {k: round(v, 2) for k, v in reranker.times.summary().items()}


def add_reranked(
    ranked: dict[str, SearchResult],
    database: GeoImageTable,
    queries: GeoImageTable,
    methods: Sequence[str],
    options: RerankOptions,
    masks: MaskSource | None = None,
) -> dict[str, dict[str, Any]]:
    """Add the re-ranked list of each of ``methods`` to ``ranked`` (and its semantic one
    when ``options.semantic`` is not ``none``, labelled by ``masks``); return each one's
    record: the method it re-ranks (``plain``: the plain re-ranking beside a semantic
    one), the options, the class weights, and the stage times."""
    lists = [ranked[method] for method in methods]  # one pass over the queries for all
    with tempfile.TemporaryDirectory(prefix="semloc-rerank-") as tmp:
        found, stage_ms = match_lists(lists, database, queries, options, Path(tmp) / "map", masks)
    settings = {**asdict(options), "size": list(options.size)}
    records = {}
    for method, (counts, by_class) in zip(methods, found, strict=True):
        name = reranked_name(method, options)
        ranked[name] = apply_rule(ranked[method], counts, options.rule, options.w)
        # stage_ms: of the one pass shared by every method
        records[name] = {"reranks": method, "options": settings, "stage_ms": stage_ms}
        if by_class is None:
            continue
        scores, weights = _semantic_scores(
            ranked[method], counts, by_class, options, database, queries
        )
        semantic = reranked_name(method, options, semantic=True)
        ranked[semantic] = apply_rule(ranked[method], scores, options.rule, options.w)
        records[semantic] = {**records[name], "plain": name, "class_weights": weights}
    return records


def _semantic_scores(
    result: SearchResult,
    plain: np.ndarray,
    by_class: np.ndarray,
    options: RerankOptions,
    database: GeoImageTable,
    queries: GeoImageTable,
) -> tuple[np.ndarray, Any]:
    """The semantic scores of one list and its class weights (two halves' for ``fitted``)."""
    if options.semantic != "fitted":
        weights = mode_weights(options.semantic)
        return semantic_scores(by_class, weights), named_weights(weights)
    positives = positives_from_table(queries, database)
    hits = is_positive_matrix(result.indices[:, : options.k], positives)
    return cross_fitted_scores(plain, by_class, hits)
