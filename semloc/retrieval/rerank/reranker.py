"""Re-rank the top ``k`` of a ranked list by local matches, timed stage by stage.

For each query: extract its local features (at ``RerankOptions.size``), then for each of
its first ``k`` candidates read the candidate's stored features, match (LightGlue, or
mutual nearest neighbours for SIFT / ORB) and verify with MAGSAC; the inlier counts then
reorder the ``k`` by the rule of :mod:`semloc.retrieval.rerank.rules`. The time of the
three stages is summed in :attr:`Reranker.times` (for the latency benchmark).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from semloc.data.feature_store import FeatureStore
from semloc.errors import SemlocInputError
from semloc.retrieval.keypoint_detection import Method
from semloc.retrieval.rerank.extractors import Extractor, LocalFeatures, OpenCVExtractor
from semloc.retrieval.rerank.geometry import inlier_mask
from semloc.retrieval.rerank.map_features import open_map_features
from semloc.retrieval.rerank.matching import MutualMatcher
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.rules import apply_rule, check_w
from semloc.retrieval.search import SearchResult

Q = TypeVar("Q")
"""What a query is to :meth:`Reranker.shared_evidence` (an RGB array, or an image and its mask)."""

Matcher = Callable[[LocalFeatures, LocalFeatures], np.ndarray]
"""Index pairs ``(s, 2)`` (query keypoint, candidate keypoint) of two images' features."""


def make_extractor(options: RerankOptions) -> Extractor:
    """The extractor of ``options.matcher`` (ALIKED/DISK for ``lightglue``)."""
    size = (int(options.size[0]), int(options.size[1]))
    if options.matcher == "lightglue":
        from semloc.retrieval.rerank.lightglue import LightGlueExtractor

        return LightGlueExtractor(options.features, options.max_keypoints, size)
    method: Method = "sift" if options.matcher == "sift" else "orb"
    return OpenCVExtractor(method, options.max_keypoints, size)


def make_matcher(options: RerankOptions) -> Matcher:
    """LightGlue for ``lightglue``, mutual nearest neighbours + ratio test otherwise."""
    if options.matcher == "lightglue":
        from semloc.retrieval.rerank.lightglue import LightGlueMatcher

        return LightGlueMatcher(options.features, (int(options.size[0]), int(options.size[1])))
    return MutualMatcher(options.ratio)


@dataclass
class StageTimes:
    """Seconds spent per stage, summed over ``queries`` queries and ``pairs`` pairs."""

    extraction_s: float = 0.0
    matching_s: float = 0.0
    verification_s: float = 0.0
    queries: int = 0
    pairs: int = 0

    def summary(self) -> dict[str, float]:
        """Milliseconds: extraction per query, matching and verification per pair, and the
        whole re-ranking per query."""
        q, p = max(self.queries, 1), max(self.pairs, 1)
        total = self.extraction_s + self.matching_s + self.verification_s
        return {
            "query_extraction_ms": 1e3 * self.extraction_s / q,
            "matching_ms_per_pair": 1e3 * self.matching_s / p,
            "verification_ms_per_pair": 1e3 * self.verification_s / p,
            "total_ms_per_query": 1e3 * total / q,
        }


class Reranker:
    """Re-ranks ranked lists against a map whose local features are in ``store``."""

    def __init__(
        self,
        options: RerankOptions,
        store: FeatureStore,
        extractor: Extractor,
        matcher: Matcher,
    ) -> None:
        self.options, self.store = options.check(), store
        self.extractor, self.matcher = extractor, matcher
        self.times = StageTimes()

    @classmethod
    def load(
        cls,
        options: RerankOptions,
        store_path: str | os.PathLike,
        paths: Sequence[str] | None = None,
    ) -> Reranker:
        """The re-ranker of ``options`` over the store at ``store_path`` (checked to be this
        extractor's features, of ``paths`` when given); options are checked first."""
        options.check()
        extractor = make_extractor(options)
        store = open_map_features(store_path, extractor, paths)
        return cls(options, store, extractor, make_matcher(options))

    def _candidate(self, row: int) -> LocalFeatures:
        return self.extractor.from_stored(*self.store.features(row))

    def matched_pairs(self, features: LocalFeatures, row: int) -> tuple[LocalFeatures, np.ndarray]:
        """Map row ``row``'s features and the ``(s, 2)`` index pairs (query keypoint,
        candidate keypoint) of all its matches with the query's ``features``, before any
        verification (timed into :attr:`times`)."""
        candidate = self._candidate(row)
        start = time.perf_counter()
        pairs = self.matcher(features, candidate)
        self.times.matching_s += time.perf_counter() - start
        self.times.pairs += 1
        return candidate, pairs

    def verify(
        self, features: LocalFeatures, candidate: LocalFeatures, pairs: np.ndarray
    ) -> np.ndarray:
        """``(s,)`` bool: which of the index ``pairs`` the geometric model (MAGSAC) keeps
        (timed into :attr:`times`)."""
        start = time.perf_counter()
        mask = inlier_mask(
            features.points[pairs[:, 0]],
            candidate.points[pairs[:, 1]],
            self.options.geometry,
            self.options.threshold,
        )
        self.times.verification_s += time.perf_counter() - start
        return mask

    def verified_pairs(self, features: LocalFeatures, row: int) -> tuple[LocalFeatures, np.ndarray]:
        """Map row ``row``'s features and the ``(s, 2)`` index pairs (query keypoint,
        candidate keypoint) of its matches with the query's ``features`` that the
        geometric model verifies (timed into :attr:`times`)."""
        candidate, pairs = self.matched_pairs(features, row)
        return candidate, pairs[self.verify(features, candidate, pairs)]

    def query_features(self, query: np.ndarray) -> LocalFeatures:
        """The local features of an RGB ``query`` (timed into :attr:`times`)."""
        start = time.perf_counter()
        features = self.extractor(query)
        self.times.extraction_s += time.perf_counter() - start
        self.times.queries += 1
        return features

    def query_inliers(
        self, query: np.ndarray, candidates: Sequence[int] | np.ndarray
    ) -> np.ndarray:
        """``(len(candidates),)`` inlier counts of an RGB ``query`` with map rows
        ``candidates`` (a negative row, faiss's "none", counts 0)."""
        features = self.query_features(query)
        counts = np.zeros(len(candidates), dtype=np.int64)
        for j, row in enumerate(candidates):
            if row >= 0:
                counts[j] = len(self.verified_pairs(features, int(row))[1])
        return counts

    def inliers(self, result: SearchResult, queries: Iterable[np.ndarray]) -> np.ndarray:
        """``(m, k)`` inlier counts of each query (RGB arrays, in ``result``'s row order)
        with its first ``k`` candidates."""
        return self.shared_inliers([result], queries)[0]

    def shared_inliers(
        self, results: Sequence[SearchResult], queries: Iterable[np.ndarray]
    ) -> list[np.ndarray]:
        """The ``(m, k)`` inlier counts of each of ``results`` (lists of the same queries,
        e.g. several methods'): each query's features are extracted once and each pair of
        a query and a map image is matched once, however many lists name it."""
        return self.shared_evidence(results, queries, self.query_inliers)

    def shared_evidence(
        self,
        results: Sequence[SearchResult],
        queries: Iterable[Q],
        evidence: Callable[[Q, np.ndarray], np.ndarray],
    ) -> list[np.ndarray]:
        """``evidence(query, rows)`` (an array of ``len(rows)`` rows, e.g. inlier counts)
        of each query with the distinct map rows among its first ``k`` candidates in any of
        ``results``, spread back to each list: ``(m, k, ...)`` per list, so that a pair
        named by several lists is matched once. Checks the lists and the query count."""
        k = self.options.k
        m = results[0].indices.shape[0]
        for result in results:
            if k > result.indices.shape[1]:
                raise SemlocInputError(
                    f"rerank.k: {k} exceeds the ranked lists' {result.indices.shape[1]} candidates"
                )
            if result.indices.shape[0] != m:
                raise SemlocInputError(f"ranked lists of {result.indices.shape[0]} and {m} queries")
            if result.indices.max(initial=-1) >= len(self.store):
                raise SemlocInputError(
                    f"{self.store.path}: ranked lists name map rows beyond its "
                    f"{len(self.store)} images"
                )
        heads = [result.indices[:, :k] for result in results]
        found: list[np.ndarray] = []
        for i, query in enumerate(queries):
            if i >= m:
                raise SemlocInputError(f"more query images than the {m} ranked lists")
            rows = np.unique(np.concatenate([head[i] for head in heads]))
            values = np.asarray(evidence(query, rows))
            found.append(np.stack([values[np.searchsorted(rows, head[i])] for head in heads]))
        if len(found) != m:
            raise SemlocInputError(f"{len(found)} query images for {m} ranked lists")
        if not found:  # no query: nothing to match
            return [np.zeros((0, k), dtype=np.int64) for _ in results]
        stacked = np.stack(found, axis=1)  # (lists, m, k, ...)
        return [stacked[j] for j in range(len(results))]

    def rerank(
        self, result: SearchResult, queries: Iterable[np.ndarray], w: float | None = None
    ) -> SearchResult:
        """``result`` with each query's top ``k`` reordered by ``options.rule`` (``w``, or
        ``options.w``, for the mixed rule)."""
        w = self.options.w if w is None else w
        check_w(self.options.rule, w)
        return apply_rule(result, self.inliers(result, queries), self.options.rule, w)
