"""Query-adaptive fusion on a hand-built case where the right list differs per query."""

import numpy as np
import pytest

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import EARTH_RADIUS_M
from semloc.retrieval.list_fusion.adaptive import (
    FEATURES,
    AdaptiveFusion,
    fit_adaptive,
    query_features,
)
from semloc.retrieval.list_fusion.rules import fuse_linear
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import SearchResult


def _tables(m: int, split: str) -> tuple[GeoImageTable, GeoImageTable]:
    """Query i at i km north; database 3i at the query, 3i+1 and 3i+2 500 m / 300 m off."""
    lat = lambda north_m: float(np.degrees(north_m / EARTH_RADIUS_M))  # noqa: E731
    queries = GeoImageTable.from_records(
        {"path": f"q/{i}.png", "traversal": "t", "role": "query", "lat": lat(1000 * i),
         "lon": 0.0, "split": split}
        for i in range(m)
    )  # fmt: skip
    database = GeoImageTable.from_records(
        {"path": f"d/{3 * i + j}.png", "traversal": "t", "role": "database",
         "lat": lat(1000 * i + off), "lon": 0.0, "split": split}
        for i in range(m) for j, off in enumerate((0, 500, 300))
    )  # fmt: skip
    return queries, database


def _lists(m: int, seed: int) -> tuple[SearchResult, SearchResult]:
    """Every query has one right method, sure of its top-1 (a wide gap to the second
    candidate), and one wrong method whose list holds only wrong images at nearly equal,
    even smaller distances. Which one is right changes at random from query to query,
    like overcast and sunny queries; only the gaps tell them apart."""
    rng = np.random.default_rng(seed)
    i = np.arange(m)
    right = np.stack([3 * i, 3 * i + 1, 3 * i + 2], axis=1)
    wrong = np.stack([3 * i + 1, 3 * i + 2, 3 * ((i + 1) % m) + 1], axis=1)
    noise = rng.random((m, 3)) * 0.01
    sure = np.array([0.30, 0.80, 0.85]) + noise
    flat = np.array([0.20, 0.22, 0.24]) + noise
    sd_right = (rng.random(m) < 0.5)[:, None]
    sd = SearchResult(np.where(sd_right, right, wrong), np.where(sd_right, sure, flat))
    ld = SearchResult(np.where(sd_right, wrong, right), np.where(sd_right, flat, sure))
    return sd, ld


def _recall1(result: SearchResult, queries, database) -> float:
    return evaluate(result.indices, queries, database, radius_m=25.0)["recall@N"][1]


def test_features_of_a_hand_built_query():
    sd = SearchResult(np.array([[0, 1, 2], [5, 6, 7]]), np.array([[0.0, 1, 2], [3, 4, 5]]))
    ld = SearchResult(np.array([[0, 2, 9], [8, 9, 4]]), np.array([[0.0, 1, 2], [3, 4, 5]]))
    f = query_features(sd, ld)
    assert f.shape == (2, len(FEATURES))
    overlap, agree = FEATURES.index("overlap"), FEATURES.index("top1_agree")
    assert f[:, overlap].tolist() == pytest.approx([2 / 3, 0.0])  # {0, 2} shared; none
    assert f[:, agree].tolist() == [1.0, 0.0]
    shared_rank = FEATURES.index("ld_rank_of_shared")
    assert f[0, shared_rank] == pytest.approx((1 + 2) / 2 / 3)  # LD ranks 1 and 2 of 3
    assert f[1, shared_rank] == pytest.approx(4 / 3)  # nothing shared: k + 1


def test_adaptive_beats_every_fixed_w_when_the_right_list_differs_per_query():
    q_val, db_val = _tables(200, "val")
    sd_val, ld_val = _lists(200, seed=0)
    model, curve = fit_adaptive(sd_val, ld_val, q_val, db_val)
    assert model.adaptive and model.validation["cv_recall@1_adaptive"] > 0.95
    assert max(c["recall@1"] for c in curve.values()) < 0.75  # no single W gets both halves
    q_test, db_test = _tables(150, "test")
    sd_test, ld_test = _lists(150, seed=1)
    adaptive = _recall1(model.fuse(sd_test, ld_test), q_test, db_test)
    fixed = max(_recall1(fuse_linear(sd_test, ld_test, w), q_test, db_test) for w in model.grid)
    assert adaptive > 0.95 and adaptive > fixed + 0.2
    weights = model.weights(sd_test, ld_test)
    assert set(np.unique(weights)) <= set(model.grid) and len(np.unique(weights)) >= 2


def test_without_a_per_query_signal_it_falls_back_to_the_best_fixed_w():
    q_val, db_val = _tables(120, "val")
    sd, ld = _lists(120, seed=2)
    # SD always right and confident: one W (SD alone) is best; the model cannot beat it
    model, _ = fit_adaptive(sd, sd, q_val, db_val)
    assert not model.adaptive
    assert np.all(model.weights(sd, sd) == model.fixed_w)


def test_round_trip_and_refusals():
    q_val, db_val = _tables(60, "val")
    sd, ld = _lists(60, seed=3)
    model, _ = fit_adaptive(sd, ld, q_val, db_val)
    again = AdaptiveFusion.from_dict(model.to_dict())
    assert np.array_equal(again.weights(sd, ld), model.weights(sd, ld))
    broken = model.to_dict() | {"coef": [[1.0, 2.0]]}
    with pytest.raises(SemlocInputError, match="coefficient shape"):
        AdaptiveFusion.from_dict(broken, where="hybrids.json")
    q_test, db_test = _tables(60, "test")
    with pytest.raises(SemlocInputError, match="validation, not test"):
        fit_adaptive(sd, ld, q_test, db_test)
