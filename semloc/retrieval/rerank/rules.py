"""A re-ranked candidate's score, and the one parameter of the mixed rule.

- ``inliers``: the candidate's inlier count; equal counts keep the global order.
- ``mixed``: ``(1 - w) * inliers / max inliers + w * similarity``, both per query in
  ``[0, 1]``: the inliers over the most any of the query's ``k`` candidates got, and the
  global similarity min-max normalised over the same ``k`` (1 for the global top-1, 0
  for the k-th). ``w = 0`` is the inlier order, ``w = 1`` the global order; in between,
  a candidate with a few more inliers than the global top-1 does not overtake it unless
  the global descriptor also rates it. ``w`` is the rule's only parameter:
  :func:`fit_w` picks it on validation queries (never on the scored ones) as the value
  of :data:`W_GRID` with the best Recall@1 there (the smallest such ``w`` on a tie).

The re-ranked list keeps :class:`~semloc.retrieval.search.SearchResult`'s convention
(smaller is better): the top ``k`` get ``1 - score`` (``1 / (1 + inliers)`` for the
inlier rule), in ``[0, 1]``; candidates past ``k`` keep their order after them, with
``1 +`` their global distance.
"""

from __future__ import annotations

import numpy as np

from semloc.errors import SemlocInputError
from semloc.retrieval.search import SearchResult

W_GRID = np.round(np.linspace(0.0, 1.0, 21), 2)


def _similarity(distances: np.ndarray) -> np.ndarray:
    """Per-row min-max of the negated distances: 1 for the row's best, 0 for its worst."""
    low, high = distances.min(axis=1, keepdims=True), distances.max(axis=1, keepdims=True)
    span = np.where(high > low, high - low, 1.0)
    return np.where(high > low, (high - distances) / span, 1.0)


def check_w(rule: str, w: float | None) -> None:
    """Refuse the mixed rule without its ``w`` (before any image is matched)."""
    if rule == "mixed" and w is None:
        raise SemlocInputError("rerank.w: the mixed rule needs w (given, or fitted by fit_w)")


def rule_scores(
    inliers: np.ndarray, distances: np.ndarray, rule: str, w: float | None
) -> np.ndarray:
    """``(m, k)`` float64 scores (higher is better) of the top-k candidates by ``rule``."""
    counts = inliers.astype(np.float64)
    check_w(rule, w)
    if rule == "inliers" or w is None:
        return counts
    most = np.maximum(counts.max(axis=1, keepdims=True), 1.0)
    return (1.0 - w) * counts / most + w * _similarity(distances.astype(np.float64))


def apply_rule(
    result: SearchResult, inliers: np.ndarray, rule: str, w: float | None = None
) -> SearchResult:
    """``result`` with its first ``k = inliers.shape[1]`` columns reordered by ``rule``
    (a stable sort: ties keep the global order) and the distances of the module docstring."""
    m, k = inliers.shape
    if result.indices.shape[0] != m or result.indices.shape[1] < k:
        raise SemlocInputError(
            f"{inliers.shape} inlier counts for a ranked list of shape {result.indices.shape}"
        )
    scores = rule_scores(inliers, result.distances[:, :k], rule, w)
    order = np.argsort(-scores, axis=1, kind="stable")
    head = np.take_along_axis(result.indices[:, :k], order, axis=1)
    best = np.take_along_axis(scores, order, axis=1)
    head_distances = 1.0 / (1.0 + best) if rule == "inliers" else 1.0 - best
    indices = np.concatenate([head, result.indices[:, k:]], axis=1)
    distances = np.concatenate([head_distances, 1.0 + result.distances[:, k:]], axis=1)
    return SearchResult(indices.astype(np.int64), distances.astype(np.float32))


def top1_recall(scores: np.ndarray, hits: np.ndarray) -> float:
    """Recall@1 of ``(m, k)`` candidate ``scores`` (higher is better; ties keep the global
    order, as :func:`apply_rule` sorts) given the ``(m, >= k)`` bool ``hits``."""
    top = np.argsort(-scores, axis=1, kind="stable")[:, 0]
    return float(np.asarray(hits)[np.arange(len(top)), top].mean())


def fit_w(
    result: SearchResult, inliers: np.ndarray, hits: np.ndarray, validation: np.ndarray
) -> tuple[float, dict[float, float]]:
    """The mixed rule's ``w`` with the best Recall@1 on the ``validation`` rows only.

    ``hits`` is the ``(m, >= k)`` bool "candidate is a positive" matrix of ``result``
    (:func:`semloc.retrieval.metrics.is_positive_matrix`); ``validation`` an ``(m,)``
    bool mask. Returns ``w`` and the validation Recall@1 of every ``w`` of the grid.
    Rows outside ``validation`` are never read, so they cannot leak into the choice.
    """
    validation = np.asarray(validation, dtype=bool)
    if validation.shape != (len(inliers),) or not validation.any():
        raise SemlocInputError(
            f"fit_w: need a non-empty (m,) validation mask for m = {len(inliers)} queries"
        )
    rows = SearchResult(result.indices[validation], result.distances[validation])
    k = inliers.shape[1]
    val_inliers, val_hits = inliers[validation], np.asarray(hits)[validation, :k]
    recall = {}
    for w in W_GRID:
        scores = rule_scores(val_inliers, rows.distances[:, :k], "mixed", float(w))
        recall[float(w)] = top1_recall(scores, val_hits)
    best = max(recall.values())
    return min(w for w, r in recall.items() if r == best), recall
