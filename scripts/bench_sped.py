"""Real-data check on SPED (VPR-Bench thumbnails, seasons and day/night; index ground truth).

Methods, Recall@1/5/10 side by side:
- ``ld_netvlad_untrained``: ImageNet MobileNetV2 + NetVLAD, k-means centroids from
  SynthTown training images (no SPED image is used for anything but evaluation);
- ``ld_netvlad_synthtown``: the same network fine-tuned on SynthTown `small`
  (the best checkpoint of scripts/bench_netvlad.py);
- ``sd_handcrafted_camvid``: Eq. 3.1 on masks of the CamVid-trained DeepLabV3+
  (MobileNetV2, from scripts/bench_segmentation.py);
- ``hybrid_dl``: Eq. 3.6 of the last two, W chosen on the even-indexed queries and
  all methods scored on the odd-indexed ones (SPED has no validation split).

Writes benchmarks/results/sped_real.json. Needs the two checkpoints (paths below).
Usage: python scripts/bench_sped.py [--sped DIR] [--ld-ckpt CKPT] [--seg-ckpt CKPT]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from semloc.data.datamodule import GeoDataModule
from semloc.data.datasets import GeoImageDataset, build_transform
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.descriptors.handcrafted import class_ratio_pyramid_soft
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.retrieval.list_fusion.rules import fuse, select_w
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import SearchResult, exact_search
from semloc.tasks.place_recognition import PlaceRecognitionModule
from semloc.tasks.segmentation import SegmentationModule
from semloc.training.mining import compute_descriptors

REPO = Path(__file__).resolve().parents[1]
NETVLAD_SIZE = (120, 160)  # as trained on SynthTown
SEG_SIZE = (192, 256)  # as trained on CamVid
K = 10


def loader(table: GeoImageTable, size: tuple[int, int]) -> DataLoader:
    return DataLoader(GeoImageDataset(table, build_transform(size)), batch_size=32)


def netvlad(module: PlaceRecognitionModule, table: GeoImageTable) -> np.ndarray:
    return compute_descriptors(module.net, loader(table, NETVLAD_SIZE)).numpy()


@torch.no_grad()
def semantic(module: SegmentationModule, table: GeoImageTable) -> np.ndarray:
    out = [
        class_ratio_pyramid_soft(module.predict_probs(batch["image"]))
        for batch in loader(table, SEG_SIZE)
    ]
    return torch.cat(out).numpy()


def half(found: SearchResult, rows: np.ndarray) -> SearchResult:
    return SearchResult(found.indices[rows], found.distances[rows])


def scores(ranked: np.ndarray, queries: GeoImageTable, database: GeoImageTable) -> dict:
    recall = evaluate(ranked, queries, database, ns=(1, 5, 10))["recall@N"]
    return {f"recall@{n}": recall[n] for n in (1, 5, 10)}


def main() -> int:
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sped", default=str(shared / "vpr" / "sped"))
    parser.add_argument(
        "--ld-ckpt",
        default=str(next((REPO / "runs/bench-netvlad/ld_trained").rglob("best-*.ckpt"), "")),
    )
    parser.add_argument(
        "--seg-ckpt",
        default=str(
            next(
                (REPO / "runs/bench-segmentation/camvid/mobilenet_v2_imagenet").rglob(
                    "best-*.ckpt"
                ),
                "",
            )
        ),
    )
    parser.add_argument("--synthtown", default=str(REPO / "runs/data/synthtown-small-seed0"))
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/sped_real.json"))
    args = parser.parse_args()

    table = read_dataset(args.sped, format="vprbench")
    database, queries = table.select(role="database"), table.select(role="query")
    untrained = PlaceRecognitionModule(backbone="mobilenet_v2", pretrained="imagenet")
    dm = GeoDataModule(args.synthtown, image_size=NETVLAD_SIZE)
    dm.setup()
    untrained.initialise_centroids(dm)
    trained = PlaceRecognitionModule.load_from_checkpoint(args.ld_ckpt, map_location="cpu")
    segmenter = SegmentationModule.load_from_checkpoint(args.seg_ckpt, map_location="cpu")

    found = {
        "ld_netvlad_untrained": exact_search(
            netvlad(untrained, queries), netvlad(untrained, database), k=K
        ),
        "ld_netvlad_synthtown": exact_search(
            netvlad(trained, queries), netvlad(trained, database), k=K
        ),
        "sd_handcrafted_camvid": exact_search(
            semantic(segmenter, queries), semantic(segmenter, database), k=K
        ),
    }
    val = np.arange(len(queries)) % 2 == 0
    test = ~val
    q_val, q_test = queries.subset(val), queries.subset(test)
    sd, ld = found["sd_handcrafted_camvid"], found["ld_netvlad_synthtown"]
    w, _ = select_w(half(sd, val), half(ld, val), q_val, database)
    methods = {name: scores(r.indices[test], q_test, database) for name, r in found.items()}
    methods["hybrid_dl"] = scores(fuse(half(sd, test), half(ld, test), w).indices, q_test, database)
    payload = {
        "cpu": cpu_record(),
        "benchmark": "sped_real",
        "command": " ".join(["python", *sys.argv]),
        "queries_scored": int(test.sum()),
        "w_selected_on_even_queries": w,
        "methods": methods,
    }
    write_json_atomic(args.out, payload)
    for name, m in methods.items():
        print(f"{name:<24}" + "".join(f"{v:>8.3f}" for v in m.values()))
    print(f"W = {w} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
