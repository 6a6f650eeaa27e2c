"""Segmentation benchmark: CamVid on this CPU, weak supervision on SynthTown, downstream recall.

1. CamVid (real data, ../shared/data/camvid or $SEMLOC_SHARED_DATA/camvid): DeepLabV3+
   trained on the train split with `configs/segmentation/camvid.yaml`, from scratch
   (ResNet-18) and from the offline ImageNet MobileNetV2 encoder; test mIoU and
   per-class IoU at the label resolution (360x480), epochs and wall time.
2. Weak supervision on SynthTown `small` (thesis Section 3.2): a teacher trained on the
   source-domain city (other horizon), its pseudo-labels of the target traversals, the
   best ~N per traversal selected (and removed from the localization table), then
   Retrained-1 (pseudo-labels), Retrained-2 (+ horizon-adjusted source images) and
   Retrained-2 without the horizon adjustment. mIoU per condition on held-out target
   images (ground truth used only to measure).
3. Downstream: Recall@5 (25 m, test split) of the hand-crafted SD (Eq. 3.1) computed
   from each model's masks vs from ground-truth masks.

Writes benchmarks/results/segmentation.json.
Usage: python scripts/bench_segmentation.py [--camvid-epochs N] [--synth-epochs N]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from semloc.cli import main as semloc_main
from semloc.data.images import load_label, load_rgb
from semloc.data.palette import CAMVID_CLASSES, N_CLASSES, VOID
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.descriptors.handcrafted import class_ratio_pyramid
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import exact_search
from semloc.tasks.segmentation import SegmentationModule
from semloc.weak import (
    adjust_dataset,
    build_retrain2,
    predict_masks,
    select_pseudo_labels,
    table_horizon,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs" / "segmentation"


def fit(config: str, root: Path, work: Path, epochs: int, *extra: str) -> tuple[Path, float]:
    """`semloc fit` of one config; returns the best checkpoint and the wall time."""
    start = time.perf_counter()
    code = semloc_main(
        [
            "fit",
            "--config",
            str(CONFIGS / f"{config}.yaml"),
            f"--data.root={root}",
            f"--trainer.max_epochs={epochs}",
            f"--trainer.default_root_dir={work}",
            f"--trainer.logger.init_args.save_dir={work}",
            f"--trainer.logger.init_args.name={config}",
            "--trainer.logger.init_args.version=0",
            "--trainer.enable_progress_bar=false",
            *extra,
        ]
    )
    if code != 0:
        raise SystemExit(f"semloc fit {config} failed with exit code {code}")
    wall = time.perf_counter() - start
    return next((work / config / "version_0" / "checkpoints").glob("best-*.ckpt")), wall


def predict_labels(
    module: SegmentationModule, rgb: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """Class ids at the image's own resolution from a prediction at the training size."""
    x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
    probs = module.predict_probs(F.interpolate(x, size=size, mode="bilinear", align_corners=False))
    probs = F.interpolate(probs, size=rgb.shape[:2], mode="bilinear", align_corners=False)
    return probs.argmax(1)[0].numpy().astype(np.uint8)


def confusion(
    module: SegmentationModule, table: GeoImageTable, size: tuple[int, int], label_col: str
) -> np.ndarray:
    """(C, C) confusion matrix (rows: truth) over the table, void pixels ignored."""
    conf = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
    for row in table.df.itertuples(index=False):
        truth = load_label(table.resolve(getattr(row, label_col)))
        pred = predict_labels(module, load_rgb(table.resolve(row.path)), size)
        keep = truth != VOID
        conf += np.bincount(
            truth[keep].astype(np.int64) * N_CLASSES + pred[keep], minlength=N_CLASSES**2
        ).reshape(N_CLASSES, N_CLASSES)
    return conf


def iou(conf: np.ndarray) -> dict:
    """Per-class IoU (classes absent from truth and prediction left out) and their mean."""
    inter = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - inter
    per_class = {CAMVID_CLASSES[c]: inter[c] / union[c] for c in range(N_CLASSES) if union[c] > 0}
    return {"miou": float(np.mean(list(per_class.values()))), "per_class_iou": per_class}


def load(ckpt: Path) -> SegmentationModule:
    return SegmentationModule.load_from_checkpoint(ckpt, map_location="cpu").eval()


def camvid_benchmark(camvid: Path, work: Path, epochs: int, size: tuple[int, int]) -> dict:
    test = read_dataset(camvid, format="camvid").select(split="test")
    results = {}
    for encoder, init in (("resnet18", None), ("mobilenet_v2", "imagenet")):
        name = f"{encoder}_{init or 'scratch'}"
        ckpt, wall = fit(
            "camvid",
            camvid,
            work / name,
            epochs,
            f"--model.init_args.encoder={encoder}",
            f"--model.init_args.encoder_weights={init or 'null'}",
            f"--data.image_size=[{size[0]},{size[1]}]",
        )
        scores = iou(confusion(load(ckpt), test, size, "label_path"))
        results[name] = {**scores, "epochs": epochs, "wall_s": round(wall, 1)}
        print(f"CamVid {name}: mIoU {scores['miou']:.3f} ({epochs} epochs, {wall:.0f} s)")
    return results


def per_condition_miou(module, table: GeoImageTable, size, per_condition: int) -> dict:
    out = {}
    for cond, rows in table.df.groupby("condition", sort=False):
        picks = rows.index[np.linspace(0, len(rows) - 1, min(per_condition, len(rows))).astype(int)]
        sub = table.subset(np.isin(np.arange(len(table)), picks))
        out[str(cond)] = iou(confusion(module, sub, size, "label_path"))["miou"]
    return out


def mask_lookup(table: GeoImageTable) -> dict[str, Path]:
    """Absolute image path -> its label map (ground truth or a predicted folder's masks)."""
    return {
        str(table.resolve(p)): table.resolve(lab)
        for p, lab in zip(table.df["path"], table.df["label_path"], strict=True)
        if lab
    }


def downstream_recall(table: GeoImageTable, masks: dict[str, dict[str, Path]]) -> dict:
    """Recall@5 of the Eq. 3.1 descriptor on the test split, from each model's masks."""
    database, queries = table.database_and_queries("test")
    out = {}
    for name, lookup in masks.items():

        def describe(t: GeoImageTable, lookup=lookup) -> np.ndarray:
            labels = [load_label(lookup[str(t.resolve(p))]) for p in t.df["path"]]
            return np.stack([class_ratio_pyramid(lab) for lab in labels])

        found = exact_search(describe(queries), describe(database), k=5)
        out[name] = evaluate(found.indices, queries, database, ns=(5,))["recall@N"][5]
    return out


def synthtown_benchmark(
    data: Path, work: Path, teacher_epochs: int, epochs: int, per_traversal: int
) -> dict:
    size = (120, 160)
    teacher_ckpt, _ = fit(
        "synthtown_source", data / "source-city", work / "teacher", teacher_epochs
    )
    predicted = work / "predicted"
    predict_masks(teacher_ckpt, data, predicted)
    retrain1 = work / "retrain1"
    select_pseudo_labels(predicted, retrain1, per_traversal=per_traversal)
    target = table_horizon(GeoImageTable.load(data), max_images=200)
    adjust_dataset(data / "source-city", target, work / "adjusted")
    build_retrain2(retrain1, work / "adjusted", work / "retrain2")
    build_retrain2(retrain1, data / "source-city", work / "retrain2_unadjusted")
    ckpts = {"teacher": teacher_ckpt}
    ckpts["retrained1"], _ = fit("synthtown_retrain1", retrain1, work / "r1", epochs)
    ckpts["retrained2"], _ = fit("synthtown_retrain2", work / "retrain2", work / "r2", epochs)
    ckpts["retrained2_unadjusted"], _ = fit(
        "synthtown_retrain2", work / "retrain2_unadjusted", work / "r2u", epochs
    )
    # held out: the localization table without the selected images, ground-truth labels
    held_out = GeoImageTable.load(retrain1 / "localization")
    weak = {
        name: per_condition_miou(load(ckpt), held_out, size, per_condition=30)
        for name, ckpt in ckpts.items()
    }
    for name, scores in weak.items():
        print(f"SynthTown {name}: " + ", ".join(f"{c} {v:.3f}" for c, v in scores.items()))
    retrained2_masks = work / "predicted_retrained2"
    predict_masks(ckpts["retrained2"], held_out, retrained2_masks)
    recall = downstream_recall(
        held_out,
        {
            "gt_masks": mask_lookup(held_out),
            "teacher": mask_lookup(GeoImageTable.load(predicted)),
            "retrained2": mask_lookup(GeoImageTable.load(retrained2_masks)),
        },
    )
    return {"synthtown_weak": weak, "downstream_recall@5": recall, "horizon_target": target}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--camvid-epochs", type=int, default=3)
    parser.add_argument("--teacher-epochs", type=int, default=20)
    parser.add_argument("--synth-epochs", type=int, default=10)
    parser.add_argument("--per-traversal", type=int, default=40)
    parser.add_argument("--camvid-size", default="192,256", help="H,W for CamVid training")
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--camvid", default=str(shared / "camvid"))
    parser.add_argument("--data", default=str(REPO / "runs" / "data" / "synthtown-small-seed0"))
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-segmentation"))
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/segmentation.json"))
    parser.add_argument("--skip-camvid", action="store_true")
    args = parser.parse_args()
    work, data = Path(args.work), Path(args.data)
    shutil.rmtree(work, ignore_errors=True)
    if not (data / "manifest.csv").is_file():
        from semloc.data.synthtown import generate

        generate("small", data, seed=0)
    payload: dict = {
        "benchmark": "segmentation",
        "command": " ".join(["python", *sys.argv]),
        "cpu": cpu_record(),
    }
    payload.update(
        synthtown_benchmark(
            data, work / "synthtown", args.teacher_epochs, args.synth_epochs, args.per_traversal
        )
    )
    payload["epochs"] = {"teacher": args.teacher_epochs, "retrained": args.synth_epochs}
    write_json_atomic(args.out, payload)  # keep the SynthTown part if CamVid is interrupted
    if not args.skip_camvid:
        size = tuple(int(v) for v in args.camvid_size.split(","))
        payload["camvid"] = camvid_benchmark(
            Path(args.camvid), work / "camvid", args.camvid_epochs, size
        )
        payload["camvid_image_size"] = list(size)
    write_json_atomic(args.out, payload)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
