"""Cold start of the command line: this tree against an earlier commit, in one run.

    python scripts/bench_cold_start.py --baseline REV [--repeats 5]

Each measurement is one fresh process, wall time, the two trees alternating so that a
change in the machine's load falls on both: ``python -c "import torch"`` (the floor
every torch command pays), ``semloc --help`` and ``semloc localize --bundle
localizer-synthtown-small zoo/samples/night-000112.png --json`` (one image, the demo
localizer). The baseline runs from a temporary ``git worktree`` of ``REV`` put first on
``PYTHONPATH``, with the same interpreter and packages. Also records, per tree, which
of the libraries that inference does not need a localize run imports. Medians go in
benchmarks/results/cold_start.json with the ratios baseline / this tree.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from semloc.hardware import cpu_record
from semloc.io import write_json_atomic

REPO = Path(__file__).resolve().parents[1]
LOCALIZE = [
    "localize",
    "--bundle",
    "localizer-synthtown-small",
    "zoo/samples/night-000112.png",
    "--json",
]
COMMANDS = {
    "import_torch": ["-c", "import torch"],
    "help": ["-m", "semloc", "--help"],
    "localize": ["-m", "semloc", *LOCALIZE],
}
UNNEEDED = (
    *("albumentations", "lightning", "torchmetrics", "matplotlib", "scipy", "torchvision"),
    *("segmentation_models_pytorch", "torch._dynamo"),
)


def timed(tree: Path, args: list[str]) -> float:
    """Wall seconds of one fresh ``python ARGS`` run with ``tree`` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=tree, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def imported(tree: Path) -> list[str]:
    """The libraries of :data:`UNNEEDED` that one localize run has imported when it ends."""
    code = (
        "import contextlib, io, sys; from semloc.cli import main; "
        f"contextlib.redirect_stdout(io.StringIO()).__enter__(); main({LOCALIZE!r}); "
        f"sys.__stdout__.write(','.join(m for m in {UNNEEDED!r} if m in sys.modules))"
    )
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, check=True,
                         capture_output=True, text=True)  # fmt: skip
    return [m for m in out.stdout.strip().split(",") if m]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the commit to compare against")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/cold_start.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(base), args.baseline],
                       cwd=REPO, check=True)  # fmt: skip
        try:
            trees = {"baseline": base, "current": REPO}
            runs: dict[str, dict[str, list[float]]] = {t: {c: [] for c in COMMANDS} for t in trees}
            for repeat in range(args.repeats):
                for command, argv in COMMANDS.items():
                    for tree, folder in trees.items():
                        runs[tree][command].append(round(timed(folder, argv), 3))
                print(f"repeat {repeat + 1}/{args.repeats}", flush=True)
            modules = {tree: imported(folder) for tree, folder in trees.items()}
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO)
    medians = {t: {c: statistics.median(v) for c, v in r.items()} for t, r in runs.items()}
    payload = {
        "cpu": cpu_record(),
        "benchmark": "cold_start",
        "command": " ".join(["python", "scripts/bench_cold_start.py", *sys.argv[1:]]),
        "baseline": args.baseline,
        "what": "wall seconds of one fresh process (median of the repeats, trees alternating)",
        "commands": {c: " ".join(["python", *a]) for c, a in COMMANDS.items()},
        "median_s": medians,
        "runs_s": runs,
        "ratio_baseline_over_current": {
            c: round(medians["baseline"][c] / medians["current"][c], 3) for c in COMMANDS
        },
        # what semloc adds to the torch import every command pays: the part of the 3 s
        # this code controls, steadier than either median when the machine's speed drifts
        "localize_over_import_torch_s": {
            t: round(medians[t]["localize"] - medians[t]["import_torch"], 3) for t in trees
        },
        "unneeded_imports_of_localize": modules,
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
    }
    write_json_atomic(args.out, payload)
    for command in COMMANDS:
        base_s, cur_s = medians["baseline"][command], medians["current"][command]
        print(f"{command}: baseline {base_s:.2f} s, current {cur_s:.2f} s")
    over = payload["localize_over_import_torch_s"]
    base_s, cur_s = over["baseline"], over["current"]
    print(f"localize - import torch: baseline {base_s:.2f} s, current {cur_s:.2f} s")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
