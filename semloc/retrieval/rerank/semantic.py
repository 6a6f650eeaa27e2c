"""Semantic re-ranking: a match counts according to the classes of its two endpoints.

Every keypoint takes the class of its pixel in its image's label mask (the mask resized
to the matching size by nearest neighbour, so no class is invented at a border). Of the
matches of a query and a candidate:

- those with an endpoint on sky, on a transient class (car, pedestrian, bicyclist) or on
  void are dropped: the sky changes with the weather and the time of day, and a parked
  car or a passer-by is evidence of the day, not of the place;
- those whose two endpoints' classes disagree are rejected (a building corner matched to
  a tree is a wrong match);
- the rest are verified by the same MAGSAC model as plain re-ranking, and each inlier
  counts the weight of its class: the candidate's score is ``sum_c weight_c * inliers_c``.

**The filter acts before verification** (drop, then verify). MAGSAC then fits its model
to the static scene: a group of consistent matches on a car or on clouds cannot win the
model and push the building's matches out as outliers, which counting afterwards could
not repair; and the model is fitted on fewer outliers. Matching, the costly step, is
shared: one match per pair gives both plain re-ranking's inliers (MAGSAC on all matches)
and the semantic ones (MAGSAC on the kept matches), so the two are reported side by side
from one pass (:meth:`SemanticMatcher.evidence`).

The weights (``RerankOptions.semantic``, :data:`~semloc.retrieval.rerank.options.SEMANTIC_MODES`):

- ``filter``: 1 for every class kept (only the dropping and the rejection act);
- ``static``: the thesis's static classes, a fixed rule: 1 for those of its seven
  classes that are neither sky nor transient (Building, Wall in Building, Road,
  Pavement for Sidewalk, Tree: :data:`STATIC_CLASSES`), 0 for Pole, SignSymbol, Fence;
- ``fitted``: fitted on validation queries only (:func:`fit_class_weights`): a
  coordinate search, from the filter's weights, over :data:`WEIGHT_GRID` for one class at
  a time, keeping a change only where it raises the validation Recall@1 (two sweeps).
  It is small (7 numbers, each from 4 values) and each weight reads as "how much an
  inlier on this class is worth"; with no validation gain it stays the filter. Where the
  weighted semantic inliers do not beat plain re-ranking on the validation queries,
  ``fitted`` is plain re-ranking (:func:`fit_semantic`), as a hybrid that does not beat
  its better input is that input: semantics are used where they were seen to help.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from semloc.data.feature_store import read_keypoint_classes, write_keypoint_classes
from semloc.data.palette import (
    BICYCLIST,
    BUILDING,
    CAMVID_CLASSES,
    CAR,
    N_CLASSES,
    PAVEMENT,
    PEDESTRIAN,
    ROAD,
    SKY,
    TREE,
    VOID,
)
from semloc.errors import SemlocInputError
from semloc.retrieval.rerank.extractors import LocalFeatures
from semloc.retrieval.rerank.reranker import Reranker
from semloc.retrieval.rerank.rules import top1_recall

DROPPED_CLASSES = (SKY, CAR, PEDESTRIAN, BICYCLIST)
"""Classes whose matches never count: the sky and the transient classes."""
STATIC_CLASSES = (BUILDING, ROAD, PAVEMENT, TREE)
"""The thesis's seven classes (Section 3.3.2) in CamVid-11, less sky and car."""
KEPT_CLASSES = tuple(c for c in range(N_CLASSES) if c not in DROPPED_CLASSES)
WEIGHT_GRID = (0.0, 0.5, 1.0, 2.0)
SWEEPS = 2

LabelledImage = tuple[np.ndarray, np.ndarray]
"""An RGB image and its ``(H, W)`` label mask (CamVid ids), of any two sizes."""


def keypoint_classes(points: np.ndarray, mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(n,)`` uint8: the class of each of ``points`` (``(n, 2)`` pixel ``x, y`` in the
    matching image of ``size`` = ``(height, width)``) in ``mask`` resized to ``size`` by
    nearest neighbour."""
    labels = np.asarray(mask)
    if labels.ndim != 2:
        raise SemlocInputError(f"expected an (H, W) label mask, got shape {labels.shape}")
    height, width = size
    if labels.shape != (height, width):
        labels = cv2.resize(
            labels.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST
        )
    x = np.clip(np.floor(points[:, 0]).astype(np.int64), 0, width - 1)
    y = np.clip(np.floor(points[:, 1]).astype(np.int64), 0, height - 1)
    return labels[y, x].astype(np.uint8)


def kept_matches(
    query_classes: np.ndarray, candidate_classes: np.ndarray, pairs: np.ndarray
) -> np.ndarray:
    """``(s,)`` bool: the index ``pairs`` (query keypoint, candidate keypoint) whose two
    endpoints have one class, neither dropped (:data:`DROPPED_CLASSES`) nor void."""
    ours, theirs = query_classes[pairs[:, 0]], candidate_classes[pairs[:, 1]]
    unusable = np.isin(ours, (*DROPPED_CLASSES, VOID)) | (ours >= N_CLASSES)
    return (ours == theirs) & ~unusable


def mode_weights(mode: str) -> np.ndarray:
    """``(N_CLASSES,)`` float64 class weights of the fixed modes ``filter`` and ``static``."""
    weights = np.zeros(N_CLASSES)
    if mode == "filter":
        weights[list(KEPT_CLASSES)] = 1.0
    elif mode == "static":
        weights[list(STATIC_CLASSES)] = 1.0
    else:
        raise SemlocInputError(f"rerank.semantic: {mode!r} has no fixed weights (filter, static)")
    return weights


def semantic_scores(by_class: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``(m, k)`` weighted inlier counts of ``(m, k, N_CLASSES)`` per-class inliers."""
    return np.asarray(by_class, dtype=np.float64) @ np.asarray(weights, dtype=np.float64)


def fit_class_weights(
    by_class: np.ndarray, hits: np.ndarray, validation: np.ndarray
) -> tuple[np.ndarray, float]:
    """The ``fitted`` mode's class weights and their validation Recall@1, read from the
    ``validation`` rows only (an ``(m,)`` bool mask) of ``by_class`` (``(m, k,
    N_CLASSES)`` per-class inliers) and ``hits`` (``(m, >= k)`` "candidate is a positive").

    The coordinate search of the module docstring: start at the filter's weights; for each
    kept class in turn try every value of :data:`WEIGHT_GRID` and keep the best
    validation Recall@1 (the current value on a tie); two sweeps. Rows outside
    ``validation`` are never read."""
    validation = np.asarray(validation, dtype=bool)
    if validation.shape != (len(by_class),) or not validation.any():
        raise SemlocInputError(
            f"fit_class_weights: need a non-empty (m,) validation mask for m = {len(by_class)}"
        )
    counts = np.asarray(by_class)[validation].astype(np.float64)
    val_hits = np.asarray(hits)[validation, : counts.shape[1]]
    weights = mode_weights("filter")
    best = top1_recall(semantic_scores(counts, weights), val_hits)
    for _ in range(SWEEPS):
        for c in KEPT_CLASSES:
            for value in WEIGHT_GRID:
                trial = weights.copy()
                trial[c] = value
                found = top1_recall(semantic_scores(counts, trial), val_hits)
                if found > best:
                    best, weights = found, trial
    return weights, best


def named_weights(weights: np.ndarray) -> dict[str, float]:
    """The class weights by CamVid class name (for reports)."""
    return {name: float(w) for name, w in zip(CAMVID_CLASSES, weights, strict=True)}


@dataclass
class SemanticMatcher:
    """Plain and semantic evidence of query–candidate pairs, from one match per pair.

    ``reranker`` matches and verifies; ``map_classes`` holds the class of every keypoint
    of its store (:meth:`label_map`, stored beside the store's features)."""

    reranker: Reranker
    map_classes: np.ndarray

    @classmethod
    def open(cls, reranker: Reranker, source: dict) -> SemanticMatcher:
        """The matcher over ``reranker``'s store with its stored classes of ``source``."""
        classes = read_keypoint_classes(reranker.store, source)
        if classes is None:
            raise SemlocInputError(
                f"{reranker.store.path}: no keypoint classes beside it (semantic re-ranking "
                "needs the map's masks: label_map)"
            )
        return cls(reranker, classes)

    @classmethod
    def label_map(
        cls, reranker: Reranker, masks: Iterable[np.ndarray], source: dict
    ) -> SemanticMatcher:
        """Compute the class of every keypoint of ``reranker``'s store from ``masks`` (one
        label mask per map image, in row order), store it beside the store, and return
        the matcher."""
        store, size = reranker.store, reranker.options.size
        classes = np.zeros(store.meta["count"], dtype=np.uint8)
        seen = 0
        for row, mask in enumerate(masks):
            if row >= len(store):
                raise SemlocInputError(f"more masks than the {len(store)} map images")
            points, _ = store.features(row)
            classes[store.offsets[row] : store.offsets[row + 1]] = keypoint_classes(
                points, mask, (int(size[0]), int(size[1]))
            )
            seen = row + 1
        if seen != len(store):
            raise SemlocInputError(f"{seen} masks for {len(store)} map images")
        write_keypoint_classes(store, classes, source)
        return cls.open(reranker, source)

    def _classes(self, row: int) -> np.ndarray:
        offsets = self.reranker.store.offsets
        return np.asarray(self.map_classes[offsets[row] : offsets[row + 1]])

    def pair_evidence(
        self, features: LocalFeatures, query_classes: np.ndarray, row: int
    ) -> np.ndarray:
        """``(1 + N_CLASSES,)`` int64: plain re-ranking's inlier count (MAGSAC on every
        match), then the inliers per class of MAGSAC on the kept matches only."""
        out = np.zeros(1 + N_CLASSES, dtype=np.int64)
        candidate, pairs = self.reranker.matched_pairs(features, row)
        out[0] = np.count_nonzero(self.reranker.verify(features, candidate, pairs))
        kept = pairs[kept_matches(query_classes, self._classes(row), pairs)]
        inliers = kept[self.reranker.verify(features, candidate, kept)]
        out[1:] = np.bincount(query_classes[inliers[:, 0]], minlength=N_CLASSES)[:N_CLASSES]
        return out

    def query_evidence(self, query: LabelledImage, rows: np.ndarray) -> np.ndarray:
        """``(len(rows), 1 + N_CLASSES)`` :meth:`pair_evidence` of a labelled query with map
        ``rows`` (a negative row, faiss's "none", gives zeros)."""
        image, mask = query
        features = self.reranker.query_features(image)
        size = self.reranker.options.size
        classes = keypoint_classes(features.points, mask, (int(size[0]), int(size[1])))
        out = np.zeros((len(rows), 1 + N_CLASSES), dtype=np.int64)
        for j, row in enumerate(rows):
            if row >= 0:
                out[j] = self.pair_evidence(features, classes, int(row))
        return out

    def evidence(
        self, results: Sequence, queries: Iterable[LabelledImage]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per list of ``results`` (the same queries): ``(plain (m, k) inliers, by_class
        (m, k, N_CLASSES) semantic inliers)``, each pair matched once for every list."""
        found = self.reranker.shared_evidence(results, queries, self.query_evidence)
        if found and found[0].ndim == 2:  # no query at all
            k = found[0].shape[1]
            return [(f, np.zeros((0, k, N_CLASSES), dtype=np.int64)) for f in found]
        return [(f[..., 0], f[..., 1:]) for f in found]


def fit_semantic(
    plain: np.ndarray, by_class: np.ndarray, hits: np.ndarray, validation: np.ndarray
) -> tuple[np.ndarray | None, float]:
    """The ``fitted`` mode's choice on the ``validation`` rows: the class weights of
    :func:`fit_class_weights`, or None (plain re-ranking's ``(m, k)`` inlier counts
    ``plain``) where those do not beat plain re-ranking's validation Recall@1, as a
    hybrid that does not beat its better input falls back to it. With the validation
    Recall@1 of what is chosen."""
    weights, recall = fit_class_weights(by_class, hits, validation)
    validation = np.asarray(validation, dtype=bool)
    val_plain = np.asarray(plain, dtype=np.float64)[validation]
    plain_recall = top1_recall(val_plain, np.asarray(hits)[validation, : val_plain.shape[1]])
    return (None, plain_recall) if plain_recall >= recall else (weights, recall)


def chosen_scores(
    plain: np.ndarray, by_class: np.ndarray, weights: np.ndarray | None
) -> np.ndarray:
    """``(m, k)`` scores of :func:`fit_semantic`'s choice: weighted semantic inliers, or
    plain inliers where it chose None."""
    if weights is None:
        return np.asarray(plain, dtype=np.float64)
    return semantic_scores(by_class, weights)


def cross_fitted_scores(
    plain: np.ndarray, by_class: np.ndarray, hits: np.ndarray, seed: int = 0
) -> tuple[np.ndarray, list[dict[str, float] | str]]:
    """``(m, k)`` ``fitted`` scores where no query's choice saw it: the queries are cut
    into two seeded halves, the choice of :func:`fit_semantic` on each scores the other.
    For sets without validation queries of their own (``semloc evaluate``, SPED,
    Corridor). Returns the scores and each half's choice: weights by class name, or
    ``"plain"``."""
    m = len(by_class)
    if m < 2:
        raise SemlocInputError(f"rerank.semantic: fitted needs at least 2 queries, got {m}")
    half = np.zeros(m, dtype=bool)
    half[np.random.default_rng(seed).permutation(m)[: m // 2]] = True
    scores = np.zeros(by_class.shape[:2])
    chosen: list[dict[str, float] | str] = []
    for fit_rows in (half, ~half):
        weights, _ = fit_semantic(plain, by_class, hits, fit_rows)
        scores[~fit_rows] = chosen_scores(plain[~fit_rows], by_class[~fit_rows], weights)
        chosen.append("plain" if weights is None else named_weights(weights))
    return scores, chosen
