"""CamVid-C: a segmenter's mIoU on CamVid test, clean and under each fixed adverse condition.

Builds CamVid-C (:mod:`semloc.data.camvid_c`: night, dusk, fog, rain, snow, fixed strength
and seed, labels unchanged) from ../shared/data/camvid (or ``--camvid``) once into
``runs/camvid-c``, then scores each ``--models`` card or bundle on clean CamVid test and on
every condition at the labels' resolution (:func:`semloc.zoo.card_metrics.segmentation_iou`).

Writes the key ``camvid_c`` of benchmarks/results/segmentation.json: ``{model: {"clean":
miou, <condition>: miou, ..., "mean_adverse": ..., "per_class_iou": {...}}}``. Run it alone:
    flock /tmp/semloc.lock python scripts/bench_camvid_c.py
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from semloc.data.camvid_c import CONDITIONS, MANIFEST, build_camvid_c
from semloc.data.readers import read_dataset
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.zoo.card_metrics import segmentation_iou
from semloc.zoo.model import SegmentationModel, load

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "segmentation.json"
COMMAND = "flock /tmp/semloc.lock python scripts/bench_camvid_c.py"


def test_split(folder: Path):
    table = read_dataset(folder, format="camvid")
    return table.subset(table.column("split") == "test")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camvid", type=Path, default=REPO.parent / "shared" / "data" / "camvid")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "camvid-c")
    parser.add_argument("--models", nargs="+", default=["deeplab-camvid"])
    args = parser.parse_args()
    if not (args.work / MANIFEST).is_file():
        build_camvid_c(args.camvid, args.work)
    results = json.loads(RESULTS.read_text())
    entry = results.setdefault("camvid_c", {})
    entry.update(
        {"command": COMMAND, "cpu": cpu_record(), "conditions": list(CONDITIONS), "seed": 0}
    )
    for name in args.models:
        model = load(name)
        if not isinstance(model, SegmentationModel):
            raise SystemExit(f"{name}: not a segmentation model")
        start = time.perf_counter()
        clean = segmentation_iou(model, test_split(args.camvid))
        scores = {"clean": clean["miou"], "per_class_iou": {"clean": clean["per_class_iou"]}}
        for condition in CONDITIONS:
            found = segmentation_iou(model, test_split(args.work / condition))
            scores[condition] = found["miou"]
            scores["per_class_iou"][condition] = found["per_class_iou"]
            print(name, condition, found["miou"], flush=True)
        scores["mean_adverse"] = round(float(np.mean([scores[c] for c in CONDITIONS])), 4)
        scores["images_per_condition"] = clean["images"]
        scores["wall_s"] = round(time.perf_counter() - start, 1)
        entry[name] = scores
        write_json_atomic(RESULTS, results)
        print(name, {k: v for k, v in scores.items() if k != "per_class_iou"})


if __name__ == "__main__":
    main()
