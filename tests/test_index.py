"""faiss indexes over descriptor stores: exactness, ANN recall, save/load, refusals."""

from pathlib import Path

import numpy as np
import pytest

from semloc.descriptors.store import DescriptorStore, DescriptorStoreWriter
from semloc.errors import SemlocInputError
from semloc.retrieval.index import INDEX_FILE, DescriptorIndex, build_index, recall_vs_exact
from semloc.retrieval.search import SearchResult, exact_search


def _clustered(n: int, dim: int, seed: int = 0, clusters: int = 20) -> np.ndarray:
    """L2-normalised rows scattered around ``clusters`` random centres (so ANN is meaningful)."""
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((clusters, dim))
    x = centres[rng.integers(clusters, size=n)] + 0.3 * rng.standard_normal((n, dim))
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def _store(path: Path, rows: np.ndarray, model_hash: str = "h1") -> DescriptorStore:
    meta = {
        "model_id": "netvlad-test",
        "model_hash": model_hash,
        "modality": "rgb",
        "traversal": "day",
        "paths": [f"day/{i:06d}.png" for i in range(len(rows))],
        "normalisation": "l2",
    }
    with DescriptorStoreWriter(path, len(rows), rows.shape[1], meta) as writer:
        writer.write(rows)
    return DescriptorStore.open(path)


@pytest.mark.parametrize("batch_size", [None, 7])
def test_flat_equals_exact_search(batch_size):
    rng = np.random.default_rng(1)
    db, q = rng.standard_normal((300, 32)), rng.standard_normal((25, 32))
    res = build_index(db, kind="flat").search(q, k=10, batch_size=batch_size)
    ref = exact_search(q, db, k=10)
    np.testing.assert_array_equal(res.indices, ref.indices)
    np.testing.assert_allclose(res.distances, ref.distances, rtol=1e-4, atol=1e-5)
    assert res.indices.dtype == np.int64 and res.distances.dtype == np.float32


def test_hnsw_recall_at_10():
    db = _clustered(2000, 64)
    q = _clustered(200, 64, seed=1)
    res = build_index(db, kind="hnsw").search(q, k=10)
    assert recall_vs_exact(res, exact_search(q, db, k=10)) >= 0.95


def test_ivfpq_returns_k_results():
    db = _clustered(2000, 64)
    res = build_index(db, kind="ivfpq", nlist=16, m=8, nprobe=4).search(db[:30], k=10)
    assert res.indices.shape == (30, 10) and res.distances.shape == (30, 10)
    assert (res.indices >= 0).all() and (np.diff(res.distances, axis=1) >= 0).all()
    assert (res.indices[:, 0] == np.arange(30)).mean() > 0.8  # each row finds itself


def test_recall_vs_exact_counts_shared_neighbours():
    exact = SearchResult(np.array([[0, 1], [2, 3]]), np.zeros((2, 2), np.float32))
    approx = SearchResult(np.array([[1, 0], [2, -1]]), np.zeros((2, 2), np.float32))
    assert recall_vs_exact(approx, exact) == 0.75


def test_ivfpq_too_few_vectors_to_train():
    with pytest.raises(SemlocInputError, match="too few to train"):
        build_index(_clustered(100, 16), kind="ivfpq", nlist=4, m=4)


def test_ivfpq_m_must_divide_dim():
    with pytest.raises(SemlocInputError, match="must divide the dimension 16"):
        build_index(_clustered(300, 16), kind="ivfpq", nlist=4, m=5)


def test_unknown_parameter_refused():
    with pytest.raises(SemlocInputError, match="unknown parameter"):
        build_index(_clustered(50, 8), kind="hnsw", nprobe=3)


@pytest.mark.parametrize(("kind", "pca_dim"), [("flat", None), ("hnsw", None), ("flat", 16)])
def test_save_load_round_trip(tmp_path, kind, pca_dim):
    store = _store(tmp_path / "db", _clustered(400, 32))
    q = _clustered(20, 32, seed=3)
    index = build_index(store, kind=kind, pca_dim=pca_dim)
    before = index.search(q, k=5)
    index.save(tmp_path / "idx")
    index.save(tmp_path / "idx")  # overwriting an existing index folder
    loaded = DescriptorIndex.load(tmp_path / "idx")
    after = loaded.search(q, k=5)
    np.testing.assert_array_equal(after.indices, before.indices)
    np.testing.assert_array_equal(after.distances, before.distances)
    assert loaded.meta["model_hash"] == "h1" and loaded.meta["paths"] == store.paths
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db.json", "db.npy", "idx"]


def test_ivfpq_round_trip_keeps_nprobe(tmp_path):
    index = build_index(_clustered(1000, 32), kind="ivfpq", nlist=16, m=8, nprobe=2)
    index.set_search_params(nprobe=5)
    with pytest.raises(SemlocInputError, match="efSearch cannot be changed"):
        index.set_search_params(efSearch=5)
    index.save(tmp_path / "idx")
    loaded = DescriptorIndex.load(tmp_path / "idx")
    assert loaded.index.nprobe == 5
    q = _clustered(10, 32, seed=4)
    np.testing.assert_array_equal(loaded.search(q).indices, index.search(q).indices)


def test_search_store_refuses_other_model_and_dim(tmp_path):
    index = build_index(_store(tmp_path / "db", _clustered(50, 8)))
    same = _store(tmp_path / "q_ok", _clustered(5, 8, seed=1))
    assert index.search_store(same, k=3).indices.shape == (5, 3)
    with pytest.raises(SemlocInputError, match="model_hash"):
        index.search_store(_store(tmp_path / "q_hash", _clustered(5, 8), model_hash="h2"))
    with pytest.raises(SemlocInputError, match="dim"):
        index.search_store(_store(tmp_path / "q_dim", _clustered(5, 6)))


def test_query_dimension_and_k_refused():
    index = build_index(_clustered(50, 8))
    with pytest.raises(SemlocInputError, match=r"\(m, 8\)"):
        index.search(np.zeros((3, 7), np.float32))
    with pytest.raises(SemlocInputError, match="k=51"):
        index.search(np.zeros((3, 8), np.float32), k=51)


def test_corrupt_or_missing_index_file_named(tmp_path):
    build_index(_clustered(50, 8)).save(tmp_path / "idx")
    path = tmp_path / "idx" / INDEX_FILE
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(SemlocInputError, match=INDEX_FILE) as err:
        DescriptorIndex.load(tmp_path / "idx")
    assert "corrupt" in str(err.value)
    path.unlink()
    with pytest.raises(SemlocInputError, match=f"{INDEX_FILE}: faiss index file not found"):
        DescriptorIndex.load(tmp_path / "idx")
