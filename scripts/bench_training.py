"""Training throughput: the thesis's training step against the fast path, in one run.

    python scripts/bench_training.py [--epochs 2] [--work runs/bench-training] [--only NAME...]

Each variant trains LD-VL on SynthTown ``small`` (``configs/netvlad/synthtown_rgb.yaml``:
MobileNetV2 + NetVLAD 64 at 120x160, trainable from stage5, 4 tuples of 10 negatives a
step, seed 0) for the same ``--epochs`` with ``semloc fit``, differing only in:

- ``old``: the thesis's step: every image of every tuple decoded and run through the
  whole network, contiguous tensors, the cache refreshed every 1000 queries only;
- one variant per change, each alone on top of ``old``: ``distinct`` (each distinct
  image of a step run once), ``frozen_cache`` (the frozen layers' output, stem..stage4,
  kept per image), ``skip_easy`` (tuples with zero loss on the mining cache left out of
  the step), ``channels_last`` (network and inputs channels-last), ``refresh_each_epoch``
  (the cache also recomputed at every epoch start);
- ``new``: all of them, the library's defaults.

Tuples/s: training tuples over training seconds (``train/tuples`` / ``train/epoch_s``,
summed over the epochs: decoding, forward, backward and the mining-cache refreshes;
validation excluded), and the validation Recall@1/5 of the last epoch. A variant whose
TensorBoard events exist in ``--work`` is not trained again, so ``--only`` can train the
variants a few at a time (the JSON is written once ``old`` and ``new`` are there; the
variants not trained yet are listed as ``not_measured``). ``trainable_step_ms``
times one forward+backward+SGD step of the trainable part alone (35 cached prefix
outputs, the median distinct images of a step) in fp32 and channels-last, and under bf16
autocast on a CPU with native bf16 (elsewhere bf16 is refused, and the refusal recorded).
Writes this CPU's entry of benchmarks/results/training.json (keyed by CPU: the other
CPUs' entries are kept).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
import yaml

from semloc.cli import main as semloc_main
from semloc.hardware import cpu_record, this_cpu, write_per_cpu
from semloc.models.inference_plan import chosen_plan
from semloc.reporting.tensorboard import logged_scalars
from semloc.tasks.place_recognition import PlaceRecognitionModule

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "netvlad" / "synthtown_rgb.yaml"
CACHE_MB = 2048
OLD = {
    "distinct_images": False,
    "frozen_cache_mb": 0,
    "skip_easy_tuples": False,
    "channels_last": False,
    "refresh_each_epoch": False,
}
CHANGES = {
    "distinct": {"distinct_images": True},
    "frozen_cache": {"frozen_cache_mb": CACHE_MB},
    "skip_easy": {"skip_easy_tuples": True},
    "channels_last": {"channels_last": True},
    "refresh_each_epoch": {"refresh_each_epoch": True},
}
VARIANTS = {
    "old": OLD,
    **{name: {**OLD, **change} for name, change in CHANGES.items()},
    "new": {key: value for change in CHANGES.values() for key, value in change.items()},
}
STEP_IMAGES = 35


def train(name: str, settings: dict, work: Path, epochs: int) -> Path:
    """The TensorBoard run folder of variant ``name`` (trained unless it exists)."""
    run = work / name / "version_0"
    if any(run.glob("events.out.tfevents.*")):
        return run
    args = ["fit", "--config", str(CONFIG), f"--trainer.max_epochs={epochs}"]
    args += [f"--trainer.default_root_dir={work / name}"]
    logger = "--trainer.logger.init_args"
    args += [f"{logger}.save_dir={work}", f"{logger}.name={name}", f"{logger}.version=0"]
    args += [f"--model.init_args.{key}={value}" for key, value in settings.items()]
    args += [f"--model.init_args.centroids_cache={work / 'centroids.pt'}"]
    if semloc_main(args) != 0:
        raise SystemExit(f"training variant {name} failed")
    return run


def scalars(run: Path) -> dict[str, list[float]]:
    return {tag: [v for _, v in events] for tag, events in logged_scalars(run).items()}


def summary(run: Path) -> dict[str, float]:
    logged = scalars(run)
    seconds, tuples = sum(logged["train/epoch_s"]), sum(logged["train/tuples"])
    return {
        "tuples_per_s": round(tuples / seconds, 3),
        "train_s": round(seconds, 1),
        "tuples": int(tuples),
        "cache_refresh_s": round(sum(logged.get("train/cache_refresh_s", [0.0])), 1),
        "skipped_tuples": int(sum(logged.get("train/skipped_tuples", [0.0]))),
        "val_recall@1": round(logged["val/recall@1"][-1], 4),
        "val_recall@5": round(logged["val/recall@5"][-1], 4),
    }


def config_module() -> PlaceRecognitionModule:
    """The config's network (contiguous, NetVLAD not initialised)."""
    settings = yaml.safe_load(CONFIG.read_text())["model"]["init_args"]
    keep = ("backbone", "pretrained", "trainable_from", "num_clusters")
    return PlaceRecognitionModule(
        **{k: settings[k] for k in keep}, allow_uninitialised=True, channels_last=False
    )


def choose_mining_plan() -> str:
    """The inference plan of the mining cache and validation, chosen (and cached for this
    machine) before any variant is timed, so that none pays the one-off calibration."""
    return chosen_plan(config_module().net, torch.rand(1, 3, 120, 160), "fp32").name


def trainable_step_ms(repeats: int = 6) -> dict[str, float | str]:
    """Median ms of one forward+backward+SGD step of the trainable part (stage5..NetVLAD)
    on :data:`STEP_IMAGES` cached prefix outputs, per memory format and precision."""
    module = config_module()
    net, backbone = module.net.train(), module.net.backbone
    with torch.no_grad():
        prefix = backbone.frozen_prefix(torch.rand(STEP_IMAGES, 3, 120, 160))
    optimiser = torch.optim.SGD([p for p in net.parameters() if p.requires_grad], lr=1e-4)

    def step(inputs: torch.Tensor, bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = net.head(backbone.trainable_suffix(inputs)).float()
        loss = (out[:4] - out[4:8]).pow(2).sum()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    times: dict[str, float | str] = {}
    cases = [
        ("fp32", torch.contiguous_format, False),
        ("fp32_channels_last", torch.channels_last, False),
    ]
    if this_cpu().native_bf16:
        cases += [
            ("bf16", torch.contiguous_format, True),
            ("bf16_channels_last", torch.channels_last, True),
        ]
    else:
        times["bf16"] = f"not measured: no native bf16 on {this_cpu().describe()}"
    for name, layout, bf16 in cases:
        net.to(memory_format=layout)
        inputs = prefix.contiguous(memory_format=layout)
        step(inputs, bf16)  # warm-up
        seconds = []
        for _ in range(repeats):
            start = time.perf_counter()
            step(inputs, bf16)
            seconds.append(time.perf_counter() - start)
        times[name] = round(1000 * statistics.median(seconds), 1)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "bench-training")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/training.json")
    parser.add_argument("--only", nargs="+", choices=list(VARIANTS), help="train these now")
    args = parser.parse_args()
    cpu = cpu_record()
    print(f"mining and validation run: {choose_mining_plan()}")
    for name in args.only or VARIANTS:
        train(name, VARIANTS[name], args.work, args.epochs)
    trained = [n for n in VARIANTS if any((args.work / n).glob("version_0/events.*"))]
    if not {"old", "new"} <= set(trained):
        print(f"old and new are needed; trained so far: {' '.join(trained)}; nothing written")
        return 0
    results = {}
    for name in trained:
        results[name] = {**summary(train(name, VARIANTS[name], args.work, args.epochs))}
        results[name].update(VARIANTS[name])
        print(f"{name:<14} {results[name]}")
    old = results["old"]
    steps = trainable_step_ms()
    print(f"trainable step (ms): {steps}")
    payload = {
        "cpu": cpu,
        "command": " ".join(["python", *sys.argv]),
        "config": str(CONFIG.relative_to(REPO)),
        "epochs": args.epochs,
        "old": old,
        "new": results["new"],
        "changes": {k: v for k, v in results.items() if k not in ("old", "new")},
        "not_measured": [n for n in VARIANTS if n not in results],
        "skipped_tuples": results["new"]["skipped_tuples"],
        "trainable_step_ms": steps,
        "speedup_vs_old": {
            k: round(v["tuples_per_s"] / old["tuples_per_s"], 2) for k, v in results.items()
        },
        "recall@1_change_vs_old": {
            k: round(v["val_recall@1"] - old["val_recall@1"], 4) for k, v in results.items()
        },
    }
    key = write_per_cpu(args.out, "training", payload)
    print(f"speed-up vs old: {payload['speedup_vs_old']} -> {args.out} [{key}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
