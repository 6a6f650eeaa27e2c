"""Local-descriptor visual localization by keypoint vote counting (thesis Section 3.3.1).

The thesis's LD-VL_SURF represents an image by a variable number of SURF keypoint
descriptors, matches every query keypoint with FLANN against an index of *all*
database keypoints that remembers which image each one came from, and scores each
database image by how many query keypoints were matched into it: "higher the score,
higher are the chances our query is contained into those images". SURF is patented
and absent from OpenCV's default build, so SIFT (default) and ORB (fast, binary)
stand in for it, and faiss does the (here exact) nearest-neighbour search.

Memory (bytes per database keypoint, plus 4 B for its owner image id):

============  =======================================  ========  ===============  ================
method        faiss index (``storage``)                 B / kp    500 kp / image   10k images
============  =======================================  ========  ===============  ================
sift          ``IndexFlatL2`` (``"float32"``)           512       256 KB           2.6 GB
sift          ``IndexScalarQuantizer`` 8-bit direct     128       64 KB            0.66 GB
              (``"uint8"``; lossless: OpenCV SIFT
              descriptors are integers in 0..255)
orb           ``IndexBinaryFlat`` (Hamming)             32        16 KB            0.18 GB
============  =======================================  ========  ===============  ================

``max_keypoints`` caps every image (the strongest responses are kept), so the index
is at most ``n_images x max_keypoints`` rows: ``max_keypoints=300`` cuts the numbers
above by 40 %. Search is exhaustive, ``O(query keypoints x database keypoints)``;
maps of many thousands of images need an IVF index, which this module does not build.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Literal

import faiss
import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from semloc.data.images import load_rgb
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.keypoint_detection import (
    DEFAULT_MAX_KEYPOINTS,
    DESCRIPTOR_DIM,
    Method,
    check_method,
    extract_keypoints,
)
from semloc.retrieval.search import SearchResult

Storage = Literal["float32", "uint8"]
STORAGES = ("float32", "uint8")
DEFAULT_RATIO = 0.8  # Lowe's ratio test threshold

Images = Iterable[np.ndarray] | GeoImageTable


# ---------------------------------------------------------------- image sources
def _image_iter(images: Images) -> Iterator[np.ndarray]:
    """The images themselves, loading a table's rows in order."""
    if isinstance(images, GeoImageTable):
        return (load_rgb(images.resolve(p)) for p in images.paths())
    return iter(images)


def _tracked(images: Images, description: str, show: bool) -> Iterator[np.ndarray]:
    """``images`` one by one, with a rich progress bar over a table's rows when ``show``."""
    if not show:
        yield from _image_iter(images)
        return
    total = len(images) if isinstance(images, GeoImageTable) else None
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeRemainingColumn(), transient=True) as progress:
        task = progress.add_task(description, total=total)
        for img in _image_iter(images):
            yield img
            progress.advance(task)


# ---------------------------------------------------------------- faiss helpers
def _new_index(method: Method, storage: Storage) -> faiss.Index | faiss.IndexBinary:
    dim = DESCRIPTOR_DIM[method]
    if method == "orb":
        return faiss.IndexBinaryFlat(dim * 8)
    if storage == "uint8":
        sq = faiss.ScalarQuantizer.QT_8bit_direct
        return faiss.IndexScalarQuantizer(dim, sq, faiss.METRIC_L2)
    return faiss.IndexFlatL2(dim)


def _ratio_pass(dist: np.ndarray, labels: np.ndarray, ratio: float, squared: bool) -> np.ndarray:
    """Lowe's test ``d1 < ratio * d2`` per row of 2-NN results (no second neighbour: pass).

    ``squared`` distances (faiss L2) are compared as ``d1² < ratio² d2²``.
    """
    has_match = labels[:, 0] >= 0
    if ratio >= 1.0:
        return has_match
    threshold = ratio * ratio if squared else ratio
    no_second = labels[:, 1] < 0
    return has_match & (no_second | (dist[:, 0] < threshold * dist[:, 1]))


# ---------------------------------------------------------------- index
@dataclass
class KeypointIndex:
    """All database keypoint descriptors in one faiss index, with their owner images.

    ``owner[j]`` is the database image (row) of the index's j-th keypoint;
    ``n_images`` counts every database image, including those without keypoints.
    Build with :meth:`build`; rank with :meth:`search` (thesis Section 3.3.1).
    """

    index: faiss.Index | faiss.IndexBinary
    owner: np.ndarray
    n_images: int
    method: Method
    max_keypoints: int

    @classmethod
    def build(
        cls,
        database: Images,
        method: Method = "sift",
        max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
        storage: Storage = "float32",
        progress: bool = False,
    ) -> KeypointIndex:
        """Extract every database image's keypoints and index them, image by image.

        ``database`` is an iterable of RGB arrays or a :class:`GeoImageTable` (its rows
        in order). ``storage="uint8"`` keeps SIFT descriptors in 128 B instead of 512 B
        (lossless, see the module docstring); ORB always uses a binary Hamming index.
        Memory grows by one image's descriptors at a time (no stacked copy).
        """
        check_method(method, max_keypoints)
        if storage not in STORAGES:
            raise SemlocInputError(f"storage must be one of {'|'.join(STORAGES)}, got {storage!r}")
        index = _new_index(method, storage)
        owners = []
        n_images = 0
        for i, img in enumerate(_tracked(database, "keypoints: database", progress)):
            desc = extract_keypoints(img, method, max_keypoints)
            if len(desc):
                index.add(desc)
                owners.append(np.full(len(desc), i, dtype=np.int32))
            n_images = i + 1
        if n_images == 0:
            raise SemlocInputError("keypoint index: the database has no images")
        owner = np.concatenate(owners) if owners else np.empty(0, dtype=np.int32)
        return cls(index, owner, n_images, method, max_keypoints)

    @property
    def n_keypoints(self) -> int:
        """Number of database keypoints in the index."""
        return int(self.index.ntotal)

    def votes_for(self, descriptors: np.ndarray, ratio: float = DEFAULT_RATIO) -> np.ndarray:
        """``(n_images,)`` int64 votes of one query image's keypoint descriptors.

        Each query keypoint looks up its 2 nearest database keypoints; if it passes
        Lowe's ratio test (``ratio >= 1`` disables it) it casts one vote for the owner
        image of the nearest one. No keypoints (or an empty index): all zeros.
        """
        if ratio <= 0:
            raise SemlocInputError(f"ratio must be > 0, got {ratio}")
        if len(descriptors) == 0 or self.n_keypoints == 0:
            return np.zeros(self.n_images, dtype=np.int64)
        dist, labels = self.index.search(descriptors, 2)
        keep = _ratio_pass(dist, labels, ratio, squared=self.method == "sift")
        return np.bincount(self.owner[labels[keep, 0]], minlength=self.n_images).astype(np.int64)

    def votes(self, query_images: Images, ratio: float = DEFAULT_RATIO) -> np.ndarray:
        """``(m, n_images)`` vote matrix of the query images (see :meth:`votes_for`)."""
        rows = [
            self.votes_for(extract_keypoints(img, self.method, self.max_keypoints), ratio)
            for img in _image_iter(query_images)
        ]
        return np.stack(rows) if rows else np.zeros((0, self.n_images), dtype=np.int64)

    def search(
        self,
        query_images: Images,
        k: int = 10,
        ratio: float = DEFAULT_RATIO,
        progress: bool = False,
    ) -> SearchResult:
        """The ``k`` database images with the most keypoint votes for every query image.

        Image-level vote counting of thesis Section 3.3.1. ``distances`` are
        ``1 / (1 + votes)`` (in ``(0, 1]``, smaller is better, 1 = no vote), so the
        result follows the :class:`SearchResult` convention of
        :func:`~semloc.retrieval.search.exact_search` (one row per query, the transpose of
        the thesis's ``k x m`` matrices). Images with equal votes, zero included,
        rank by lower database index. Only one query's votes are held at a time.
        """
        if not 1 <= k <= self.n_images:
            raise SemlocInputError(
                f"k={k} must be between 1 and the database size ({self.n_images} images)"
            )
        indices, distances = [], []
        for img in _tracked(query_images, "keypoints: queries", progress):
            votes = self.votes_for(extract_keypoints(img, self.method, self.max_keypoints), ratio)
            top = np.argsort(-votes, kind="stable")[:k]
            indices.append(top)
            distances.append(1.0 / (1.0 + votes[top]))
        if not indices:
            return SearchResult(np.empty((0, k), np.int64), np.empty((0, k), np.float32))
        return SearchResult(
            indices=np.stack(indices).astype(np.int64),
            distances=np.stack(distances).astype(np.float32),
        )


def keypoint_search(
    database: GeoImageTable,
    queries: GeoImageTable,
    k: int = 10,
    method: Method = "sift",
    max_keypoints: int = DEFAULT_MAX_KEYPOINTS,
    ratio: float = DEFAULT_RATIO,
    storage: Storage = "float32",
    progress: bool = True,
) -> SearchResult:
    """LD-VL by keypoint vote counting (thesis Section 3.3.1) of a query table against a database.

    Builds a :class:`KeypointIndex` of ``database`` and ranks its rows for every row
    of ``queries``, with rich progress bars; ``k`` is capped at the database size.
    """
    index = KeypointIndex.build(database, method, max_keypoints, storage, progress=progress)
    return index.search(queries, min(k, index.n_images), ratio, progress=progress)
