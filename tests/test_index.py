"""faiss indexes over descriptor stores: exactness, ANN recall, save/load, refusals."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from semloc.cli import INDEX_KINDS, main
from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter
from semloc.errors import SemlocInputError
from semloc.retrieval import index as index_module
from semloc.retrieval.index import (
    INDEX_FILE,
    KINDS,
    DescriptorIndex,
    build_index,
    recall_vs_exact,
)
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


# ------------------------------------------------ IVF kinds, refine, mmap (issue 12 §5)
# 5,000 x 64 rows around 20 centres, queries perturbed rows (as the benchmarks do); nlist
# defaults to sqrt(n) = 70, nprobe 16: every query's cluster is covered, so what is left is
# each kind's coding error. Measured on this data: ivfflat 1.0, ivfsq8 0.995, ivfpq m=8
# with refine=8 0.993 (without re-ranking, i.e. refine=1, 0.57); 0.95 leaves room for
# faiss version drift while still failing a kind that searches the wrong lists or
# re-ranks nothing.
IVF_CASES = [("ivfflat", {}), ("ivfsq8", {}), ("ivfpq", {"m": 8, "refine": 8})]


@pytest.fixture(scope="module")
def ivf_data() -> tuple[np.ndarray, np.ndarray, SearchResult]:
    db = _clustered(5000, 64)
    rng = np.random.default_rng(1)
    q = db[rng.choice(len(db), 200, replace=False)] + 0.05 * rng.standard_normal((200, 64))
    return db, q, exact_search(q, db, k=10)


@pytest.mark.parametrize(("kind", "params"), IVF_CASES)
def test_ivf_kinds_recall_at_10(ivf_data, kind, params):
    db, q, exact = ivf_data
    index = build_index(db, kind=kind, **params)
    assert recall_vs_exact(index.search(q, k=10), exact) >= 0.95


def test_refine_reranks_the_ivfpq_candidates(ivf_data):
    db, q, exact = ivf_data
    index = build_index(db, kind="ivfpq", m=8, refine=8)
    refined = recall_vs_exact(index.search(q, k=10), exact)
    index.set_search_params(refine=1)  # exact order of the top 10 only: IVF-PQ's recall
    assert refined - recall_vs_exact(index.search(q, k=10), exact) > 0.2


@pytest.mark.parametrize(
    ("kind", "params"), [("flat", {}), ("hnsw", {}), ("ivfpq", {"m": 8}), *IVF_CASES]
)
def test_mmap_load_searches_like_ram_load(tmp_path, kind, params):
    db, q = _clustered(3000, 32), _clustered(50, 32, seed=2)
    build_index(db, kind=kind, **params).save(tmp_path / "idx")
    in_ram = DescriptorIndex.load(tmp_path / "idx").search(q, k=10)
    mapped = DescriptorIndex.load(tmp_path / "idx", mmap=True)
    found = mapped.search(q, k=10)
    np.testing.assert_array_equal(found.indices, in_ram.indices)
    np.testing.assert_array_equal(found.distances, in_ram.distances)
    maps = Path("/proc/self/maps").read_text()
    assert str((tmp_path / "idx" / INDEX_FILE).resolve()) in maps  # mapped, not read


@pytest.mark.parametrize(
    ("kind", "params", "message"),
    [
        ("ivfflat", {"nprobe": 0}, "nprobe=0 must be >= 1"),
        ("ivfsq8", {"nlist": 0}, "nlist=0 must be >= 1"),
        ("ivfpq", {"m": 8, "refine": -1}, "refine=-1 must be >= 0"),
        ("ivfpq", {"m": 8, "nbits": 17}, "nbits=17 must be between 1 and 16"),
        ("hnsw", {"M": 0}, "M=0 must be between 2 and 256"),
        ("hnsw", {"M": 1}, "M=1 must be between 2 and 256"),  # faiss would segfault
        ("hnsw", {"M": 2**40}, "M=1099511627776 must be between 2 and 256"),
        ("hnsw", {"M": 100_000}, "M=100000 must be between 2 and 256"),  # 800 kB per vector
        ("hnsw", {"efConstruction": 2**31}, "efConstruction=2147483648 must be between 1 and"),
        ("hnsw", {"efSearch": 2**31}, "efSearch=2147483648 must be between 1 and 65536"),
        ("ivfsq8", {"m": 8}, "unknown parameter(s) m"),
        ("ivfflat", {"nlist": 200}, "too few to train nlist=200"),
    ],
)
def test_bad_index_parameters_refused(kind, params, message):
    with pytest.raises(SemlocInputError, match=re.escape(message)) as err:
        build_index(_clustered(150, 16), kind=kind, **params)
    assert len(str(err.value).splitlines()) == 1


def test_refine_at_search_time_needs_a_refine_index():
    plain = build_index(_clustered(600, 16), kind="ivfpq", m=4, nbits=4, nlist=8)
    with pytest.raises(SemlocInputError, match="built with refine=0"):
        plain.set_search_params(refine=4)
    refined = build_index(_clustered(600, 16), kind="ivfpq", m=4, nbits=4, nlist=8, refine=4)
    with pytest.raises(SemlocInputError, match="built with refine=4"):
        refined.set_search_params(refine=0)
    with pytest.raises(SemlocInputError, match="nprobe=0 must be >= 1"):
        refined.set_search_params(nprobe=0)


def test_cli_builds_and_searches_mmap_with_params(tmp_path, capsys):
    store = _store(tmp_path / "db", _clustered(2000, 32))
    out, found = tmp_path / "idx", tmp_path / "found.json"
    build = ["index", "build", "--store", str(store.path), "--out", str(out)]
    assert main([*build, "--kind", "ivfpq", "--params", "m=8,refine=4,nlist=20"]) == 0
    assert DescriptorIndex.load(out).meta["params"]["refine"] == 4
    search = ["index", "search", "--index", str(out), "--queries", str(store.path)]
    assert main([*search, "--mmap", "--params", "nprobe=20,refine=8", "--out", str(found)]) == 0
    hits = json.loads(found.read_text())["indices_k_by_m"]
    assert np.mean(np.array(hits[0]) == np.arange(2000)) > 0.99  # each row finds itself
    for bad, needle in (("m=x", "name=integer"), ("nprobe=0", "nprobe=0 must be >= 1")):
        capsys.readouterr()
        assert main([*build, "--kind", "ivfflat", "--params", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err


def test_cli_refuses_hnsw_parameters_faiss_cannot_take_in_one_line(tmp_path, capsys):
    store = _store(tmp_path / "db", _clustered(50, 8))
    build = ["index", "build", "--store", str(store.path), "--out", str(tmp_path / "idx")]
    for params in ("M=99999999999", "M=1", "efSearch=4294967296"):
        assert main([*build, "--kind", "hnsw", "--params", params]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"hnsw index: {params} must be between" in err, err
    assert not (tmp_path / "idx").exists()


def test_index_search_results_are_json_without_infinities(tmp_path):
    store = _store(tmp_path / "db", _clustered(200, 16))
    out, found = tmp_path / "idx", tmp_path / "found.json"
    build = ["index", "build", "--store", str(store.path), "--out", str(out), "--kind", "ivfflat"]
    assert main([*build, "--params", "nlist=4,nprobe=1"]) == 0
    search = ["index", "search", "--index", str(out), "--queries", str(store.path), "--k", "200"]
    assert main([*search, "--out", str(found)]) == 0

    def not_json(token: str) -> None:
        raise AssertionError(f"{token} is not JSON")

    hits = json.loads(found.read_text(), parse_constant=not_json)
    indices, distances = np.array(hits["indices_k_by_m"]), hits["distances_k_by_m"]
    missing = indices == -1  # one probed list of four: most of the 200 are not found
    assert missing.any() and (~missing).any()
    assert [[d is None for d in row] for row in distances] == missing.tolist()


def test_cli_index_kinds_match_the_library():
    assert INDEX_KINDS == KINDS


def test_training_sample_of_a_memmapped_store_is_gathered_chunk_by_chunk(tmp_path, monkeypatch):
    store = _store(tmp_path / "db", _clustered(1000, 16))
    monkeypatch.setattr(index_module, "_CHUNK_BYTES", 64 * 100)  # 100 rows per chunk
    rows = np.sort(np.random.default_rng(0).choice(1000, size=300, replace=False))
    sample = index_module._sample_rows(store.vectors, 300)
    np.testing.assert_array_equal(sample, np.asarray(store.vectors)[rows])
