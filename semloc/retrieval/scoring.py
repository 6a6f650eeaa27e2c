"""Evaluate retrieval methods on a GeoImageTable: describe, search, score per condition.

The database is every ``database`` row (optionally of one split); queries are every
``query`` row of the same split. Results are the dictionaries of
:func:`semloc.retrieval.metrics.evaluate`, keyed by method name, ready for the report. (The
learnt methods and the hybrids are scored by the pipeline, :mod:`semloc.pipeline`.)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.descriptors.baselines import describe_table
from semloc.retrieval.index import build_index
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import SearchResult

MAX_N = 20  # Recall@N is reported for N = 1..20 (thesis Section 4.1)


TableDescriber = Callable[[GeoImageTable], np.ndarray]
"""``(n, D)`` float32 descriptors of every row of a table (e.g. a zoo model's)."""


def rank_methods(
    database: GeoImageTable,
    queries: GeoImageTable,
    methods: Sequence[str],
    progress: bool = True,
    describers: Mapping[str, TableDescriber] | None = None,
) -> dict[str, SearchResult]:
    """Each method's top-``MAX_N`` (at most the database) lists of the queries: a method
    of ``describers`` is described by it, any other is a named baseline."""
    k = min(MAX_N, len(database))
    describers = describers or {}
    ranked = {}
    for method in methods:
        if method in describers:
            db_desc, q_desc = describers[method](database), describers[method](queries)
        else:
            db_desc = describe_table(database, method, progress=progress)
            q_desc = describe_table(queries, method, progress=progress)
        ranked[method] = build_index(db_desc).search(q_desc, k=k)
    return ranked


def score_methods(
    ranked: dict[str, SearchResult],
    database: GeoImageTable,
    queries: GeoImageTable,
    radius_m: float = 25.0,
) -> dict[str, dict]:
    """Recall@N (N = 1..k) / Top-1 recall@D of ranked lists, overall and per condition."""
    scored = {}
    for method, found in ranked.items():
        ns = range(1, found.indices.shape[1] + 1)
        scored[method] = evaluate(found.indices, queries, database, radius_m=radius_m, ns=ns)
    return scored


def evaluate_methods(
    table: GeoImageTable,
    methods: Sequence[str],
    split: str | None = None,
    radius_m: float = 25.0,
    progress: bool = True,
) -> dict[str, dict]:
    """Recall@N / Top-1 recall@D of each baseline method, overall and per query condition."""
    database, queries = table.database_and_queries(split)
    ranked = rank_methods(database, queries, methods, progress=progress)
    return score_methods(ranked, database, queries, radius_m=radius_m)
