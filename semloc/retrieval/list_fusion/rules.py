"""Decision-level Hybrid-VL (Hybrid-VL_DL, thesis Section 3.5.1, Eq. 3.6) and its W sweep.

SD-VL and LD-VL each return their ``k`` nearest database images per query
(:class:`semloc.retrieval.search.SearchResult`). Hybrid-VL_DL fuses the two lists in
post-processing:

1. per method, the whole ``(m, k)`` distance matrix (the thesis's ``k x m_dist``, all
   queries together) is min-max normalised to ``[0, 1]`` (:func:`normalise_distances`)
   and histogram-equalised (:func:`equalise_histogram`, Fig. 3.14), because the two
   methods' normalised distances are very unevenly spread (LD crowded near 0, SD near 1);
2. per query, over the union of the two lists, Eq. 3.6 gives every candidate a new
   score and the ``k`` best form the hybrid result (:func:`fuse`).

The weight ``W`` (SD's share; ``1 - W`` is LD's) is chosen on the validation split
(:func:`select_w`); its ablation curve is drawn like Figs. 4.13-4.14 (Section 4.6) by
:func:`semloc.reporting.w_ablation.plot_w_ablation`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from semloc.errors import SemlocInputError
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, evaluate
from semloc.retrieval.search import SearchResult

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

DEFAULT_GRID = np.round(np.arange(0.0, 1.0001, 0.1), 2)
RECALL_NS = (1, 5, 10)
TOP1_D_M = 25.0
TOP1_KEY = "top1_recall@25m"
METRIC_KEYS = tuple(f"recall@{n}" for n in RECALL_NS) + (TOP1_KEY,)


# ------------------------------------------------------------------ distance pre-processing
def _as_distance_matrix(values: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.size == 0:
        raise SemlocInputError(f"{name}: expected a non-empty (m, k) matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise SemlocInputError(f"{name}: NaN or infinite distances")
    return arr


def normalise_distances(distances: ArrayLike) -> np.ndarray:
    """Min-max normalise one method's ``(m, k)`` distances into ``[0, 1]`` (Section 3.5.1).

    The minimum and maximum are taken over the whole matrix (all queries and all ``k``
    ranks together), not per query, as the thesis normalises each method's ``k x m_dist``
    collection "within itself". A constant matrix (max == min) carries no ordering
    information and maps to all zeros. Returns float64.
    """
    d = _as_distance_matrix(distances, "distances")
    lo, span = d.min(), d.max() - d.min()
    return np.zeros_like(d) if span == 0 else (d - lo) / span


def _rank_cdf(values: np.ndarray) -> np.ndarray:
    """Empirical CDF ``F(x) = #{v <= x} / N`` of every entry (ties share the largest count)."""
    flat = values.ravel()
    return np.searchsorted(np.sort(flat), flat, side="right").reshape(values.shape) / flat.size


def _bin_cdf(values: np.ndarray, bins: int) -> np.ndarray:
    """Classic histogram-equalisation CDF: cumulative count of each value's bin over [0, 1], / N."""
    counts, _ = np.histogram(values, bins=bins, range=(0.0, 1.0))
    cdf = np.cumsum(counts) / values.size
    return cdf[np.minimum((values * bins).astype(np.int64), bins - 1)]


def equalise_histogram(values: ArrayLike, bins: int | None = None) -> np.ndarray:
    """Histogram-equalise a normalised ``(m, k)`` distance matrix onto ``[0, 1]`` (Fig. 3.14).

    Every entry ``x`` is mapped through the empirical CDF ``F`` of all entries of the
    matrix, rescaled so that the smallest value goes to 0 and the largest to 1 (the
    OpenCV ``equalizeHist`` convention)::

        y = (F(x) - F_min) / (1 - F_min),    F_min = F(min value)

    ``bins=None`` (default) uses the exact, rank-based CDF ``F(x) = #{v <= x} / N``:
    with ``N`` distinct values the result is exactly the uniform grid
    ``(rank - 1) / (N - 1)`` (rank 1-based, ascending). ``bins=B`` uses the classic
    bin-based CDF (cumulative count of ``x``'s bin among ``B`` equal bins of ``[0, 1]``;
    ``values`` must then lie in ``[0, 1]``, e.g. from :func:`normalise_distances`); it
    agrees with the rank-based one whenever no two distinct values share a bin.

    The rank-based CDF is the default because it is exact and free of a bin width: the
    thesis's distributions are extremely skewed (LD-VL has a few outliers of about 1000
    against a bulk near 1), so after min-max normalisation the bulk sits inside one
    256th of ``[0, 1]`` and a 256-bin CDF would collapse it onto a single value, losing
    its ordering. Both conventions are deterministic, monotone (order-preserving) and
    give tied inputs the same output. A constant matrix maps to all zeros. Returns float64.
    """
    v = _as_distance_matrix(values, "values")
    if bins is None:
        cdf = _rank_cdf(v)
    elif bins < 1:
        raise SemlocInputError(f"bins must be >= 1 (or None for the rank-based CDF), got {bins}")
    elif v.min() < 0.0 or v.max() > 1.0:
        raise SemlocInputError("bin-based equalisation needs values in [0, 1]: normalise first")
    else:
        cdf = _bin_cdf(v, bins)
    cdf_min = cdf.min()
    return np.zeros_like(v) if cdf_min == 1.0 else (cdf - cdf_min) / (1.0 - cdf_min)


def _prepared(result: SearchResult) -> np.ndarray:
    """A method's distances normalised and equalised over all its queries (Section 3.5.1)."""
    return equalise_histogram(normalise_distances(result.distances))


# --------------------------------------------------------------------------- Eq. 3.6 fusion
def _check_result(result: SearchResult, name: str) -> np.ndarray:
    idx = np.asarray(result.indices)
    dist = np.asarray(result.distances)
    if idx.ndim != 2 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
        raise SemlocInputError(
            f"{name}: indices must be a non-empty (m, k) integer array, got {idx.dtype} {idx.shape}"
        )
    if dist.shape != idx.shape:
        raise SemlocInputError(f"{name}: distances {dist.shape} != indices {idx.shape}")
    if idx.min() < 0:
        raise SemlocInputError(f"{name}: negative database index (missing result) in the lists")
    ordered = np.sort(idx, axis=1)
    if (ordered[:, 1:] == ordered[:, :-1]).any():
        raise SemlocInputError(f"{name}: a database image appears twice in one query's list")
    return idx.astype(np.int64, copy=False)


def _check_inputs(
    sd: SearchResult, ld: SearchResult, w: float, k: int | None
) -> tuple[np.ndarray, np.ndarray, int]:
    """Validated ``(sd_indices, ld_indices, k_out)``."""
    sd_idx, ld_idx = _check_result(sd, "SD-VL result"), _check_result(ld, "LD-VL result")
    if sd_idx.shape != ld_idx.shape:
        raise SemlocInputError(
            f"SD-VL result {sd_idx.shape} and LD-VL result {ld_idx.shape} must have the same "
            "(queries, k) shape"
        )
    if not 0.0 <= w <= 1.0:
        raise SemlocInputError(f"W must lie in [0, 1], got {w}")
    k_in = sd_idx.shape[1]
    k_out = k_in if k is None else k
    if not 1 <= k_out <= k_in:
        raise SemlocInputError(f"k={k_out} must be between 1 and the input list length {k_in}")
    return sd_idx, ld_idx, k_out


def _union_ranked(
    sd: SearchResult,
    ld: SearchResult,
    w: float,
    k: int | None,
    shared: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    ld_only: Callable[[np.ndarray], np.ndarray],
    sd_only: Callable[[np.ndarray], np.ndarray],
) -> SearchResult:
    """Re-rank the union of the two lists: ``shared(d_sd, d_ld, rank_sd)`` scores the LD
    entries SD also found (``rank_sd`` 1-based), ``ld_only(d)`` / ``sd_only(d)`` the
    entries of one list only.

    Distances are prepared (normalised, equalised) per method first. Ties: lower score,
    then lower LD rank (SD-only candidates after every LD one), then lower database index.
    """
    sd_idx, ld_idx, k_out = _check_inputs(sd, ld, w, k)
    d_sd, d_ld = _prepared(sd), _prepared(ld)
    k_in = sd_idx.shape[1]
    rank = np.arange(1, k_in + 1, dtype=np.float64)

    same = sd_idx[:, :, None] == ld_idx[:, None, :]  # (m, K_sd, K_ld)
    ld_in_sd, sd_pos = same.any(axis=1), same.argmax(axis=1)  # per LD entry
    sd_in_ld = same.any(axis=2)  # per SD entry
    d_sd_of_ld = np.take_along_axis(d_sd, sd_pos, axis=1)
    ld_score = np.where(ld_in_sd, shared(d_sd_of_ld, d_ld, sd_pos + 1.0), ld_only(d_ld))
    sd_score = np.where(sd_in_ld, np.inf, sd_only(d_sd))  # shared SD entries are scored via LD

    scores = np.concatenate([ld_score, sd_score], axis=1)
    cands = np.concatenate([ld_idx, sd_idx], axis=1)
    sd_only_rank = np.full(sd_idx.shape, k_in + 1.0)  # after every LD candidate
    ld_rank = np.concatenate([np.broadcast_to(rank, ld_idx.shape), sd_only_rank], axis=1)
    order = np.lexsort((cands, ld_rank, scores), axis=-1)[:, :k_out]
    return SearchResult(
        indices=np.take_along_axis(cands, order, axis=1),
        distances=np.take_along_axis(scores, order, axis=1).astype(np.float32),
    )


def fuse(sd: SearchResult, ld: SearchResult, w: float, k: int | None = None) -> SearchResult:
    """Decision-level Hybrid-VL of thesis Eq. 3.6: fuse SD-VL and LD-VL top-``K`` lists.

    ``sd`` and ``ld`` hold the same queries, ``(m, K)`` each. Each method's distances are
    min-max normalised and histogram-equalised over all its queries (``D`` below, in
    ``[0, 1]``; :func:`normalise_distances`, :func:`equalise_histogram`). Then for every
    query, each candidate of the union of the two lists (up to ``2K``) is scored::

        in both lists:  D_SD * (rank_SD / K) * W  +  D_LD * (rank_LD / K) * (1 - W)
        LD list only:   D_LD
        SD list only:   D_SD

    ``rank`` is the 1-based position in that method's list and ``K`` the input list
    length. The candidates are re-ranked by ascending score and the first ``k`` (default
    ``K``; ``1 <= k <= K``) kept. Ties are broken deterministically: lower score, then
    lower LD rank (SD-only candidates come after every LD candidate), then lower database
    index.

    Limits, as the formula gives them (not a plain SD-VL / LD-VL result):

    - ``W = 0``: a candidate in both lists scores ``D_LD * rank_LD / K``; its SD distance
      and rank are ignored. Single-list candidates keep their own ``D``, so SD-only
      candidates still compete with their ``D_SD``.
    - ``W = 1``: a candidate in both lists scores ``D_SD * rank_SD / K``; its LD distance
      and rank are ignored. LD-only candidates still compete with their ``D_LD``.

    Lower ``W`` trusts LD-VL more; the thesis found ``W = 0.1-0.2`` best (Section 4.6).
    Returns a :class:`SearchResult` of the fused database indices (int64) and the fused
    scores as float32 "distances" (ascending per row). Raises :class:`SemlocInputError`
    for mismatched shapes or query counts, ``W`` outside ``[0, 1]``, a bad ``k``,
    negative or repeated indices in a list, or non-finite distances.
    """
    k_in = np.asarray(ld.indices).shape[-1]
    rank_ld = np.arange(1, k_in + 1, dtype=np.float64)

    def shared(d_sd: np.ndarray, d_ld: np.ndarray, rank_sd: np.ndarray) -> np.ndarray:
        return d_sd * rank_sd / k_in * w + d_ld * rank_ld / k_in * (1.0 - w)

    return _union_ranked(sd, ld, w, k, shared, lambda d: d, lambda d: d)


def fuse_linear(sd: SearchResult, ld: SearchResult, w: float, k: int | None = None) -> SearchResult:
    """A linear decision-level fusion (semloc's addition beside Eq. 3.6).

    The same prepared distances ``D`` and union of the two top-``K`` lists as
    :func:`fuse`, scored ``W * D_SD + (1 - W) * D_LD``, where a method that did not
    return the candidate contributes its worst distance, 1. Unlike Eq. 3.6 there is no
    bonus for being in both lists beyond the two distances themselves, so ``W`` trades
    the methods off smoothly: ``W = 0`` gives LD-VL's own ranking (SD-only candidates
    after it), ``W = 1`` SD-VL's. Its val-chosen ``W`` therefore starts from the better
    of the two inputs. Arguments and result as :func:`fuse`.
    """

    def shared(d_sd: np.ndarray, d_ld: np.ndarray, rank_sd: np.ndarray) -> np.ndarray:
        return w * d_sd + (1.0 - w) * d_ld

    return _union_ranked(
        sd, ld, w, k, shared, lambda d: (1.0 - w) * d + w, lambda d: w * d + (1.0 - w)
    )


FUSION_RULES: dict[str, Callable[..., SearchResult]] = {"eq3.6": fuse, "linear": fuse_linear}


# ------------------------------------------------------------------------- W sweep (4.6)
def _summary(
    ranked: np.ndarray, queries: GeoImageTable, database: GeoImageTable, radius_m: float
) -> dict[str, float]:
    ns = [n for n in RECALL_NS if n <= ranked.shape[1]]
    result = evaluate(ranked, queries, database, radius_m=radius_m, ns=ns, ds=(TOP1_D_M,))
    summary = {f"recall@{n}": r for n, r in result["recall@N"].items()}
    if "top1_recall@D" in result:
        summary[TOP1_KEY] = result["top1_recall@D"][TOP1_D_M]
    return summary


def _check_grid(grid: Iterable[float]) -> list[float]:
    ws = [float(w) for w in grid]
    if not ws or any(not 0.0 <= w <= 1.0 for w in ws):
        raise SemlocInputError(f"the W grid must be non-empty with values in [0, 1], got {ws}")
    return ws


def select_w(
    sd_val: SearchResult,
    ld_val: SearchResult,
    queries_val: GeoImageTable,
    database_val: GeoImageTable,
    grid: Iterable[float] = DEFAULT_GRID,
    metric: str = "recall@1",
    radius_m: float = DEFAULT_RADIUS_M,
    rule: str = "eq3.6",
) -> tuple[float, dict[float, dict[str, float]]]:
    """Sweep Eq. 3.6's ``W`` over ``grid`` on the VALIDATION split and pick the best (Section 4.6).

    Use validation queries only, never the test split: ``W`` is a hyper-parameter and
    choosing it on test would overstate the hybrid's test results. Query rows whose
    ``split`` column says ``test`` are refused.

    For every ``W`` the fused lists (``rule``: ``eq3.6`` = :func:`fuse`, ``linear`` =
    :func:`fuse_linear`) are scored with
    :func:`semloc.retrieval.metrics.evaluate` (positives within ``radius_m``). Returns
    ``(best_w, curve)`` where ``curve`` maps each ``W`` (in grid order) to
    ``{"recall@1", "recall@5", "recall@10", "top1_recall@25m"}`` (recall@N only for
    ``N <= k``; top-1 recall@25 m only when both tables have positions). ``best_w``
    maximises ``metric`` (one of those keys); among equal values the smallest ``W`` wins,
    i.e. the one trusting LD-VL most, in line with the thesis's finding (W = 0.1-0.2).
    """
    if metric not in METRIC_KEYS:
        raise SemlocInputError(f"metric must be one of {'|'.join(METRIC_KEYS)}, got {metric!r}")
    if rule not in FUSION_RULES:
        raise SemlocInputError(f"rule must be one of {'|'.join(FUSION_RULES)}, got {rule!r}")
    if queries_val.rows_of_split("test").any():
        raise SemlocInputError(f"{queries_val.source}: W must be chosen on validation, not test")
    curve = {
        w: _summary(
            FUSION_RULES[rule](sd_val, ld_val, w).indices, queries_val, database_val, radius_m
        )
        for w in _check_grid(grid)
    }
    if any(metric not in scores for scores in curve.values()):
        raise SemlocInputError(f"metric {metric!r} not available (k too small or no positions)")
    best_w = min(curve, key=lambda w: (-curve[w][metric], w))
    return best_w, curve
