"""`semloc extract` speed: the plain network against the inference path chosen for the CPU.

One run, one checkpoint, one dataset (SynthTown ``small``, every image of every
traversal, MobileNetV2 + NetVLAD at 120x160): each variant writes its stores with
:func:`semloc.tasks.extract.extract_store` and is timed end to end (decoding,
forward passes, store writing), best of ``--repeats``:

- ``old``: the plain network, whole batches (``optimised=False``), fp32;
- ``new``: the inference path chosen for this CPU
  (:func:`semloc.models.inference.inference_runner`: calibrated once, cached), fp32;
- ``new_bf16``: the same under bf16 autocast (``--precision bf16``), only on a CPU with
  native bf16 (elsewhere it is refused, and the refusal is recorded).

Beside the speed:

- the largest absolute difference of every variant's descriptors from the old path
  (the fp32 path must be identical up to float rounding);
- Recall@1/5/10 on the test split (all query conditions against the overcast
  reference), so a faster variant that moves the ranking shows by how much;
- ``calibration``: the plan chosen, what choosing it took, and the timings it was chosen
  from (a fresh ``$SEMLOC_HOME`` in ``--work``, so this run measures it; 0 s when the
  checkpoint's fit of this run already chose it, as its mining cache runs the same network);
- ``changes``: forward passes alone (no decoding, no store), every candidate plan on
  batches of 64, so each change's share shows, with the chosen plan against plain;
  ``bound``: the forward pass's GFLOP/s against the CPU's measured fp32 matmul peak;
  ``store_write_ms_per_row``: the store writer alone, with the old progress policy
  (flush after every batch) and the new one (every few seconds);
  ``segmentation_images_per_s``: DeepLabV3+ forward passes, plain and through the path
  chosen for it (`segment predict`); ``loader_workers``: the new fp32 extraction with 0,
  1 and 2 DataLoader workers.

The checkpoint is a short ``semloc fit`` of configs/netvlad/synthtown_rgb.yaml
(``--train-batches`` steps): speed does not depend on how long it trained.

Writes this CPU's entry of benchmarks/results/extract.json (keyed by CPU: the other
CPUs' entries are kept).
Usage: python scripts/bench_extract.py [--repeats N] [--work DIR]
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
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from semloc.cli import main as semloc_main
from semloc.data.datamodule import GeoDataModule
from semloc.data.descriptor_store import PROGRESS_EVERY_S, DescriptorStore, DescriptorStoreWriter
from semloc.data.loading import resolve_workers
from semloc.errors import SemlocInputError
from semloc.hardware import cpu_record, require_native_bf16, write_per_cpu
from semloc.models.inference import inference_runner
from semloc.models.inference_plan import (
    CPU_CANDIDATES,
    PLAIN,
    InferencePlan,
    cache_path,
    chosen_plan,
    plan_key,
    read_cache,
)
from semloc.models.segmentation import build_deeplabv3plus
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import exact_search
from semloc.tasks.extract import extract_store
from semloc.tasks.place_recognition import PlaceRecognitionModule

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "netvlad" / "synthtown_rgb.yaml"
DATABASE = "overcast-reference"
SIZE = (120, 160)
BATCH = 64  # images per extraction batch
# name: (precision, optimised)
VARIANTS = {"old": ("fp32", False), "new": ("fp32", True), "new_bf16": ("bf16", True)}


def checkpoint(data: Path, work: Path, train_batches: int) -> Path:
    """A short `semloc fit` (one epoch of ``train_batches`` steps); its last checkpoint."""
    runs = work / "fit"
    last = runs / "synthtown_rgb" / "version_0" / "checkpoints" / "last.ckpt"
    if last.is_file():
        return last
    code = semloc_main(
        [
            "fit",
            "--config",
            str(CONFIG),
            f"--data.root={data}",
            "--trainer.max_epochs=1",
            f"--trainer.limit_train_batches={train_batches}",
            f"--trainer.default_root_dir={runs}",
            f"--trainer.logger.init_args.save_dir={runs}",
            "--trainer.logger.init_args.version=0",
            f"--model.init_args.centroids_cache={runs / 'centroids.pt'}",
        ]
    )
    if code != 0:
        raise SystemExit(f"semloc fit failed with exit code {code}")
    return last


def timed_extract(
    ckpt: Path, data: Path, out: Path, precision: str, optimised: bool, workers: int = 0
) -> float:
    """Seconds for a fresh extraction of every image (stores written from scratch)."""
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    extract_store(
        ckpt,
        data,
        out,
        batch_size=64,
        progress=False,
        precision=precision,  # type: ignore[arg-type]
        optimised=optimised,
        num_workers=workers,
    )
    return time.perf_counter() - start


def loader_workers(ckpt: Path, data: Path, work: Path, repeats: int) -> dict[str, float]:
    """Images/s of the optimised fp32 extraction with 0, 1 and 2 DataLoader workers: what
    ``num_workers: auto`` is chosen from (semloc.data.loading)."""
    speeds = {}
    for workers in (0, 1, 2):
        out = work / "stores" / f"workers{workers}"
        runs = [timed_extract(ckpt, data, out, "fp32", True, workers) for _ in range(repeats)]
        speeds[str(workers)] = round(len(descriptors(out)) / min(runs), 1)
    return speeds


def descriptors(out: Path) -> dict[str, np.ndarray]:
    """``{image path: descriptor}`` of every store in ``out``."""
    rows: dict[str, np.ndarray] = {}
    for npy in sorted(out.glob("*.npy")):
        store = DescriptorStore.open(npy)
        rows.update(zip(store.meta["paths"], np.asarray(store.vectors), strict=True))
    return rows


def test_recall(rows: dict[str, np.ndarray], data: Path) -> dict[str, float]:
    """Recall@1/5/10 of the test split's queries against its overcast reference."""
    dm = GeoDataModule(str(data), image_size=(120, 160))
    dm.setup()
    database, queries = dm.split("test")
    db = np.stack([rows[p] for p in database.paths()])
    q = np.stack([rows[p] for p in queries.paths()])
    ranked = exact_search(q, db, k=10).indices
    result = evaluate(ranked, queries, database, ns=(1, 5, 10))
    return {f"recall@{n}": result["recall@N"][n] for n in (1, 5, 10)}


def load_net(ckpt: Path) -> nn.Module:
    return PlaceRecognitionModule.load_from_checkpoint(ckpt, map_location="cpu").net.eval()


def calibration(ckpt: Path) -> dict:
    """The plan extraction will run, chosen now in this run's fresh ``$SEMLOC_HOME``: its
    name, the seconds the choice took and the timings it was made from."""
    net, sample = load_net(ckpt), torch.rand(BATCH, 3, *SIZE)
    start = time.perf_counter()
    plan = chosen_plan(net, sample, "fp32")
    seconds = time.perf_counter() - start
    entry = read_cache(cache_path())[plan_key(net, sample, "fp32")]
    return {"plan": plan.name, "seconds": round(seconds, 2), "pass_seconds": entry["seconds"]}


def timed_passes(network: nn.Module, plan: InferencePlan, images: torch.Tensor) -> float:
    start = time.perf_counter()
    for batch in images.split(BATCH):
        for chunk in plan.passes(batch):
            network(chunk)
    return time.perf_counter() - start


def forward_changes(ckpt: Path, repeats: int) -> dict[str, float]:
    """Images/s of the forward passes alone (512 random 120x160 images in batches of 64),
    for every candidate plan and channels-last alone, best of ``repeats`` interleaved."""
    net = load_net(ckpt)
    images = torch.rand(512, 3, *SIZE, generator=torch.Generator().manual_seed(0))
    plans = (*CPU_CANDIDATES, InferencePlan(channels_last=True))
    networks = {plan: plan.network(net) for plan in plans}
    best = dict.fromkeys(plans, float("inf"))
    with torch.no_grad():
        for plan in plans:
            timed_passes(networks[plan], plan, images[:BATCH])  # warm-up
        for _ in range(repeats):
            for plan in plans:
                best[plan] = min(best[plan], timed_passes(networks[plan], plan, images))
    return {plan.name: round(len(images) / seconds, 1) for plan, seconds in best.items()}


def gflop_per_image(ckpt: Path) -> float:
    """Forward-pass GFLOP of one 120x160 image (torch's FLOP counter: convolutions and
    matrix products)."""
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        load_net(ckpt)(torch.rand(1, 3, *SIZE))
    return counter.get_total_flops() / 1e9


def store_write_ms_per_row(work: Path, rows: int, dim: int, batch: int = 64) -> dict[str, float]:
    """Milliseconds per row of a resumable store write, progress recorded after every batch
    (the old policy) or every PROGRESS_EVERY_S seconds (the new one)."""
    vectors = np.random.default_rng(0).standard_normal((rows, dim), dtype=np.float32)
    meta = {
        **dict.fromkeys(("model_id", "model_hash", "modality", "traversal", "normalisation"), "-"),
        "paths": [str(i) for i in range(rows)],
    }
    speeds = {}
    for name, every in (("every batch", 0.0), (f"every {PROGRESS_EVERY_S:g} s", PROGRESS_EVERY_S)):
        target = work / "store-write" / "rows"
        shutil.rmtree(target.parent, ignore_errors=True)
        start = time.perf_counter()
        with DescriptorStoreWriter(target, rows, dim, meta, True, every) as writer:
            for chunk in np.array_split(vectors, -(-rows // batch)):
                writer.write(chunk)
        speeds[name] = round((time.perf_counter() - start) / rows * 1e3, 3)
    return speeds


def segmentation_forward(repeats: int) -> dict[str, float | str]:
    """Images/s of DeepLabV3+ (MobileNetV2 encoder, 11 classes, 120x160, 16 per call) as
    `semloc segment predict` runs it: the plain network against the path chosen for it."""
    net = build_deeplabv3plus(encoder="mobilenet_v2").eval()
    images = torch.rand(128, 3, *SIZE, generator=torch.Generator().manual_seed(0))
    plan = chosen_plan(net, images[:16], "fp32")
    speeds: dict[str, float | str] = {"chosen plan": plan.name}
    with torch.no_grad():
        for name, run in (("plain", net), ("chosen path", inference_runner(net))):
            run(images[:16])  # warm-up
            best = float("inf")
            for _ in range(repeats):
                start = time.perf_counter()
                for chunk in images.split(16):
                    run(chunk)
                best = min(best, time.perf_counter() - start)
            speeds[name] = round(len(images) / best, 1)
    return speeds


def bf16_refusal() -> str | None:
    """Why bf16 is not measured on this CPU (the line ``--precision bf16`` gives), or None."""
    try:
        require_native_bf16()
    except SemlocInputError as exc:
        return str(exc)
    return None


def bound(changes: dict[str, float], gflop: float, peak: float) -> dict:
    """The forward pass's GFLOP/s per plan against the measured fp32 matmul peak: how far
    from the arithmetic limit each path runs."""
    return {
        "forward_gflop_per_image": round(gflop, 3),
        "matmul_fp32_gflops": peak,
        "forward_gflops": {name: round(gflop * speed, 1) for name, speed in changes.items()},
        "fraction_of_matmul_peak": {
            name: round(gflop * speed / peak, 3) for name, speed in changes.items()
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--train-batches", type=int, default=20)
    parser.add_argument("--data", default=str(REPO / "runs" / "data" / "synthtown-small-seed0"))
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-extract"))
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/extract.json"))
    args = parser.parse_args()
    data, work = Path(args.data), Path(args.work)
    cpu = cpu_record()
    home = work / "semloc-home"  # the plans are chosen afresh in this run
    shutil.rmtree(home, ignore_errors=True)
    os.environ["SEMLOC_HOME"] = str(home)
    if not (data / "manifest.csv").is_file():
        from semloc.data.synthtown import generate

        generate("small", data, seed=0)
    ckpt = checkpoint(data, work, args.train_batches)
    calibrated = calibration(ckpt)
    print(f"chosen: {calibrated['plan']} ({calibrated['seconds']} s to choose)")

    refused = bf16_refusal()
    results: dict[str, dict] = {}
    reference: dict[str, np.ndarray] = {}
    for name, (precision, optimised) in VARIANTS.items():
        if precision == "bf16" and refused:
            results[name] = {"precision": precision, "refused": refused}
            continue
        out = work / "stores" / name
        seconds = min(
            timed_extract(ckpt, data, out, precision, optimised) for _ in range(args.repeats)
        )
        rows = descriptors(out)
        reference = reference or rows
        diff = max(float(np.abs(rows[p] - reference[p]).max()) for p in reference)
        results[name] = {
            "precision": precision,
            "optimised": optimised,
            "seconds": round(seconds, 2),
            "images_per_s": round(len(rows) / seconds, 1),
            "max_abs_diff_from_old": diff,
            "test": test_recall(rows, data),
        }
        print(f"{name:<20} {results[name]['images_per_s']:>7} images/s  diff {diff:.2e}")
    workers = loader_workers(ckpt, data, work, args.repeats)
    changes = forward_changes(ckpt, args.repeats)
    segmentation = segmentation_forward(args.repeats)
    dim = next(iter(reference.values())).shape[0]
    writes = store_write_ms_per_row(work, len(reference), dim)
    old = results["old"]["images_per_s"]
    speedup = {k: round(v["images_per_s"] / old, 2) for k, v in results.items() if "seconds" in v}
    chosen_vs_plain = round(changes[calibrated["plan"]] / changes[PLAIN.name], 2)
    entry = {
        "cpu": cpu,
        "command": " ".join(["python", *sys.argv]),
        "model": f"mobilenet_v2 + netvlad64, {SIZE[0]}x{SIZE[1]}, rgb, batch {BATCH}",
        "images": len(reference),
        "timing": f"best of {args.repeats} full extractions (decode + forward + store)",
        "calibration": calibrated,
        "variants": results,
        "speedup_vs_old": speedup,
        "targets": {
            "new_vs_old": speedup["new"],
            "new_at_least_2x_old": speedup["new"] >= 2,
            "chosen_forward_vs_plain": chosen_vs_plain,
            "chosen_never_below_plain": chosen_vs_plain >= 1,
        },
        "segmentation_images_per_s": segmentation,
        "loader_workers": {
            "images_per_s": workers,
            "what": "the new fp32 extraction with 0, 1, 2 DataLoader workers; the "
            f"variants above use 0; auto gives {resolve_workers('auto')} on this machine",
        },
        "store_write_ms_per_row": {**writes, "descriptor_dim": dim},
        "changes": {
            "images_per_s": changes,
            "chosen": calibrated["plan"],
            "timing": f"forward passes only, batches of {BATCH}, best of {args.repeats}",
        },
        "bound": bound(changes, gflop_per_image(ckpt), cpu["matmul_fp32_gflops"]),
    }
    key = write_per_cpu(args.out, "extract", entry)
    print(
        f"speed-up vs old: {speedup}, chosen forward {chosen_vs_plain}x plain -> {args.out} [{key}]"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
