"""Localization metrics of thesis Section 4.1: Recall@N (25 m) and Top-1 recall@D.

A query is correctly localized if at least one of its top N retrieved database
images is a *positive*: within ``radius_m`` (25 m) of the query's ground-truth
position (haversine), or listed in the dataset's explicit ground truth when it
has no GPS. Every query counts in the denominator: a query without any positive
in the database can never be localized and counts as a failure (their number is
reported as ``n_without_positive``).

Ranked retrieval results are ``(m, k)`` arrays of database row indices, one row
per query, best first (see :class:`semloc.retrieval.search.SearchResult`); negative
entries (faiss's "no result") never count as a hit. The same Recall@N as a torchmetrics
``Metric``, accumulated over batches, is :class:`semloc.retrieval.recall_metric.RecallAtN`
(its own module, so that this one imports neither torch nor torchmetrics).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from semloc.errors import SemlocInputError
from semloc.geo import haversine, radius_neighbours

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

DEFAULT_RADIUS_M = 25.0
DEFAULT_DS = range(5, 155, 5)
MAX_DEFAULT_N = 20


# ------------------------------------------------------------------------ ground truth
def positives_by_distance(
    query_latlon: ArrayLike, db_latlon: ArrayLike, radius_m: float = DEFAULT_RADIUS_M
) -> list[np.ndarray]:
    """Database rows within ``radius_m`` metres (haversine, inclusive) of each query, nearest first.

    The positive criterion of Recall@N in thesis Section 4.1 (radius 25 m).
    """
    return radius_neighbours(query_latlon, db_latlon, radius_m, sort=True)


def _explicit_positives(queries: GeoImageTable, database: GeoImageTable) -> list[np.ndarray]:
    merged: dict[str, set[str]] = {}
    for table in (queries, database):
        for q, dbs in (table.positives or {}).items():
            merged.setdefault(q, set()).update(dbs)
    row = {path: i for i, path in enumerate(database.paths())}
    return [
        np.array(sorted(row[d] for d in merged.get(q, ()) if d in row), dtype=np.int64)
        for q in queries.paths()
    ]


def positives_from_table(
    queries: GeoImageTable, database: GeoImageTable, radius_m: float = DEFAULT_RADIUS_M
) -> list[np.ndarray]:
    """Positive database row indices of every query row.

    Uses the explicit ground truth (``positives``: query path -> database paths, taken
    from either table; paths not in ``database`` are ignored) when present, else the
    positions (:func:`positives_by_distance`). Raises if neither is available.
    """
    if queries.positives is not None or database.positives is not None:
        return _explicit_positives(queries, database)
    if not (queries.has_positions and database.has_positions):
        raise SemlocInputError(
            f"{queries.source}: no ground truth: neither explicit positives nor lat/lon "
            "for every query and database image"
        )
    return positives_by_distance(queries.latlon(), database.latlon(), radius_m)


def is_positive_matrix(ranked: ArrayLike, positives: Sequence[ArrayLike]) -> np.ndarray:
    """``(m, k)`` bool: whether the j-th retrieved image of query i is one of its positives."""
    ranked = _as_ranked(ranked)
    if len(positives) != len(ranked):
        raise SemlocInputError(
            f"{len(positives)} positive lists for {len(ranked)} ranked queries: "
            "expected one per query"
        )
    hits = np.zeros(ranked.shape, dtype=bool)
    for i, (row, pos) in enumerate(zip(ranked, positives, strict=True)):
        hits[i] = np.isin(row, np.asarray(pos, dtype=np.int64)) & (row >= 0)
    return hits


# ----------------------------------------------------------------------------- metrics
def _as_ranked(ranked: ArrayLike) -> np.ndarray:
    arr = np.asarray(ranked)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise SemlocInputError(
            "ranked: expected an (m, k) integer array of database indices, "
            f"got {arr.dtype} {arr.shape}"
        )
    return arr


def sorted_ns(ns: Iterable[int]) -> list[int]:
    """The distinct Ns of Recall@N, ascending; refused unless every N >= 1."""
    ns = sorted({int(n) for n in ns})
    if not ns or ns[0] < 1:
        raise SemlocInputError(f"Recall@N needs at least one N >= 1, got {ns}")
    return ns


def check_ns(ns: Iterable[int], k: int) -> list[int]:
    """:func:`sorted_ns`, refused when the largest N exceeds the ``k`` images retrieved."""
    ns = sorted_ns(ns)
    if ns[-1] > k:
        raise SemlocInputError(f"Recall@{ns[-1]} needs at least N retrieved images, only k = {k}")
    return ns


def _recall_from_hits(hits: np.ndarray, ns: Iterable[int] | None) -> dict[int, float]:
    if len(hits) == 0:
        raise SemlocInputError("Recall@N of zero queries is undefined")
    k = hits.shape[1]
    ns = check_ns(range(1, min(MAX_DEFAULT_N, k) + 1) if ns is None else ns, k)
    first_hit = np.where(hits.any(axis=1), hits.argmax(axis=1), hits.shape[1])
    return {n: float(np.mean(first_hit < n)) for n in ns}


def recall_at_n(
    ranked: ArrayLike, positives: Sequence[ArrayLike], ns: Iterable[int] | None = None
) -> dict[int, float]:
    """Recall@N (thesis Section 4.1): fraction of all queries with a positive among their top N.

    ``ranked`` is ``(m, k)``; every ``N`` must satisfy ``1 <= N <= k`` (default
    ``1..min(20, k)``). Queries with no positive at all count as failures.
    """
    return _recall_from_hits(is_positive_matrix(ranked, positives), ns)


def top1_error_m(
    ranked_or_top1: ArrayLike, query_latlon: ArrayLike, db_latlon: ArrayLike
) -> np.ndarray:
    """Haversine distance (m) between each query and its top-ranked database image."""
    ranked = np.asarray(ranked_or_top1)
    top1 = ranked[:, 0] if ranked.ndim == 2 else ranked
    q = np.asarray(query_latlon, dtype=np.float64).reshape(-1, 2)
    db = np.asarray(db_latlon, dtype=np.float64).reshape(-1, 2)
    if top1.ndim != 1 or len(top1) != len(q):
        raise SemlocInputError(
            f"top-1 results of shape {ranked.shape} for {len(q)} query positions"
        )
    if len(top1) and (top1.min() < 0 or top1.max() >= len(db)):
        raise SemlocInputError(f"top-1 database indices must lie in 0..{len(db) - 1}")
    return haversine(q[:, 0], q[:, 1], db[top1, 0], db[top1, 1])


def _recall_from_errors(errors: np.ndarray, ds: Iterable[float]) -> dict[float, float]:
    if len(errors) == 0:
        raise SemlocInputError("Top-1 recall@D of zero queries is undefined")
    return {d: float(np.mean(errors <= d)) for d in ds}


def top1_recall_at_d(
    ranked_or_top1: ArrayLike,
    query_latlon: ArrayLike,
    db_latlon: ArrayLike,
    ds: Iterable[float] = DEFAULT_DS,
) -> dict[float, float]:
    """Top-1 recall@D (thesis Section 4.1): fraction of queries whose top-1 image is within D m.

    ``ranked_or_top1`` is ``(m, k)`` ranked indices or ``(m,)`` top-1 indices. A query
    counts when the haversine distance is ``<= D`` (the thesis says "less than"; the
    boundary is included here, like the 25 m radius of the positives).
    """
    return _recall_from_errors(top1_error_m(ranked_or_top1, query_latlon, db_latlon), ds)


def _summary(
    hits: np.ndarray,
    has_positive: np.ndarray,
    errors: np.ndarray | None,
    ns: Iterable[int] | None,
    ds: Sequence[float],
) -> dict:
    out: dict = {
        "recall@N": _recall_from_hits(hits, ns),
        "n_queries": len(hits),
        "n_without_positive": int((~has_positive).sum()),
    }
    if errors is not None:
        out["top1_recall@D"] = _recall_from_errors(errors, ds)
    return out


def evaluate(
    ranked: ArrayLike,
    queries: GeoImageTable,
    database: GeoImageTable,
    radius_m: float = DEFAULT_RADIUS_M,
    ns: Iterable[int] | None = None,
    ds: Iterable[float] = DEFAULT_DS,
) -> dict:
    """All Section 4.1 metrics of one method's ranked results, overall and per query condition.

    Returns ``{"recall@N": {N: r}, "top1_recall@D": {D: r}, "n_queries": m,
    "n_without_positive": c, "radius_m": radius_m, "per_condition": {condition: {...}}}``
    where each per-condition entry has the same keys except ``per_condition`` and
    ``radius_m``. ``top1_recall@D`` is present only when both tables have positions.
    ``ns`` defaults to ``1..min(20, k)``. Values are plain Python numbers (JSON-ready).
    """
    ranked = _as_ranked(ranked)
    if len(ranked) != len(queries):
        raise SemlocInputError(f"{len(ranked)} ranked rows for {len(queries)} queries")
    if ranked.size and ranked.max() >= len(database):
        raise SemlocInputError(
            f"ranked index {ranked.max()} beyond the {len(database)} database images"
        )
    ns, ds = None if ns is None else list(ns), list(ds)
    positives = positives_from_table(queries, database, radius_m)
    hits = is_positive_matrix(ranked, positives)
    has_positive = np.array([len(p) > 0 for p in positives], dtype=bool)
    errors = None
    if queries.has_positions and database.has_positions:
        errors = top1_error_m(ranked, queries.latlon(), database.latlon())

    result = _summary(hits, has_positive, errors, ns, ds)
    result["radius_m"] = float(radius_m)
    result["per_condition"] = {}
    conditions = queries.column("condition")
    for condition in dict.fromkeys(conditions):
        rows = conditions == condition
        sub_errors = None if errors is None else errors[rows]
        result["per_condition"][str(condition)] = _summary(
            hits[rows], has_positive[rows], sub_errors, ns, ds
        )
    return result
