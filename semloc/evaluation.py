"""Evaluate retrieval methods on a GeoImageTable: describe, search, score per condition.

The database is every ``database`` row (optionally of one split); queries are every
``query`` row of the same split. Results are the dictionaries of
:func:`semloc.metrics.evaluate`, keyed by method name, ready for the report.
:func:`evaluate_hybrid` adds the decision-level Hybrid-VL of two methods (Eq. 3.6),
its weight W chosen on the validation split and scored on the test split.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.descriptors.baselines import describe_table
from semloc.hybrid import fuse, select_w
from semloc.metrics import evaluate
from semloc.retrieval import SearchResult, exact_search

MAX_N = 20  # Recall@N is reported for N = 1..20 (thesis Section 4.1)
HYBRID_K = 10  # candidates per method fused by Eq. 3.6 (thesis: k = 10)


def database_and_queries(
    table: GeoImageTable, split: str | None = None
) -> tuple[GeoImageTable, GeoImageTable]:
    """The database and query tables of ``split`` (all rows with a split when None)."""
    return table.select(role="database", split=split), table.select(role="query", split=split)


def evaluate_methods(
    table: GeoImageTable,
    methods: Sequence[str],
    split: str | None = None,
    radius_m: float = 25.0,
    progress: bool = True,
) -> dict[str, dict]:
    """Recall@N / Top-1 recall@D of each baseline method, overall and per query condition."""
    database, queries = database_and_queries(table, split)
    k = min(MAX_N, len(database))
    results = {}
    for method in methods:
        db_desc = describe_table(database, method, progress=progress)
        q_desc = describe_table(queries, method, progress=progress)
        found = exact_search(q_desc, db_desc, k=k)
        results[method] = evaluate(
            found.indices, queries, database, radius_m=radius_m, ns=range(1, k + 1)
        )
    return results


def _search_split(
    table: GeoImageTable, descriptors: np.ndarray, split: str, k: int
) -> tuple[SearchResult, GeoImageTable, GeoImageTable]:
    """Exact search of a split's queries against its database, from whole-table descriptors."""
    rows = table.df["split"].to_numpy() == split
    db_rows = rows & (table.df["role"].to_numpy() == "database")
    q_rows = rows & (table.df["role"].to_numpy() == "query")
    found = exact_search(descriptors[q_rows], descriptors[db_rows], k=min(k, int(db_rows.sum())))
    return found, table.subset(db_rows), table.subset(q_rows)


def evaluate_hybrid(
    table: GeoImageTable,
    ld_method: str,
    sd_method: str,
    radius_m: float = 25.0,
    progress: bool = True,
) -> tuple[dict[str, dict], float, dict]:
    """LD, SD and their Hybrid-VL_DL on the test split; W swept on the validation split.

    Returns ``(results, w, curve)``: metrics per method (``ld_method``, ``sd_method``,
    ``hybrid_dl``), the W chosen on val (Section 4.6) and the val W-ablation curve.
    """
    descriptors = {m: describe_table(table, m, progress=progress) for m in (ld_method, sd_method)}
    val = {m: _search_split(table, d, "val", HYBRID_K) for m, d in descriptors.items()}
    test = {m: _search_split(table, d, "test", HYBRID_K) for m, d in descriptors.items()}
    (sd_val, db_val, q_val), (ld_val, _, _) = val[sd_method], val[ld_method]
    w, curve = select_w(sd_val, ld_val, q_val, db_val, radius_m=radius_m)
    (sd_test, database, queries), (ld_test, _, _) = test[sd_method], test[ld_method]
    ranked = {
        ld_method: ld_test.indices,
        sd_method: sd_test.indices,
        "hybrid_dl": fuse(sd_test, ld_test, w).indices,
    }
    ns = range(1, ld_test.indices.shape[1] + 1)
    results = {
        name: evaluate(r, queries, database, radius_m=radius_m, ns=ns) for name, r in ranked.items()
    }
    return results, w, curve
