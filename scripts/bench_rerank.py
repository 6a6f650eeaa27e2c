"""Re-ranking LD-VL's top-k by local matches on real imagery: accuracy and latency.

Accuracy: SPED and Corridor (VPR-Bench layout), every query. The zoo LD model
``netvlad-ld-imagenet`` ranks the map (its global list), then its top ``k`` are
re-ranked by SIFT or by ALIKED + LightGlue with MAGSAC inliers, matching every image at
``--size`` (SPED's ~100x68 thumbnails are enlarged). Two rules: the inlier count (no
parameter), and the mixed rule whose ``w`` is cross-fitted: fitted on one seeded half of
the queries and applied to the other, then the other way round, so every query is scored
by a ``w`` fitted without it.

Semantic (``--semantic``): the same pairs re-ranked semantically
(semloc.retrieval.rerank.semantic), masks by the zoo segmenter ``deeplab-camvid`` on
every photograph: matches on sky and transient classes dropped and disagreeing classes
rejected before MAGSAC, then the ``filter``, ``static`` and (cross-fitted, as the mixed
rule's w) ``fitted`` class weights, beside plain re-ranking from the same matches. The
queries are matched in chunks cached under runs/bench-rerank/, so a run stopped at its
time limit continues where it stopped.

Latency: a fresh process per (matcher, k) re-ranks the first ``--latency-queries`` SPED
queries at k = 10, 25, 50, with the query extraction, matching per pair and
verification per pair timed apart; its peak RSS is recorded.

Writes benchmarks/results/rerank.json (and caches the global lists and the map feature
stores under runs/bench-rerank/). Run it as
    OMP_NUM_THREADS=1 flock /tmp/semloc.lock python scripts/bench_rerank.py
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from semloc.data.images import load_rgb
from semloc.data.palette import CAMVID_CLASSES
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.evaluation.describers import zoo_describers
from semloc.evaluation.reranking import mask_source, match_lists
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic, write_with_atomic
from semloc.retrieval.index import build_index
from semloc.retrieval.metrics import evaluate, is_positive_matrix, positives_from_table
from semloc.retrieval.rerank.map_features import build_map_features, store_name
from semloc.retrieval.rerank.options import RerankOptions
from semloc.retrieval.rerank.reranker import Reranker, StageTimes, make_extractor
from semloc.retrieval.rerank.rules import apply_rule, fit_w
from semloc.retrieval.rerank.semantic import (
    cross_fitted_scores,
    mode_weights,
    semantic_scores,
)
from semloc.retrieval.search import SearchResult

REPO = Path(__file__).resolve().parents[1]
LD = "netvlad-ld-imagenet"
LIST_K = 50  # width of the global lists (the largest latency k)
NS = (1, 5, 10)
COMMAND = "OMP_NUM_THREADS=1 flock /tmp/semloc.lock python scripts/bench_rerank.py"
SEMANTIC_COMMAND = (
    "flock /tmp/semloc.lock python scripts/bench_rerank.py --semantic --skip-accuracy "
    "--skip-latency (2 torch threads; resumable pieces under timeout)"
)
SEGMENTER = "deeplab-camvid"
CHUNK = 50  # queries matched per cached piece


def cpu() -> dict:
    """The machine the numbers come from."""
    return {**cpu_record(), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}


def images(table: GeoImageTable):
    """The table's RGB images, in row order, one at a time."""
    return (load_rgb(table.resolve(p)) for p in table.paths())


def recall(indices: np.ndarray, queries: GeoImageTable, database: GeoImageTable) -> dict:
    found = evaluate(indices, queries, database, ns=NS)["recall@N"]
    return {f"recall@{n}": round(float(found[n]), 4) for n in NS}


def global_lists(data: Path, work: Path) -> tuple[GeoImageTable, GeoImageTable, SearchResult]:
    """The LD model's top-``LIST_K`` lists of every query (cached in ``work``)."""
    table = read_dataset(data)
    database, queries = table.database_and_queries(None)
    cache = work / "global.npz"
    if not cache.is_file():
        describe = zoo_describers([LD])[LD]
        found = build_index(describe(database)).search(
            describe(queries), k=min(LIST_K, len(database))
        )
        work.mkdir(parents=True, exist_ok=True)
        np.savez(cache, indices=found.indices, distances=found.distances)
    with np.load(cache) as z:
        return database, queries, SearchResult(z["indices"], z["distances"])


def map_store(options: RerankOptions, database: GeoImageTable, work: Path) -> tuple[Path, float]:
    """The map's local-feature store for ``options`` (built once) and its build seconds."""
    path = work / store_name("ref", make_extractor(options))
    if path.with_name(path.name + ".json").is_file():
        return path, float("nan")
    start = time.perf_counter()
    build_map_features(database.paths(), images(database), make_extractor(options), path)
    return path, time.perf_counter() - start


def cross_fitted(result: SearchResult, inliers: np.ndarray, hits: np.ndarray) -> tuple:
    """The mixed rule with ``w`` fitted on one seeded half and applied to the other."""
    half = np.zeros(len(inliers), dtype=bool)
    half[np.random.default_rng(0).permutation(len(inliers))[: len(inliers) // 2]] = True
    indices = result.indices.copy()
    ws = []
    for fit_rows in (half, ~half):
        w, _ = fit_w(result, inliers, hits, fit_rows)
        applied = apply_rule(result, inliers, "mixed", w)
        indices[~fit_rows] = applied.indices[~fit_rows]
        ws.append(w)
    return indices, ws


def accuracy(name: str, data: Path, work: Path, matchers: list[str], k: int, size) -> dict:
    database, queries, found = global_lists(data, work)
    hits = is_positive_matrix(found.indices, positives_from_table(queries, database))
    out: dict = {
        "queries": len(queries),
        "map_images": len(database),
        "global": {LD: recall(found.indices, queries, database)},
        "reranked": {},
    }
    for matcher in matchers:
        options = RerankOptions(matcher=matcher, k=k, size=size).check()
        store, build_s = map_store(options, database, work)
        reranker = Reranker.load(options, store, database.paths())
        cache = work / f"inliers-{store.name}-k{k}.npy"
        if cache.is_file():
            inliers = np.load(cache)
        else:
            inliers = reranker.inliers(found, images(queries))
            np.save(cache, inliers)
        by_inliers = apply_rule(found, inliers, "inliers").indices
        mixed, ws = cross_fitted(found, inliers, hits)
        out["reranked"][matcher] = {
            "options": {**asdict(options), "size": list(options.size)},
            "map_features_build_s": round(build_s, 1),
            "inliers_rule": recall(by_inliers, queries, database),
            "mixed_rule_cross_fitted": {**recall(mixed, queries, database), "w_per_half": ws},
            "median_inliers_top1_global": float(np.median(inliers[:, 0])),
            "stage_ms": {key: round(v, 2) for key, v in reranker.times.summary().items()},
        }
        print(name, matcher, json.dumps(out["reranked"][matcher]), flush=True)
    return out


def semantic_evidence(
    options: RerankOptions, found: SearchResult, database, queries, work: Path
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Plain ``(m, k)`` and per-class ``(m, k, classes)`` inliers of every query, matched
    :data:`CHUNK` queries at a time, each chunk cached (resumable); and the stage times."""
    store, _ = map_store(replace(options, semantic="none"), database, work)
    masks = mask_source(SEGMENTER)
    plain, by_class, times = [], [], {}
    for start in range(0, len(queries), CHUNK):
        rows = np.arange(len(queries))
        rows = (rows >= start) & (rows < start + CHUNK)
        cache = work / f"semantic-{store.name}-k{options.k}-{start:05d}.npz"
        if not cache.is_file():
            part = SearchResult(found.indices[rows], found.distances[rows])
            [(p, b)], times = match_lists(
                [part], database, queries.subset(rows), options, store, masks
            )
            arrays = {"plain": p, "by_class": b, "ms": json.dumps(times)}
            write_with_atomic(cache, lambda tmp, arrays=arrays: np.savez(tmp, **arrays))
            print("semantic", store.name, start, times, flush=True)
        with np.load(cache) as z:
            plain.append(z["plain"])
            by_class.append(z["by_class"])
            times = json.loads(str(z["ms"]))
    return np.concatenate(plain), np.concatenate(by_class), times


def semantic_accuracy(name: str, data: Path, work: Path, matchers: list[str], k: int, size):
    """Plain and semantic re-ranking of the LD model's top ``k`` from the same matches."""
    database, queries, found = global_lists(data, work)
    hits = is_positive_matrix(found.indices[:, :k], positives_from_table(queries, database))
    out: dict = {
        "masks": SEGMENTER,
        "command": SEMANTIC_COMMAND,
        "cpu": cpu(),
        "k": k,
        "size": list(size),
    }
    for matcher in matchers:
        options = RerankOptions(matcher=matcher, k=k, size=size, semantic="filter").check()
        plain, by_class, times = semantic_evidence(options, found, database, queries, work)

        def reranked(scores: np.ndarray) -> dict:
            return recall(apply_rule(found, scores, "inliers").indices, queries, database)

        entry: dict = {"plain_inliers_rule": reranked(plain)}
        for mode in ("filter", "static"):
            entry[mode] = reranked(semantic_scores(by_class, mode_weights(mode)))
        scores, weights = cross_fitted_scores(plain, by_class, hits)
        entry["fitted_cross_fitted"] = {**reranked(scores), "choice_per_half": weights}
        entry["kept_inliers_by_class"] = {  # of all k candidates, summed over the queries
            name: int(n) for name, n in zip(CAMVID_CLASSES, by_class.sum(axis=(0, 1)), strict=True)
        }
        entry["inliers_total"] = {"plain": int(plain.sum()), "semantic": int(by_class.sum())}
        kept = by_class.sum(axis=2)
        entry["median_inliers_top1_global"] = {
            "plain": float(np.median(plain[:, 0])),
            "semantic_filter": float(np.median(kept[:, 0])),
        }
        entry["stage_ms_last_chunk"] = times
        out[matcher] = entry
        print(name, matcher, json.dumps(entry), flush=True)
    return out


def latency_worker(spec: dict) -> dict:
    """One (matcher, keypoints, threads, k) latency run in this process: stage times and
    peak RSS."""
    torch.set_num_threads(spec["threads"])
    options = RerankOptions(
        matcher=spec["matcher"],
        k=spec["k"],
        size=tuple(spec["size"]),
        max_keypoints=spec["max_keypoints"],
    )
    reranker = Reranker.load(options.check(), spec["store"], spec["map_paths"])
    found = SearchResult(np.asarray(spec["indices"]), np.asarray(spec["distances"], np.float32))
    queries = (load_rgb(p) for p in spec["query_paths"])
    reranker.query_inliers(load_rgb(spec["query_paths"][0]), found.indices[0, :1])  # warm-up
    reranker.times = StageTimes()
    start = time.perf_counter()
    reranker.rerank(found, queries)
    wall = time.perf_counter() - start
    summary = {key: round(v, 2) for key, v in reranker.times.summary().items()}
    return {
        **summary,
        "wall_ms_per_query": round(1e3 * wall / len(spec["query_paths"]), 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "load_average_1min_after": round(os.getloadavg()[0], 2),  # > 1: the cores were shared
    }


def latency(data: Path, work: Path, configs: list[str], n: int, size, save) -> None:
    """Latency of each ``MATCHER:KEYPOINTS:THREADS`` configuration at k = 10, 25, 50;
    ``save(config, results)`` after each configuration."""
    database, queries, found = global_lists(data, work)
    for config in configs:
        matcher, keypoints, threads = config.split(":")
        options = RerankOptions(matcher=matcher, size=size, max_keypoints=int(keypoints))
        store, _ = map_store(options.check(), database, work)
        results = {}
        for k in (10, 25, 50):
            spec = {
                "matcher": matcher,
                "max_keypoints": int(keypoints),
                "threads": int(threads),
                "k": k,
                "size": list(size),
                "store": str(store),
                "map_paths": database.paths(),
                "query_paths": [str(queries.resolve(p)) for p in queries.paths()[:n]],
                "indices": found.indices[:n].tolist(),
                "distances": found.distances[:n].tolist(),
            }
            spec_file = work / f"latency-{config.replace(':', '-')}-{k}.json"
            spec_file.write_text(json.dumps(spec))
            run = subprocess.run(
                [sys.executable, __file__, "--latency-worker", str(spec_file)],
                capture_output=True,
                text=True,
                check=True,
            )
            result = json.loads(run.stdout.strip().splitlines()[-1])
            results[f"k={k}"] = result
            print("latency", config, k, result, flush=True)
        save(config, results)


def main() -> int:
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(shared / "vpr"), help="folder of sped/, corridor/")
    parser.add_argument("--datasets", nargs="+", default=["sped", "corridor"])
    parser.add_argument("--matchers", nargs="+", default=["sift", "lightglue"])
    parser.add_argument("--k", type=int, default=10, help="candidates re-ranked for accuracy")
    parser.add_argument("--size", type=int, nargs=2, default=[240, 320], metavar=("H", "W"))
    parser.add_argument("--latency-queries", type=int, default=30)
    parser.add_argument(
        "--latency-configs",
        nargs="+",
        default=["sift:512:1", "lightglue:512:1", "lightglue:256:1"],
        metavar="MATCHER:KEYPOINTS:THREADS",
    )
    parser.add_argument("--skip-accuracy", action="store_true")
    parser.add_argument("--semantic", action="store_true", help="plain vs semantic re-ranking")
    parser.add_argument("--skip-latency", action="store_true")
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-rerank"))
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "rerank.json"))
    parser.add_argument("--latency-worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.latency_worker:
        print(json.dumps(latency_worker(json.loads(Path(args.latency_worker).read_text()))))
        return 0
    out_path = Path(args.out)
    report = json.loads(out_path.read_text()) if out_path.is_file() else {}
    size = tuple(args.size)
    if not (args.skip_accuracy and args.skip_latency):  # the figures these keys describe
        report |= {"benchmark": "rerank", "command": COMMAND, "cpu": cpu(), "ld_model": LD}
        report["matching_size"] = list(size)
    if not args.skip_accuracy:
        for name in args.datasets:
            data, work = Path(args.data) / name, Path(args.work) / name
            result = accuracy(name, data, work, args.matchers, args.k, size)
            earlier = report.get(name, {}).get("reranked", {})
            report[name] = {**report.get(name, {}), **result}
            report[name]["reranked"] = {**earlier, **result["reranked"]}
            write_json_atomic(out_path, report)
    if args.semantic:
        for name in args.datasets:
            data, work = Path(args.data) / name, Path(args.work) / name
            result = semantic_accuracy(name, data, work, args.matchers, args.k, size)
            entry = report.setdefault(name, {})
            entry["semantic"] = {**entry.get("semantic", {}), **result}
            write_json_atomic(out_path, report)
    if args.skip_latency:
        return 0
    sped = Path(args.data) / "sped"
    timed = report.setdefault("latency", {"dataset": "sped"})
    timed["queries"] = args.latency_queries
    timed["note"] = (
        "a fresh process per configuration (matcher:keypoints:torch threads) and k; "
        "stage times summed over the queries, after one warm-up pair"
    )

    def save(config: str, results: dict) -> None:
        timed[config] = results
        write_json_atomic(out_path, report)

    work = Path(args.work) / "sped"
    latency(sped, work, args.latency_configs, args.latency_queries, size, save)
    return 0


if __name__ == "__main__":
    sys.exit(main())
