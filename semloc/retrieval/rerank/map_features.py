"""The map side of re-ranking: every map image's local features, extracted once.

:func:`build_map_features` writes them into a local-feature store
(:mod:`semloc.data.feature_store`: float16, memory-mapped, sha256-checked), beside the
map's descriptor store; :func:`open_map_features` opens one and refuses a store made by
other extractor settings or for other images, so that a query pays only its own
extraction and its ``k`` matches.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from semloc.data.feature_store import FeatureStore, FeatureStoreWriter
from semloc.errors import SemlocInputError
from semloc.retrieval.rerank.extractors import Extractor


def store_name(base: str, extractor: Extractor) -> str:
    """``<base>.<extractor>-<keypoints>-<H>x<W>``: the store of ``base``'s images (a
    descriptor store's name) for this extractor, so that several can sit side by side."""
    who = extractor.identity()
    height, width = who["size"]
    return f"{base}.{who['extractor']}-{who['max_keypoints']}-{height}x{width}"


def build_map_features(
    paths: Sequence[str],
    images: Iterable[np.ndarray],
    extractor: Extractor,
    out: str | os.PathLike,
) -> FeatureStore:
    """Extract the features of ``images`` (named ``paths``, in that order) into the store
    at ``out``, one image in memory at a time, and open it."""
    with FeatureStoreWriter(out, paths, extractor.dim, extractor.identity()) as writer:
        for image in images:
            found = extractor(image)
            writer.add(found.points, found.descriptors)
    return FeatureStore.open(out)


def open_map_features(
    path: str | os.PathLike, extractor: Extractor, paths: Sequence[str] | None = None
) -> FeatureStore:
    """The store at ``path``, checked to hold ``extractor``'s features (same identity:
    extractor, weights, keypoints, size) and, when given, of exactly ``paths``."""
    store = FeatureStore.open(path)
    expected = extractor.identity()
    if store.meta["extractor"] != expected:
        raise SemlocInputError(
            f"{Path(path)}: features made by {store.meta['extractor']}, expected {expected}"
        )
    if paths is not None and store.paths != [str(p) for p in paths]:
        raise SemlocInputError(f"{Path(path)}: features of other images than the map's")
    return store
