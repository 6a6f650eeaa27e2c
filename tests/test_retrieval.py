import numpy as np
import pytest

from semloc.errors import SemlocInputError
from semloc.retrieval.search import exact_search

DB = np.array([[0, 0], [3, 0], [0, 4]], dtype=np.float32)
QUERIES = np.array([[1, 0], [0, 3], [3, 1], [2, 2]], dtype=np.float32)


def _brute_force(q: np.ndarray, db: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    dist = np.linalg.norm(q[:, None, :].astype(np.float64) - db[None, :, :], axis=2)
    order = np.argsort(dist, axis=1, kind="stable")[:, :k]
    return order, np.take_along_axis(dist, order, axis=1)


def test_hand_example_ranking_and_euclidean_distances():
    # squared distances (rows: queries, cols: database 0, 1, 2):
    # q0 (1,0): 1, 4, 1+16=17      -> [0, 1, 2]
    # q1 (0,3): 9, 9+9=18, 1       -> [2, 0, 1]
    # q2 (3,1): 9+1=10, 1, 9+9=18  -> [1, 0, 2]
    # q3 (2,2): 4+4=8, 1+4=5, 4+4=8 -> [1, 0, 2]  (tie 0/2 at 8: lower index first)
    res = exact_search(QUERIES, DB, k=3)
    assert res.indices.dtype == np.int64 and res.distances.dtype == np.float32
    np.testing.assert_array_equal(res.indices, [[0, 1, 2], [2, 0, 1], [1, 0, 2], [1, 0, 2]])
    expected_sq = [[1, 4, 17], [1, 9, 18], [1, 10, 18], [5, 8, 8]]
    np.testing.assert_allclose(res.distances, np.sqrt(expected_sq), rtol=1e-6)


def test_ties_rank_by_lower_database_index():
    db = np.array([[2, 0], [1, 0], [0, 1], [1, 0], [-1, 0]], dtype=np.float32)
    res = exact_search(np.zeros((1, 2), np.float32), db, k=5)
    # distances 2, 1, 1, 1, 1: the four ties keep database order
    np.testing.assert_array_equal(res.indices[0], [1, 2, 3, 4, 0])


def test_identical_vector_has_zero_distance():
    x = np.random.default_rng(0).normal(size=(4, 64)).astype(np.float32) * 100
    res = exact_search(x, x, k=1)
    np.testing.assert_array_equal(res.indices[:, 0], np.arange(4))
    # zero up to the float64 rounding of ||q||^2 + ||d||^2 - 2 q.d (norms ~800 here), whose
    # summation order the BLAS kernel of the CPU decides
    np.testing.assert_allclose(res.distances[:, 0], 0.0, atol=1e-4)


@pytest.mark.parametrize("batch_size", [1, 7, None])
def test_matches_brute_force_for_any_chunking(batch_size):
    rng = np.random.default_rng(1)
    q, db = rng.normal(size=(23, 16)), rng.normal(size=(40, 16))
    res = exact_search(q, db, k=6, batch_size=batch_size)
    order, dist = _brute_force(q, db, 6)
    np.testing.assert_array_equal(res.indices, order)
    np.testing.assert_allclose(res.distances, dist, rtol=1e-5)


def test_cosine_distance():
    rng = np.random.default_rng(2)
    q, db = rng.normal(size=(5, 8)), rng.normal(size=(12, 8))
    res = exact_search(q, db * 7.0, k=12, metric="cosine")
    qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    dbn = db / np.linalg.norm(db, axis=1, keepdims=True)
    dist = 1.0 - qn @ dbn.T
    np.testing.assert_array_equal(res.indices, np.argsort(dist, axis=1, kind="stable"))
    np.testing.assert_allclose(res.distances, np.sort(dist, axis=1), atol=1e-6)


def test_empty_query_set():
    res = exact_search(np.empty((0, 2)), DB, k=2)
    assert res.indices.shape == (0, 2) and res.distances.shape == (0, 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"k": 4}, "k=4 must be between 1 and the database size \\(3 images\\)"),
        ({"k": 0}, "k=0"),
        ({"k": 1, "metric": "l1"}, "metric must be one of l2\\|cosine"),
        ({"k": 1, "batch_size": 0}, "batch_size"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(SemlocInputError, match=message):
        exact_search(QUERIES, DB, **kwargs)


def test_dimension_mismatch_names_both_dims():
    with pytest.raises(SemlocInputError, match="query dim 5 != database dim 2"):
        exact_search(np.zeros((2, 5)), DB, k=1)


def test_non_matrix_and_non_finite_inputs():
    with pytest.raises(SemlocInputError, match="2-D"):
        exact_search(np.zeros(2), DB, k=1)
    bad = QUERIES.copy()
    bad[2, 1] = np.nan
    with pytest.raises(
        SemlocInputError, match="query descriptors: NaN or infinite values in row 2"
    ):
        exact_search(bad, DB, k=1, batch_size=2)
