"""Build the zoo's real-world segmenter `deeplab-camvid`: DeepLabV3+ trained on CamVid.

    python scripts/build_camvid_zoo.py [--epochs 30] [--camvid DIR] [--work runs/zoo-build]

1. ``semloc fit --config configs/segmentation/camvid.yaml`` on CamVid's train split
   (MobileNetV2 ImageNet encoder, 256x320 inputs, ASPP rates that follow the input size,
   channels-last), ``--epochs`` epochs; it resumes from ``last.ckpt`` when interrupted.
2. The best epoch (val mIoU) is exported as a float16 bundle in ``zoo/bundles/``.
3. The bundle itself is scored on CamVid's test split at the label resolution (360x480,
   void ignored): per-class IoU and their mean go in the card
   ``semloc/zoo/model_cards/deeplab-camvid.yaml`` with the training wall time, so the card
   states what the shipped weights do, and in benchmarks/results/segmentation.json
   (``camvid.deeplab_camvid_zoo``, beside the short runs of bench_segmentation.py).

CamVid is read from ``--camvid`` (default ``$SEMLOC_SHARED_DATA/camvid``, else
``../shared/data/camvid``); it is never copied into the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from semloc.cli import main as semloc_main
from semloc.data.readers import read_dataset
from semloc.io import write_json_atomic
from semloc.zoo.bundle import read_yaml, write_yaml
from semloc.zoo.card_metrics import segmentation_iou
from semloc.zoo.cards import CARDS_DIR, REPO_ZOO, bundle_fields
from semloc.zoo.export import METRICS_FILE, export_checkpoint
from semloc.zoo.model import load

REPO = Path(__file__).resolve().parents[1]
NAME = "deeplab-camvid"
CONFIG = REPO / "configs" / "segmentation" / "camvid.yaml"
BUNDLE = REPO_ZOO / "bundles" / NAME
RESULTS = REPO / "benchmarks" / "results" / "segmentation.json"


def train(camvid: Path, work: Path, epochs: int) -> tuple[Path, float]:
    """The best checkpoint of the CamVid fit (resumed from its last.ckpt) and its wall
    time, summed over the runs that trained it (``<work>/deeplab-camvid/wall_s.json``)."""
    run = work / NAME
    clock = run / "wall_s.json"
    earlier = json.loads(clock.read_text())["wall_s"] if clock.is_file() else 0.0
    args = ["fit", "--config", str(CONFIG), f"--data.root={camvid}"]
    args += [f"--trainer.max_epochs={epochs}", f"--trainer.default_root_dir={run}"]
    logger = "--trainer.logger.init_args"
    args += [f"{logger}.save_dir={work}", f"{logger}.name={NAME}", f"{logger}.version=0"]
    checkpoints = work / NAME / "version_0" / "checkpoints"
    if (checkpoints / "last.ckpt").is_file():
        args.append(f"--ckpt_path={checkpoints / 'last.ckpt'}")
    start = time.perf_counter()
    if semloc_main(args) != 0:
        raise SystemExit("training deeplab-camvid failed")
    wall = earlier + time.perf_counter() - start
    write_json_atomic(clock, {"wall_s": wall})
    return max(checkpoints.glob("best-*.ckpt"), key=lambda p: p.stat().st_mtime), wall


def test_iou(bundle: Path, camvid: Path) -> dict:
    """Per-class IoU and mean of the bundle on CamVid test at the label resolution."""
    model = load(bundle)
    table = read_dataset(camvid)
    scores = segmentation_iou(model, table.subset(table.column("split") == "test"))
    return {
        "test/miou": scores["miou"],
        **{f"test/iou/{name}": value for name, value in scores["per_class_iou"].items()},
        "test/images": scores["images"],
    }


def card(bundle: Path, metrics: dict, wall_s: float, epochs: int) -> dict:
    echo = read_yaml(bundle / "training.yaml", "training config echo")
    recorded = json.loads((bundle / METRICS_FILE).read_text())
    return {
        "name": NAME,
        "task": "segmentation",
        "description": "DeepLabV3+ (MobileNetV2 encoder, ImageNet init) for the 11 CamVid "
        "classes, trained on CamVid's train split (real Cambridge street photographs) at "
        "256x320: the zoo's real-world segmenter.",
        "data": {
            "dataset": "CamVid (SegNet copy: train 367 / val 101 / test 233 images, 360x480)",
            "generate": "not generated: place CamVid at $SEMLOC_SHARED_DATA/camvid",
        },
        "training": {
            "config": str(CONFIG.relative_to(REPO)),
            "steps": [
                f"semloc fit --config {CONFIG.relative_to(REPO)} --trainer.max_epochs={epochs}",
                "semloc export --ckpt BEST.ckpt --dtype float16 --out BUNDLE",
            ],
            "builder": "scripts/build_camvid_zoo.py",
            "epochs": epochs,
            "wall_s": round(wall_s),
            "hardware": f"{os.cpu_count()} CPU cores",
            "recorded_metrics": recorded.get("metrics", {}),
            "hyper_parameters": echo.get("model", {}),
            "data": echo.get("data", {}),
        },
        "metrics": metrics,
        **bundle_fields(bundle, "semloc zoo bundle, float16 weights"),
        "license": "Apache-2.0 (code and weights); CamVid: its authors' research terms",
    }


def record(metrics: dict, wall_s: float, epochs: int, out: Path = RESULTS) -> None:
    """The bundle's test scores as ``camvid.deeplab_camvid_zoo`` of the benchmark JSON."""
    payload = json.loads(out.read_text()) if out.is_file() else {"benchmark": "segmentation"}
    prefix = "test/iou/"
    payload.setdefault("camvid", {})["deeplab_camvid_zoo"] = {
        "miou": metrics["test/miou"],
        "per_class_iou": {k[len(prefix) :]: v for k, v in metrics.items() if k.startswith(prefix)},
        "epochs": epochs,
        "wall_s": round(wall_s, 1),
        "what": "the zoo bundle (float16) on CamVid test at 360x480, trained at 256x320",
        "command": f"python scripts/build_camvid_zoo.py --epochs {epochs}",
    }
    write_json_atomic(out, payload)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=30)
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--camvid", type=Path, default=shared / "camvid")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "zoo-build")
    args = parser.parse_args()
    best, wall = train(args.camvid.resolve(), args.work.resolve(), args.epochs)
    export_checkpoint(best, BUNDLE, name=NAME, dtype="float16")
    metrics = test_iou(BUNDLE, args.camvid.resolve())
    write_yaml(CARDS_DIR / f"{NAME}.yaml", card(BUNDLE, metrics, wall, args.epochs))
    record(metrics, wall, args.epochs)
    print(f"{NAME}: test mIoU {metrics['test/miou']:.3f} ({args.epochs} epochs, {wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
