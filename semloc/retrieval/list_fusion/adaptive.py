"""Query-adaptive decision-level fusion: a weight per query, predicted from its two lists.

The thesis found the best Eq. 3.6 weight to depend on the conditions: W = 0.1 on
overcast queries, W = 0.9 on sunny ones (Fig. 4.10). One W for all queries must
compromise; this rule lets each query choose. From the two top-k lists alone (no
ground truth, no condition label) it computes a few features per query
(:func:`query_features`): the prepared top-1 distance of each method, the gap to its
second candidate (a confident method has a clear winner), the overlap of the two lists,
whether their top-1 agree, and the mean rank in each list of the shared candidates.

On the validation split, for every W of the grid, a logistic regression learns
P(the fused top-1 is a positive | features); at inference each query takes the W with
the highest predicted probability. The fusion is the linear rule
(:func:`~semloc.retrieval.list_fusion.rules.fuse_linear`), whose W = 0 and W = 1 are the LD and
SD rankings themselves, so a query can fall back on either input entirely. The model
is only used when it beats the best single W in a cross-validation on the validation
split; otherwise the rule is that best fixed W (:attr:`AdaptiveFusion.adaptive` False).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from semloc.errors import SemlocInputError
from semloc.retrieval.list_fusion.rules import (
    DEFAULT_GRID,
    FUSION_RULES,
    _check_grid,
    _prepared,
    fuse_linear,
)
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, is_positive_matrix, positives_from_table
from semloc.retrieval.search import SearchResult

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

FEATURES = (
    "ld_top1",
    "sd_top1",
    "ld_gap",
    "sd_gap",
    "overlap",
    "top1_agree",
    "ld_rank_of_shared",
    "sd_rank_of_shared",
)
HYBRID_RULES = (*FUSION_RULES, "adaptive")  # the rules a pipeline hybrid pair may name
FOLDS = 5
REGULARISATION_C = 1.0


def query_features(sd: SearchResult, ld: SearchResult) -> np.ndarray:
    """``(m, len(FEATURES))`` features of each query's two top-k lists (see module doc).

    Distances are the methods' prepared ones (min-max normalised and equalised over the
    queries given, as Eq. 3.6 uses them), so features are comparable across methods."""
    d_sd, d_ld = _prepared(sd), _prepared(ld)
    sd_idx, ld_idx = np.asarray(sd.indices), np.asarray(ld.indices)
    k = ld_idx.shape[1]
    same = sd_idx[:, :, None] == ld_idx[:, None, :]  # (m, k_sd, k_ld)
    shared_sd, shared_ld = same.any(axis=2), same.any(axis=1)
    ranks = np.arange(1, k + 1, dtype=np.float64)

    def mean_rank(shared: np.ndarray) -> np.ndarray:
        count = shared.sum(axis=1)
        total = (shared * ranks).sum(axis=1)
        return np.where(count > 0, total / np.maximum(count, 1), k + 1.0) / k

    def gap(d: np.ndarray) -> np.ndarray:
        return d[:, 1] - d[:, 0] if d.shape[1] > 1 else np.zeros(len(d))

    return np.stack(
        [
            d_ld[:, 0],
            d_sd[:, 0],
            gap(d_ld),
            gap(d_sd),
            shared_ld.sum(axis=1) / k,
            (ld_idx[:, 0] == sd_idx[:, 0]).astype(np.float64),
            mean_rank(shared_ld),
            mean_rank(shared_sd),
        ],
        axis=1,
    )


@dataclass
class AdaptiveFusion:
    """Per-W logistic models over :data:`FEATURES` and the W each query gets from them.

    ``coef`` is ``(len(grid), len(FEATURES))`` and ``intercept`` ``(len(grid),)``;
    ``fixed_w`` is the best single W on validation, used for every query when
    ``adaptive`` is False and to break ties otherwise."""

    grid: list[float]
    coef: np.ndarray
    intercept: np.ndarray
    fixed_w: float
    adaptive: bool = True
    validation: dict[str, float] = field(default_factory=dict)

    def weights(self, sd: SearchResult, ld: SearchResult) -> np.ndarray:
        """The W of every query (``(m,)``)."""
        m = np.asarray(ld.indices).shape[0]
        if not self.adaptive:
            return np.full(m, self.fixed_w)
        chosen = _choose(
            query_features(sd, ld), self.coef, self.intercept, self.grid.index(self.fixed_w)
        )
        return np.asarray(self.grid)[chosen]

    def fuse(self, sd: SearchResult, ld: SearchResult, k: int | None = None) -> SearchResult:
        """The linear fusion of every query with its own W."""
        return _fuse_per_query(sd, ld, self.weights(sd, ld), k)

    def to_dict(self) -> dict:
        """Plain JSON/YAML values (for ``hybrids.json`` and localizer bundles)."""
        return {
            "grid": list(self.grid),
            "features": list(FEATURES),
            "coef": np.round(self.coef, 8).tolist(),
            "intercept": np.round(self.intercept, 8).tolist(),
            "fixed_w": self.fixed_w,
            "adaptive": self.adaptive,
            "validation": dict(self.validation),
        }

    @classmethod
    def from_dict(cls, spec: Mapping, where: str = "adaptive fusion") -> AdaptiveFusion:
        """Rebuild from :meth:`to_dict` output, checking every shape and value."""
        try:
            grid = _check_grid(spec["grid"])
            coef = np.asarray(spec["coef"], dtype=np.float64)
            intercept = np.asarray(spec["intercept"], dtype=np.float64)
            fixed_w, adaptive = float(spec["fixed_w"]), spec["adaptive"]
            features = list(spec["features"])
        except (KeyError, TypeError, ValueError) as exc:
            raise SemlocInputError(f"{where}: not an adaptive fusion model ({exc})") from None
        if features != list(FEATURES) or coef.shape != (len(grid), len(FEATURES)):
            raise SemlocInputError(f"{where}: features or coefficient shape do not match")
        if intercept.shape != (len(grid),) or fixed_w not in grid or not isinstance(adaptive, bool):
            raise SemlocInputError(f"{where}: intercept, fixed_w or adaptive out of range")
        if not (np.isfinite(coef).all() and np.isfinite(intercept).all()):
            raise SemlocInputError(f"{where}: non-finite coefficients")
        return cls(grid, coef, intercept, fixed_w, adaptive, dict(spec.get("validation", {})))


def _fuse_per_query(
    sd: SearchResult, ld: SearchResult, weights: np.ndarray, k: int | None
) -> SearchResult:
    """Linear fusion with ``weights[i]`` for query ``i``: each distinct W fused once over
    all queries (the preparation is over all queries), its rows picked."""
    rows_idx: list = [None] * len(weights)  # filled for every query below
    rows_dist: list = [None] * len(weights)
    for w in np.unique(weights):
        fused = fuse_linear(sd, ld, float(w), k)
        for i in np.flatnonzero(weights == w):
            rows_idx[i], rows_dist[i] = fused.indices[i], fused.distances[i]
    return SearchResult(np.stack(rows_idx), np.stack(rows_dist))


def _top1_correct_per_w(
    sd: SearchResult,
    ld: SearchResult,
    queries: GeoImageTable,
    database: GeoImageTable,
    grid: list[float],
    radius_m: float,
) -> np.ndarray:
    """``(m, len(grid))`` bool: is query i's fused top-1 a positive with W = grid[j]?"""
    positives = positives_from_table(queries, database, radius_m)
    columns = [
        is_positive_matrix(fuse_linear(sd, ld, w).indices[:, :1], positives)[:, 0] for w in grid
    ]
    return np.stack(columns, axis=1)


def _fit_logistic(features: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One regularised logistic regression per W column; a column with one class only
    gets zero weights and the (clipped) log-odds of its rate."""
    from sklearn.linear_model import LogisticRegression

    coef = np.zeros((correct.shape[1], features.shape[1]))
    intercept = np.zeros(correct.shape[1])
    for j in range(correct.shape[1]):
        y = correct[:, j]
        if y.all() or not y.any():
            rate = np.clip(y.mean(), 1e-3, 1 - 1e-3)
            intercept[j] = np.log(rate / (1 - rate))
            continue
        model = LogisticRegression(C=REGULARISATION_C, max_iter=1000).fit(features, y)
        coef[j], intercept[j] = model.coef_[0], model.intercept_[0]
    return coef, intercept


def _choose(
    features: np.ndarray, coef: np.ndarray, intercept: np.ndarray, fixed: int
) -> np.ndarray:
    logits = features @ coef.T + intercept
    logits[:, fixed] += 1e-9
    return np.argmax(logits, axis=1)


def fit_adaptive(
    sd_val: SearchResult,
    ld_val: SearchResult,
    queries_val: GeoImageTable,
    database_val: GeoImageTable,
    grid: Iterable[float] = DEFAULT_GRID,
    radius_m: float = DEFAULT_RADIUS_M,
    seed: int = 0,
) -> tuple[AdaptiveFusion, dict[float, dict[str, float]]]:
    """Fit the per-query W model on the VALIDATION split (test rows are refused).

    A ``FOLDS``-fold cross-validation over the validation queries compares the model's
    Recall@1 with the best fixed W chosen on the same training folds; the model is kept
    (``adaptive=True``) only when it is strictly better. Returns the model and the
    fixed-W Recall@1 curve over the whole validation split (``{W: {"recall@1": r}}``).
    """
    if queries_val.rows_of_split("test").any():
        raise SemlocInputError(f"{queries_val.source}: W must be chosen on validation, not test")
    ws = _check_grid(grid)
    correct = _top1_correct_per_w(sd_val, ld_val, queries_val, database_val, ws, radius_m)
    features = query_features(sd_val, ld_val)
    curve = {w: {"recall@1": float(correct[:, j].mean())} for j, w in enumerate(ws)}
    best = int(np.argmax(correct.mean(axis=0)))  # first maximum: the smallest W
    folds = np.random.default_rng(seed).permutation(len(features)) % FOLDS
    adaptive_hits = fixed_hits = 0
    for fold in range(FOLDS):
        train, held = folds != fold, folds == fold
        if not held.any() or not train.any():
            continue
        fixed = int(np.argmax(correct[train].mean(axis=0)))
        coef, intercept = _fit_logistic(features[train], correct[train])
        chosen = _choose(features[held], coef, intercept, fixed)
        adaptive_hits += int(correct[held][np.arange(held.sum()), chosen].sum())
        fixed_hits += int(correct[held, fixed].sum())
    coef, intercept = _fit_logistic(features, correct)
    n = len(features)
    validation = {"cv_recall@1_adaptive": adaptive_hits / n, "cv_recall@1_fixed": fixed_hits / n}
    model = AdaptiveFusion(
        ws, coef, intercept, ws[best], adaptive=adaptive_hits > fixed_hits, validation=validation
    )
    return model, curve
