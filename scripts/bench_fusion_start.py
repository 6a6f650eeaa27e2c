"""Where the weighted Hybrid-VL_FL starts: the untrained equal-weight concatenation
[SD ‖ LD] of a finished pipeline run's stores, scored on its test split beside LD and SD
alone (exact search of each test query against the test database, L2-normalised).

    python scripts/bench_fusion_start.py --run runs/pipeline/ablations/fusion_weighted_default

``WeightedFusionNet`` (semloc.models.weighted_fusion) outputs exactly this
concatenation before training, so the run's ``hybrid_fl`` minus ``concat`` here is what
training its weights added. Merges ``{run: {method: {"recall@1": r, "top1_recall@5m":
t}}}`` into benchmarks/results/fusion_start.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from semloc.data.descriptor_data import ConcatenatedDescriptors
from semloc.data.table import GeoImageTable
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import exact_search

REPO = Path(__file__).resolve().parents[1]


def scores(folders: list[str], table: GeoImageTable) -> dict[str, float]:
    """Recall@1 and Top-1 recall@5 m of the test queries, descriptors of ``folders``
    concatenated and L2-normalised."""
    database, queries = table.database_and_queries("test")
    found = ConcatenatedDescriptors(folders)
    db, q = (found.vectors(t) for t in (database, queries))
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    result = evaluate(exact_search(q, db, k=10).indices, queries, database, ns=[1], ds=(5.0,))
    return {
        "recall@1": round(float(result["recall@N"][1]), 4),
        "top1_recall@5m": round(float(result["top1_recall@D"][5.0]), 4),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/fusion_start.json")
    args = parser.parse_args()
    record = json.loads((args.run / "stores" / "stage.json").read_text())["outputs"]
    localization = json.loads((args.run / "pseudo_labels" / "stage.json").read_text())
    table = GeoImageTable.load(localization["outputs"]["localization"])
    methods = {"ld": [record["ld"]], "sd": [record["sd"]], "concat": [record["sd"], record["ld"]]}
    found = {name: scores(folders, table) for name, folders in methods.items()}
    for name, values in found.items():
        r1, t5 = values["recall@1"], values["top1_recall@5m"]
        print(f"{name}: R@1 {r1:.3f}, Top-1 recall@5 m {t5:.3f}")
    payload = json.loads(args.out.read_text()) if args.out.is_file() else {}
    payload[str(args.run)] = {
        "cpu": cpu_record(),
        **found,
        "command": " ".join(["python", "scripts/bench_fusion_start.py", *sys.argv[1:]]),
    }
    write_json_atomic(args.out, payload)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
