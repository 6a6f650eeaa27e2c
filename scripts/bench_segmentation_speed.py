"""Segmentation step speed and teacher mIoU per output stride, ASPP rates, precision and
memory format (issue "Semantics that pay", section 1).

1. Step time: one DeepLabV3+ training step (forward, cross-entropy, backward, AdamW) at
   SynthTown's 120x160, batch 8, for each encoder and each choice: output stride 16 with
   smp's ASPP rates 12/24/36 (what semloc used), 16 with rates that follow the input
   (``atrous_rates: auto``, here 1/3/4), 8 with auto rates (3/5/8); each in fp32, fp32
   channels-last and bf16 autocast channels-last. Median of ``--steps`` after two
   warm-up steps; random weights (the speed does not depend on them).
2. Teacher mIoU: the SynthTown source-city teacher (``configs/segmentation/
   synthtown_source.yaml``, MobileNetV2 ImageNet) trained ``--epochs`` epochs with each
   network choice, mIoU per condition on the target's held-out test-split images
   (<= ``--per-condition`` per condition; ground truth only measures), wall time.

Writes the key ``step_configs`` of benchmarks/results/segmentation.json (other keys kept).
Usage: python scripts/bench_segmentation_speed.py [--epochs 16] [--steps 8]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from bench_segmentation import REPO, fit, load, per_condition_miou
from bench_self_training import held_out

from semloc.data.readers import read_dataset
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.tasks.segmentation import SegmentationModule

SIZE, BATCH = (120, 160), 8
NETWORKS = {  # name -> SegmentationModule arguments
    "os16_smp_rates": {"output_stride": 16, "atrous_rates": None},
    "os16_auto_rates": {"output_stride": 16, "atrous_rates": "auto"},
    "os8_auto_rates": {"output_stride": 8, "atrous_rates": "auto"},
}
FORMATS = {  # name -> (bf16 autocast, channels_last)
    "fp32": (False, False),
    "fp32_channels_last": (False, True),
    "bf16_channels_last": (True, True),
}
TEACHERS = {  # name -> (network, channels_last, trainer precision)
    "os16_smp_rates_fp32": ("os16_smp_rates", False, "32-true"),
    "os16_auto_rates_channels_last": ("os16_auto_rates", True, "32-true"),
    "os8_auto_rates_channels_last": ("os8_auto_rates", True, "32-true"),
}


def step_ms(encoder: str, network: dict, bf16: bool, channels_last: bool, steps: int) -> float:
    """Median milliseconds of one training step of this network and format."""
    torch.manual_seed(0)
    module = SegmentationModule(
        encoder=encoder, encoder_weights=None, channels_last=channels_last, **network
    )
    optimiser = torch.optim.AdamW(module.parameters(), lr=1e-3)
    images = torch.rand(BATCH, 3, *SIZE)
    labels = torch.randint(0, module.hparams.num_classes, (BATCH, *SIZE))
    times = []
    for _ in range(steps + 2):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits = module(images)
        loss = module.loss(logits.float(), labels)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times[2:])


def step_table(steps: int) -> dict:
    table: dict = {}
    for encoder in ("mobilenet_v2", "resnet18"):
        rows = table[encoder] = {}
        for net_name, network in NETWORKS.items():
            for fmt_name, (bf16, channels_last) in FORMATS.items():
                ms = step_ms(encoder, network, bf16, channels_last, steps)
                rows[f"{net_name}/{fmt_name}"] = {"step_ms": round(ms, 1)}
                print(f"{encoder} {net_name} {fmt_name}: {ms:.0f} ms/step", flush=True)
        base = rows["os16_smp_rates/fp32"]["step_ms"]
        for row in rows.values():
            row["speedup"] = round(base / row["step_ms"], 2)
    return table


def teacher_table(epochs: int, per_condition: int) -> dict:
    data_dir = REPO / "runs" / "data" / "synthtown-small-seed0"
    if not (data_dir / "manifest.csv").is_file():
        from semloc.data.synthtown import generate

        generate("small", data_dir, seed=0)
    evaluation = held_out(read_dataset(data_dir))
    work = REPO / "runs" / "bench-segmentation-speed"
    results = {}
    for name, (network, channels_last, precision) in TEACHERS.items():
        rates = NETWORKS[network]["atrous_rates"]
        ckpt, wall = fit(
            "synthtown_source",
            data_dir / "source-city",
            work / name,
            epochs,
            f"--model.init_args.output_stride={NETWORKS[network]['output_stride']}",
            f"--model.init_args.atrous_rates={rates or 'null'}",
            f"--model.init_args.channels_last={str(channels_last).lower()}",
            f"--trainer.precision={precision}",
        )
        miou = per_condition_miou(load(ckpt), evaluation, SIZE, per_condition)
        mean = sum(miou.values()) / len(miou)
        results[name] = {"mean_miou": round(mean, 4), "per_condition": miou, "wall_s": round(wall)}
        print(f"teacher {name}: mean mIoU {mean:.3f}, {wall:.0f} s", flush=True)
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=16, help="teacher epochs")
    parser.add_argument("--steps", type=int, default=8, help="timed steps per choice")
    parser.add_argument("--per-condition", type=int, default=30)
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/segmentation.json"))
    args = parser.parse_args()
    record = {
        "cpu": cpu_record(),
        "command": "python scripts/bench_segmentation_speed.py " + " ".join(sys.argv[1:]),
        "image_size": list(SIZE),
        "batch_size": BATCH,
        "threads": torch.get_num_threads(),
        "step": step_table(args.steps),
        "teacher_epochs": args.epochs,
        "teacher": teacher_table(args.epochs, args.per_condition),
    }
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.is_file() else {}
    results["step_configs"] = record
    write_json_atomic(out, results)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
