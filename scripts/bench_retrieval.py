"""Retrieval speed and accuracy: exact search paths vs faiss HNSW and IVF-PQ on a synthetic map.

The map is shaped like the descriptors of a 10k-image traversal: ``--n`` x ``--dim``
float32 rows, L2-normalised, drawn around ``--places`` random centres (several images
per place, so that nearest neighbours are meaningful and ANN is not searching noise);
the ``--queries`` queries are perturbed database rows (another traversal of the same
places). Compared, side by side in one process and on the same queries:

- ``exact_search``: :func:`semloc.retrieval.search.exact_search` (numpy, float64, full sort);
- ``torch_exact``: a float32 torch matmul + top-k, the reference the faiss issue was
  measured against (faiss's bundled OpenBLAS can misdetect the CPU unless
  OPENBLAS_CORETYPE is set before import; this script never sets it and records it);
- ``faiss_flat``, ``hnsw``, ``ivfpq``: :func:`semloc.retrieval.index.build_index` kinds, default
  parameters, plus HNSW and IVF-PQ at a second query-time setting (``efSearch``,
  ``nprobe``) to show the speed / recall trade-off.

For each: build seconds, search ms/query (after a short warm-up), recall@10 against
``exact_search`` and the ms/query ratio to the fastest exact path.
Writes benchmarks/results/retrieval.json.
Usage: python scripts/bench_retrieval.py [--n 10000] [--dim 4096] [--queries 500]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import faiss
import numpy as np
import torch

from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.index import DescriptorIndex, build_index, recall_vs_exact
from semloc.retrieval.search import SearchResult, exact_search

REPO = Path(__file__).resolve().parents[1]
K = 10
WARMUP_QUERIES = 16
EXACT_PATHS = ("exact_search", "torch_exact", "faiss_flat")
Searcher = Callable[[np.ndarray], SearchResult]
Method = tuple[float, Searcher, dict]  # build seconds, search function, index parameters
SECOND_SETTING = {"hnsw": {"efSearch": 32}, "ivfpq": {"nprobe": 64}}


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def synthetic_map(n: int, dim: int, places: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(database (n, dim), queries (m, dim))``: clustered, L2-normalised float32 rows."""
    rng = np.random.default_rng(0)
    centres = rng.standard_normal((places, dim), dtype=np.float32)
    db = centres[rng.integers(places, size=n)]
    db += 0.5 * rng.standard_normal((n, dim), dtype=np.float32)
    db = _unit(db)
    queries = db[rng.choice(n, size=m, replace=False)]
    queries = _unit(queries + 0.02 * rng.standard_normal((m, dim), dtype=np.float32))
    return db, queries


def torch_exact(db: np.ndarray) -> Searcher:
    """Float32 ``||q||^2 + ||d||^2 - 2 q.d`` + ``torch.topk``, the issue's comparison point."""
    tdb = torch.from_numpy(db)
    db_sq = (tdb * tdb).sum(1)

    def search(queries: np.ndarray) -> SearchResult:
        tq = torch.from_numpy(queries)
        sq = (tq * tq).sum(1)[:, None] + db_sq[None, :] - 2.0 * (tq @ tdb.T)
        values, indices = torch.topk(sq, K, dim=1, largest=False)
        return SearchResult(indices.numpy(), values.clamp_min(0).sqrt().numpy())

    return search


def methods_for(db: np.ndarray) -> dict[str, Method]:
    """Every compared method, ``exact_search`` (the recall reference) first."""
    out: dict[str, Method] = {
        "exact_search": (0.0, lambda q: exact_search(q, db, k=K), {}),
        "torch_exact": (0.0, torch_exact(db), {}),
    }
    for name, kind in (("faiss_flat", "flat"), ("hnsw", "hnsw"), ("ivfpq", "ivfpq")):
        start = time.perf_counter()
        index = build_index(db, kind=kind)
        build_s = time.perf_counter() - start
        print(f"built {name} in {build_s:.1f} s", file=sys.stderr)
        params = dict(index.meta["params"])
        out[name] = (build_s, _searcher(index, params), params)
        if kind in SECOND_SETTING:
            tuned = {**params, **SECOND_SETTING[kind]}
            setting = "_".join(f"{k}{v}" for k, v in SECOND_SETTING[kind].items())
            out[f"{name}_{setting}"] = (build_s, _searcher(index, tuned), tuned)
    return out


def _searcher(index: DescriptorIndex, params: dict[str, int]) -> Searcher:
    """Search ``index`` at the query-time ``params`` (one index serves several settings)."""
    query_time = {k: v for k, v in params.items() if k in ("efSearch", "nprobe")}

    def search(queries: np.ndarray) -> SearchResult:
        index.set_search_params(**query_time)
        return index.search(queries, k=K)

    return search


def merge_json(path: Path, entries: dict) -> None:
    """Write ``entries`` into the JSON object at ``path``, keeping its other keys: the 10k
    comparison of this script and the 1M entry of ``bench_index_1m.py`` share one file."""
    old = json.loads(path.read_text()) if path.is_file() else {}
    write_json_atomic(path, {**old, **entries})


def timed(search: Searcher, queries: np.ndarray) -> tuple[float, SearchResult]:
    """``(ms per query, result)`` of one batched search, after a warm-up search."""
    search(queries[:WARMUP_QUERIES])
    start = time.perf_counter()
    result = search(queries)
    return 1e3 * (time.perf_counter() - start) / len(queries), result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000, help="database images")
    parser.add_argument("--dim", type=int, default=4096, help="descriptor dimension")
    parser.add_argument("--places", type=int, default=1000, help="clusters in the map")
    parser.add_argument("--queries", type=int, default=500)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/retrieval.json")
    args = parser.parse_args()

    db, queries = synthetic_map(args.n, args.dim, args.places, args.queries)
    methods = {}
    reference = None
    for name, (build_s, search, params) in methods_for(db).items():
        ms, result = timed(search, queries)
        if reference is None:
            reference = result
        methods[name] = {
            "params": params,
            "build_s": round(build_s, 3),
            "ms_per_query": round(ms, 4),
            "recall@10_vs_exact": recall_vs_exact(result, reference),
        }
        print(f"{name:>12}: {ms:8.3f} ms/query  {methods[name]}", file=sys.stderr)
    fastest = min(EXACT_PATHS, key=lambda name: methods[name]["ms_per_query"])
    for entry in methods.values():
        entry["ratio_to_fastest_exact"] = round(
            entry["ms_per_query"] / methods[fastest]["ms_per_query"], 3
        )
    merge_json(
        args.out,
        {
            "cpu": cpu_record(),
            "benchmark": "retrieval",
            "command": "python scripts/bench_retrieval.py " + " ".join(sys.argv[1:]),
            "database": {"n": args.n, "dim": args.dim, "places": args.places},
            "queries": args.queries,
            "k": K,
            "fastest_exact": fastest,
            "methods": methods,
            "environment": {
                "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
                "faiss": faiss.__version__,
                "torch": torch.__version__,
                "faiss_omp_threads": faiss.omp_get_max_threads(),
                "torch_threads": torch.get_num_threads(),
                "cpu_count": os.cpu_count(),
            },
        },
    )
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
