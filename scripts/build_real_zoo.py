"""Build the zoo's real-world place-recognition models, with no triplet training.

    python scripts/build_real_zoo.py [--camvid DIR] [--vpr DIR] [--work runs/zoo-build]

- ``netvlad-ld-imagenet`` (LD-VL): MobileNetV2 with its ImageNet weights, cut after its
  last inverted residual (320 channels), + NetVLAD with 64 clusters. The centroids are
  k-means of local features of CamVid's 367 train photographs (real Cambridge street
  frames; 100 random positions per image, as the NetVLAD clustering step does).
- ``netvlad-sd-camvid`` (SD-VL): the same network on colour-coded segmentations; its
  centroids come from the masks that ``deeplab-camvid`` predicts for the same train
  photographs, the masks it describes at run time.

Both see 120x160 inputs, the size of every other zoo model and the native size of the
real test sets (Corridor 160x120, SPED about 100x74). Nothing was chosen on SPED or
Corridor: these settings are the library defaults (``num_clusters=64``) on the first
real street set at hand. No PCA: a whitening fitted on 367 images of one city would be
fitted to that city.

Each bundle is then scored by ``semloc evaluate`` on the real VPR-Bench sets SPED and
Corridor (every query; the SD model as ``deeplab-camvid+netvlad-sd-camvid``, on
``deeplab-camvid``'s masks), and its card ``semloc/zoo/model_cards/<name>.yaml`` records
those recalls. Data is read from ``--camvid`` and ``--vpr`` (default
``$SEMLOC_SHARED_DATA/...``, else ``../shared/data/...``); it is never copied into the
repository. The card of ``deeplab-camvid`` (``scripts/build_camvid_zoo.py``)
gets the same recalls of its Eq. 3.1 descriptor: run this script after that one.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from semloc.cli import main as semloc_main
from semloc.data.readers import read_dataset
from semloc.models.aggregators import build_place_recognition_net
from semloc.models.netvlad import PlaceRecognitionNet, kmeans_centroids, sample_local_features
from semloc.zoo.bundle import read_yaml, write_yaml
from semloc.zoo.cards import CARDS_DIR, REPO_ZOO, bundle_fields
from semloc.zoo.export import export_network
from semloc.zoo.model import SegmentationModel, load
from semloc.zoo.preprocess import image_batch, image_chunks
from semloc.zoo.semantic import colour_coded_masks

REPO = Path(__file__).resolve().parents[1]
IMAGE_SIZE = (120, 160)
NUM_CLUSTERS = 64
SEED = 0
SEGMENTER = "deeplab-camvid"
SETS = ("sped", "corridor")
MODELS = {
    "netvlad-ld-imagenet": {
        "modality": "rgb",
        "description": "LD-VL for real photographs without triplet training: MobileNetV2 "
        "(ImageNet weights, cut after its last inverted residual) + NetVLAD (64 clusters) "
        "whose centroids are k-means of local features of CamVid's train photographs.",
    },
    "netvlad-sd-camvid": {
        "modality": "segmentation",
        "description": "SD-VL for real photographs: the same ImageNet MobileNetV2 + NetVLAD on "
        "colour-coded deeplab-camvid segmentations; centroids from deeplab-camvid's masks "
        "of CamVid's train photographs. Give --segmenter deeplab-camvid (or the method "
        "deeplab-camvid+netvlad-sd-camvid) to evaluate it.",
    },
}


def camvid_train_photos(camvid: Path) -> list[Path]:
    table = read_dataset(camvid, format="camvid")
    return list(table.subset(table.column("split") == "train").absolute("path"))


def inputs(photos: list[Path], modality: str, segmenter: SegmentationModel | None):
    """Batches of the network's input at :data:`IMAGE_SIZE`: photographs, or the
    colour-coded masks ``segmenter`` predicts for them."""
    for chunk in image_chunks(photos, 32):
        if modality == "segmentation":
            assert segmenter is not None
            chunk = colour_coded_masks(segmenter, chunk)
        yield image_batch(chunk, IMAGE_SIZE, modality)


def fit_network(photos: list[Path], modality: str) -> tuple[PlaceRecognitionNet, dict]:
    """The ImageNet network with NetVLAD centroids fitted on the CamVid inputs."""
    net = build_place_recognition_net("mobilenet_v2", "imagenet", num_clusters=NUM_CLUSTERS)
    segmenter = load(SEGMENTER) if modality == "segmentation" else None
    assert segmenter is None or isinstance(segmenter, SegmentationModel)
    start = time.perf_counter()
    features = sample_local_features(
        net.backbone, inputs(photos, modality, segmenter), per_image=100, seed=SEED
    )
    net.netvlad.initialise(kmeans_centroids(features, NUM_CLUSTERS, seed=SEED), features)
    recipe = {
        "backbone": "mobilenet_v2",
        "pretrained": "imagenet",
        "num_clusters": NUM_CLUSTERS,
        "image_size": list(IMAGE_SIZE),
        "centroid_images": f"CamVid train, {len(photos)} photographs"
        + (f", masks by {SEGMENTER}" if segmenter else ""),
        "centroid_features": len(features),
        "features_per_image": 100,
        "seed": SEED,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    return net.eval(), recipe


def real_recall(method: str, vpr: Path, work: Path) -> dict[str, float]:
    """Recall@1/5/10 of a ``semloc evaluate`` method on every query of SPED and Corridor."""
    metrics = {}
    for dataset in SETS:
        out = work / "real-eval" / method / dataset
        argv = ["evaluate", "--data", str(vpr / dataset), "--methods", method]
        if semloc_main([*argv, "--out", str(out)]) != 0:
            raise SystemExit(f"semloc evaluate of {method} on {dataset} failed")
        report = json.loads((out / "report.json").read_text())
        recall = report["methods"][method]["recall@n"]
        metrics |= {f"{dataset}/recall@{n}": round(recall[str(n)], 4) for n in (1, 5, 10)}
        metrics[f"{dataset}/queries"] = report["scored_queries"]
    return metrics


def add_segmenter_recall(vpr: Path, work: Path) -> None:
    """Put the recall of ``deeplab-camvid``'s own Eq. 3.1 descriptor in its card."""
    card_file = CARDS_DIR / f"{SEGMENTER}.yaml"
    data = read_yaml(card_file, "model card")
    metrics = {k: v for k, v in data["metrics"].items() if not k.startswith(SETS)}
    data["metrics"] = metrics | real_recall(SEGMENTER, vpr, work)
    write_yaml(card_file, data)


def card(name: str, bundle: Path, recipe: dict, metrics: dict) -> dict[str, Any]:
    return {
        "name": name,
        "task": "place_recognition",
        "description": MODELS[name]["description"],
        "data": {
            "dataset": "CamVid train photographs (centroids only); scored on VPR-Bench SPED "
            "(607 queries) and Corridor (111)",
            "generate": "not generated: place CamVid and the VPR-Bench sets under "
            "$SEMLOC_SHARED_DATA",
        },
        "training": {
            "steps": ["no triplet training: NetVLAD centroids by k-means, then export"],
            "builder": "scripts/build_real_zoo.py",
            "recipe": recipe,
            "hardware": f"{os.cpu_count()} CPU cores",
        },
        "metrics": metrics,
        **bundle_fields(bundle, "semloc zoo bundle, float16 weights"),
        "license": "Apache-2.0 (code); MobileNetV2 ImageNet weights: torchvision's BSD-3-Clause",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    shared = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--camvid", type=Path, default=shared / "camvid")
    parser.add_argument("--vpr", type=Path, default=shared / "vpr")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "zoo-build")
    args = parser.parse_args()
    photos = camvid_train_photos(args.camvid.resolve())
    for name, model in MODELS.items():
        net, recipe = fit_network(photos, model["modality"])
        bundle = REPO_ZOO / "bundles" / name
        export_network(
            net,
            bundle,
            name=name,
            modality=model["modality"],
            image_size=IMAGE_SIZE,
            training={"model": recipe, "data": {"image_size": list(IMAGE_SIZE)}},
            source={"builder": "scripts/build_real_zoo.py"},
            dtype="float16",
        )
        card_file = CARDS_DIR / f"{name}.yaml"
        write_yaml(card_file, card(name, bundle, recipe, {}))  # so that evaluate finds it
        method = f"{SEGMENTER}+{name}" if model["modality"] == "segmentation" else name
        metrics = real_recall(method, args.vpr.resolve(), args.work.resolve())
        write_yaml(card_file, card(name, bundle, recipe, metrics))
        print(f"{name}: " + ", ".join(f"{k} {v}" for k, v in metrics.items()))
    add_segmenter_recall(args.vpr.resolve(), args.work.resolve())
    return 0


if __name__ == "__main__":
    sys.exit(main())
