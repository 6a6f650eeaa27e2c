"""Descriptor stores: an ``(n, d)`` float32 ``.npy`` array plus a JSON sidecar.

The contract is described in docs/architecture.md ("Descriptor store").

A store ``<name>`` is two files in one folder:

- ``<name>.npy``: the descriptors, one row per image, memory-mapped on read so that a
  map larger than RAM can be searched chunk by chunk;
- ``<name>.json``: the sidecar, with ``model_id``, ``model_hash`` (sha256 of the
  weights), ``modality``, ``traversal`` (a name or a list), ``paths`` (the image of
  each row, in row order), ``dim``, ``normalisation`` (e.g. ``"l2"``), ``count`` and
  ``created_with`` (the semloc version), plus any extra keys the writer was given.

:class:`DescriptorStoreWriter` streams rows into a memory-mapped temporary array
sized up front, so RAM stays bounded whatever ``n`` is, and renames the finished
files into place only after every row is written and flushed (the sidecar last).
An interrupted extraction therefore never leaves a store that looks complete. With
``resume=True`` the partial array and a small progress file survive an interruption,
and the next writer with the same metadata continues after the last written chunk.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.lib.format import open_memmap

from semloc import __version__
from semloc.errors import SemlocInputError
from semloc.io import read_json_sidecar, reserve, space_checked, write_json_atomic

REQUIRED_META = ("model_id", "model_hash", "modality", "traversal", "paths", "normalisation")
"""Keys the caller of :class:`DescriptorStoreWriter` must give."""
SIDECAR_KEYS = (*REQUIRED_META, "dim", "count", "created_with")
"""Keys every sidecar holds."""
_VERIFY_CHUNK_BYTES = 64 << 20  # rows checked for NaN at once on open(verify=True)


def store_files(path: str | os.PathLike) -> tuple[Path, Path]:
    """``(<name>.npy, <name>.json)`` of the store at ``path`` (given with or without a suffix)."""
    path = Path(path)
    if path.suffix in (".npy", ".json"):
        path = path.with_suffix("")
    return path.with_name(path.name + ".npy"), path.with_name(path.name + ".json")


def _identity(meta: dict[str, Any]) -> dict[str, Any]:
    """The sidecar without ``created_with``: what decides whether two stores hold the same rows."""
    return {k: v for k, v in meta.items() if k != "created_with"}


def _fingerprint(meta: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of ``meta`` (raises TypeError if it is not JSON-able)."""
    text = json.dumps(_identity(meta), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _sidecar_meta(n: int, dim: int, meta: dict[str, Any], where: Path) -> dict[str, Any]:
    """The full sidecar of a store being written: the caller's ``meta`` checked and completed."""
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise SemlocInputError(f"{where}: store metadata lacks {', '.join(missing)}")
    if n < 0 or dim < 1:
        raise SemlocInputError(f"{where}: need n >= 0 rows and dim >= 1, got {n} and {dim}")
    if len(meta["paths"]) != n:
        raise SemlocInputError(f"{where}: {len(meta['paths'])} paths for {n} rows")
    full = {**meta, "paths": [str(p) for p in meta["paths"]], "dim": int(dim), "count": int(n)}
    full["created_with"] = __version__
    try:
        _fingerprint(full)
    except TypeError as exc:
        raise SemlocInputError(f"{where}: store metadata is not JSON data ({exc})") from None
    return full


PROGRESS_EVERY_S = 5.0  # seconds between progress records of a resumable writer


class DescriptorStoreWriter:
    """Write a store of ``n`` rows of ``dim`` float32 values, streamed, atomically on success.

    Use as a context manager and call :meth:`write` with consecutive chunks of rows::

        with DescriptorStoreWriter(out / "night", n, dim, meta, resume=True) as writer:
            for batch in batches_from(writer.rows_done):
                writer.write(descriptors(batch))

    Rows go to ``<name>.npy.tmp``; on a clean exit with all ``n`` rows written the
    array is flushed and renamed to ``<name>.npy`` and the sidecar written last, so a
    store whose sidecar exists is complete. If the block raises, or exits early, the
    temporary array is deleted; with ``resume=True`` it is kept together with
    ``<name>.npy.progress`` (rows done + a fingerprint of the metadata), and a later
    writer with identical metadata starts at :attr:`rows_done` instead of 0. A
    mismatching or unreadable partial state is discarded and the write starts over.

    The progress file is brought up to date at most every ``progress_every_s`` seconds
    and when the block raises (rows flushed first), not after every batch: 0.16 instead
    of 0.28 ms per 20,480-d row here (``benchmarks/results/extract.json``), more on slow
    disks, where each flush waits for the writes. A killed process loses at most those
    seconds of work.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        n: int,
        dim: int,
        meta: dict[str, Any],
        resume: bool = False,
        progress_every_s: float = PROGRESS_EVERY_S,
    ) -> None:
        self.npy_path, self.json_path = store_files(path)
        self.tmp_path = self.npy_path.with_name(self.npy_path.name + ".tmp")
        self.progress_path = self.npy_path.with_name(self.npy_path.name + ".progress")
        self.n, self.dim, self.resume = int(n), int(dim), resume
        self.progress_every_s = progress_every_s
        self._saved_at = time.monotonic()
        self.meta = _sidecar_meta(self.n, self.dim, meta, self.npy_path)
        self._fingerprint = _fingerprint(self.meta)
        self.rows_done = 0
        self._array: np.memmap | None = None

    def _bytes(self) -> int:
        """Bytes the array needs on disk (its header aside)."""
        return self.n * self.dim * np.dtype(np.float32).itemsize

    # ----------------------------------------------------------------- context
    def __enter__(self) -> DescriptorStoreWriter:
        self.npy_path.parent.mkdir(parents=True, exist_ok=True)
        if self.resume and self._open_partial():
            return self
        self._remove_temporaries()
        shape = (self.n, self.dim)
        with space_checked(self.npy_path, self._bytes()):
            self._array = open_memmap(self.tmp_path, mode="w+", dtype=np.float32, shape=shape)
        self.rows_done = 0
        try:
            reserve(self.tmp_path, self.tmp_path.stat().st_size, self.npy_path)
        except SemlocInputError:
            self._remove_temporaries()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            self._abort()
            return
        if self.rows_done != self.n:
            self._abort()
            raise SemlocInputError(
                f"{self.npy_path}: only {self.rows_done} of {self.n} rows were written"
            )
        self._commit()

    # ------------------------------------------------------------------ writing
    def write(self, rows: np.ndarray) -> None:
        """Append ``rows`` (``(k, dim)``, finite) after the rows written so far."""
        if self._array is None:
            raise SemlocInputError(f"{self.npy_path}: write() outside the writer's with-block")
        rows = np.asarray(rows, dtype=np.float32)
        if rows.ndim != 2 or rows.shape[1] != self.dim:
            raise SemlocInputError(
                f"{self.npy_path}: expected rows of shape (k, {self.dim}), got {rows.shape}"
            )
        end = self.rows_done + len(rows)
        if end > self.n:
            raise SemlocInputError(f"{self.npy_path}: {end} rows written to a store of {self.n}")
        bad = ~np.isfinite(rows).all(axis=1)
        if bad.any():
            row = self.rows_done + int(np.argmax(bad))
            raise SemlocInputError(f"{self.npy_path}: NaN or infinite descriptor in row {row}")
        self._array[self.rows_done : end] = rows
        self.rows_done = end
        if self.resume and time.monotonic() - self._saved_at >= self.progress_every_s:
            self._save_progress()

    def _save_progress(self) -> None:
        """Flush the rows, then record how many there are (never the other way round)."""
        assert self._array is not None
        self._array.flush()
        write_json_atomic(
            self.progress_path, {"rows_done": self.rows_done, "fingerprint": self._fingerprint}
        )
        self._saved_at = time.monotonic()

    # ---------------------------------------------------------- partial state
    def _open_partial(self) -> bool:
        """Reopen a partial array left by an interrupted writer with the same metadata."""
        try:
            progress = json.loads(self.progress_path.read_text())
            rows_done = int(progress["rows_done"])
            same = progress["fingerprint"] == self._fingerprint and 0 <= rows_done <= self.n
            array = np.load(self.tmp_path, mmap_mode="r+") if same else None
        except (OSError, ValueError, KeyError, TypeError, EOFError):
            return False
        if array is None or array.shape != (self.n, self.dim) or array.dtype != np.float32:
            return False
        self._array, self.rows_done = array, rows_done
        return True

    def _remove_temporaries(self) -> None:
        self._array = None
        for path in (self.tmp_path, self.progress_path):
            path.unlink(missing_ok=True)

    def _abort(self) -> None:
        """Keep the partial state (flushed and recorded) when resumable, else delete it."""
        if self.resume and self._array is not None:
            self._save_progress()
            self._array = None
        else:
            self._remove_temporaries()

    def _commit(self) -> None:
        """Flush, then rename the array and write the sidecar; drop the progress file.

        Any old sidecar goes first, so that no moment pairs it with the new array.
        """
        assert self._array is not None, "commit of a store that is not being written"
        self._array.flush()
        self._array = None
        self.json_path.unlink(missing_ok=True)
        os.replace(self.tmp_path, self.npy_path)
        write_json_atomic(self.json_path, self.meta)
        self.progress_path.unlink(missing_ok=True)


@dataclass(frozen=True)
class DescriptorStore:
    """A validated store opened read-only: ``vectors`` is an ``(n, dim)`` float32 memmap."""

    path: Path
    vectors: np.memmap
    meta: dict[str, Any]

    @classmethod
    def open(cls, path: str | os.PathLike, verify: bool = False) -> DescriptorStore:
        """Open the store at ``path`` (with or without suffix) and check it against its sidecar.

        Raises :class:`SemlocInputError` naming the file for a missing ``.npy`` or
        ``.json``, an unreadable or truncated array, a sidecar lacking keys, a shape,
        ``dim`` or ``count`` mismatch, or a dtype other than float32. ``verify``
        also reads the whole array, in chunks of bounded size, and rejects rows with
        NaN or infinite values (a full pass over the file, hence opt-in).
        """
        npy_path, json_path = store_files(path)
        meta = _read_sidecar(json_path)
        vectors = _read_array(npy_path)
        _check_consistent(npy_path, vectors, meta, json_path)
        if verify:
            _check_finite(npy_path, vectors)
        return cls(npy_path, vectors, meta)

    @property
    def paths(self) -> list[str]:
        """Image path of each row, in row order."""
        return self.meta["paths"]

    @property
    def dim(self) -> int:
        return int(self.meta["dim"])

    def __len__(self) -> int:
        return len(self.vectors)

    def matches(self, dim: int, meta: dict[str, Any]) -> bool:
        """True when this store holds what ``DescriptorStoreWriter(path, n, dim, meta)`` would
        write: same model hash, paths, dimension, ... (the semloc version is ignored)."""
        expected = _sidecar_meta(len(meta["paths"]), dim, meta, self.path)
        return _identity(self.meta) == _identity(expected)


def is_complete_store(path: str | os.PathLike, dim: int, meta: dict[str, Any]) -> bool:
    """True when a complete, readable store of exactly these rows, this model and this
    metadata is at ``path`` (a writer with the same arguments has nothing left to do)."""
    try:
        return DescriptorStore.open(path).matches(dim, meta)
    except SemlocInputError:
        return False


def _read_sidecar(json_path: Path) -> dict[str, Any]:
    return read_json_sidecar(json_path, "descriptor store sidecar", tuple(SIDECAR_KEYS))


def _read_array(npy_path: Path) -> np.memmap:
    if not npy_path.is_file():
        raise SemlocInputError(f"{npy_path}: descriptor array not found")
    try:
        return np.load(npy_path, mmap_mode="r")
    except (ValueError, OSError, EOFError) as exc:
        raise SemlocInputError(f"{npy_path}: unreadable or truncated .npy ({exc})") from None


def _check_consistent(npy_path: Path, vectors: np.ndarray, meta: dict, json_path: Path) -> None:
    if vectors.dtype != np.float32:
        raise SemlocInputError(f"{npy_path}: dtype {vectors.dtype}, expected float32")
    if vectors.ndim != 2:
        raise SemlocInputError(f"{npy_path}: shape {vectors.shape}, expected (n, dim)")
    n, dim = vectors.shape
    if dim != meta["dim"]:
        raise SemlocInputError(f"{npy_path}: {dim}-d rows but {json_path} says dim {meta['dim']}")
    if n != meta["count"] or n != len(meta["paths"]):
        raise SemlocInputError(
            f"{npy_path}: {n} rows but {json_path} says count {meta['count']} "
            f"with {len(meta['paths'])} paths"
        )


def _check_finite(npy_path: Path, vectors: np.ndarray) -> None:
    step = max(1, _VERIFY_CHUNK_BYTES // max(1, vectors.shape[1] * vectors.itemsize))
    for start in range(0, len(vectors), step):
        bad = ~np.isfinite(vectors[start : start + step]).all(axis=1)
        if bad.any():
            row = start + int(np.argmax(bad))
            raise SemlocInputError(f"{npy_path}: NaN or infinite values in row {row}")
