"""faiss indexes over descriptor stores: exact, HNSW and IVF-PQ search, saved with a sidecar.

:func:`build_index` turns a :class:`~semloc.descriptors.store.DescriptorStore` (or a bare
``(n, d)`` array) into a :class:`DescriptorIndex` whose :meth:`~DescriptorIndex.search`
returns the same :class:`~semloc.retrieval.search.SearchResult` as
:func:`~semloc.retrieval.search.exact_search`: one row per query, best first, Euclidean (not
squared) distances. Kinds (docs/architecture.md, "Descriptor store"):

- ``"flat"``: exact search, faiss ``IndexFlatL2``, chosen over ``exact_search`` by
  measurement (``scripts/bench_retrieval.py``: 10,000 x 4,096 L2-normalised float32 map,
  500 queries, 2 CPU cores shared with another job, OPENBLAS_CORETYPE unset):
  ``IndexFlatL2`` 0.81 ms/query, ``exact_search`` (float64, full sort) 2.6 ms/query.
  A float32 torch matmul + top-k ran at 0.78 ms/query: the 4x OpenBLAS slowdown
  reported for faiss did not show here, and a few percent (within this machine's noise)
  does not pay for a second search path and on-disk format. Same rankings as
  ``exact_search`` up to ties and float32 rounding of near-ties;
- ``"hnsw"``: ``IndexHNSWFlat`` (graph search; params ``M``, ``efConstruction``,
  ``efSearch``), no training, for maps far larger than 10k images: on the benchmark map
  it is slower than exact search (3.4 ms/query at recall@10 0.995, 1.1 ms at efSearch 32);
- ``"ivfpq"``: ``IndexIVFPQ`` (params ``nlist``, ``m``, ``nbits``, ``nprobe``), trained on
  the database vectors, compressed to ``m * nbits / 8`` bytes per image (benchmark map:
  0.28 ms/query, recall@10 0.79 with the default 64-byte codes).

``pca_dim`` first projects database and queries with :func:`semloc.models.pca.fit_pca`
(not whitened, then L2-normalised): ``faiss.PCAMatrix`` took about 9 minutes for
16384 -> 4096 on 7000 vectors here; ``fit_pca`` (exact eigendecomposition) is far
faster. Distances are then those of the projected vectors.

:meth:`DescriptorIndex.save` writes a folder atomically: ``index.faiss``
(``faiss.serialize_index``), ``index.json`` (kind, params, dims, count and the store's model
id/hash, modality, traversal, paths) and, with PCA, ``pca.npz``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import faiss
import numpy as np
import torch
from numpy.typing import ArrayLike

from semloc import __version__
from semloc.descriptors.store import DescriptorStore
from semloc.errors import SemlocInputError
from semloc.io import atomic_dir, guard_output, read_json_sidecar
from semloc.models.pca import PCAProjection, fit_pca
from semloc.retrieval.search import SearchResult

IndexKind = Literal["flat", "hnsw", "ivfpq"]
KINDS = ("flat", "hnsw", "ivfpq")
DEFAULT_PARAMS: dict[str, dict[str, int]] = {
    "flat": {},
    "hnsw": {"M": 32, "efConstruction": 80, "efSearch": 128},  # recall@10 0.99 in the tests
    "ivfpq": {"nbits": 8, "nprobe": 16},  # nlist and m default from the data, see below
}
_SEARCH_PARAMS = {"flat": (), "hnsw": ("efSearch",), "ivfpq": ("nprobe",)}  # query-time knobs
STORE_KEYS = ("model_id", "model_hash", "modality", "traversal", "paths", "normalisation")
"""Store sidecar keys copied into the index sidecar (``None`` for a bare array)."""
INDEX_FILE, SIDECAR_FILE, PCA_FILE = "index.faiss", "index.json", "pca.npz"
INDEX_FOLDER = "an index folder"  # what an output guard calls it
_CHUNK_BYTES = 64 << 20  # database rows copied from a memmap into faiss at once
_SEARCH_ELEMENTS = 1 << 24  # query-batch x database distances held at once by a flat search
_MAX_TRAIN_PER_CENTROID = 256  # faiss k-means subsamples to this many points per centroid


@dataclass
class DescriptorIndex:
    """A built or loaded faiss index plus what it was built from.

    ``meta`` is the sidecar: ``kind``, ``params``, ``dim`` (input descriptor dimension),
    ``index_dim`` (after PCA), ``pca_dim``, ``count`` and the :data:`STORE_KEYS`.
    """

    index: faiss.Index
    meta: dict[str, Any]
    pca: PCAProjection | None = None

    @property
    def dim(self) -> int:
        return int(self.meta["dim"])

    def __len__(self) -> int:
        return int(self.meta["count"])

    # ------------------------------------------------------------------ search
    def set_search_params(self, **params: int) -> None:
        """Change the query-time knobs (``efSearch`` for HNSW, ``nprobe`` for IVF-PQ).

        Trades speed for recall without rebuilding; the new values are kept in
        :attr:`meta` and so saved with the index.
        """
        allowed = _SEARCH_PARAMS[self.meta["kind"]]
        unknown = sorted(set(params) - set(allowed))
        if unknown:
            raise SemlocInputError(
                f"{self.meta['kind']} index: {', '.join(unknown)} cannot be changed at search "
                f"time; expected {', '.join(allowed) or 'none'}"
            )
        self.meta["params"] = {**self.meta["params"], **{k: int(v) for k, v in params.items()}}
        _apply_search_params(self.index, self.meta["kind"], self.meta["params"])

    def search(
        self, queries: ArrayLike, k: int = 10, batch_size: int | None = None
    ) -> SearchResult:
        """The ``k`` nearest database rows of every query row, best first.

        Queries (``(m, dim)``, any float dtype, a memmap is fine) are read ``batch_size``
        rows at a time, so RAM stays bounded: by default a batch holds about 16 M
        query x database distances. Rows for which an approximate index finds fewer
        than ``k`` candidates are padded with index ``-1`` and distance ``inf``.

        Raises :class:`SemlocInputError` for a non-2-D input, a dimension other than
        :attr:`dim`, non-finite values, ``k`` outside ``1..len(self)`` or a bad batch size.
        """
        q = np.asarray(queries)
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise SemlocInputError(
                f"query descriptors: expected shape (m, {self.dim}) to match the index, "
                f"got {q.shape}"
            )
        if not 1 <= k <= len(self):
            raise SemlocInputError(f"k={k} must be between 1 and the index size ({len(self)})")
        if batch_size is None:
            batch_size = max(1, _SEARCH_ELEMENTS // len(self))
        elif batch_size < 1:
            raise SemlocInputError(f"batch_size must be >= 1, got {batch_size}")
        indices = np.empty((len(q), k), dtype=np.int64)
        distances = np.empty((len(q), k), dtype=np.float32)
        for start in range(0, len(q), batch_size):
            chunk = self._prepare(q[start : start + batch_size], "query descriptors", start)
            sq, idx = self.index.search(chunk, k)
            rows = slice(start, start + len(chunk))
            indices[rows] = idx
            distances[rows] = np.where(idx < 0, np.inf, np.sqrt(np.maximum(sq, 0.0)))
        return SearchResult(indices=indices, distances=distances)

    def search_store(
        self, query_store: DescriptorStore, k: int = 10, batch_size: int | None = None
    ) -> SearchResult:
        """:meth:`search` with a store's vectors, refused unless its model matches the index.

        The query store must have the index's ``model_id``, ``model_hash`` and ``dim``:
        descriptors of another model live in another space and their neighbours would be
        meaningless.
        """
        for key in ("model_id", "model_hash", "dim"):
            if query_store.meta.get(key) != self.meta.get(key):
                raise SemlocInputError(
                    f"{query_store.path}: query store {key} {query_store.meta.get(key)!r} "
                    f"does not match the index's {key} {self.meta.get(key)!r}"
                )
        return self.search(query_store.vectors, k=k, batch_size=batch_size)

    def _prepare(self, rows: np.ndarray, name: str, offset: int) -> np.ndarray:
        """Contiguous float32 rows, checked finite and PCA-projected when the index has PCA."""
        x = np.ascontiguousarray(rows, dtype=np.float32)
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            raise SemlocInputError(
                f"{name}: NaN or infinite values in row {offset + np.argmax(bad)}"
            )
        return _project(self.pca, x)

    # ------------------------------------------------------------- save / load
    def save(self, folder: str | os.PathLike) -> None:
        """Write the index folder atomically (:func:`semloc.io.atomic_dir`): built in a
        temporary sibling, then renamed. An existing index folder (one with ``index.json``)
        or an empty one is replaced, anything else refused (:func:`semloc.io.guard_output`);
        several writers of one folder at once each succeed, the last one's index stays."""
        with atomic_dir(guard_output(folder, SIDECAR_FILE, INDEX_FOLDER)) as tmp:
            # serialised here and written by Python, so a full disk is an OSError, not a
            # faiss RuntimeError
            (tmp / INDEX_FILE).write_bytes(faiss.serialize_index(self.index).tobytes())
            if self.pca is not None:
                state = {name: t.numpy() for name, t in self.pca.state_dict().items()}
                np.savez(tmp / PCA_FILE, **state)
            (tmp / SIDECAR_FILE).write_text(json.dumps(self.meta, indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, folder: str | os.PathLike) -> DescriptorIndex:
        """Read a folder written by :meth:`save`.

        Raises :class:`SemlocInputError` naming the file when the sidecar, the faiss
        index or the PCA file is missing, unreadable, or disagrees with the sidecar.
        """
        folder = Path(folder)
        meta = _read_sidecar(folder / SIDECAR_FILE)
        index = _read_faiss(folder / INDEX_FILE, meta)
        _apply_search_params(index, meta["kind"], meta["params"])
        pca = _read_pca(folder / PCA_FILE, meta) if meta["pca_dim"] is not None else None
        return cls(index=index, meta=meta, pca=pca)


def recall_vs_exact(approx: SearchResult, exact: SearchResult) -> float:
    """Mean share of each query's exact k nearest rows that ``approx`` also returned.

    The usual accuracy measure of an approximate index (recall@k against exact search,
    not against ground-truth positions): 1.0 means identical neighbour sets.
    """
    hits = (approx.indices[:, :, None] == exact.indices[:, None, :]).any(axis=2)
    return float(hits.sum() / exact.indices.size)


# ---------------------------------------------------------------------- build
def build_index(
    store_or_vectors: DescriptorStore | ArrayLike,
    kind: IndexKind = "flat",
    pca_dim: int | None = None,
    **params: int,
) -> DescriptorIndex:
    """Build a :class:`DescriptorIndex` of ``kind`` over a store's rows (or an ``(n, d)`` array).

    ``params`` override :data:`DEFAULT_PARAMS`: for ``"hnsw"`` ``M``, ``efConstruction``,
    ``efSearch``; for ``"ivfpq"`` ``nlist`` (default ``sqrt(n)``, capped so that every
    list gets 39 training vectors, faiss's minimum without warning), ``m`` (sub-quantisers,
    must divide the indexed dimension; default its largest divisor <= 64), ``nbits`` and
    ``nprobe``. Database rows are streamed into faiss in chunks of bounded size; PCA and
    IVF-PQ training use at most ``256`` vectors per centroid (faiss would subsample
    to that anyway), drawn with a fixed seed.

    Raises :class:`SemlocInputError` for an unknown kind or parameter, an empty or
    non-finite database, too few vectors to train IVF-PQ or fit PCA, or a bad ``m``.
    """
    vectors, store_meta = _unpack(store_or_vectors)
    if kind not in KINDS:
        raise SemlocInputError(f"index kind must be one of {'|'.join(KINDS)}, got {kind!r}")
    n, dim = vectors.shape
    pca = _fit_pca(vectors, pca_dim) if pca_dim is not None else None
    index_dim = pca_dim or dim
    full = _resolve_params(kind, params, n, index_dim)
    index = _new_index(kind, index_dim, full)
    result = DescriptorIndex(index=index, meta={}, pca=pca)
    if kind == "ivfpq":
        _train_ivfpq(result, vectors, full)
    for start, chunk in _chunks(vectors):
        index.add(result._prepare(chunk, "database descriptors", start))
    _apply_search_params(index, kind, full)
    result.meta = {
        "kind": kind,
        "params": full,
        "dim": int(dim),
        "index_dim": int(index_dim),
        "pca_dim": pca_dim,
        "count": int(n),
        **store_meta,
        "created_with": __version__,
    }
    return result


def _unpack(store_or_vectors: DescriptorStore | ArrayLike) -> tuple[np.ndarray, dict[str, Any]]:
    """The ``(n, d)`` rows and the :data:`STORE_KEYS` of a store (all ``None`` for an array)."""
    vectors: np.ndarray
    if isinstance(store_or_vectors, DescriptorStore):
        vectors = store_or_vectors.vectors
        meta = {key: store_or_vectors.meta.get(key) for key in STORE_KEYS}
    else:
        vectors, meta = np.asarray(store_or_vectors), dict.fromkeys(STORE_KEYS)
    if vectors.ndim != 2 or len(vectors) == 0 or vectors.shape[1] == 0:
        raise SemlocInputError(
            f"database descriptors: expected a non-empty (n, dim) array, got {vectors.shape}"
        )
    return vectors, meta


def _resolve_params(kind: str, given: dict[str, int], n: int, dim: int) -> dict[str, int]:
    """Defaults completed with ``given``, unknown names refused; IVF-PQ sizes checked."""
    allowed = set(DEFAULT_PARAMS[kind]) | ({"nlist", "m"} if kind == "ivfpq" else set())
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise SemlocInputError(
            f"{kind} index: unknown parameter(s) {', '.join(unknown)}; "
            f"expected {', '.join(sorted(allowed)) or 'none'}"
        )
    full = {**DEFAULT_PARAMS[kind], **{key: int(value) for key, value in given.items()}}
    if kind == "ivfpq":
        full.setdefault("nlist", max(1, min(math.isqrt(n), n // 39)))
        full.setdefault("m", max(d for d in range(1, min(64, dim) + 1) if dim % d == 0))
        _check_ivfpq(full, n, dim)
    return full


def _check_ivfpq(params: dict[str, int], n: int, dim: int) -> None:
    if params["m"] < 1 or dim % params["m"]:
        raise SemlocInputError(
            f"ivfpq index: m={params['m']} sub-quantisers must divide the dimension {dim}"
        )
    needed = max(params["nlist"], 2 ** params["nbits"])
    if n < needed:
        raise SemlocInputError(
            f"ivfpq index: {n} database vectors are too few to train nlist={params['nlist']} "
            f"lists and 2^nbits={2 ** params['nbits']} codes per sub-quantiser "
            f"(need at least {needed}); use kind 'flat' or 'hnsw', or smaller nlist/nbits"
        )


def _new_index(kind: str, dim: int, params: dict[str, int]) -> faiss.Index:
    if kind == "flat":
        return faiss.IndexFlatL2(dim)
    if kind == "hnsw":
        index = faiss.IndexHNSWFlat(dim, params["M"])
        index.hnsw.efConstruction = params["efConstruction"]
        return index
    quantizer = faiss.IndexFlatL2(dim)  # the faiss wrapper keeps it referenced by the index
    return faiss.IndexIVFPQ(quantizer, dim, params["nlist"], params["m"], params["nbits"])


def _apply_search_params(index: faiss.Index, kind: str, params: dict[str, int]) -> None:
    """Set the query-time knobs (``faiss.write_index`` does not keep IVF's ``nprobe``)."""
    if kind == "hnsw":
        cast(faiss.IndexHNSW, index).hnsw.efSearch = params["efSearch"]
    elif kind == "ivfpq":
        cast(faiss.IndexIVF, index).nprobe = params["nprobe"]


def _train_ivfpq(result: DescriptorIndex, vectors: np.ndarray, params: dict[str, int]) -> None:
    cap = _MAX_TRAIN_PER_CENTROID * max(params["nlist"], 2 ** params["nbits"])
    sample = result._prepare(_sample_rows(vectors, cap), "database descriptors", 0)
    result.index.train(sample)


def _fit_pca(vectors: np.ndarray, pca_dim: int) -> PCAProjection:
    """Unwhitened PCA fitted on (a bounded sample of) the database rows."""
    sample = np.array(_sample_rows(vectors, _MAX_TRAIN_PER_CENTROID * pca_dim), np.float32)
    if not np.isfinite(sample).all():
        raise SemlocInputError("database descriptors: NaN or infinite values (PCA fit)")
    return fit_pca(torch.from_numpy(sample), pca_dim, whiten=False).eval()


def _project(pca: PCAProjection | None, x: np.ndarray) -> np.ndarray:
    if pca is None:
        return x
    with torch.no_grad():
        return np.ascontiguousarray(pca(torch.from_numpy(np.require(x, requirements="W"))).numpy())


def _sample_rows(vectors: np.ndarray, cap: int) -> np.ndarray:
    """All rows when there are at most ``cap``, else ``cap`` rows drawn with seed 0, in order."""
    if len(vectors) <= cap:
        return vectors[:]
    rows = np.sort(np.random.default_rng(0).choice(len(vectors), size=cap, replace=False))
    return vectors[rows]


def _chunks(vectors: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    """``(start, rows)`` slices of about ``_CHUNK_BYTES`` float32 data each."""
    step = max(1, _CHUNK_BYTES // (4 * vectors.shape[1]))
    for start in range(0, len(vectors), step):
        yield start, vectors[start : start + step]


# ----------------------------------------------------------------- save / load
def _read_sidecar(path: Path) -> dict[str, Any]:
    required = ("kind", "params", "dim", "index_dim", "pca_dim", "count", *STORE_KEYS)
    meta = read_json_sidecar(path, "index sidecar", required)
    if meta["kind"] not in KINDS:
        raise SemlocInputError(f"{path}: unknown index kind {meta['kind']!r}")
    return meta


def _read_faiss(path: Path, meta: dict[str, Any]) -> faiss.Index:
    if not path.is_file():
        raise SemlocInputError(f"{path}: faiss index file not found")
    try:
        index = faiss.read_index(str(path))
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else "unreadable"
        raise SemlocInputError(f"{path}: corrupt or unreadable faiss index ({reason})") from None
    if index.ntotal != meta["count"] or index.d != meta["index_dim"]:
        raise SemlocInputError(
            f"{path}: holds {index.ntotal} vectors of dim {index.d} but the sidecar says "
            f"{meta['count']} of dim {meta['index_dim']}"
        )
    return index


def _read_pca(path: Path, meta: dict[str, Any]) -> PCAProjection:
    if not path.is_file():
        raise SemlocInputError(f"{path}: PCA file of a pca_dim={meta['pca_dim']} index not found")
    pca = PCAProjection(meta["dim"], meta["pca_dim"], whiten=False)
    try:
        with np.load(path) as arrays:
            pca.load_state_dict({name: torch.from_numpy(arrays[name]) for name in arrays.files})
    except (OSError, ValueError, EOFError, KeyError, RuntimeError) as exc:
        raise SemlocInputError(f"{path}: corrupt or unreadable PCA file ({exc})") from None
    return pca.eval()
