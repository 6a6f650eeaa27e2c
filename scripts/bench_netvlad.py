"""NetVLAD on SynthTown `small`: untrained vs trained LD / SD vs the hand-crafted SD.

On the test split (all conditions pooled, and per condition) it reports Recall@1/5/10
and Top-1 recall@25m of:
- ``untrained_random`` / ``untrained_imagenet``: the backbone with random or ImageNet
  weights and k-means NetVLAD centroids, no triplet training;
- ``ld_trained``: `semloc fit --config configs/netvlad/synthtown_rgb.yaml`, best epoch;
- ``sd_trained_gt_masks``: the same on colour-coded ground-truth masks (synthtown_seg);
- ``sd_handcrafted_gt``: the class-ratio pyramid (Eq. 3.1) of the ground-truth labels.
Throughput on this machine: descriptor extraction images/s, training tuples/s and
the share of training time spent refreshing the mining cache.

Writes benchmarks/results/netvlad_synthtown_small.json.
Usage: python scripts/bench_netvlad.py [--epochs N] [--work DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from semloc.cli import main as semloc_main
from semloc.data.datamodule import GeoDataModule
from semloc.descriptors.baselines import describe_table
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.reporting.tensorboard import logged_scalars
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import exact_search
from semloc.tasks.place_recognition import PlaceRecognitionModule
from semloc.training.mining import compute_descriptors

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {"ld_trained": "synthtown_rgb", "sd_trained_gt_masks": "synthtown_seg"}
MODALITY = {"ld_trained": "rgb", "sd_trained_gt_masks": "segmentation"}
IMAGE_SIZE = (120, 160)
K = 10


def summarise(ranked: np.ndarray, database, queries) -> dict:
    """Recall@1/5/10 and Top-1 recall@25m, pooled and per condition."""
    result = evaluate(ranked, queries, database, radius_m=25.0, ns=(1, 5, 10), ds=(25,))

    def pick(r: dict) -> dict:
        return {
            "recall@1": r["recall@N"][1],
            "recall@5": r["recall@N"][5],
            "recall@10": r["recall@N"][10],
            "top1_recall@25m": r["top1_recall@D"][25],
        }

    return {
        **pick(result),
        "per_condition": {c: pick(r) for c, r in result["per_condition"].items()},
    }


def evaluate_net(module: PlaceRecognitionModule, dm: GeoDataModule) -> tuple[dict, float]:
    """Metrics of a model on the test split and its extraction speed (images/s)."""
    database, queries = dm.split("test")
    start = time.perf_counter()
    db = compute_descriptors(module.net, dm.loader(database)).numpy()
    q = compute_descriptors(module.net, dm.loader(queries)).numpy()
    speed = (len(db) + len(q)) / (time.perf_counter() - start)
    return summarise(exact_search(q, db, k=K).indices, database, queries), speed


def datamodule(data: Path, modality: str) -> GeoDataModule:
    dm = GeoDataModule(str(data), modality=modality, image_size=IMAGE_SIZE, eval_batch_size=64)
    dm.setup()
    return dm


def untrained(data: Path, pretrained: str | None) -> dict:
    dm = datamodule(data, "rgb")
    module = PlaceRecognitionModule(backbone="mobilenet_v2", pretrained=pretrained)
    module.initialise_centroids(dm)
    return evaluate_net(module, dm)[0]


def train(name: str, data: Path, work: Path, epochs: int) -> tuple[Path, Path]:
    """Run `semloc fit` for one config; return (best checkpoint, TensorBoard run folder)."""
    cfg = CONFIGS[name]
    runs = work / name
    code = semloc_main(
        [
            "fit",
            "--config",
            str(REPO / "configs" / "netvlad" / f"{cfg}.yaml"),
            f"--data.root={data}",
            f"--trainer.max_epochs={epochs}",
            f"--trainer.default_root_dir={runs}",
            f"--trainer.logger.init_args.save_dir={runs}",
            "--trainer.logger.init_args.version=0",
            f"--model.init_args.centroids_cache={runs / 'centroids.pt'}",
        ]
    )
    if code != 0:
        raise SystemExit(f"semloc fit {cfg} failed with exit code {code}")
    run_dir = runs / cfg / "version_0"
    return next((run_dir / "checkpoints").glob("best-*.ckpt")), run_dir


def throughput_from_logs(run_dir: Path) -> dict:
    """Training tuples/s (excluding cache refreshes) and the cache-refresh share of epoch time."""
    logged = logged_scalars(run_dir)

    def total(tag: str) -> float:
        return sum(value for _, value in logged[tag])

    epoch_s, refresh_s, tuples = (
        total("train/epoch_s"),
        total("train/cache_refresh_s"),
        total("train/tuples"),
    )
    return {
        "train_tuples_per_s": tuples / (epoch_s - refresh_s),
        "cache_refresh_share": refresh_s / epoch_s,
        "train_epoch_s_mean": epoch_s / len(logged["train/epoch_s"]),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--data", default=str(REPO / "runs" / "data" / "synthtown-small-seed0"))
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-netvlad"))
    parser.add_argument(
        "--out", default=str(REPO / "benchmarks/results/netvlad_synthtown_small.json")
    )
    args = parser.parse_args()
    data, work = Path(args.data), Path(args.work)
    if not (data / "manifest.csv").is_file():
        from semloc.data.synthtown import generate

        generate("small", data, seed=0)

    methods = {
        "untrained_random": untrained(data, None),
        "untrained_imagenet": untrained(data, "imagenet"),
    }
    throughput: dict = {}
    for name in CONFIGS:
        best, run_dir = train(name, data, work, args.epochs)
        module = PlaceRecognitionModule.load_from_checkpoint(best, map_location="cpu")
        methods[name], speed = evaluate_net(module, datamodule(data, MODALITY[name]))
        if name == "ld_trained":
            throughput = {"embed_images_per_s": speed, **throughput_from_logs(run_dir)}
    dm = datamodule(data, "rgb")
    database, queries = dm.split("test")
    sd = exact_search(
        describe_table(queries, "sd_handcrafted_gt"),
        describe_table(database, "sd_handcrafted_gt"),
        k=K,
    )
    methods["sd_handcrafted_gt"] = summarise(sd.indices, database, queries)

    payload = {
        "cpu": cpu_record(),
        "benchmark": "netvlad_synthtown_small",
        "command": " ".join(["python", *sys.argv]),
        "split": "test",
        "backbone": "mobilenet_v2",
        "image_size": list(IMAGE_SIZE),
        "epochs": args.epochs,
        "n_test_queries": len(queries),
        "n_test_database": len(database),
        "methods": {
            k: {m: v for m, v in r.items() if m != "per_condition"} for k, r in methods.items()
        },
        "per_condition": {k: r["per_condition"] for k, r in methods.items()},
        "throughput": throughput,
    }
    write_json_atomic(args.out, payload)
    print(f"{'method':<22}{'R@1':>8}{'R@5':>8}{'R@10':>8}{'top1@25m':>10}")
    for name, m in payload["methods"].items():
        print(
            f"{name:<22}{m['recall@1']:>8.3f}{m['recall@5']:>8.3f}{m['recall@10']:>8.3f}"
            f"{m['top1_recall@25m']:>10.3f}"
        )
    print(f"throughput: {throughput} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
