"""Re-ranked twins of the evaluated methods: ``semloc evaluate --rerank MATCHER``.

Each method's top ``k`` is re-ranked by local matches (:mod:`semloc.retrieval.rerank`,
the inlier rule: no parameter to fit) and reported beside it as
``<method>+rerank-<matcher>``, on the same queries. The map's local features are
extracted once into a store in a temporary folder, shared by every method.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from semloc.data.images import load_rgb
from semloc.data.table import GeoImageTable
from semloc.retrieval.rerank.map_features import build_map_features
from semloc.retrieval.rerank.options import RerankOptions, cli_options
from semloc.retrieval.rerank.reranker import Reranker, make_extractor, make_matcher
from semloc.retrieval.rerank.rules import apply_rule
from semloc.retrieval.search import SearchResult


def rerank_options(matcher: str | None, k: int | None, width: int) -> RerankOptions | None:
    """The checked options of ``--rerank MATCHER --rerank-k K`` (None without
    ``--rerank``); ``k`` (10 by default) may not exceed the ranked lists' ``width``."""
    return cli_options(matcher, k, width, 10, "the candidates ranked")


def reranked_name(method: str, options: RerankOptions) -> str:
    return f"{method}+rerank-{options.matcher}"


def _images(table: GeoImageTable, what: str) -> Iterator[np.ndarray]:
    """The table's images in row order, with a progress bar."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeRemainingColumn(), transient=True) as progress:
        task = progress.add_task(what, total=len(table))
        for path in table.paths():
            yield load_rgb(table.resolve(path))
            progress.advance(task)


def add_reranked(
    ranked: dict[str, SearchResult],
    database: GeoImageTable,
    queries: GeoImageTable,
    methods: Sequence[str],
    options: RerankOptions,
) -> dict[str, dict[str, Any]]:
    """Add the re-ranked list of each of ``methods`` to ``ranked``; return each one's
    record: the method it re-ranks, the options, and the stage times."""
    extractor = make_extractor(options)
    with tempfile.TemporaryDirectory(prefix="semloc-rerank-") as tmp:
        images = _images(database, f"local features ({options.matcher}): map")
        store = build_map_features(database.paths(), images, extractor, Path(tmp) / "map")
        reranker = Reranker(options, store, extractor, make_matcher(options))
        lists = [ranked[method] for method in methods]  # one pass over the queries for all
        inliers = reranker.shared_inliers(lists, _images(queries, "re-ranking"))
    stage_ms = {k: round(v, 2) for k, v in reranker.times.summary().items()}
    records = {}
    for method, counts in zip(methods, inliers, strict=True):
        name = reranked_name(method, options)
        ranked[name] = apply_rule(ranked[method], counts, options.rule, options.w)
        records[name] = {
            "reranks": method,
            "options": {**asdict(options), "size": list(options.size)},
            "stage_ms": stage_ms,  # of the one pass shared by every method
        }
    return records
