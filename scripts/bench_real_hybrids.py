"""Real photographs: does a real-world segmenter make the SD input, or a hybrid, pay?

On the VPR-Bench sets SPED (607 queries: seasons, day/night) and Corridor (111), through
``semloc evaluate`` exactly as a user runs it:

- ``thumbnail``; the LD-VL models ``netvlad-ld-synthtown-small`` (triplet-trained on
  SynthTown) and ``netvlad-ld-imagenet`` (ImageNet features, CamVid centroids, no
  triplet training);
- ``deeplab-camvid`` / ``deeplab-synthtown-small``: the hand-crafted SD (Eq. 3.1) of the
  masks of the CamVid segmenter / the SynthTown one;
- SD-VL on ``deeplab-camvid``'s masks: ``netvlad-sd-synthtown-small`` (trained on
  SynthTown masks) and ``netvlad-sd-camvid`` (ImageNet features, centroids from
  ``deeplab-camvid``'s masks of CamVid);
- hybrids of LD with each SD input, once with Eq. 3.6 and once with the linear rule. The
  sets have no val split, so W is chosen on a seeded half of the queries and every
  method is scored on the other half; a hybrid that does not beat its better input on
  that half falls back to it.

A run whose report exists in ``--work`` is not evaluated again. Writes
benchmarks/results/real_hybrids.json (per set and rule: Recall@1/5/10 per method, each
hybrid's choice).
Usage: python scripts/bench_real_hybrids.py [--vpr DIR] [--work runs/bench-real-hybrids]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from semloc.cli import main as semloc_main
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic

REPO = Path(__file__).resolve().parents[1]
LD, LD_IMAGENET = "netvlad-ld-synthtown-small", "netvlad-ld-imagenet"
SD_NET, SD_CAMVID = "netvlad-sd-synthtown-small", "deeplab-camvid+netvlad-sd-camvid"
METHODS = ["thumbnail", LD, LD_IMAGENET, "deeplab-camvid", "deeplab-synthtown-small", SD_NET]
HYBRIDS = [[LD, "deeplab-camvid"], [LD, SD_NET], [LD_IMAGENET, SD_CAMVID]]
SETS = ("sped", "corridor")
RULES = ("eq3.6", "linear")


def arguments(data: Path, rule: str, out: Path) -> list[str]:
    argv = ["evaluate", "--data", str(data), "--methods", *METHODS, SD_CAMVID]
    argv += ["--segmenter", "deeplab-camvid", "--fuse", rule]
    for pair in HYBRIDS:
        argv += ["--hybrid", *pair]
    return [*argv, "--out", str(out)]


def compact(report: dict) -> dict:
    methods = {
        m: {f"recall@{n}": round(v["recall@n"][str(n)], 4) for n in (1, 5, 10)}
        for m, v in report["methods"].items()
    }
    hybrids = {
        name: {
            "w": h["w_selected"],
            "fallback": h["fallback"],
            "validation": {k: round(v, 4) for k, v in h["validation"].items()},
            "validation_queries": h["validation_queries"],
        }
        for name, h in report["hybrids"].items()
    }
    return {"scored_queries": report["scored_queries"], "methods": methods, "hybrids": hybrids}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--vpr", type=Path, default=shared / "vpr")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "bench-real-hybrids")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/real_hybrids.json")
    args = parser.parse_args()
    record: dict = {
        "command": "python scripts/bench_real_hybrids.py " + " ".join(sys.argv[1:]),
        "cpu": cpu_record(),
    }
    for name in SETS:
        record[name] = {}
        for rule in RULES:
            out = args.work / name / rule
            argv = arguments(args.vpr / name, rule, out)
            if not (out / "report.json").is_file() and semloc_main(argv) != 0:
                raise SystemExit(f"semloc evaluate on {name} ({rule}) failed")
            shown = arguments(Path(os.path.relpath(args.vpr / name, REPO)), rule, Path("OUT"))
            record[name][rule] = {
                "semloc": "semloc " + " ".join(shown),
                **compact(json.loads((out / "report.json").read_text())),
            }
    write_json_atomic(args.out, record)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
