"""Mutual nearest neighbours with Lowe's ratio test: the SIFT and ORB matcher.

A query keypoint ``i`` and a candidate keypoint ``j`` match when ``j`` is ``i``'s nearest
candidate descriptor, ``i`` is ``j``'s nearest query descriptor (mutual), and ``i``'s
nearest distance is below ``ratio`` times its second nearest (Lowe's test: an ambiguous
keypoint, e.g. on a repeated facade, is dropped). L2 distance for SIFT, Hamming for ORB's
packed bits; both from one matrix product (``|a|^2 + |b|^2 - 2ab``; for bits mapped to
+-1, Hamming ``= (bits - a.b) / 2``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semloc.retrieval.rerank.extractors import LocalFeatures


def descriptor_distances(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """``(n0, n1)`` float32 distances: Hamming for uint8 (packed bits), else L2."""
    if d0.dtype == np.uint8:
        s0 = np.unpackbits(d0, axis=1).astype(np.float32) * 2 - 1
        s1 = np.unpackbits(d1, axis=1).astype(np.float32) * 2 - 1
        return (s0.shape[1] - s0 @ s1.T) / 2
    a, b = d0.astype(np.float32), d1.astype(np.float32)
    squared = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2 * (a @ b.T)
    return np.sqrt(np.maximum(squared, 0))


def mutual_ratio_matches(d0: np.ndarray, d1: np.ndarray, ratio: float) -> np.ndarray:
    """``(s, 2)`` int64 index pairs ``(i in d0, j in d1)`` passing the mutual and ratio tests
    (a keypoint without a second neighbour passes the ratio test)."""
    if len(d0) == 0 or len(d1) == 0:
        return np.empty((0, 2), dtype=np.int64)
    dist = descriptor_distances(d0, d1)
    nearest = dist.argmin(axis=1)
    rows = np.arange(len(d0))
    mutual = dist.argmin(axis=0)[nearest] == rows
    if dist.shape[1] > 1:
        two = np.partition(dist, 1, axis=1)[:, :2]
        distinct = two[:, 0] < ratio * two[:, 1]
    else:
        distinct = np.ones(len(d0), dtype=bool)
    keep = mutual & distinct
    return np.stack([rows[keep], nearest[keep]], axis=1).astype(np.int64)


@dataclass(frozen=True)
class MutualMatcher:
    """The SIFT / ORB matcher: :func:`mutual_ratio_matches` of two images' descriptors."""

    ratio: float

    def __call__(self, query: LocalFeatures, candidate: LocalFeatures) -> np.ndarray:
        return mutual_ratio_matches(query.descriptors, candidate.descriptors, self.ratio)
