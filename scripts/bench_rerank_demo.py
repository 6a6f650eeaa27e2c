"""Re-ranking inside the demo's localizer: accuracy on its test queries, and latency.

The demo localizer ``localizer-synthtown-small`` (SynthTown ``small``, seed 0, the
overcast-reference traversal as the map) is exported again from its own three models with
``rerank=`` SIFT, k = 10, matching at ``--size`` (the renders are 120x160, enlarged);
its mixed rule's ``w`` is fitted on the validation queries. The test queries are then
localized through ``Localizer.localize_many``, the online path: by the demo bundle
(global), and by the new one with its mixed rule and with the inlier rule. Recorded for
each: R@1, R@5 and Top-1 recall@5 m / 25 m, overall and per condition; the latency per
query (median of ``--latency-queries`` one-at-a-time calls, after a warm-up); and the
JSON of the demo's night sample (``zoo/samples``).

Writes the key ``demo_localizer`` of benchmarks/results/rerank.json (other keys are kept).
Run it alone:
    flock /tmp/semloc.lock python scripts/bench_rerank_demo.py
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from semloc.data.datamodule import GeoDataModule
from semloc.data.synthtown import generate
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.rerank.options import RerankOptions
from semloc.zoo.bundle import read_yaml
from semloc.zoo.cards import find_card
from semloc.zoo.localizer import Localizer
from semloc.zoo.localizer_export import export_localizer

REPO = Path(__file__).resolve().parents[1]
DEMO = "localizer-synthtown-small"
DATA = REPO / "runs" / "data" / "synthtown-small-seed0"
WORK = REPO / "runs" / "bench-rerank-demo"
RESULTS = REPO / "benchmarks" / "results" / "rerank.json"
COMMAND = "flock /tmp/semloc.lock python scripts/bench_rerank_demo.py"
NIGHT_SAMPLE = REPO / "zoo" / "samples" / "night-000112.png"


def scores(localizer: Localizer, queries, database) -> tuple[dict, float]:
    """R@1/5, Top-1 recall@5/25 m (overall, per condition) of the test queries, and the
    seconds it took."""
    start = time.perf_counter()
    found = localizer.localize_many([queries.resolve(p) for p in queries.paths()], k=localizer.k)
    seconds = time.perf_counter() - start
    ranked = np.array([[m.index for m in r.matches] for r in found])
    metrics = evaluate(ranked, queries, database, ns=(1, 5), ds=(5.0, 25.0))

    def brief(m: dict) -> dict:
        return {
            "recall@1": round(m["recall@N"][1], 4),
            "recall@5": round(m["recall@N"][5], 4),
            "top1_recall@5m": round(m["top1_recall@D"][5.0], 4),
            "top1_recall@25m": round(m["top1_recall@D"][25.0], 4),
        }

    per_condition = {c: brief(v) for c, v in metrics["per_condition"].items()}
    return {**brief(metrics), "per_condition": per_condition}, seconds


def latency_ms(localizer: Localizer, paths: list[Path]) -> float:
    """Median milliseconds of one-image ``localize`` calls (the first one is a warm-up)."""
    localizer.localize(paths[0])
    times = []
    for path in paths:
        start = time.perf_counter()
        localizer.localize(path)
        times.append(1e3 * (time.perf_counter() - start))
    return round(statistics.median(times), 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--matcher", default="sift", choices=["sift", "orb", "lightglue"])
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    parser.add_argument("--latency-queries", type=int, default=30)
    args = parser.parse_args()
    if not (DATA / "manifest.csv").is_file():
        generate("small", DATA, seed=0)  # what scripts/build_demo_zoo.py trained on
    plain = Localizer.load(DEMO)
    models = [find_card(DEMO).bundle_folder() / "models" / r for r in ("segmentation", "ld", "sd")]
    options = RerankOptions(matcher=args.matcher, k=args.k, size=tuple(args.size)).check()
    out = WORK / f"{DEMO}-rerank-{args.matcher}"
    start = time.perf_counter()
    export_localizer(*models, DATA, out, traversals=["overcast-reference"], k=10, rerank=options)
    # (the mixed rule's w is fitted on the validation queries; the inlier rule is scored too)
    export_s = time.perf_counter() - start
    reranked = Localizer.load(out)
    if reranked.map_rows.paths != plain.map_rows.paths:
        raise SystemExit(f"{DATA}: not the demo bundle's map (regenerate it with seed 0)")
    table = GeoDataModule(str(DATA)).load_table()
    queries = table.select(role="query", split="test")
    database = reranked.table
    paths = [Path(queries.resolve(p)) for p in queries.paths()]
    picked = paths[:: max(1, len(paths) // args.latency_queries)][: args.latency_queries]
    record = {
        "command": COMMAND,
        "cpu": cpu_record(),
        "queries": len(queries),
        "map": len(database),
    }
    record["options"] = {"matcher": args.matcher, "k": args.k, "size": list(args.size)}
    record["export_with_rerank_s"] = round(export_s, 1)
    by_inliers = Localizer.load(out)  # the same bundle, re-ranking by the inlier count alone
    assert by_inliers.reranker is not None
    by_inliers.reranker = by_inliers.reranker.with_rule("inliers", None)
    record["mixed_rule"] = read_yaml(out / "localizer.yaml", "localizer")["rerank"]
    rerank = f"rerank-{args.matcher}"
    runs = (("global", plain), (f"{rerank}-mixed", reranked), (f"{rerank}-inliers", by_inliers))
    for name, localizer in runs:
        found, seconds = scores(localizer, queries, database)
        found["localize_many_s"] = round(seconds, 1)
        found["latency_ms_per_query"] = latency_ms(localizer, picked)
        record[name] = found
    record["night_sample"] = reranked.localize(NIGHT_SAMPLE, k=3).as_dict()
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    results["demo_localizer"] = record
    write_json_atomic(RESULTS, results)
    print(json.dumps({k: v for k, v in record.items() if k != "night_sample"}, indent=1)[:3000])


if __name__ == "__main__":
    main()
