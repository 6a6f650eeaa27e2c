"""Cached hard-negative mining for NetVLAD training (thesis Section 3.4.1).

Each training tuple is ``(q, p, {n_j})``:

- the positive ``p`` is, by default, the database image nearest to the query in
  GPS (thesis Eq. 3.2, ``positive_mode="gps_nearest"``), provided it lies within
  ``positive_radius_m``; the original NetVLAD instead takes, among the database
  images within that radius, the one nearest in descriptor space
  (``"descriptor_nearest"``);
- the negatives are database images farther than the negative-sampling threshold
  TNS (25 m for RobotCar Seasons, 70 m for Malaga), and the ``n_negatives`` (10)
  hardest are kept: those with the smallest squared descriptor distance to the
  query (Eq. 3.5).

Descriptor distances come from a cache of all database and query descriptors that
the training loop recomputes every 500-1000 queries (the thesis's "compute and cache
frequency"), see :meth:`HardNegativeMiner.refresh` and :func:`compute_descriptors`.
With ``candidate_pool=P`` only P random eligible negatives plus the query's previous
hard negatives are ranked (the reference implementation samples 1000), which bounds
the cost on large maps and adds variety.

The cache holds every training database and query descriptor: ``n x D x 4`` bytes in
float32, 6.55 GB for 100,000 images of 16,384-d (the thesis's PCA size), 8.19 GB at
20,480-d. ``cache_dtype="float16"`` halves that (3.28 GB / 4.10 GB); distances are then
computed in float32 from the stored halves, :data:`DISTANCE_ROWS` database rows at a
time, so no float32 copy of the cache is made. Rounding to float16 (relative 5e-4) can
reorder negatives whose distances are that close; float32 stays the default.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import Tensor, nn

from semloc.errors import SemlocInputError
from semloc.geo import radius_neighbours
from semloc.models.inference import batch_images, inference_mode

PositiveMode = Literal["gps_nearest", "descriptor_nearest"]
POSITIVE_MODES = ("gps_nearest", "descriptor_nearest")
CACHE_DTYPES = {"float32": torch.float32, "float16": torch.float16}
DISTANCE_ROWS = 4096
"""Database rows upcast to float32 at a time by a float16 cache (64 MB at 4,096-d)."""


class MinedTuple(NamedTuple):
    """Indices of one training tuple: a query, its positive and its hard negatives
    (database indices, hardest first; fewer than ``n_negatives`` on tiny maps)."""

    query: int
    positive: int
    negatives: np.ndarray


def _latlon(values: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.isfinite(arr).all():
        raise SemlocInputError(f"{name}: expected finite (n, 2) lat/lon degrees, got {arr.shape}")
    return arr


def _descriptors(values: Tensor | ArrayLike, rows: int, name: str) -> Tensor:
    x = torch.as_tensor(values).detach().to("cpu", torch.float32).contiguous()
    if x.ndim != 2 or len(x) != rows:
        raise SemlocInputError(f"{name}: expected ({rows}, D) descriptors, got {tuple(x.shape)}")
    if not torch.isfinite(x).all():
        raise SemlocInputError(f"{name}: NaN or infinite descriptor values")
    return x


class HardNegativeMiner:
    """Positives (Eq. 3.2) and cached hard negatives (Eq. 3.5) for a set of training queries.

    Queries without a database image within ``positive_radius_m`` (or, on tiny maps,
    without any database image beyond ``tns_m``) cannot form a tuple and are
    dropped: see ``usable_queries`` and ``n_dropped``. All indices are row numbers
    of ``db_latlon`` / ``query_latlon``; the cached descriptors must be in the same
    order.
    """

    def __init__(
        self,
        db_latlon: ArrayLike,
        query_latlon: ArrayLike,
        tns_m: float = 25.0,
        positive_mode: PositiveMode = "gps_nearest",
        positive_radius_m: float = 10.0,
        n_negatives: int = 10,
        candidate_pool: int | None = None,
        seed: int = 0,
        cache_dtype: str = "float32",
    ) -> None:
        if cache_dtype not in CACHE_DTYPES:
            raise SemlocInputError(
                f"cache_dtype {cache_dtype!r}: expected one of {', '.join(CACHE_DTYPES)}"
            )
        self.cache_dtype = CACHE_DTYPES[cache_dtype]
        self._db_latlon = _latlon(db_latlon, "db_latlon")
        self._query_latlon = _latlon(query_latlon, "query_latlon")
        if positive_mode not in POSITIVE_MODES:
            raise SemlocInputError(
                f"positive_mode {positive_mode!r}: expected one of {', '.join(POSITIVE_MODES)}"
            )
        if not 0 < positive_radius_m <= tns_m:
            raise SemlocInputError(
                f"need 0 < positive_radius_m <= tns_m (a positive must never be a negative), "
                f"got {positive_radius_m} and {tns_m}"
            )
        if n_negatives < 1 or (candidate_pool is not None and candidate_pool < n_negatives):
            raise SemlocInputError(
                f"need n_negatives >= 1 and candidate_pool >= n_negatives, "
                f"got {n_negatives} and {candidate_pool}"
            )
        self.tns_m = tns_m
        self.positive_mode = positive_mode
        self.positive_radius_m = positive_radius_m
        self.n_negatives = n_negatives
        self.candidate_pool = candidate_pool
        # database indices within the positive radius, nearest first, and within the TNS
        self._positive_candidates = radius_neighbours(
            self._query_latlon, self._db_latlon, positive_radius_m, sort=True
        )
        self._non_negatives = radius_neighbours(
            self._query_latlon, self._db_latlon, tns_m, sort=False
        )
        n_db = len(self._db_latlon)
        self._usable = np.array(
            [
                len(p) > 0 and len(nn) < n_db
                for p, nn in zip(self._positive_candidates, self._non_negatives, strict=True)
            ],
            dtype=bool,
        )
        self.usable_queries = np.flatnonzero(self._usable)
        self._rng = np.random.default_rng(seed)
        self._db: Tensor | None = None
        self._db_sq_norms: Tensor | None = None
        self._queries: Tensor | None = None
        self._previous: dict[int, np.ndarray] = {}
        self._new_negatives: set[int] = set()  # queries mined since take_new_negatives()
        self.n_refreshes = 0
        self.queries_since_refresh = 0

    @property
    def n_dropped(self) -> int:
        return len(self._usable) - len(self.usable_queries)

    @property
    def has_cache(self) -> bool:
        return self._db is not None

    # ---------------------------------------------------------------- cache

    def refresh(
        self, db_descriptors: Tensor | ArrayLike, query_descriptors: Tensor | ArrayLike
    ) -> None:
        """Store freshly computed descriptors of all database and query images (CPU, in
        :attr:`cache_dtype`)."""
        db = _descriptors(db_descriptors, len(self._db_latlon), "database descriptors")
        queries = _descriptors(query_descriptors, len(self._query_latlon), "query descriptors")
        if db.shape[1] != queries.shape[1]:
            raise SemlocInputError(
                f"database ({db.shape[1]}-d) and query ({queries.shape[1]}-d) descriptors differ"
            )
        self._set_cache(db, queries)
        self.n_refreshes += 1
        self.queries_since_refresh = 0

    def needs_refresh(
        self, queries_since_refresh: int | None = None, cache_refresh: int = 1000
    ) -> bool:
        """True without a cache, or once ``cache_refresh`` queries were mined since the last
        refresh (counted by :meth:`mine` unless the caller passes its own count)."""
        count = (
            self.queries_since_refresh if queries_since_refresh is None else queries_since_refresh
        )
        return not self.has_cache or count >= cache_refresh

    @property
    def cache_bytes(self) -> int:
        """Bytes the cached descriptors take (database and queries)."""
        cached = [t for t in (self._db, self._queries) if t is not None]
        return sum(t.numel() * t.element_size() for t in cached)

    def _set_cache(self, db: Tensor | None, queries: Tensor | None) -> None:
        """Keep the descriptors in :attr:`cache_dtype`; norms (n floats) stay float32, from
        the stored values, so that distances are those of the cached vectors."""
        if db is None or queries is None:
            self._db = self._queries = self._db_sq_norms = None
            return
        self._db, self._queries = db.to(self.cache_dtype), queries.to(self.cache_dtype)
        if self._db.dtype == torch.float32:
            self._db_sq_norms = self._db.pow(2).sum(1)
        else:
            chunks = self._db.split(DISTANCE_ROWS)
            self._db_sq_norms = torch.cat([chunk.float().pow(2).sum(1) for chunk in chunks])

    # ---------------------------------------------------------------- mining

    def mine(self, query_indices: Iterable[int]) -> list[MinedTuple]:
        """One tuple per query (query-set indices, all in ``usable_queries``), from the cache."""
        if not self.has_cache:
            raise SemlocInputError(
                "hard-negative cache is empty: call refresh() with descriptors first"
            )
        queries = self._check_queries(query_indices)
        tuples = [MinedTuple(q, self._positive(q), self._hard_negatives(q)) for q in queries]
        self.queries_since_refresh += len(tuples)
        return tuples

    def cached_losses(self, tuples: Sequence[MinedTuple], margin: float) -> np.ndarray:
        """Eq. 3.4 of each tuple on the cached descriptors (float32): zero when every
        negative was farther than the positive by the margin at the last refresh, which
        is how :class:`~semloc.tasks.place_recognition.PlaceRecognitionModule` finds the
        tuples that are not worth a forward and backward pass (``skip_easy_tuples``)."""
        assert self._queries is not None and self._db is not None, "mine() needs a cache"
        losses = np.empty(len(tuples))
        for i, t in enumerate(tuples):
            rows = np.concatenate([[t.positive], t.negatives])
            d2 = self._distances(t.query, rows)
            losses[i] = np.maximum(d2[0] + margin - d2[1:], 0.0).sum()
        return losses

    def previous_negatives(self, query: int) -> np.ndarray:
        """The negatives last mined for ``query`` (empty before its first tuple)."""
        return self._previous.get(int(query), np.empty(0, dtype=np.int64)).copy()

    def take_new_negatives(self) -> dict[int, np.ndarray]:
        """The negatives mined since the last call, by query (and they are no longer new):
        what one process of a multi-process fit hands the others (:meth:`adopt_negatives`)."""
        new = {q: self._previous[q].copy() for q in sorted(self._new_negatives)}
        self._new_negatives.clear()
        return new

    def adopt_negatives(self, negatives: Mapping[int, np.ndarray]) -> None:
        """Take ``negatives`` (by query) as these queries' previous hard negatives: mined by
        another process of the fit, they join the candidates when this one mines the query
        next (``candidate_pool``), as they would have in a single process."""
        for query, hardest in negatives.items():
            self._previous[int(query)] = np.asarray(hardest, dtype=np.int64).copy()

    def _check_queries(self, query_indices: Iterable[int]) -> list[int]:
        idx = np.asarray(list(query_indices), dtype=np.int64)
        bad = idx[(idx < 0) | (idx >= len(self._usable))]
        if len(bad):
            raise SemlocInputError(
                f"query indices out of range 0..{len(self._usable) - 1}: {bad[:5]}"
            )
        dropped = idx[~self._usable[idx]]
        if len(dropped):
            raise SemlocInputError(
                f"queries {dropped[:5].tolist()} were dropped (no database image within "
                f"{self.positive_radius_m} m or none beyond {self.tns_m} m): use usable_queries"
            )
        return idx.tolist()

    def _distances(self, query: int, rows: np.ndarray | None) -> np.ndarray:
        """Squared descriptor distances d^2(q, t) (Eq. 3.5) to the cached database ``rows``
        (all rows when None, without copying the cache)."""
        assert self._db is not None and self._db_sq_norms is not None  # mine() checks the cache
        assert self._queries is not None
        q = self._queries[query].float()
        db = self._db if rows is None else self._db[torch.from_numpy(rows)]
        norms = self._db_sq_norms if rows is None else self._db_sq_norms[torch.from_numpy(rows)]
        if db.dtype == torch.float32:
            dots = db @ q
        else:  # float16 cache: float32 products, a bounded float32 copy at a time
            dots = torch.cat([chunk.float() @ q for chunk in db.split(DISTANCE_ROWS)])
        return (norms - 2 * dots + q @ q).clamp_min_(0).numpy()

    def _positive(self, query: int) -> int:
        candidates = self._positive_candidates[query]
        if self.positive_mode == "gps_nearest":  # Eq. 3.2: sorted by GPS distance
            return int(candidates[0])
        return int(candidates[np.argmin(self._distances(query, candidates))])

    def _hard_negatives(self, query: int) -> np.ndarray:
        eligible = np.setdiff1d(
            np.arange(len(self._db_latlon)), self._non_negatives[query], assume_unique=True
        )
        if self.candidate_pool is None:
            candidates, distances = eligible, self._distances(query, None)[eligible]
        else:
            drawn = self._rng.choice(
                eligible, min(self.candidate_pool, len(eligible)), replace=False
            )
            candidates = np.union1d(drawn, self._previous.get(query, drawn[:0]))
            distances = self._distances(query, candidates)
        hardest = candidates[np.argsort(distances, kind="stable")[: self.n_negatives]]
        self._previous[query] = hardest.astype(np.int64)
        self._new_negatives.add(query)
        return self._previous[query].copy()

    # ---------------------------------------------------------------- resume

    def _fingerprint(self) -> dict[str, Any]:
        digest = hashlib.sha256(
            self._db_latlon.tobytes() + self._query_latlon.tobytes()
        ).hexdigest()
        return {
            "latlon_sha256": digest,
            "tns_m": float(self.tns_m),
            "positive_mode": self.positive_mode,
            "positive_radius_m": float(self.positive_radius_m),
            "n_negatives": int(self.n_negatives),
            "candidate_pool": self.candidate_pool,
        }

    def state_dict(self) -> dict[str, Any]:
        """Cache, previous negatives, RNG state and counters, in types that
        ``torch.load(weights_only=True)`` accepts (tensors, dicts, str, int, float, None)."""
        return {
            "fingerprint": self._fingerprint(),
            "database_descriptors": self._db,
            "query_descriptors": self._queries,
            "previous_negatives": {q: torch.from_numpy(v) for q, v in self._previous.items()},
            "rng_state": self._rng.bit_generator.state,
            "n_refreshes": self.n_refreshes,
            "queries_since_refresh": self.queries_since_refresh,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output, so that a resumed run mines the same tuples.

        Refuses a state saved for other coordinates or another configuration.
        """
        theirs, ours = state["fingerprint"], self._fingerprint()
        differ = sorted(k for k in ours if theirs.get(k) != ours[k])
        if differ:
            raise SemlocInputError(
                f"miner state was saved for another setup (differs in {', '.join(differ)})"
            )
        db, queries = state["database_descriptors"], state["query_descriptors"]
        if db is not None:
            db = _descriptors(db, len(self._db_latlon), "saved database descriptors")
            queries = _descriptors(queries, len(self._query_latlon), "saved query descriptors")
        self._set_cache(db, queries)
        self._previous = {
            int(q): v.numpy().astype(np.int64) for q, v in state["previous_negatives"].items()
        }
        self._new_negatives = set()
        self._rng.bit_generator.state = state["rng_state"]
        self.n_refreshes = int(state["n_refreshes"])
        self.queries_since_refresh = int(state["queries_since_refresh"])


def compute_descriptors(model: nn.Module, loader: Iterable[object]) -> Tensor:
    """Descriptors ``(N, D)`` (float32, CPU) of every batch of ``loader``, in loader order.

    Runs without gradients on an eval-mode inference copy of the model, on its device
    (:func:`~semloc.models.inference.inference_mode`: the model's own modes, weights and
    layout are left as they are); for the mining cache.
    """
    chunks: list[Tensor] = []
    with inference_mode(model) as run:
        for batch in loader:
            chunks.append(run(batch_images(batch)))
    if not chunks:
        raise SemlocInputError("compute_descriptors: the loader yielded no batches")
    return torch.cat(chunks)
