"""Semantic re-ranking (semloc.retrieval.rerank.semantic): hand-built pairs whose
transient, sky and disagreeing matches are known, real mutual matching, real MAGSAC,
real feature stores and their keypoint classes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from semloc.data.feature_store import FeatureStoreWriter, read_keypoint_classes
from semloc.data.palette import BUILDING, CAR, N_CLASSES, POLE, ROAD, SKY, TREE
from semloc.errors import SemlocInputError
from semloc.retrieval.rerank.extractors import LocalFeatures, OpenCVExtractor
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.reranker import Reranker, make_extractor, make_matcher
from semloc.retrieval.rerank.semantic import (
    SemanticMatcher,
    chosen_scores,
    cross_fitted_scores,
    fit_class_weights,
    fit_semantic,
    keypoint_classes,
    mode_weights,
    semantic_scores,
)
from semloc.retrieval.search import SearchResult

SIZE = (240, 320)
SHIFT = np.array([6.0, 4.0])  # the candidate is the query moved by (6, 4) px
# x-bands of the query (x from, x to, class): the candidate's mask is the same moved by SHIFT
BANDS = ((0, 64, BUILDING), (64, 128, TREE), (128, 192, SKY), (192, 256, CAR), (256, 320, POLE))
# points per band; 5 more on the building's band fall where the candidate's mask says road
COUNTS = {BUILDING: 12, TREE: 8, SKY: 6, CAR: 5, POLE: 4}
DISAGREE = 5


def band_mask(height: int, width: int, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The bands' label mask at ``height x width`` (scaled from 240x320), moved by ``shift``."""
    scale = width / SIZE[1]
    mask = np.zeros((height, width), np.uint8)
    for x0, x1, label in BANDS:
        a, b = (np.array([x0, x1]) + shift[0]) * scale
        mask[:, max(int(round(a)), 0) : int(round(b))] = label
    return mask


def hand_built_pair():
    """Query points (and descriptors) per band, the candidate's = the query's moved by SHIFT;
    the candidate's mask marks the rectangle x 20..50, y 190..230 as road."""
    rng = np.random.default_rng(0)
    points = []
    for x0, x1, label in BANDS:
        n = COUNTS[label]
        xs = rng.uniform(x0 + 12, x1 - 12, n)
        ys = rng.uniform(15, 170, n)
        points.append(np.stack([xs, ys], axis=1))
    xs, ys = rng.uniform(25, 45, DISAGREE), rng.uniform(195, 225, DISAGREE)
    points.append(np.stack([xs, ys], axis=1))
    query_points = np.concatenate(points).astype(np.float32)
    descriptors = rng.normal(size=(len(query_points), 128)).astype(np.float32)
    candidate_points = query_points + SHIFT.astype(np.float32)
    query_mask = band_mask(120, 160)  # half size: resized to the matching size by nearest
    candidate_mask = band_mask(*SIZE, (SHIFT[0], SHIFT[1]))
    candidate_mask[190:235, 20:60] = ROAD
    return (query_points, descriptors, query_mask), (candidate_points, descriptors, candidate_mask)


@dataclass(frozen=True)
class HandBuilt(OpenCVExtractor):
    """SIFT's extractor whose "keypoints" of any image are the hand-built ones."""

    found: LocalFeatures | None = None

    def __call__(self, rgb: np.ndarray) -> LocalFeatures:
        assert self.found is not None
        return self.found


def semantic_matcher(tmp_path, candidates, masks) -> SemanticMatcher:
    options = RerankOptions(matcher="sift", k=len(candidates), semantic="filter").check()
    extractor = make_extractor(options)
    paths = [f"ref/{i}.png" for i in range(len(candidates))]
    with FeatureStoreWriter(tmp_path / "map", paths, 128, extractor.identity()) as writer:
        for points, descriptors in candidates:
            writer.add(points, descriptors)
    reranker = Reranker.load(options, tmp_path / "map", paths)
    return SemanticMatcher.label_map(reranker, masks, {"masks": "hand-built"})


def test_keypoint_classes_read_the_mask_resized_by_nearest_neighbour():
    mask = np.array([[1, 2], [3, 4]], np.uint8)  # 2x2, read at 4x6
    points = np.array([[0.0, 0.0], [5.9, 0.5], [2.9, 1.99], [3.0, 2.0], [7.0, -3.0]], np.float32)
    assert keypoint_classes(points, mask, (4, 6)).tolist() == [1, 2, 1, 4, 2]  # clipped last


def test_transient_sky_and_disagreeing_matches_do_not_count(tmp_path):
    (qp, qd, qmask), (cp, cd, cmask) = hand_built_pair()
    matcher = semantic_matcher(tmp_path, [(cp, cd)], [cmask])
    classes = keypoint_classes(qp, qmask, SIZE)
    evidence = matcher.pair_evidence(LocalFeatures(qp, qd), classes, 0)
    assert evidence[0] == 40  # plain: every match lies on the one translation
    by_class = evidence[1:]
    expected = np.zeros(N_CLASSES, np.int64)
    expected[[BUILDING, TREE, POLE]] = [12, 8, 4]  # sky, car and building-on-road are out
    assert by_class.tolist() == expected.tolist()
    assert semantic_scores(by_class, mode_weights("filter")) == 24.0  # 12 + 8 + 4
    assert semantic_scores(by_class, mode_weights("static")) == 20.0  # pole is not static


def test_the_filter_acts_before_verification(tmp_path):
    """20 car matches agree on one translation, 10 building matches on another: MAGSAC on
    every match takes the car's model (plain: 20 inliers); semantic drops the cars first,
    so the building's 10 are the model, not its outliers."""
    rng = np.random.default_rng(1)
    cars = np.stack([rng.uniform(200, 250, 20), rng.uniform(20, 200, 20)], axis=1)
    building = np.stack([rng.uniform(10, 60, 10), rng.uniform(20, 200, 10)], axis=1)
    qp = np.concatenate([cars, building]).astype(np.float32)
    cp = np.concatenate([cars + [6, 4], building + [-30, 25]]).astype(np.float32)
    qd = rng.normal(size=(30, 128)).astype(np.float32)
    mask = np.full(SIZE, BUILDING, np.uint8)
    mask[:, 170:] = CAR  # the cars, in both images
    matcher = semantic_matcher(tmp_path, [(cp, qd)], [mask])
    evidence = matcher.pair_evidence(LocalFeatures(qp, qd), keypoint_classes(qp, mask, SIZE), 0)
    assert evidence[0] == 20 and evidence[1 + BUILDING] == 10 and evidence[1:].sum() == 10


def test_semantic_evidence_reranks_the_static_match_first(tmp_path):
    """Candidate 0 agrees with the query on the sky, the cars and the 5 points the
    candidate's mask calls road (16 matches on one translation), candidate 1 (the place)
    on the building's 12 only: plain counts put 0 first, semantic counts 1. The query's
    keypoints are the hand-built ones (an extractor returning them), so the counts are
    known."""
    (qp, qd, qmask), (cp, cd, cmask) = hand_built_pair()
    rng = np.random.default_rng(2)
    classes = keypoint_classes(qp, qmask, SIZE)
    road = np.zeros(len(qp), bool)
    road[-DISAGREE:] = True
    decoy, place = cp.copy(), cp.copy()
    lost = ~(np.isin(classes, (SKY, CAR)) | road)
    decoy[lost] = rng.uniform(0, 240, (int(lost.sum()), 2))
    lost = (classes != BUILDING) | road
    place[lost] = rng.uniform(0, 240, (int(lost.sum()), 2))
    matcher = semantic_matcher(tmp_path, [(decoy, cd), (place, cd)], [cmask, cmask])
    matcher.reranker.extractor = HandBuilt("sift", 512, SIZE, LocalFeatures(qp, qd))
    ranked = SearchResult(np.array([[0, 1]]), np.array([[0.1, 0.2]], np.float32))
    [(plain, by_class)] = matcher.evidence([ranked], [(np.zeros((*SIZE, 3), np.uint8), qmask)])
    assert plain.tolist() == [[16, 12]]
    assert semantic_scores(by_class, mode_weights("filter")).tolist() == [[0.0, 12.0]]
    assert matcher.reranker.times.pairs == 2


def test_classes_are_checked_against_their_store_and_source(tmp_path):
    (qp, qd, _), (cp, cd, cmask) = hand_built_pair()
    matcher = semantic_matcher(tmp_path, [(cp, cd)], [cmask])
    store = matcher.reranker.store
    assert read_keypoint_classes(store, {"masks": "hand-built"}).shape == (len(cp),)
    with pytest.raises(SemlocInputError, match="classes labelled by"):
        read_keypoint_classes(store, {"masks": "deeplab-camvid"})
    npy = store.path.with_name("map.classes.npy")
    npy.write_bytes(npy.read_bytes()[:-1] + b"\x07")
    with pytest.raises(SemlocInputError, match="sha256 differs"):
        read_keypoint_classes(store)
    plain = Reranker.load(RerankOptions(matcher="sift", k=1), tmp_path / "map", ["ref/0.png"])
    assert len(plain.verified_pairs(LocalFeatures(qp, qd), 0)[1]) == 40  # plain still works


def test_fitted_weights_follow_the_validation_rows_only():
    """On validation rows the true candidate (column 1) has more tree inliers, the wrong
    one (column 0) more road inliers: fitting weighs road down. Flipping every scored
    row's hits changes nothing."""
    m, k = 10, 2
    by_class = np.zeros((m, k, N_CLASSES), np.int64)
    by_class[:, 0, ROAD], by_class[:, 0, TREE] = 9, 1
    by_class[:, 1, ROAD], by_class[:, 1, TREE] = 2, 5
    hits = np.zeros((m, k), bool)
    validation = np.arange(m) < 6
    hits[:, 1] = True
    weights, recall = fit_class_weights(by_class, hits, validation)
    assert recall == 1.0 and weights[ROAD] == 0.0 and weights[TREE] == 1.0
    assert weights[SKY] == weights[CAR] == 0.0  # dropped classes never get a weight
    assert (semantic_scores(by_class, mode_weights("filter")).argmax(axis=1) == 0).all()
    flipped = hits.copy()
    flipped[~validation] = ~flipped[~validation]
    garbage = by_class.copy()
    garbage[~validation] = 1000
    again, same = fit_class_weights(garbage, flipped, validation)
    assert same == recall and again.tolist() == weights.tolist()
    with pytest.raises(SemlocInputError, match="validation mask"):
        fit_class_weights(by_class, hits, np.zeros(m, bool))


def test_fitted_falls_back_to_plain_where_semantics_do_not_help_on_validation():
    """Validation rows where plain inliers (column 1 wins) beat every class weighting
    (column 0 has more semantic inliers in every class): fitted is plain there; where
    a weighting wins it is chosen. Cross-fitting scores each half by the other's choice."""
    m, k = 8, 2
    plain = np.tile([[3, 9]], (m, 1))
    by_class = np.zeros((m, k, N_CLASSES), np.int64)
    by_class[:, 0, [BUILDING, TREE]] = 4
    by_class[:, 1, [BUILDING, TREE]] = 1
    hits = np.zeros((m, k), bool)
    hits[:, 1] = True
    every = np.ones(m, bool)
    assert fit_semantic(plain, by_class, hits, every) == (None, 1.0)
    assert chosen_scores(plain, by_class, None).tolist() == plain.tolist()
    scores, chosen = cross_fitted_scores(plain, by_class, hits)
    assert chosen == ["plain", "plain"] and (scores.argmax(axis=1) == 1).all()
    hits = ~hits  # now the semantic evidence is right
    weights, recall = fit_semantic(plain, by_class, hits, every)
    assert recall == 1.0 and weights is not None and weights[BUILDING] > 0


def test_the_semantic_option_is_checked_in_one_line():
    with pytest.raises(SemlocInputError, match=r"rerank\.semantic: expected one of"):
        RerankOptions(semantic="cars").check()
    assert make_matcher(RerankOptions(semantic="static").check()) is not None


@pytest.mark.slow
def test_evaluate_reports_plain_and_semantic_reranking_beside_the_global_list(
    synthtown_tiny, tmp_path
):
    """SynthTown ``tiny`` with its ground-truth masks: the three lists side by side, and
    each re-ranked one's points over its global list (and the semantic over the plain)
    with a paired bootstrap interval."""
    import json

    from semloc.cli import main

    out = tmp_path / "report"
    argv = ["evaluate", "--data", str(synthtown_tiny), "--methods", "thumbnail", "--split", "test"]
    assert (
        main(
            [
                *argv,
                "--rerank",
                "sift",
                "--rerank-k",
                "3",
                "--rerank-semantic",
                "static",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    report = json.loads((out / "report.json").read_text())
    plain, semantic = "thumbnail+rerank-sift", "thumbnail+rerank-sift+sem-static"
    assert set(report["methods"]) == {"thumbnail", plain, semantic}
    record = report["reranked"][semantic]
    assert record["reranks"] == "thumbnail" and record["plain"] == plain
    assert record["class_weights"]["Building"] == 1.0 and record["class_weights"]["Pole"] == 0.0
    gains = report["rerank_gains"][semantic]["all"]
    r1 = {m: report["methods"][m]["recall@n"]["1"] for m in report["methods"]}
    over_global = gains["Recall@1 over global"]
    assert over_global["over"] == "thumbnail"
    assert over_global["points"] == pytest.approx(100 * (r1[semantic] - r1["thumbnail"]), abs=0.01)
    low, high = over_global["ci95"]
    assert low <= over_global["points"] <= high
    assert gains["Recall@1 over plain"]["over"] == plain
    assert "Re-ranking gains" in (out / "report.md").read_text()


def test_semantic_reranking_without_masks_is_one_line(tmp_path, capsys):
    """A VPR-Bench folder has no label maps: without --segmenter, one line, exit 2."""
    from conftest import one_line_error
    from test_rerank import vpr_set

    out = tmp_path / "report"
    argv = ["evaluate", "--data", str(vpr_set(tmp_path)), "--methods", "thumbnail"]
    one_line_error(
        capsys,
        [*argv, "--rerank", "sift", "--rerank-semantic", "filter", "--out", str(out)],
        "--rerank-semantic needs masks",
    )
    one_line_error(capsys, [*argv, "--rerank-semantic", "filter", "--out", str(out)], "--rerank")
