"""Re-ranking inside a localizer bundle: the map's local features, and the online step.

A bundle written with ``--rerank MATCHER`` (``semloc map build`` and ``semloc export
--localizer``) holds the local features of every map image in a local-feature store
(:mod:`semloc.data.feature_store`, at :data:`STORE`) and a ``rerank`` section in
``localizer.yaml``: the :class:`~semloc.retrieval.rerank.options.RerankOptions` they
were extracted with. :class:`BundleReranker` then re-orders the first ``k`` of the
localizer's final (fused) list by the inliers of each candidate with the query
(:mod:`semloc.retrieval.rerank`): by the inlier count in a ``map build`` bundle, which
has no validation queries, and by the mixed rule (inliers and the fused similarity) with
``w`` fitted on the validation queries in an ``export --localizer`` bundle. It keeps the
verified matches of the chosen image, which ``--viz`` draws. A bundle without the
section localizes exactly as before.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from semloc.data.feature_store import FeatureStore
from semloc.errors import SemlocInputError
from semloc.retrieval.rerank.map_features import build_map_features, open_map_features
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.reranker import Reranker, make_extractor, make_matcher
from semloc.retrieval.rerank.rules import apply_rule, check_w, fit_w
from semloc.retrieval.search import SearchResult

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

STORE = "map/local-features"
"""Where a bundle keeps its map's local features (``.npy`` + ``.json``)."""


@dataclass(frozen=True)
class Verified:
    """The verified local matches of a query with its chosen map image: positions
    ``(s, 2)`` in pixels of the matching image (``size`` = ``(height, width)``) of the
    query and of the map image, one row per inlier."""

    matcher: str
    size: tuple[int, int]
    query_points: np.ndarray
    map_points: np.ndarray

    @property
    def inliers(self) -> int:
        return len(self.query_points)


def rerank_section(options: RerankOptions) -> dict[str, Any]:
    """The ``rerank`` section of ``localizer.yaml`` (YAML data)."""
    return {"store": STORE, "options": {**asdict(options), "size": list(options.size)}}


def map_features(
    target: Path,
    options: RerankOptions,
    paths: Sequence[str],
    images: Iterable[np.ndarray],
) -> FeatureStore:
    """The local features of the map images ``paths`` (``images``, read lazily) at
    ``target``: an existing complete store of the same extractor and images is reused (a
    resumed ``map build``), anything else is (re)built."""
    extractor = make_extractor(options)
    try:
        return open_map_features(target, extractor, paths)
    except SemlocInputError:
        return build_map_features(paths, images, extractor, target)


def read_options(section: object, where: str, list_k: int) -> RerankOptions:
    """The options of a ``rerank`` section, or one line naming the bad field."""
    settings = section.get("options") if isinstance(section, dict) else None
    known = {f.name for f in fields(RerankOptions)}
    if not isinstance(settings, dict) or not set(settings) <= known:
        raise SemlocInputError(
            f"{where}: rerank.options must be a mapping of {sorted(known)}, got {settings!r}"
        )
    if isinstance(settings.get("size"), list):
        settings = settings | {"size": tuple(settings["size"])}
    options = RerankOptions(**settings)
    try:
        options.check()
    except SemlocInputError as exc:
        raise SemlocInputError(f"{where}: {exc}") from None
    if options.k > list_k:
        raise SemlocInputError(f"{where}: rerank.k {options.k} exceeds fusion.k {list_k}")
    if options.semantic != "none":  # a bundle stores no keypoint classes
        raise SemlocInputError(f"{where}: rerank.semantic: a bundle re-ranks plainly (none)")
    try:
        check_w(options.rule, options.w)
    except SemlocInputError as exc:
        raise SemlocInputError(f"{where}: {exc}") from None
    return options


class BundleReranker:
    """Re-ranks a localizer's lists against the bundle's map features."""

    def __init__(self, reranker: Reranker) -> None:
        self.reranker = reranker
        self.options = reranker.options

    @classmethod
    def load(cls, store: Path, options: RerankOptions, paths: Sequence[str]) -> BundleReranker:
        """Open the map's features (checked: this extractor's, of exactly ``paths``)."""
        extractor = make_extractor(options)
        features = open_map_features(store, extractor, paths)
        return cls(Reranker(options, features, extractor, make_matcher(options)))

    def with_rule(self, rule: str, w: float | None) -> BundleReranker:
        """The same map features, extractor and matcher, re-ranking by ``rule`` / ``w``."""
        options = replace(self.options, rule=rule, w=w).check()
        check_w(rule, w)
        r = self.reranker
        return BundleReranker(Reranker(options, r.store, r.extractor, r.matcher))

    def fitted_on(
        self,
        result: SearchResult,
        photos: Iterable[np.ndarray],
        queries: GeoImageTable,
        database: GeoImageTable,
    ) -> tuple[BundleReranker, dict[str, Any]]:
        """The mixed rule with ``w`` fitted on validation queries (their fused lists
        ``result`` and photographs): :func:`~semloc.retrieval.rerank.rules.fit_w`, the
        ``w`` with the best validation Recall@1; and its record for ``localizer.yaml``."""
        from semloc.retrieval.metrics import is_positive_matrix, positives_from_table

        counts, _ = self.inliers(result, photos)  # (metrics reads tables: pandas, not online)
        hits = is_positive_matrix(result.indices, positives_from_table(queries, database))
        w, recall = fit_w(result, counts, hits, np.ones(len(counts), dtype=bool))
        record = {
            "w_source": f"fitted on {len(counts)} validation queries",
            "validation_recall@1": {str(key): round(value, 4) for key, value in recall.items()},
        }
        return self.with_rule("mixed", w), record

    def inliers(
        self, result: SearchResult, photos: Iterable[np.ndarray]
    ) -> tuple[np.ndarray, list[list[tuple[np.ndarray, np.ndarray]]]]:
        """The ``(m, k)`` inlier counts of each photo (read one at a time) with the first
        ``k`` candidates of its row of ``result``, and the verified matches of each pair
        (query and map positions in the matching image), in the list's order."""
        rows = result.indices[:, : self.options.k]
        counts = np.zeros(rows.shape, dtype=np.int64)
        matches: list[list[tuple[np.ndarray, np.ndarray]]] = []
        for i, photo in enumerate(photos):
            query = self.reranker.query_features(photo)
            found = []
            for j, row in enumerate(rows[i]):
                candidate, pairs = self.reranker.verified_pairs(query, int(row))
                counts[i, j] = len(pairs)
                found.append((query.points[pairs[:, 0]], candidate.points[pairs[:, 1]]))
            matches.append(found)
        return counts, matches

    def rerank(
        self, result: SearchResult, photos: Iterable[np.ndarray]
    ) -> tuple[SearchResult, np.ndarray, list[Verified]]:
        """``result`` (one row per photo) with each row's first ``k`` reordered by the
        options' rule (the inlier count, or the mixed rule of its ``w``), those ``(m, k)``
        inlier counts in the new order, and each photo's verified matches with its new
        top-1."""
        counts, matches = self.inliers(result, photos)
        reranked = apply_rule(result, counts, self.options.rule, self.options.w)
        k = counts.shape[1]
        order = np.array(
            [
                [list(old).index(new) for new in head]
                for old, head in zip(result.indices[:, :k], reranked.indices[:, :k], strict=True)
            ],
            dtype=np.int64,
        ).reshape(counts.shape)
        size = (int(self.options.size[0]), int(self.options.size[1]))
        verified = [
            Verified(self.options.matcher, size, *matches[i][order[i, 0]])
            for i in range(len(matches))
        ]
        return reranked, np.take_along_axis(counts, order, axis=1), verified
