"""Nearest-neighbour search over descriptor stores (the kNN matching step of thesis Section 3.3).

Exact brute-force search; the faiss indexes of :mod:`semloc.retrieval.index` (PCA, HNSW,
IVF-PQ) keep the same :class:`SearchResult` contract. Ranked lists are saved as one
``<method>.npz`` per method (:func:`save_results`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from semloc.errors import SemlocInputError
from semloc.io import write_with_atomic

Metric = Literal["l2", "cosine"]
METRICS = ("l2", "cosine")
_CHUNK_ELEMENTS = 1 << 24  # query-chunk x database distance entries held at once (128 MiB f64)


@dataclass(frozen=True)
class SearchResult:
    """The k nearest database rows of every query, best first.

    ``indices`` is ``(m, k)`` int64 and ``distances`` ``(m, k)`` float32: one row per
    query. The thesis (Section 2.2) writes these as the ``k x m_ngh`` and ``k x m_dist``
    matrices; they are the transpose of these arrays.
    """

    indices: np.ndarray
    distances: np.ndarray


def _as_matrix(x: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 2:
        raise SemlocInputError(f"{name}: expected a 2-D (rows, dim) array, got shape {arr.shape}")
    return arr


def _squared_norms(x: np.ndarray, name: str, offset: int = 0) -> np.ndarray:
    norms = np.einsum("ij,ij->i", x, x)
    bad = ~np.isfinite(norms)
    if bad.any():
        raise SemlocInputError(f"{name}: NaN or infinite values in row {offset + np.argmax(bad)}")
    return norms


def _unit_rows(x: np.ndarray, norms: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.sqrt(norms), np.finfo(np.float64).tiny)[:, None]


def _top_k(dist: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(dist, axis=1, kind="stable")[:, :k]
    return order, np.take_along_axis(dist, order, axis=1)


def _chunk_distances(
    chunk: np.ndarray, db: np.ndarray, db_norms: np.ndarray, metric: Metric, start: int
) -> np.ndarray:
    """Ranking distances of a query chunk to all database rows: squared L2 or 1 - cos."""
    q_norms = _squared_norms(chunk, "query descriptors", offset=start)
    if metric == "cosine":
        dist = 1.0 - _unit_rows(chunk, q_norms) @ db.T
    else:
        dist = q_norms[:, None] + db_norms[None, :] - 2.0 * (chunk @ db.T)
    return np.maximum(dist, 0.0, out=dist)


def exact_search(
    query: ArrayLike,
    database: ArrayLike,
    k: int = 10,
    metric: Metric = "l2",
    batch_size: int | None = None,
) -> SearchResult:
    """Exact k-nearest-neighbour search of every query row among the database rows.

    Distances, smaller is better:

    - ``"l2"``: Euclidean distance, as in the thesis's ``k x m_dist`` (Section 2.2; note
      that faiss ``IndexFlatL2`` reports its square). Ranked on the squared distance,
      computed in float64 as ``||q||^2 + ||d||^2 - 2 q.d`` and clamped at 0;
    - ``"cosine"``: ``1 - cos(q, d)`` in ``[0, 2]`` (an all-zero row has cosine 0).

    Ties are broken deterministically: database rows at equal (float64) distance
    rank by lower database index (a stable sort of each distance row).

    Queries are processed ``batch_size`` rows at a time, so the working memory is
    ``batch_size x n`` float64 plus the database itself; by default the chunk holds
    about 16 M distances. Each chunk is fully sorted (``O(n log n)`` per query):
    large maps should use a faiss index instead.

    Raises :class:`SemlocInputError` for non-2-D inputs, a dimension mismatch,
    non-finite values, an unknown metric, or ``k`` outside ``1..n``.
    """
    q, db = _as_matrix(query, "query descriptors"), _as_matrix(database, "database descriptors")
    if q.shape[1] != db.shape[1]:
        raise SemlocInputError(
            f"descriptor dimension mismatch: query dim {q.shape[1]} != database dim {db.shape[1]}"
        )
    if metric not in METRICS:
        raise SemlocInputError(f"metric must be one of {'|'.join(METRICS)}, got {metric!r}")
    n = len(db)
    if not 1 <= k <= n:
        raise SemlocInputError(f"k={k} must be between 1 and the database size ({n} images)")
    if batch_size is None:
        batch_size = max(1, _CHUNK_ELEMENTS // n)
    elif batch_size < 1:
        raise SemlocInputError(f"batch_size must be >= 1, got {batch_size}")

    db = db.astype(np.float64, copy=False)
    db_norms = _squared_norms(db, "database descriptors")
    if metric == "cosine":
        db = _unit_rows(db, db_norms)
    indices = np.empty((len(q), k), dtype=np.int64)
    distances = np.empty((len(q), k), dtype=np.float32)
    for start in range(0, len(q), batch_size):
        chunk = q[start : start + batch_size].astype(np.float64, copy=False)
        order, best = _top_k(_chunk_distances(chunk, db, db_norms, metric, start), k)
        rows = slice(start, start + len(chunk))
        indices[rows] = order
        distances[rows] = np.sqrt(best) if metric == "l2" else best
    return SearchResult(indices=indices, distances=distances)


def save_results(results: Mapping[str, SearchResult], folder: Path) -> None:
    """One ``<method>.npz`` (indices, distances) per method in ``folder`` (atomic writes)."""
    folder.mkdir(parents=True, exist_ok=True)
    for method, r in results.items():

        def write(path: Path, r: SearchResult = r) -> None:
            with path.open("wb") as f:
                np.savez(f, indices=r.indices, distances=r.distances)

        write_with_atomic(folder / f"{method}.npz", write)


def load_results(folder: Path) -> dict[str, SearchResult]:
    """The results :func:`save_results` wrote, by method name."""
    out = {}
    for path in sorted(folder.glob("*.npz")):
        with np.load(path) as z:
            out[path.stem] = SearchResult(z["indices"], z["distances"])
    return out
