"""Test-time input size of the zoo LD model on real photographs: recall and images/s.

``semloc evaluate --methods netvlad-ld-imagenet@HxW`` runs a card at another input size
than the one it was exported with (120x160 for ``netvlad-ld-imagenet``); this measures
what the size costs and gives on SPED (100x74 webcam thumbnails across seasons and day /
night) and Corridor (160x120 indoor frames), every query: Recall@1/5/10 of the global
list, and images/s of describing the map and the queries (all images of the set, one
timed pass after the model is loaded).

Writes benchmarks/results/image_size.json. Run it alone:
    flock /tmp/semloc.lock python scripts/bench_image_size.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench_rerank import recall

from semloc.data.readers import read_dataset
from semloc.evaluation.describers import zoo_describers
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.index import build_index

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "image_size.json"
COMMAND = "flock /tmp/semloc.lock python scripts/bench_image_size.py"
SIZES = ("120x160", "240x320", "480x640")


def measure(model: str, data: Path) -> dict:
    """Recall and describing speed of ``model`` (a ``NAME@HxW``) on the set at ``data``."""
    database, queries = read_dataset(data).database_and_queries(None)
    describe = zoo_describers([model])[model]
    start = time.perf_counter()
    map_vectors = describe(database)
    query_vectors = describe(queries)
    seconds = time.perf_counter() - start
    found = build_index(map_vectors).search(query_vectors, k=10)
    images = len(database) + len(queries)
    return {**recall(found.indices, queries, database), "images_per_s": round(images / seconds, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="netvlad-ld-imagenet")
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "vpr")
    parser.add_argument("--datasets", nargs="+", default=["sped", "corridor"])
    args = parser.parse_args()
    results = {"command": COMMAND, "cpu": cpu_record(), "model": args.model, "sets": {}}
    for name in args.datasets:
        results["sets"][name] = {}
        for size in SIZES:
            found = measure(f"{args.model}@{size}", args.data / name)
            results["sets"][name][size] = found
            print(name, size, found, flush=True)
            write_json_atomic(RESULTS, results)


if __name__ == "__main__":
    main()
