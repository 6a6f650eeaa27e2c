"""Local-feature stores: every map image's keypoints and descriptors, for re-ranking.

The map side of :mod:`semloc.retrieval.rerank`, computed once and kept beside the
descriptor stores (docs/architecture.md, "Local-feature store"). A store ``<name>`` is
two files, named as a descriptor store's are (:func:`~semloc.data.descriptor_store.store_files`):

- ``<name>.npy``: ``(total keypoints, 2 + dim)`` float16, one row per keypoint: its
  ``x, y`` (pixels of the matching image) then its descriptor; the images' keypoints
  follow each other in row order. Memory-mapped on read, so a query reads only the rows
  of its candidates. float16 holds SIFT's and ORB's integer descriptor values exactly,
  learnt unit-norm descriptors to 3 digits, and coordinates below 512 px to 1/8 pixel;
- ``<name>.json``: the sidecar: ``extractor`` (what made the features and with which
  settings: a mapping, compared as a whole), ``paths`` and ``counts`` (the image and the
  number of keypoints of each image, in row order), ``dim``, ``count`` (the total),
  ``sha256`` of the ``.npy`` file, ``created_with``.

The ``.npy`` is checked against the sidecar's sha256 when opened (a changed or truncated
file is one line naming it), since a flipped byte in a keypoint would otherwise quietly
move a match. The writer streams rows to a temporary file, so RAM holds one image's
features at a time, and renames the finished files into place, the sidecar last.

Semantic re-ranking adds the semantic class of every keypoint beside the store, as two
more files (:func:`write_keypoint_classes`): ``<name>.classes.npy``, ``(total keypoints,)``
uint8 class ids in the store's row order, and ``<name>.classes.json``, its sidecar
(``source``: what labelled the images, ``features_sha256``: the sha256 of the store's
``.npy`` it belongs to, ``count``, ``sha256`` of the ``.classes.npy``). A store without
them still serves plain re-ranking; classes of another store or source are refused.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

from semloc import __version__
from semloc.data.descriptor_store import store_files
from semloc.errors import SemlocInputError
from semloc.io import (
    read_json_sidecar,
    sha256_file,
    space_checked,
    write_json_atomic,
    write_with_atomic,
)

DTYPE = np.dtype("<f2")
SIDECAR_KEYS = ("extractor", "paths", "counts", "dim", "count", "sha256", "created_with")
"""Keys every sidecar holds."""
CLASSES_KEYS = ("source", "features_sha256", "count", "sha256", "created_with")
"""Keys every keypoint-classes sidecar holds."""


class FeatureStoreWriter:
    """Write the local features of ``paths`` (in that order) into the store at ``path``.

    Use as a context manager and :meth:`add` one image's features at a time, in the
    order of ``paths``::

        with FeatureStoreWriter(out / "ref.sift", paths, dim=128, extractor=info) as w:
            for image in images:
                w.add(*extract(image))

    On a clean exit with every image added, the ``.npy`` and then the sidecar are put
    in place; otherwise (an exception, images missing) nothing is left behind.
    """

    def __init__(
        self, path: str | os.PathLike, paths: Sequence[str], dim: int, extractor: dict[str, Any]
    ) -> None:
        self.npy_path, self.json_path = store_files(path)
        if dim < 1:
            raise SemlocInputError(f"{self.npy_path}: descriptor dim must be >= 1, got {dim}")
        self.paths, self.dim, self.extractor = [str(p) for p in paths], int(dim), extractor
        self.counts: list[int] = []
        self.raw_path = self.npy_path.with_name(self.npy_path.name + ".rows.tmp")
        self.tmp_path = self.npy_path.with_name(self.npy_path.name + ".tmp")
        self._raw: Any = None

    def __enter__(self) -> FeatureStoreWriter:
        self.npy_path.parent.mkdir(parents=True, exist_ok=True)
        self._raw = self.raw_path.open("wb")
        return self

    def add(self, points: np.ndarray, descriptors: np.ndarray) -> None:
        """Append one image's ``(n, 2)`` keypoint positions and ``(n, dim)`` descriptors."""
        points, descriptors = np.asarray(points), np.asarray(descriptors)
        n = len(points)
        if points.shape != (n, 2) or descriptors.shape != (n, self.dim):
            raise SemlocInputError(
                f"{self.npy_path}: expected (n, 2) points and (n, {self.dim}) descriptors, "
                f"got {points.shape} and {descriptors.shape}"
            )
        if len(self.counts) == len(self.paths):
            raise SemlocInputError(f"{self.npy_path}: more images than the {len(self.paths)} paths")
        rows = np.concatenate([points, descriptors], axis=1).astype(DTYPE)
        if not np.isfinite(rows).all():
            raise SemlocInputError(
                f"{self.npy_path}: non-finite feature (or beyond float16) in image "
                f"{self.paths[len(self.counts)]}"
            )
        with space_checked(self.npy_path):
            self._raw.write(rows.tobytes())
        self.counts.append(n)

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._raw.close()
        try:
            if exc_type is None:
                self._commit()
        finally:
            for path in (self.raw_path, self.tmp_path):
                path.unlink(missing_ok=True)

    def _commit(self) -> None:
        """Header + rows into the temporary ``.npy``, renamed into place; the sidecar last."""
        if len(self.counts) != len(self.paths):
            raise SemlocInputError(
                f"{self.npy_path}: features of {len(self.counts)} of {len(self.paths)} images"
            )
        total = sum(self.counts)
        header = {"descr": npy_format.dtype_to_descr(DTYPE), "fortran_order": False}
        with space_checked(self.npy_path), self.tmp_path.open("wb") as out:
            npy_format.write_array_header_1_0(out, {**header, "shape": (total, 2 + self.dim)})
            with self.raw_path.open("rb") as rows:
                shutil.copyfileobj(rows, out)
        self.json_path.unlink(missing_ok=True)
        os.replace(self.tmp_path, self.npy_path)
        meta = {
            "extractor": self.extractor,
            "paths": self.paths,
            "counts": self.counts,
            "dim": self.dim,
            "count": total,
            "sha256": sha256_file(self.npy_path),
            "created_with": __version__,
        }
        write_json_atomic(self.json_path, meta)


@dataclass(frozen=True)
class FeatureStore:
    """A checked local-feature store opened read-only (``rows`` is memory-mapped)."""

    path: Path
    rows: np.ndarray
    meta: dict[str, Any]
    offsets: np.ndarray

    @classmethod
    def open(cls, path: str | os.PathLike) -> FeatureStore:
        """Open the store at ``path`` (with or without suffix) and check it.

        One-line :class:`SemlocInputError` naming the file for a missing or unreadable
        file, a sidecar lacking keys, counts that do not add up, a shape or dtype that is
        not the sidecar's, and a ``.npy`` whose sha256 is not the sidecar's (a changed or
        truncated file).
        """
        npy_path, json_path = store_files(path)
        meta = read_json_sidecar(json_path, "local-feature store sidecar", SIDECAR_KEYS)
        if not npy_path.is_file():
            raise SemlocInputError(f"{npy_path}: local-feature array not found")
        counts = np.asarray(meta["counts"], dtype=np.int64)
        if len(counts) != len(meta["paths"]) or int(counts.sum()) != meta["count"]:
            raise SemlocInputError(f"{json_path}: counts do not match paths and count")
        if sha256_file(npy_path) != meta["sha256"]:
            raise SemlocInputError(
                f"{npy_path}: sha256 differs from {json_path.name} (changed or truncated file)"
            )
        try:
            rows = np.load(npy_path, mmap_mode="r")
        except (ValueError, OSError, EOFError) as exc:
            raise SemlocInputError(f"{npy_path}: unreadable .npy ({exc})") from None
        if rows.dtype != DTYPE or rows.shape != (meta["count"], 2 + meta["dim"]):
            raise SemlocInputError(
                f"{npy_path}: {rows.dtype} {rows.shape}, expected float16 "
                f"({meta['count']}, {2 + meta['dim']})"
            )
        offsets = np.concatenate([[0], np.cumsum(counts)])
        return cls(npy_path, rows, meta, offsets)

    @property
    def paths(self) -> list[str]:
        """Image path of each stored image, in row order."""
        return self.meta["paths"]

    def __len__(self) -> int:
        return len(self.paths)

    def features(self, image: int) -> tuple[np.ndarray, np.ndarray]:
        """``(points (n, 2) float32, descriptors (n, dim) float16)`` of image row ``image``."""
        rows = self.rows[self.offsets[image] : self.offsets[image + 1]]
        return rows[:, :2].astype(np.float32), rows[:, 2:]


def classes_files(store: FeatureStore) -> tuple[Path, Path]:
    """``(<name>.classes.npy, <name>.classes.json)`` of ``store``."""
    return store_files(f"{store.path.with_suffix('')}.classes")


def write_keypoint_classes(
    store: FeatureStore, classes: np.ndarray, source: dict[str, Any]
) -> None:
    """Store ``classes`` (one uint8 class id per keypoint of ``store``, in row order) beside
    it, labelled as made by ``source`` (JSON data: the segmenter, or ground truth); the
    ``.npy`` first, the sidecar last, each atomically."""
    classes = np.asarray(classes)
    npy_path, json_path = classes_files(store)
    if classes.shape != (store.meta["count"],) or not np.issubdtype(classes.dtype, np.integer):
        raise SemlocInputError(
            f"{npy_path}: expected ({store.meta['count']},) integer class ids, got "
            f"{classes.dtype} {classes.shape}"
        )
    json_path.unlink(missing_ok=True)
    write_with_atomic(npy_path, lambda tmp: np.save(tmp, classes.astype(np.uint8)))
    meta = {
        "source": source,
        "features_sha256": store.meta["sha256"],
        "count": int(store.meta["count"]),
        "sha256": sha256_file(npy_path),
        "created_with": __version__,
    }
    write_json_atomic(json_path, meta)


def read_keypoint_classes(
    store: FeatureStore, source: dict[str, Any] | None = None
) -> np.ndarray | None:
    """The ``(total keypoints,)`` uint8 class ids stored beside ``store`` (memory-mapped),
    or None when it has none. One line naming the file for classes of another store (its
    features changed since), of another ``source`` than the one given, a count that is not
    the store's, or a ``.classes.npy`` whose sha256 is not its sidecar's."""
    npy_path, json_path = classes_files(store)
    if not json_path.is_file():
        return None
    meta = read_json_sidecar(json_path, "keypoint-classes sidecar", CLASSES_KEYS)
    if meta["features_sha256"] != store.meta["sha256"] or meta["count"] != store.meta["count"]:
        raise SemlocInputError(f"{json_path}: classes of other features than {store.path.name}")
    if source is not None and meta["source"] != source:
        raise SemlocInputError(
            f"{json_path}: classes labelled by {meta['source']}, expected {source}"
        )
    if not npy_path.is_file() or sha256_file(npy_path) != meta["sha256"]:
        raise SemlocInputError(
            f"{npy_path}: missing, or sha256 differs from {json_path.name} (changed file)"
        )
    classes = np.load(npy_path, mmap_mode="r")
    if classes.dtype != np.uint8 or classes.shape != (meta["count"],):
        raise SemlocInputError(f"{npy_path}: {classes.dtype} {classes.shape}, expected uint8")
    return classes
