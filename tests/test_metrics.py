import numpy as np
import pytest
import torch

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import EARTH_RADIUS_M, haversine
from semloc.retrieval.metrics import (
    evaluate,
    is_positive_matrix,
    positives_by_distance,
    positives_from_table,
    recall_at_n,
    top1_recall_at_d,
)
from semloc.retrieval.recall_metric import RecallAtN
from semloc.retrieval.search import exact_search


def _lat(north_m: float) -> float:
    """Latitude of a point ``north_m`` metres north of (0, 0) along the meridian (haversine)."""
    return float(np.degrees(north_m / EARTH_RADIUS_M))


def _table(role: str, norths: list[float], conditions: list[str] | None = None) -> GeoImageTable:
    conditions = conditions or ["overcast"] * len(norths)
    return GeoImageTable.from_records(
        {"path": f"{role}/{i}.png", "traversal": c, "role": role, "lat": _lat(n), "lon": 0.0}
        for i, (n, c) in enumerate(zip(norths, conditions, strict=True))
    )


def _no_gps_table(role: str, n: int) -> GeoImageTable:
    rows = [{"path": f"{role}/{i}.png", "traversal": "t", "role": role} for i in range(n)]
    table = GeoImageTable.from_records(rows, positives={})
    table.positives = None
    return table


# ------------------------------------------------------------------ hand-computed cases
def test_hand_computed_recall_4_queries_3_database_images():
    # Descriptors: database d0=(0,0), d1=(3,0), d2=(0,4). Squared L2 distances:
    #   q0=(1,0): 1, 4, 17   -> ranking [0, 1, 2]
    #   q1=(0,3): 9, 18, 1   -> ranking [2, 0, 1]
    #   q2=(3,1): 10, 1, 18  -> ranking [1, 0, 2]
    #   q3=(2,2): 8, 5, 8    -> ranking [1, 0, 2]   (tie d0/d2: lower index first)
    # Positives: q0 {1}, q1 {2}, q2 {2}, q3 {} (no positive at all).
    # First positive at rank: q0 -> 2, q1 -> 1, q2 -> 3, q3 -> never.
    # Recall@1 = 1/4 (q1), Recall@2 = 2/4 (q1, q0), Recall@3 = 3/4 (q3 always fails).
    db = np.array([[0, 0], [3, 0], [0, 4]], dtype=np.float32)
    q = np.array([[1, 0], [0, 3], [3, 1], [2, 2]], dtype=np.float32)
    ranked = exact_search(q, db, k=3).indices
    positives = [np.array([1]), np.array([2]), np.array([2]), np.array([], dtype=np.int64)]
    assert recall_at_n(ranked, positives) == {1: 0.25, 2: 0.5, 3: 0.75}  # default N = 1..k


def test_tie_lower_index_wins_and_recall_reflects_it():
    # The query is equidistant (1.0) from d0=(1,0) and d1=(-1,0); d2 is far away.
    db = np.array([[1, 0], [-1, 0], [5, 5]], dtype=np.float32)
    ranked = exact_search(np.zeros((1, 2), np.float32), db, k=2).indices
    np.testing.assert_array_equal(ranked, [[0, 1]])
    assert recall_at_n(ranked, [np.array([0])], ns=[1, 2]) == {1: 1.0, 2: 1.0}
    assert recall_at_n(ranked, [np.array([1])], ns=[1, 2]) == {1: 0.0, 2: 1.0}


def test_negative_indices_never_count_and_n_above_k_raises():
    ranked = np.array([[-1, 3], [2, -1]])
    assert recall_at_n(ranked, [np.array([3]), np.array([-1])], ns=[1, 2]) == {1: 0.0, 2: 0.5}
    with pytest.raises(SemlocInputError, match="Recall@3 needs at least N retrieved images"):
        recall_at_n(ranked, [np.array([3]), np.array([])], ns=[1, 3])
    with pytest.raises(SemlocInputError, match="one per query"):
        recall_at_n(ranked, [np.array([3])], ns=[1])


def test_positives_by_distance_within_radius_nearest_first():
    db = [[_lat(n), 0.0] for n in (0.0, 31.0, 9.0, 24.0)]
    positives = positives_by_distance([[_lat(5.0), 0.0]], db, radius_m=25.0)
    np.testing.assert_array_equal(positives[0], [2, 0, 3])  # 4 m, 5 m, 19 m; 26 m is out


def test_top1_recall_at_d_exact_boundary_is_included():
    query, db = [[0.0, 0.0]], [[_lat(25.0), 0.0]]
    error = float(haversine(0.0, 0.0, _lat(25.0), 0.0))
    assert error == pytest.approx(25.0, abs=1e-6)
    assert top1_recall_at_d(np.array([[0]]), query, db, ds=[error]) == {error: 1.0}
    below = float(np.nextafter(error, 0.0))
    assert top1_recall_at_d(np.array([0]), query, db, ds=[below]) == {below: 0.0}


def test_top1_recall_at_d_fraction_over_thresholds():
    db = [[_lat(n), 0.0] for n in (0.0, 100.0)]
    queries = [[_lat(n), 0.0] for n in (3.0, 60.0, 90.0, 120.0)]
    top1 = np.array([0, 1, 1, 0])  # errors 3, 40, 10, 120 m
    got = top1_recall_at_d(top1, queries, db, ds=[5, 10.5, 50, 150])
    assert got == {5: 0.25, 10.5: 0.5, 50: 0.75, 150: 1.0}


# ------------------------------------------------------------------------- evaluate
def test_evaluate_positions_per_condition_and_queries_without_positive():
    database = _table("database", [0.0, 100.0, 200.0])
    queries = _table("query", [12.0, 96.0, 190.0, 500.0], ["sunny", "sunny", "night", "night"])
    # Positives (25 m): q0 {0}, q1 {1}, q2 {2}, q3 {} -> q3 has no positive.
    # First hit rank: q0 2, q1 1, q2 3, q3 never -> Recall@1,2,3 = 1/4, 2/4, 3/4.
    # Top-1 errors: q0 -> d1 88 m, q1 -> d1 4 m, q2 -> d0 190 m, q3 -> d2 300 m.
    ranked = np.array([[1, 0, 2], [1, 0, 2], [0, 1, 2], [2, 1, 0]])
    out = evaluate(ranked, queries, database, ds=[5, 90, 150])
    assert out["recall@N"] == {1: 0.25, 2: 0.5, 3: 0.75}
    assert out["top1_recall@D"] == {5: 0.25, 90: 0.5, 150: 0.5}
    assert (out["n_queries"], out["n_without_positive"], out["radius_m"]) == (4, 1, 25.0)
    assert list(out["per_condition"]) == ["sunny", "night"]
    sunny, night = out["per_condition"]["sunny"], out["per_condition"]["night"]
    assert sunny == {
        "recall@N": {1: 0.5, 2: 1.0, 3: 1.0},
        "top1_recall@D": {5: 0.5, 90: 1.0, 150: 1.0},
        "n_queries": 2,
        "n_without_positive": 0,
    }
    assert night["recall@N"] == {1: 0.0, 2: 0.0, 3: 0.5}
    assert night["top1_recall@D"] == {5: 0.0, 90: 0.0, 150: 0.0}
    assert (night["n_queries"], night["n_without_positive"]) == (2, 1)


def test_evaluate_explicit_ground_truth_without_positions():
    database, queries = _no_gps_table("database", 3), _no_gps_table("query", 3)
    queries.positives = {
        "query/0.png": ["database/2.png"],
        "query/1.png": ["database/0.png", "elsewhere/9.png"],  # not in this database: ignored
    }  # query/2.png has no positive
    positives = positives_from_table(queries, database)
    assert [p.tolist() for p in positives] == [[2], [0], []]
    ranked = np.array([[2, 0], [1, 0], [0, 1]])
    out = evaluate(ranked, queries, database)
    assert out["recall@N"] == {1: pytest.approx(1 / 3), 2: pytest.approx(2 / 3)}
    assert out["n_without_positive"] == 1
    assert "top1_recall@D" not in out and "top1_recall@D" not in out["per_condition"]["t"]


def test_evaluate_input_errors():
    database, queries = _table("database", [0.0, 10.0]), _table("query", [0.0])
    with pytest.raises(SemlocInputError, match="2 ranked rows for 1 queries"):
        evaluate(np.array([[0], [1]]), queries, database)
    with pytest.raises(SemlocInputError, match="beyond the 2 database images"):
        evaluate(np.array([[2]]), queries, database)
    with pytest.raises(SemlocInputError, match="integer array"):
        evaluate(np.array([[0.5]]), queries, database)
    database.df["lat"] = np.nan
    with pytest.raises(SemlocInputError, match="no ground truth"):
        positives_from_table(queries, database)


# ------------------------------------------------------------------- torchmetrics Metric
def _random_case(seed: int, m: int = 53, k: int = 10, n: int = 30):
    rng = np.random.default_rng(seed)
    ranked = np.stack([rng.permutation(n)[:k] for _ in range(m)])
    positives = [rng.choice(n, size=rng.integers(0, 4), replace=False) for _ in range(m)]
    return ranked, positives


def test_recall_metric_matches_recall_at_n_over_batches():
    ranked, positives = _random_case(0)
    hits = is_positive_matrix(ranked, positives)
    has_positive = np.array([len(p) > 0 for p in positives])
    metric = RecallAtN(ns=(1, 5, 10))
    for start in range(0, len(ranked), 8):
        rows = slice(start, start + 8)
        metric.update(
            torch.from_numpy(ranked[rows]),
            torch.from_numpy(hits[rows]),
            torch.from_numpy(has_positive[rows]),
        )
    got = metric.compute()
    expected = recall_at_n(ranked, positives, ns=(1, 5, 10))
    for n in (1, 5, 10):
        assert got[f"recall@{n}"].item() == pytest.approx(expected[n])
    assert got["n_without_positive"].item() == int((~has_positive).sum())


def test_recall_metric_states_sum_across_processes():
    ranked, positives = _random_case(1)
    hits = torch.from_numpy(is_positive_matrix(ranked, positives))
    ranked = torch.from_numpy(ranked)
    a, b = RecallAtN(ns=(1, 5)), RecallAtN(ns=(1, 5))
    a.update(ranked[:20], hits[:20])
    b.update(ranked[20:], hits[20:])
    a.merge_state(b)  # what the DDP "sum" reduction does
    got = a.compute()
    expected = recall_at_n(ranked.numpy(), positives, ns=(1, 5))
    assert got["recall@1"].item() == pytest.approx(expected[1])
    assert got["recall@5"].item() == pytest.approx(expected[5])
    assert "n_without_positive" not in got  # has_positive was never given


def test_recall_metric_rejects_bad_batches():
    metric = RecallAtN(ns=(1, 5))
    ranked = torch.zeros((2, 3), dtype=torch.long)
    with pytest.raises(SemlocInputError, match="Recall@5"):
        metric.update(ranked, torch.zeros((2, 3), dtype=torch.bool))
    with pytest.raises(SemlocInputError, match="must both be"):
        metric.update(torch.zeros((2, 5), dtype=torch.long), torch.zeros((2, 4), dtype=torch.bool))
    hit = torch.zeros((2, 5), dtype=torch.bool)
    hit[0, 0] = True
    with pytest.raises(SemlocInputError, match="has_positive"):
        metric.update(torch.zeros((2, 5), dtype=torch.long), hit, torch.tensor([False, True]))
    with pytest.raises(SemlocInputError, match="N >= 1"):
        RecallAtN(ns=(0, 1))
