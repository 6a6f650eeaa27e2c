"""Keypoint vote-counting LD-VL (thesis Section 3.3.1) with SIFT/ORB in place of SURF."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.keypoint_detection import extract_keypoints
from semloc.retrieval.keypoints import KeypointIndex, keypoint_search
from semloc.retrieval.metrics import evaluate, positives_from_table

SHAPE = (120, 160)


def _texture(seed: int) -> np.ndarray:
    """A random blocky RGB texture: plenty of corners and blobs for SIFT and ORB."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 256, size=(SHAPE[0] // 8, SHAPE[1] // 8, 3), dtype=np.uint8)
    return np.kron(blocks, np.ones((8, 8, 1), dtype=np.uint8))


def _shifted(img: np.ndarray, dy: int = 3, dx: int = 4) -> np.ndarray:
    """``img`` moved by (dy, dx) pixels, the uncovered border filled by edge replication."""
    padded = np.pad(img, ((dy, 0), (dx, 0), (0, 0)), mode="edge")
    return padded[: img.shape[0], : img.shape[1]]


@pytest.fixture(scope="module")
def tiny(synthtown_tiny):
    """SynthTown tiny: the reference database and the overcast / night query drives."""
    table = GeoImageTable.load(synthtown_tiny)
    return table.select(role="database"), table


@pytest.fixture(scope="module")
def distractors() -> list[np.ndarray]:
    return [_texture(seed) for seed in range(5)]


def test_extract_shapes_and_dtypes(distractors):
    sift = extract_keypoints(distractors[0], "sift", max_keypoints=100)
    orb = extract_keypoints(distractors[0], "orb", max_keypoints=100)
    assert sift.dtype == np.float32 and sift.shape[1] == 128 and 20 < len(sift) <= 100
    assert orb.dtype == np.uint8 and orb.shape[1] == 32 and 20 < len(orb) <= 100


def test_flat_image_has_no_keypoints():
    grey = np.full((*SHAPE, 3), 128, dtype=np.uint8)
    assert extract_keypoints(grey, "sift").shape == (0, 128)
    assert extract_keypoints(grey, "orb").shape == (0, 32)


@pytest.mark.parametrize("method", ["sift", "orb"])
def test_shifted_image_wins_the_vote(distractors, method):
    index = KeypointIndex.build(distractors, method)
    result = index.search([_shifted(distractors[3])], k=3)
    assert result.indices[0, 0] == 3
    assert result.distances[0, 0] < result.distances[0, 1] <= 1.0


def test_distances_are_one_over_one_plus_votes(distractors):
    index = KeypointIndex.build(distractors, "sift")
    query = [_shifted(distractors[1])]
    votes = index.votes(query)[0]
    result = index.search(query, k=5)
    np.testing.assert_array_equal(result.indices[0], np.argsort(-votes, kind="stable"))
    np.testing.assert_allclose(result.distances[0], 1.0 / (1.0 + votes[result.indices[0]]))


def test_ratio_test_reduces_matches(distractors):
    index = KeypointIndex.build(distractors, "sift")
    query = [_shifted(distractors[2])]
    n_query_keypoints = len(extract_keypoints(query[0], "sift"))
    strict, loose = index.votes(query, ratio=0.8).sum(), index.votes(query, ratio=1.0).sum()
    assert loose == n_query_keypoints  # without the test every query keypoint votes once
    assert 0 < strict < loose


def test_uint8_storage_is_lossless_for_sift(distractors):
    query = [_shifted(distractors[4])]
    flat = KeypointIndex.build(distractors, "sift").votes(query)
    compact = KeypointIndex.build(distractors, "sift", storage="uint8").votes(query)
    np.testing.assert_array_equal(flat, compact)


def test_flat_grey_query_and_database_image(distractors):
    grey = np.full((*SHAPE, 3), 128, dtype=np.uint8)
    index = KeypointIndex.build([grey, *distractors[:2]], "sift")
    assert index.n_images == 3 and not (index.owner == 0).any()
    result = index.search([grey], k=3)
    np.testing.assert_array_equal(result.indices, [[0, 1, 2]])  # zero votes: by index
    np.testing.assert_array_equal(result.distances, [[1.0, 1.0, 1.0]])


def test_bad_arguments(distractors):
    with pytest.raises(SemlocInputError, match="method"):
        extract_keypoints(distractors[0], "surf")
    index = KeypointIndex.build(distractors[:2], "orb")
    with pytest.raises(SemlocInputError, match="k=3"):
        index.search(distractors[:1], k=3)
    with pytest.raises(SemlocInputError, match="no images"):
        KeypointIndex.build([], "sift")


def test_synthtown_overcast_beats_chance_and_night_and_is_deterministic(tiny):
    database, table = tiny
    queries = table.subset(table.df["condition"].isin(["overcast", "night"]).to_numpy())
    queries = queries.select(role="query")
    first = keypoint_search(database, queries, k=5, method="sift", progress=False)
    again = keypoint_search(database, queries, k=5, method="sift", progress=False)
    np.testing.assert_array_equal(first.indices, again.indices)
    np.testing.assert_array_equal(first.distances, again.distances)
    per_condition = evaluate(first.indices, queries, database)["per_condition"]
    recall1 = {c: v["recall@N"][1] for c, v in per_condition.items()}
    # Tiny's map is short: 10-19 of its 50 images lie within 25 m of a query, so a random
    # ranking has Recall@1 ~ 0.31 (Recall@5 ~ 0.85: saturated, hence Recall@1 here).
    positives = positives_from_table(queries, database)
    chance1 = np.mean([len(p) / len(database) for p in positives])
    # measured: overcast 0.92, night 0.31 (13 queries each)
    assert recall1["overcast"] >= max(0.75, chance1 + 0.3)
    assert recall1["night"] <= recall1["overcast"] - 0.3
