"""Does the thread count move the numbers? The same ``--quick`` pipeline (same config, same
seed) on 1 and on 2 CPU threads, compared metric by metric.

Determinism is promised for the same config, seed *and* thread count
(docs/reproducibility.md): float reductions split over another number of threads add in
another order. This measures how far that moves a report: for every method, the
difference of Recall@1/5/10 and Top-1 recall@D between the two runs, the largest weight
difference of the best checkpoints, and the wall time of each run. Each run is a
subprocess with ``OMP_NUM_THREADS`` set, one after the other.

Usage: python scripts/bench_threads.py [--threads 1 2] [--work runs/bench-threads]
Writes benchmarks/results/threads.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

from semloc.hardware import cpu_record
from semloc.io import write_json_atomic

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "pipeline" / "synthtown.yaml"
CHECKPOINTED = ("teacher", "retrain", "ld_netvlad", "sd_netvlad", "fusion")


def run(threads: int, out: Path) -> float:
    """Wall seconds of one fresh ``--quick`` pipeline run on ``threads`` threads."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    command = [sys.executable, "-m", "semloc", "pipeline", "--config", str(CONFIG), "--quick"]
    started = time.perf_counter()
    subprocess.run([*command, "--out", str(out), "--force", "all"], env=env, check=True)
    return time.perf_counter() - started


def metrics(report: dict) -> dict[str, float]:
    """``method/group/key -> value`` of a report's overall numbers."""
    return {
        f"{method}/{group}/{key}": value
        for method, groups in report["methods"].items()
        for group, values in groups.items()
        for key, value in values.items()
    }


def best_weights(stage: Path) -> dict[str, torch.Tensor]:
    """The floating-point weights of a training stage's (last-written) best checkpoint."""
    checkpoint = sorted(stage.rglob("best-*.ckpt"))[-1]
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)["state_dict"]
    return {k: v.float() for k, v in state.items() if v.is_floating_point() and v.numel()}


def max_weight_difference(a: Path, b: Path) -> float:
    """Largest absolute difference of the best checkpoints' weights of a training stage."""
    wa, wb = best_weights(a), best_weights(b)
    return max(float((wa[k] - wb[k]).abs().max()) for k in wa)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs=2, default=[1, 2])
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-threads"))
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "threads.json"))
    args = parser.parse_args()
    work = Path(args.work)
    runs = {n: work / f"threads-{n}" for n in args.threads}
    wall = {n: round(run(n, folder), 1) for n, folder in runs.items()}
    first, second = (json.loads((f / "report.json").read_text()) for f in runs.values())
    a, b = metrics(first), metrics(second)
    differences = {name: round(b[name] - a[name], 4) for name in a if name in b}
    moved = {name: d for name, d in differences.items() if d != 0}
    weights = {s: max_weight_difference(*(f / s for f in runs.values())) for s in CHECKPOINTED}
    result = {
        "cpu": cpu_record(),
        "command": "python scripts/bench_threads.py " + " ".join(sys.argv[1:]),
        "config": str(CONFIG.relative_to(REPO)) + " --quick",
        "threads": args.threads,
        "wall_s": {str(n): s for n, s in wall.items()},
        "wall_ratio": round(wall[args.threads[0]] / wall[args.threads[1]], 2),
        "identical_report_numbers": not moved,
        "metrics_moved": moved,
        "largest_metric_difference": max((abs(d) for d in differences.values()), default=0.0),
        "max_weight_difference": weights,
    }
    write_json_atomic(args.out, result)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
