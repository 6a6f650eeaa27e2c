import numpy as np
import pytest

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import EARTH_RADIUS_M
from semloc.reporting.w_ablation import plot_w_ablation
from semloc.retrieval.list_fusion.rules import (
    equalise_histogram,
    fuse,
    fuse_linear,
    normalise_distances,
    select_w,
)
from semloc.retrieval.search import SearchResult

# --------------------------------------------------------------- the hand-worked example
# k = 3, two queries. Database indices are arbitrary labels.
#
# SD-VL lists and raw distances:      q0: [10, 11, 12] @ [1, 2, 4]   q1: [20, 21, 22] @ [3, 5, 9]
#   min-max over all 6 values (min 1, max 9, (d - 1) / 8):
#                                     q0: [0, .125, .375]            q1: [.25, .5, 1]
#   equalised, 6 distinct values -> (rank - 1) / 5 with ascending rank 1..6 over the matrix:
#                                     q0: [0, .2, .6]                q1: [.4, .8, 1]
# LD-VL lists and raw distances:      q0: [11, 13, 10] @ [.5, .6, .7]
#                                     q1: [22, 23, 24] @ [.1, .2, 10.1]
#   min-max (min .1, max 10.1, (d - .1) / 10; the 10.1 outlier crowds the rest near 0):
#                                     q0: [.04, .05, .06]            q1: [0, .01, 1]
#   equalised (ranks 3, 4, 5 and 1, 2, 6):
#                                     q0: [.4, .6, .8]               q1: [0, .2, 1]
SD = SearchResult(
    indices=np.array([[10, 11, 12], [20, 21, 22]]),
    distances=np.array([[1.0, 2.0, 4.0], [3.0, 5.0, 9.0]], dtype=np.float32),
)
LD = SearchResult(
    indices=np.array([[11, 13, 10], [22, 23, 24]]),
    distances=np.array([[0.5, 0.6, 0.7], [0.1, 0.2, 10.1]], dtype=np.float32),
)


def test_hand_worked_normalisation_and_equalisation():
    norm_sd = normalise_distances(SD.distances)
    norm_ld = normalise_distances(LD.distances)
    assert norm_sd == pytest.approx(np.array([[0, 0.125, 0.375], [0.25, 0.5, 1.0]]))
    assert norm_ld == pytest.approx(np.array([[0.04, 0.05, 0.06], [0, 0.01, 1.0]]), abs=1e-6)
    assert equalise_histogram(norm_sd) == pytest.approx(np.array([[0, 0.2, 0.6], [0.4, 0.8, 1]]))
    assert equalise_histogram(norm_ld) == pytest.approx(np.array([[0.4, 0.6, 0.8], [0, 0.2, 1]]))


def test_hand_worked_eq_3_6_w_half():
    # W = 0.5, score = D_SD * rSD/3 * W + D_LD * rLD/3 * (1 - W) for candidates in both lists.
    # q0 union {10, 11, 12, 13}:
    #   10 both: SD rank 1 D 0,  LD rank 3 D .8 -> 0 * 1/3 * .5 + .8 * 3/3 * .5    = .4
    #   11 both: SD rank 2 D .2, LD rank 1 D .4 -> .2 * 2/3 * .5 + .4 * 1/3 * .5   = .1333
    #   13 LD only -> .6 ; 12 SD only -> .6   (tie: the LD candidate wins, 12 is dropped)
    #   -> [11, 10, 13] @ [.1333, .4, .6]
    # q1 union {20, 21, 22, 23, 24}:
    #   22 both: SD rank 3 D 1,  LD rank 1 D 0  -> 1 * 3/3 * .5 + 0 * 1/3 * .5     = .5
    #   23 LD only .2 ; 24 LD only 1 ; 20 SD only .4 ; 21 SD only .8
    #   -> [23, 20, 22] @ [.2, .4, .5]
    fused = fuse(SD, LD, w=0.5)
    np.testing.assert_array_equal(fused.indices, [[11, 10, 13], [23, 20, 22]])
    assert fused.distances == pytest.approx(np.array([[2 / 15, 0.4, 0.6], [0.2, 0.4, 0.5]]))
    assert fused.indices.dtype == np.int64 and fused.distances.dtype == np.float32


def test_w_zero_ignores_sd_for_shared_candidates_but_not_sd_only_ones():
    # W = 0: shared candidates score D_LD * rLD/3: 10 -> .8 * 3/3 = .8, 11 -> .4 * 1/3 = .1333,
    # 22 -> 0 * 1/3 = 0. Single-list candidates keep their own D (13 .6, 12 .6, 23 .2, 20 .4...).
    # So 10, LD-VL's third, loses to SD-only 12: W = 0 is not plain LD-VL.
    fused = fuse(SD, LD, w=0.0)
    np.testing.assert_array_equal(fused.indices, [[11, 13, 12], [22, 23, 20]])
    assert fused.distances == pytest.approx(np.array([[2 / 15, 0.6, 0.6], [0.0, 0.2, 0.4]]))


def test_w_one_ignores_ld_for_shared_candidates_but_not_ld_only_ones():
    # W = 1: shared candidates score D_SD * rSD/3: 10 -> 0 * 1/3 = 0, 11 -> .2 * 2/3 = .1333,
    # 22 -> 1 * 3/3 = 1. LD-only 13 (.6) and 23 (.2) still compete: W = 1 is not plain SD-VL.
    fused = fuse(SD, LD, w=1.0)
    np.testing.assert_array_equal(fused.indices, [[10, 11, 13], [23, 20, 21]])
    assert fused.distances == pytest.approx(np.array([[0.0, 2 / 15, 0.6], [0.2, 0.4, 0.8]]))


def test_fuse_k_truncates_and_ties_break_by_ld_rank_then_index():
    assert fuse(SD, LD, w=0.5, k=1).indices.tolist() == [[11], [23]]
    # Constant distances equalise to 0: every score is 0, so LD rank decides, then the
    # SD-only candidates (ranked after all LD ones) by database index.
    flat = np.ones((1, 3), dtype=np.float32)
    sd = SearchResult(np.array([[9, 5, 7]]), flat)
    ld = SearchResult(np.array([[8, 6, 4]]), flat)
    assert fuse(sd, ld, w=0.3).indices.tolist() == [[8, 6, 4]]
    ld_short = SearchResult(np.array([[8, 6]]), flat[:, :2])
    sd_short = SearchResult(np.array([[9, 5]]), flat[:, :2])
    assert fuse(sd_short, ld_short, w=0.3).indices.tolist() == [[8, 6]]


# ---------------------------------------------------------------------- equalisation
def test_hand_worked_linear_fusion_w_half():
    # W = .5: q0 shared 11: .5*.2 + .5*.4 = .3, shared 10: .5*0 + .5*.8 = .4, LD-only 13:
    # .5*.6 + .5*1 = .8, SD-only 12: .5*.6 + .5 = .8 (tie: the LD candidate first).
    # q1 shared 22: .5*1 + .5*0 = .5, LD-only 23: .6, 24: 1.0, SD-only 20: .7, 21: .9.
    out = fuse_linear(SD, LD, 0.5)
    np.testing.assert_array_equal(out.indices, [[11, 10, 13], [22, 23, 20]])
    np.testing.assert_allclose(out.distances, [[0.3, 0.4, 0.8], [0.5, 0.6, 0.7]], atol=1e-6)


def test_linear_fusion_limits_are_the_two_input_lists():
    np.testing.assert_array_equal(fuse_linear(SD, LD, 0.0).indices, LD.indices)
    np.testing.assert_array_equal(fuse_linear(SD, LD, 1.0).indices, SD.indices)


def test_equalise_skewed_distribution_becomes_uniform_ranks():
    rng = np.random.default_rng(0)
    values = (rng.permutation(100) / 99.0) ** 8  # 100 distinct values crowded near 0
    out = equalise_histogram(values.reshape(10, 10))
    np.testing.assert_allclose(np.sort(out.ravel()), np.linspace(0, 1, 100), atol=1e-12)
    np.testing.assert_array_equal(np.argsort(out.ravel()), np.argsort(values))  # monotone
    assert np.histogram(out, bins=10, range=(0, 1))[0].tolist() == [10] * 10


def test_equalise_ties_and_constant_matrix():
    # F(0) = 1/6, F(1) = 3/6, F(2) = 1 -> (F - 1/6) / (5/6) = 0, .4, 1
    out = equalise_histogram(np.array([[0.0, 1.0, 1.0], [2.0, 2.0, 2.0]]))
    assert out == pytest.approx(np.array([[0, 0.4, 0.4], [1, 1, 1]]))
    np.testing.assert_array_equal(equalise_histogram(np.full((2, 3), 0.7)), np.zeros((2, 3)))
    np.testing.assert_array_equal(normalise_distances(np.full((2, 3), 5.0)), np.zeros((2, 3)))


def test_bin_based_equalisation_agrees_when_bins_are_fine_and_collapses_when_coarse():
    values = np.array([[0.0, 0.1, 0.2, 0.9]])
    assert equalise_histogram(values, bins=256) == pytest.approx(equalise_histogram(values))
    # 4 bins: 0, .1 and .2 share bin 0 (cdf 3/4), .9 is in bin 3 (cdf 1) -> 0, 0, 0, 1.
    assert equalise_histogram(values, bins=4) == pytest.approx(np.array([[0, 0, 0, 1.0]]))


# ------------------------------------------------------------------------- W sweep
def _lat(north_m: float) -> float:
    return float(np.degrees(north_m / EARTH_RADIUS_M))


def _tables(m: int, split: str = "val") -> tuple[GeoImageTable, GeoImageTable]:
    """Query i at i km north; database 3i (same place), 3i+1 (500 m off), 3i+2 (300 m off)."""
    queries = GeoImageTable.from_records(
        {"path": f"q/{i}.png", "traversal": "t", "role": "query", "lat": _lat(1000 * i),
         "lon": 0.0, "split": split}
        for i in range(m)
    )  # fmt: skip
    database = GeoImageTable.from_records(
        {"path": f"d/{3 * i + j}.png", "traversal": "t", "role": "database",
         "lat": _lat(1000 * i + off), "lon": 0.0}
        for i in range(m) for j, off in enumerate((0, 500, 300))
    )  # fmt: skip
    return queries, database


def _synthetic(m: int, sd_better: bool) -> tuple[SearchResult, SearchResult]:
    """Both methods return {positive, wrong, filler}; the better one puts the positive first.

    The better method's distances grow with the query index and the worse one's shrink,
    so each query switches to the positive at a different W: recall@1 is monotone in W.
    """
    i = np.arange(m)
    right = np.stack([3 * i, 3 * i + 1, 3 * i + 2], axis=1)
    wrong = np.stack([3 * i + 1, 3 * i, 3 * i + 2], axis=1)
    up = np.stack([1.0 + i, 1.5 + i, np.full(m, 100.0)], axis=1)
    down = up[::-1].copy()
    down[:, 2] = 100.0
    better, worse = SearchResult(right, up), SearchResult(wrong, down)
    return (better, worse) if sd_better else (worse, better)


def test_select_w_high_when_sd_better_low_when_ld_better():
    queries, database = _tables(8)
    best_sd, curve_sd = select_w(*_synthetic(8, sd_better=True), queries, database)
    best_ld, curve_ld = select_w(*_synthetic(8, sd_better=False), queries, database)
    assert best_sd >= 0.8 and best_ld <= 0.2
    assert list(curve_sd) == pytest.approx(np.round(np.arange(0, 1.0001, 0.1), 2).tolist())
    assert curve_sd[best_sd]["recall@1"] == 1.0 and curve_sd[0.0]["recall@1"] == 0.0
    assert curve_ld[best_ld]["recall@1"] == 1.0
    assert set(curve_sd[0.5]) == {"recall@1", "top1_recall@25m"}  # k = 3: no recall@5/10


def test_select_w_ties_pick_the_smaller_w():
    queries, database = _tables(3)
    sd, ld = _synthetic(3, sd_better=True)
    best, curve = select_w(sd, ld, queries, database, grid=[0.9, 1.0, 0.95])
    assert best == 0.9 and all(c["recall@1"] == 1.0 for c in curve.values())


def test_select_w_refuses_test_split_and_bad_arguments():
    sd, ld = _synthetic(3, sd_better=True)
    with pytest.raises(SemlocInputError, match="validation"):
        select_w(sd, ld, *_tables(3, split="test"))
    queries, database = _tables(3)
    with pytest.raises(SemlocInputError, match="metric"):
        select_w(sd, ld, queries, database, metric="recall@2")
    with pytest.raises(SemlocInputError, match="not available"):
        select_w(sd, ld, queries, database, metric="recall@5")
    with pytest.raises(SemlocInputError, match="grid"):
        select_w(sd, ld, queries, database, grid=[0.5, 1.5])


def test_plot_w_ablation_writes_a_png(tmp_path):
    curve = {w: {"recall@1": 0.5 + w / 4, "recall@5": 0.7 + w / 5} for w in (0.0, 0.5, 1.0)}
    target = tmp_path / "out" / "w_ablation.png"
    plot_w_ablation(curve, target, chosen_w=0.5)
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in target.parent.iterdir()] == ["w_ablation.png"]
    with pytest.raises(SemlocInputError, match="nothing to plot"):
        plot_w_ablation({}, tmp_path / "empty.png")


# ----------------------------------------------------------------------- validation
def _result(indices, distances=None) -> SearchResult:
    indices = np.asarray(indices)
    if distances is None:
        distances = np.arange(indices.size, dtype=np.float32).reshape(indices.shape)
    return SearchResult(indices, np.asarray(distances, dtype=np.float32))


@pytest.mark.parametrize(
    ("sd", "ld", "w", "k", "message"),
    [
        (SD, LD, -0.1, None, "W must lie"),
        (SD, LD, 1.5, None, "W must lie"),
        (SD, LD, 0.5, 4, "k=4"),
        (SD, LD, 0.5, 0, "k=0"),
        (_result([[1, 2, 3]]), LD, 0.5, None, "same"),  # 1 query vs 2
        (_result([[1, 2], [3, 4]]), LD, 0.5, None, "same"),  # k 2 vs 3
        (_result([[1, 1, 2], [3, 4, 5]]), LD, 0.5, None, "twice"),
        (_result([[1, -1, 2], [3, 4, 5]]), LD, 0.5, None, "negative"),
        (_result([[0.5, 1, 2], [3, 4, 5]]), LD, 0.5, None, "integer"),
        (SearchResult(SD.indices, SD.distances[:, :2]), LD, 0.5, None, "distances"),
        (_result(SD.indices, [[1, np.nan, 2], [3, 4, 5]]), LD, 0.5, None, "NaN"),
    ],
)
def test_fuse_validation_errors(sd, ld, w, k, message):
    with pytest.raises(SemlocInputError, match=message):
        fuse(sd, ld, w=w, k=k)


def test_preprocessing_validation_errors():
    with pytest.raises(SemlocInputError, match="matrix"):
        normalise_distances(np.zeros(3))
    with pytest.raises(SemlocInputError, match="bins"):
        equalise_histogram(np.zeros((2, 2)), bins=0)
    with pytest.raises(SemlocInputError, match="normalise first"):
        equalise_histogram(np.array([[0.0, 2.0]]), bins=8)
