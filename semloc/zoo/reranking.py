"""Re-ranking inside a localizer bundle: the map's local features, and the online step.

A bundle written with ``--rerank MATCHER`` (``semloc map build`` and ``semloc export
--localizer``) holds the local features of every map image in a local-feature store
(:mod:`semloc.data.feature_store`, at :data:`STORE`) and a ``rerank`` section in
``localizer.yaml``: the :class:`~semloc.retrieval.rerank.options.RerankOptions` they
were extracted with. :class:`BundleReranker` then re-orders the first ``k`` of the
localizer's final (fused) list by the inliers of each candidate with the query
(:mod:`semloc.retrieval.rerank`, the inlier rule: a bundle has no validation queries to
fit the mixed rule on), and keeps the verified matches of the chosen image, which
``--viz`` draws. A bundle without the section localizes exactly as before.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from semloc.data.feature_store import FeatureStore
from semloc.errors import SemlocInputError
from semloc.retrieval.rerank.map_features import build_map_features, open_map_features
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.reranker import Reranker, make_extractor, make_matcher
from semloc.retrieval.rerank.rules import apply_rule
from semloc.retrieval.search import SearchResult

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
    if options.k > list_k or options.rule != "inliers":
        raise SemlocInputError(
            f"{where}: rerank needs k <= fusion.k ({list_k}) and rule 'inliers', got "
            f"k {options.k}, rule {options.rule!r}"
        )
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

    def rerank(
        self, result: SearchResult, photos: Iterable[np.ndarray]
    ) -> tuple[SearchResult, np.ndarray, list[Verified]]:
        """``result`` (one row per photo; the photos are read one at a time) with each
        row's first ``k`` reordered by inliers, those ``(m, k)`` inlier counts in the new
        order, and each photo's verified matches with its new top-1."""
        k, rows = self.options.k, result.indices[:, : self.options.k]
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
        reranked = apply_rule(result, counts, "inliers")
        order = np.argsort(-counts, axis=1, kind="stable")  # apply_rule's order
        size = (int(self.options.size[0]), int(self.options.size[1]))
        verified = [
            Verified(self.options.matcher, size, *matches[i][order[i, 0]])
            for i in range(len(matches))
        ]
        return reranked, np.take_along_axis(counts, order, axis=1)[:, :k], verified
