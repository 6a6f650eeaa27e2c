"""What one training step and one extracted image cost, per image, for each aggregator and
loss on this CPU (issue 29 §2).

    flock /tmp/semloc.lock python scripts/bench_aggregators.py [--repeats 3]

The networks are those of ``configs/netvlad/synthtown_rgb{,_gem,_mixvpr,_boq}.yaml``
(MobileNetV2 from ImageNet, trainable from stage5, 120 x 160 SynthTown `small` images),
their ``model.init_args`` read from the configs. A training step is forward + loss +
backward + SGD step on one batch of real training images:

- ``triplet``: the thesis's batch of 4 tuples of a query, a positive and 10 negatives (48
  images, Eq. 3.4; the library's fast path runs each distinct image once and caches the
  frozen layers, which this plain step does not, and mining adds a cache refresh: one
  extraction pass of the training split every ``cache_refresh`` queries and every epoch);
- ``multi_similarity``: 8 places x 4 images (32 images), pairs mined in the batch.

Extraction is the library's inference path (:func:`semloc.training.mining.
compute_descriptors`: the BatchNorm-folded, channels-last copy) over 64 images. Each time
is the median of ``--repeats`` after one warm-up. Writes the ``step_costs`` entry of
benchmarks/results/aggregators.json (other entries are kept).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from functools import partial
from pathlib import Path
from typing import Any

import torch
from jsonargparse import get_loader

from semloc.data.datamodule import GeoDataModule
from semloc.fit.lightning_cli import config_files
from semloc.io import write_json_atomic
from semloc.tasks.place_recognition import PlaceRecognitionModule
from semloc.training.losses import multi_similarity_loss, triplet_ranking_loss
from semloc.training.mining import compute_descriptors

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "aggregators.json"
COMMAND = "flock /tmp/semloc.lock python scripts/bench_aggregators.py"
CONFIGS = {
    "netvlad": "synthtown_rgb.yaml",
    "gem": "synthtown_rgb_gem.yaml",
    "mixvpr": "synthtown_rgb_mixvpr.yaml",
    "boq": "synthtown_rgb_boq.yaml",
}
TUPLES, NEGATIVES = 4, 10
PLACES, PER_PLACE = 8, 4


def cpu() -> dict[str, Any]:
    """The machine the numbers come from."""
    lines = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("Model name")), "")
    return {
        "lscpu_model_name": model or platform.processor(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "cores": os.cpu_count(),
    }


def model_arguments(config: str) -> dict[str, Any]:
    """``model.init_args`` of a config, its bases merged in order (later files win)."""
    merged: dict[str, Any] = {}
    for path in config_files(REPO / "configs" / "netvlad" / config):
        content = get_loader("yaml")(path.read_text())  # as LightningCLI reads it
        merged.update((content.get("model") or {}).get("init_args") or {})
    merged.pop("centroids_cache", None)
    return merged


def median_seconds(run, repeats: int) -> float:
    run()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def step_seconds(module: PlaceRecognitionModule, images: torch.Tensor, loss: str, repeats: int):
    net = module.net
    net.train()
    optimiser = torch.optim.SGD([p for p in net.parameters() if p.requires_grad], lr=1e-6)
    batch = images.contiguous(memory_format=module.memory_format)

    def step() -> None:
        optimiser.zero_grad()
        out = net(batch)
        if loss == "triplet":
            b = TUPLES
            value = triplet_ranking_loss(
                out[:b], out[b : 2 * b], out[2 * b :].view(b, NEGATIVES, -1)
            )
        else:
            labels = torch.arange(PLACES).repeat_interleave(PER_PLACE)
            value = multi_similarity_loss(out, labels)
        value.backward()
        optimiser.step()

    return median_seconds(step, repeats)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", default=str(REPO / "runs/data/synthtown-small-seed0"))
    args = parser.parse_args()
    torch.manual_seed(0)
    dm = GeoDataModule(args.data, image_size=(120, 160))
    dm.setup("fit")
    database, _ = dm.split("train")
    data = dm.dataset(database)
    images = torch.stack([data[i]["image"] for i in range(TUPLES * (2 + NEGATIVES))])
    extract = [{"image": images[:32]}, {"image": images[32:48].repeat(2, 1, 1, 1)}]
    costs: dict[str, Any] = {}
    for name, config in CONFIGS.items():
        arguments = model_arguments(config)
        arguments.update(allow_uninitialised=True)  # random centroids cost what fitted ones do
        module = PlaceRecognitionModule(**arguments)
        entry: dict[str, Any] = {
            "config": f"configs/netvlad/{config}",
            "dim": module.net.descriptor_dim,
        }
        for loss, count in (
            ("triplet", TUPLES * (2 + NEGATIVES)),
            ("multi_similarity", PLACES * PER_PLACE),
        ):
            seconds = step_seconds(module, images[:count], loss, args.repeats)
            entry[f"{loss}_step"] = {
                "images": count,
                "ms_per_step": round(1000 * seconds, 1),
                "ms_per_image": round(1000 * seconds / count, 2),
            }
        seconds = median_seconds(partial(compute_descriptors, module.net, extract), args.repeats)
        entry["extract"] = {"images": 64, "images_per_s": round(64 / seconds, 1)}
        costs[name] = entry
        print(name, json.dumps(entry))
    results = json.loads(RESULTS.read_text()) if RESULTS.is_file() else {}
    results["step_costs"] = {
        "command": COMMAND,
        "cpu": cpu(),
        "note": "plain steps (no distinct-image or frozen-prefix shortcuts), 120x160, "
        "median of --repeats after a warm-up; alone on the machine under the shared lock",
        "aggregators": costs,
    }
    write_json_atomic(RESULTS, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
