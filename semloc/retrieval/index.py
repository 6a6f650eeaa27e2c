"""faiss indexes over descriptor stores: exact, HNSW and IVF search, saved with a sidecar.

:func:`build_index` turns a :class:`~semloc.data.descriptor_store.DescriptorStore` (or a bare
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
  0.28 ms/query, recall@10 0.79 with the default 64-byte codes). With ``refine`` >= 1 it
  is wrapped in ``IndexRefineFlat``: the index also keeps the exact float32 vectors and
  re-ranks the ``refine * k`` best IVF-PQ candidates by their exact distances, which
  brings recall close to IVF-Flat's for ``4 * dim`` more bytes per image, on disk and
  (unless loaded with ``mmap``) in RAM;
- ``"ivfsq8"``: ``IndexIVFScalarQuantizer`` with 8-bit codes (``dim`` bytes per image;
  params ``nlist``, ``nprobe``), and ``"ivfflat"``: ``IndexIVFFlat`` (exact float32 vectors
  in the lists; ``nlist``, ``nprobe``).

At a million images (``scripts/bench_index_1m.py``, docs/retrieval.md "A map of a
million images": 1M x 256 tiled from real descriptors) ``"ivfsq8"`` at nprobe 16 meets
the 10 ms / 2 GB / recall@10 0.95 budget with a 300 MB index (0.984, about 1 ms/query);
IVF-PQ alone stalls at 0.64 and HNSW at 0.26 there, IVF-PQ with ``refine=100`` reaches
0.9995 for a 1 GB index. :meth:`DescriptorIndex.load` with ``mmap=True`` maps the index
file instead of reading it (faiss ``IO_FLAG_MMAP_IFC``: inverted lists, flat, refine and
HNSW vectors stay on disk and are paged in by the search), so a map need not fit in RAM.

``pca_dim`` first projects database and queries with :func:`semloc.models.pca.fit_pca`
(not whitened, then L2-normalised): ``faiss.PCAMatrix`` took about 9 minutes for
16384 -> 4096 on 7000 vectors here; ``fit_pca`` (exact eigendecomposition) is far
faster. Distances are then those of the projected vectors.

:meth:`DescriptorIndex.save` writes a folder atomically: ``index.faiss``
(``faiss.write_index``, streamed), ``index.json`` (kind, params, dims, count and the store's model
id/hash, modality, traversal, paths) and, with PCA, ``pca.npz``.
"""

from __future__ import annotations

import json
import math
import mmap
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
from semloc.data.descriptor_store import DescriptorStore
from semloc.errors import SemlocInputError
from semloc.io import atomic_dir, guard_output, read_json_sidecar
from semloc.models.pca import PCAProjection, fit_pca
from semloc.retrieval.search import SearchResult

IndexKind = Literal["flat", "hnsw", "ivfpq", "ivfsq8", "ivfflat"]
KINDS = ("flat", "hnsw", "ivfpq", "ivfsq8", "ivfflat")
IVF_KINDS = ("ivfpq", "ivfsq8", "ivfflat")
DEFAULT_PARAMS: dict[str, dict[str, int]] = {
    "flat": {},
    "hnsw": {"M": 32, "efConstruction": 80, "efSearch": 128},  # recall@10 0.99 in the tests
    "ivfpq": {"nbits": 8, "nprobe": 16, "refine": 0},  # nlist, m default from the data, below
    "ivfsq8": {"nprobe": 16},
    "ivfflat": {"nprobe": 16},
}
_SEARCH_PARAMS = {  # query-time knobs
    "flat": (),
    "hnsw": ("efSearch",),
    "ivfpq": ("nprobe", "refine"),
    "ivfsq8": ("nprobe",),
    "ivfflat": ("nprobe",),
}
C_INT_MAX = 2**31 - 1
PARAM_RANGES: dict[str, tuple[int, int]] = {
    "refine": (0, C_INT_MAX),  # 0: no re-ranking
    "nbits": (1, 16),
    # M = 1 crashes faiss (a segfault on the first add); each vector keeps 2 * M links in
    # the bottom layer, so M = 256 is 2 KB of graph per vector, well past the usual 16..64
    "M": (2, 256),
    # a search (construction) holds ef candidates per query: bounded, like M
    "efSearch": (1, 1 << 16),
    "efConstruction": (1, 1 << 16),
}
"""Bounds of the index parameters; any other parameter is in ``[1, C_INT_MAX]`` (faiss
takes them as C ints)."""
STORE_KEYS = ("model_id", "model_hash", "modality", "traversal", "paths", "normalisation")
"""Store sidecar keys copied into the index sidecar (``None`` for a bare array)."""
OPTIONAL_STORE_KEYS = ("image_size",)
"""Store sidecar keys copied when the store has them (the models' input size: newer)."""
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
        """Change the query-time knobs (``efSearch`` for HNSW, ``nprobe`` for IVF kinds,
        ``refine`` for an IVF-PQ index built with ``refine`` >= 1).

        Trades speed for recall without rebuilding; the new values are kept in
        :attr:`meta` and so saved with the index.
        """
        kind = self.meta["kind"]
        allowed = _SEARCH_PARAMS[kind]
        unknown = sorted(set(params) - set(allowed))
        if unknown:
            raise SemlocInputError(
                f"{kind} index: {', '.join(unknown)} cannot be changed at search "
                f"time; expected {', '.join(allowed) or 'none'}"
            )
        new = {**self.meta["params"], **{k: int(v) for k, v in params.items()}}
        _check_ranges(kind, new)
        built = self.meta["params"].get("refine", 0)  # absent before refine existed
        if "refine" in params and (new["refine"] == 0) != (built == 0):
            raise SemlocInputError(
                f"ivfpq index: refine={new['refine']} at search time, but the index was built "
                f"with refine={built}; refine >= 1 needs an index built with refine >= 1 "
                "(it keeps the exact vectors), and cannot be 0 for one"
            )
        self.meta["params"] = new
        _apply_search_params(self.index, kind, new)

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
            # streamed through Python's file object in 1 MiB blocks: no in-memory copy of
            # the index (serialize_index + tobytes held it twice more), and a full disk
            # is still an OSError (the callback's exception propagates), not a RuntimeError
            # (PyCallbackIOWriter is missing from faiss's type stub)
            with open(tmp / INDEX_FILE, "wb") as file:
                writer = faiss.PyCallbackIOWriter(file.write)  # type: ignore[attr-defined]
                faiss.write_index(self.index, writer)
            if self.pca is not None:
                state = {name: t.numpy() for name, t in self.pca.state_dict().items()}
                np.savez(tmp / PCA_FILE, **state)
            (tmp / SIDECAR_FILE).write_text(json.dumps(self.meta, indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, folder: str | os.PathLike, mmap: bool = False) -> DescriptorIndex:
        """Read a folder written by :meth:`save`.

        With ``mmap`` the faiss file is memory-mapped, not read (``IO_FLAG_MMAP_IFC``):
        the vectors and codes (IVF lists, flat / refine / HNSW storage) stay in the file
        and the search pages in what it touches, as reclaimable page cache, so the
        index need not fit in RAM; only the coarse centroids, codebooks and graph are
        read. Results are identical to an in-RAM load. The file must not be replaced
        in place while mapped (:meth:`save` writes a new folder and renames it).

        Raises :class:`SemlocInputError` naming the file when the sidecar, the faiss
        index or the PCA file is missing, unreadable, or disagrees with the sidecar.
        """
        folder = Path(folder)
        meta = _read_sidecar(folder / SIDECAR_FILE)
        index = _read_faiss(folder / INDEX_FILE, meta, mmap)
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
    ``efSearch``; for the IVF kinds ``nlist`` (default ``sqrt(n)``, capped so that every
    list gets 39 training vectors, faiss's minimum without warning) and ``nprobe``; for
    ``"ivfpq"`` also ``m`` (sub-quantisers, must divide the indexed dimension; default its
    largest divisor <= 64), ``nbits`` and ``refine`` (0: none; else re-rank ``refine * k``
    candidates by exact distance). All are integers in :data:`PARAM_RANGES`. Database
    rows are streamed into faiss in chunks of bounded size (a memmapped store is never
    read whole); PCA and IVF training use a sample of at most ``256`` vectors per
    centroid (faiss would subsample to that anyway), drawn with a fixed seed.

    Raises :class:`SemlocInputError` for an unknown kind or parameter, a parameter out of
    range, an empty or non-finite database, too few vectors to train an IVF kind or fit
    PCA, or a bad ``m``.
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
    if kind in IVF_KINDS:
        _train_ivf(result, vectors, full)
    for start, chunk in _chunks(vectors):
        index.add(result._prepare(chunk, "database descriptors", start))
        _drop_mapped_pages(vectors)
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
        meta |= {
            k: store_or_vectors.meta[k] for k in OPTIONAL_STORE_KEYS if k in store_or_vectors.meta
        }
    else:
        vectors, meta = np.asarray(store_or_vectors), dict.fromkeys(STORE_KEYS)
    if vectors.ndim != 2 or len(vectors) == 0 or vectors.shape[1] == 0:
        raise SemlocInputError(
            f"database descriptors: expected a non-empty (n, dim) array, got {vectors.shape}"
        )
    return vectors, meta


def _resolve_params(kind: str, given: dict[str, int], n: int, dim: int) -> dict[str, int]:
    """Defaults completed with ``given``, unknown names refused; ranges and IVF sizes checked."""
    allowed = set(DEFAULT_PARAMS[kind])
    allowed |= {"nlist"} if kind in IVF_KINDS else set()
    allowed |= {"m"} if kind == "ivfpq" else set()
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise SemlocInputError(
            f"{kind} index: unknown parameter(s) {', '.join(unknown)}; "
            f"expected {', '.join(sorted(allowed)) or 'none'}"
        )
    full = {**DEFAULT_PARAMS[kind], **{key: int(value) for key, value in given.items()}}
    if kind in IVF_KINDS:
        full.setdefault("nlist", max(1, min(math.isqrt(n), n // 39)))
    if kind == "ivfpq":
        full.setdefault("m", max(d for d in range(1, min(64, dim) + 1) if dim % d == 0))
    _check_ranges(kind, full)
    if kind in IVF_KINDS:
        _check_ivf(kind, full, n, dim)
    return full


def _check_ranges(kind: str, params: dict[str, int]) -> None:
    """Every parameter within :data:`PARAM_RANGES`, before faiss sees it: out of range,
    faiss aborts, hangs, crashes, allocates without bound or (past a C int) fails in its
    bindings with a traceback."""
    for key, value in params.items():
        low, high = PARAM_RANGES.get(key, (1, C_INT_MAX))
        if not low <= value <= high:
            open_ended = high == C_INT_MAX and value < low
            bounds = f">= {low}" if open_ended else f"between {low} and {high}"
            raise SemlocInputError(f"{kind} index: {key}={value} must be {bounds}")


def _check_ivf(kind: str, params: dict[str, int], n: int, dim: int) -> None:
    if kind == "ivfpq" and dim % params["m"]:
        raise SemlocInputError(
            f"ivfpq index: m={params['m']} sub-quantisers must divide the dimension {dim}"
        )
    codes = 2 ** params["nbits"] if kind == "ivfpq" else 0
    needed = max(params["nlist"], codes)
    if n < needed:
        per_code = f" and 2^nbits={codes} codes per sub-quantiser" if codes else ""
        raise SemlocInputError(
            f"{kind} index: {n} database vectors are too few to train nlist={params['nlist']} "
            f"lists{per_code} (need at least {needed}); use kind 'flat' or 'hnsw', or "
            f"smaller nlist{'/nbits' if codes else ''}"
        )


def _new_index(kind: str, dim: int, params: dict[str, int]) -> faiss.Index:
    if kind == "flat":
        return faiss.IndexFlatL2(dim)
    if kind == "hnsw":
        index = faiss.IndexHNSWFlat(dim, params["M"])
        index.hnsw.efConstruction = params["efConstruction"]
        return index
    # the faiss wrappers keep the quantizer and a refined base index referenced
    quantizer, nlist = faiss.IndexFlatL2(dim), params["nlist"]
    if kind == "ivfsq8":
        return faiss.IndexIVFScalarQuantizer(quantizer, dim, nlist, faiss.ScalarQuantizer.QT_8bit)
    if kind == "ivfflat":
        return faiss.IndexIVFFlat(quantizer, dim, nlist)
    ivfpq = faiss.IndexIVFPQ(quantizer, dim, nlist, params["m"], params["nbits"])
    return faiss.IndexRefineFlat(ivfpq) if params["refine"] else ivfpq


def _apply_search_params(index: faiss.Index, kind: str, params: dict[str, int]) -> None:
    """Set the query-time knobs (``faiss.write_index`` does not keep IVF's ``nprobe``)."""
    if kind == "hnsw":
        cast(faiss.IndexHNSW, index).hnsw.efSearch = params["efSearch"]
    elif kind in IVF_KINDS:
        faiss.extract_index_ivf(index).nprobe = params["nprobe"]
    if params.get("refine"):  # absent from indexes saved before refine existed
        cast(faiss.IndexRefine, index).k_factor = float(params["refine"])


def _train_ivf(result: DescriptorIndex, vectors: np.ndarray, params: dict[str, int]) -> None:
    """Train the coarse quantizer (and PQ codebooks) on a seeded sample of the rows."""
    codes = 2 ** params["nbits"] if "nbits" in params else 0
    cap = _MAX_TRAIN_PER_CENTROID * max(params["nlist"], codes)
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
    """All rows when there are at most ``cap``, else ``cap`` rows drawn with seed 0, in order.

    Gathered one :func:`_chunks` slice at a time, its mapped pages dropped after each: a
    sample spread over a memmapped store touches nearly every page of it.
    """
    if len(vectors) <= cap:
        return vectors[:]
    rows = np.sort(np.random.default_rng(0).choice(len(vectors), size=cap, replace=False))
    sample = np.empty((cap, vectors.shape[1]), dtype=vectors.dtype)
    for start, chunk in _chunks(vectors):
        lo, hi = np.searchsorted(rows, [start, start + len(chunk)])
        sample[lo:hi] = chunk[rows[lo:hi] - start]
        _drop_mapped_pages(vectors)
    return sample


def _drop_mapped_pages(vectors: np.ndarray) -> None:
    """Unmap the pages of a read-only memmapped store that a pass has touched.

    They stay in the page cache (the next read is not a disk read), but no longer count
    in this process's resident set: without this, building from a 1 GB store leaves the
    whole file resident in the builder (its peak RSS grew by the store's size) and a store
    larger than RAM would be held by the build until the kernel reclaims it. Only for
    ``mode="r"`` maps (``MAP_SHARED``, nothing private to lose); a no-op for arrays.
    """
    mapping = getattr(vectors, "_mmap", None)  # numpy's mmap.mmap behind an np.memmap
    if isinstance(vectors, np.memmap) and vectors.mode == "r" and mapping is not None:
        mapping.madvise(mmap.MADV_DONTNEED)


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


def _read_faiss(path: Path, meta: dict[str, Any], mmap: bool = False) -> faiss.Index:
    if not path.is_file():
        raise SemlocInputError(f"{path}: faiss index file not found")
    try:
        index = faiss.read_index(str(path), faiss.IO_FLAG_MMAP_IFC if mmap else 0)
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
