"""SynthTown difficulty benchmark: appearance vs semantics per condition, and generation time.

Generates the ``small`` preset (timed, fresh folder), then evaluates on all queries
against the overcast reference database:
- ``thumbnail``: 32x24 grey thumbnails, cosine (a trivial appearance baseline);
- ``sd_handcrafted_gt``: the class-ratio pyramid of Eq. 3.1 on ground-truth labels.
A fair benchmark has Recall@1 of the thumbnail baseline high on overcast-like queries
and low at night / in snow, while the semantic descriptor stays high everywhere.

Writes benchmarks/results/synthtown_difficulty.json:
``{"conditions": {"<name>": {"thumbnail": {"recall@1": x, "recall@5": y},
"sd_handcrafted_gt": {...}, "sd_over_thumbnail_recall@1": r}}, ...}``.

Usage: python scripts/bench_synthtown_difficulty.py [--preset small] [--seed 0] [--work DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from semloc.data.synthtown import generate
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.scoring import evaluate_methods

METHODS = ("thumbnail", "sd_handcrafted_gt")
REPO = Path(__file__).resolve().parents[1]


def difficulty_table(results: dict) -> dict:
    """Per condition: Recall@1/@5 (25 m) of each method and the SD/thumbnail R@1 ratio."""
    conditions = {}
    for cond in results[METHODS[0]]["per_condition"]:
        row = {}
        for method in METHODS:
            per = results[method]["per_condition"][cond]
            row[method] = {
                "recall@1": per["recall@N"][1],
                "recall@5": per["recall@N"][5],
                "n_queries": per["n_queries"],
            }
        thumb = row["thumbnail"]["recall@1"]
        row["sd_over_thumbnail_recall@1"] = (
            row["sd_handcrafted_gt"]["recall@1"] / thumb if thumb > 0 else None
        )
        conditions[cond] = row
    return conditions


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-synthtown"))
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/synthtown_difficulty.json"))
    args = parser.parse_args()

    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    t0 = time.perf_counter()
    table = generate(args.preset, work, seed=args.seed)
    generation_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    results = evaluate_methods(table, METHODS)
    evaluation_s = time.perf_counter() - t0

    payload = {
        "cpu": cpu_record(),
        "benchmark": "synthtown_difficulty",
        "command": " ".join(["python", *sys.argv]),
        "preset": args.preset,
        "seed": args.seed,
        "n_images": len(table),
        "generation_s": round(generation_s, 2),
        "evaluation_s": round(evaluation_s, 2),
        "radius_m": 25.0,
        "conditions": difficulty_table(results),
    }
    write_json_atomic(args.out, payload)
    print(f"{'condition':<14}{'thumb R@1':>10}{'thumb R@5':>10}{'SD R@1':>10}{'SD R@5':>10}")
    for cond, row in payload["conditions"].items():
        t, s = row["thumbnail"], row["sd_handcrafted_gt"]
        print(
            f"{cond:<14}{t['recall@1']:>10.3f}{t['recall@5']:>10.3f}"
            f"{s['recall@1']:>10.3f}{s['recall@5']:>10.3f}"
        )
    print(f"generation {generation_s:.1f} s, evaluation {evaluation_s:.1f} s -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
