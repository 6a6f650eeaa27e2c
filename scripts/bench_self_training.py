"""Weak supervision that improves the target: condition augmentation and class-balanced
self-training on SynthTown, against the thesis's image-level selection and an oracle.

1. Teacher on the labelled source city (the CamVid stand-in; thesis Section 3.2), once
   with the mild colour jitter semloc used so far (``augment: colour``) and once with
   the ``conditions`` preset (night-level darkening, fog, rain, snow, noise, blur).
2. The ``colour`` teacher (semloc's default augmentation) labels the target city's query
   traversals. (The first run of this script labelled with whichever teacher scored
   higher on the held-out images — a selection on them; it was ``colour``, the default,
   which is now fixed in :data:`LABELLER` so that no held-out score chooses anything.)
   Students, all with the same budget (``--student-epochs``) and the ``conditions`` augmentation:
   - ``retrained1`` / ``retrained2``: the thesis's Retrained-1 on the ~N most confident
     whole images per traversal (image-level selection, every pixel trusted, student
     from ImageNet), and Retrained-2 (+ the source images moved to the target horizon);
   - ``cbst_round1``: class-balanced pixel selection (each class's top ``keep``
     fraction of confident pixels, the rest void) over the train/val query images,
     student initialised from the teacher;
   - ``cbst_round2``: round 1's student re-labels, a new student starts from it;
   - ``cbst_daylight``: class-balanced labels of the daylight traversals only (overcast,
     sunny, long-term, streetview: the source city's light, where the teacher's labels
     are best), the student trained with the ``conditions`` augmentation, which darkens,
     fogs and snows them: can clean labels plus synthetic conditions teach the hard
     conditions better than the teacher's own labels of them?
   - ``cbst_daylight_round2``: that student re-labels every traversal (class-balanced),
     and a new student starts from it.
3. ``oracle``: the same budget on the same train/val query images with their
   ground-truth labels (SynthTown has them; used only to measure).

mIoU per condition on held-out test-split images (never used for training by any
model; at most ``--per-condition`` per condition, ground truth used only to measure).
Writes ``synthtown_weak`` maps into benchmarks/results/segmentation.json (the other
keys are kept) and the command beside them.

A model whose finished checkpoint an earlier run left in ``--work`` is kept, not trained
again (so an interrupted run resumes).

Usage: python scripts/bench_self_training.py [--preset small] [--teacher-epochs 20]
       [--student-epochs 8] [--keep 0.5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from bench_segmentation import REPO, fit, load, per_condition_miou

from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.weak import (
    adjust_dataset,
    build_retrain2,
    predict_masks,
    select_class_balanced,
    select_pseudo_labels,
    table_horizon,
)
from semloc.weak._common import random_split  # the thesis 75/25 split of a training set

SIZE = (120, 160)
LABELLER = "teacher_colour"  # the students' teacher, fixed: semloc's default augmentation
NOTES = (
    "Segmentation configs with atrous_rates: auto and channels_last: true. Students "
    "trained with the conditions augmentation; cbst_round1 and cbst_daylight start from "
    "the teacher, cbst_round2 / cbst_daylight_round2 from their labeller; retrained1/2 and "
    "the oracle from ImageNet. wall_s: this invocation only (finished models of an earlier "
    "run in --work are kept, not retrained)."
)
# the query traversals in the source city's daylight conditions
DAYLIGHT = ("overcast", "sunny", "long-term", "streetview")


def oracle_table(data: GeoImageTable, out: Path, seed: int) -> Path:
    """The train/val query images of the target with their ground-truth labels, split
    75/25 like the pseudo-labelled sets (a segmentation training set: roles query)."""
    rows = (data.column("role") == "query") & np.isin(data.column("split"), ["train", "val"])
    picked = data.subset(rows)
    table = picked.rebased(
        out,
        picked.absolute("path"),
        label_path=picked.absolute("label_path"),
        source_split=picked.column("split"),
        split=random_split(len(picked), 0.75, seed),
    )
    table.save(out / "manifest.csv")
    return out


def held_out(data: GeoImageTable) -> GeoImageTable:
    """Test-split images (database and queries): no model trains on them."""
    return data.subset(data.rows_of_split("test"))


def student(name: str, root: Path, work: Path, epochs: int, init: Path | None) -> Path:
    extra = ["--data.augment=conditions"]
    if init is not None:
        extra += [f"--model.init_args.init_checkpoint={init}"]
    ckpt, wall = fit("synthtown_retrain1", root, work / name, epochs, *extra)
    print(f"{name}: {wall:.0f} s")
    return ckpt


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small")
    parser.add_argument("--teacher-epochs", type=int, default=20)
    parser.add_argument("--student-epochs", type=int, default=8)
    parser.add_argument("--keep", type=float, default=0.5, help="CBST keep fraction")
    parser.add_argument("--per-traversal", type=int, default=40, help="thesis selection")
    parser.add_argument("--per-condition", type=int, default=30)
    parser.add_argument("--work", default=str(REPO / "runs" / "bench-self-training"))
    parser.add_argument("--out", default=str(REPO / "benchmarks/results/segmentation.json"))
    parser.add_argument(
        "--score-existing",
        action="store_true",
        help="train nothing: score the checkpoints an earlier (maybe interrupted) run left",
    )
    args = parser.parse_args()
    work = Path(args.work)
    data_dir = REPO / "runs" / "data" / f"synthtown-{args.preset}-seed0"
    if not (data_dir / "manifest.csv").is_file():
        from semloc.data.synthtown import generate

        generate(args.preset, data_dir, seed=0)
    data = read_dataset(data_dir)
    evaluation = held_out(data)
    started = time.perf_counter()
    if args.score_existing:
        return write_scores(args, existing_checkpoints(work), evaluation, started)
    done = existing_checkpoints(work)  # a model an earlier run finished is kept
    ckpts: dict[str, Path] = {}

    def trained(name: str, train: Callable[[], Path]) -> Path:
        ckpts[name] = done[name] if name in done else train()
        return ckpts[name]

    def teacher_fit(preset: str) -> Path:
        ckpt, wall = fit(
            "synthtown_source",
            data_dir / "source-city",
            work / f"teacher_{preset}",
            args.teacher_epochs,
            f"--data.augment={preset}",
        )
        print(f"teacher {preset}: {wall:.0f} s")
        return ckpt

    for preset in ("colour", "conditions"):
        trained(f"teacher_{preset}", lambda preset=preset: teacher_fit(preset))
    teacher = LABELLER
    predicted = work / "predicted-teacher"
    predict_masks(ckpts[teacher], data, predicted, image_size=SIZE)
    select_pseudo_labels(predicted, work / "retrain1", per_traversal=args.per_traversal)
    target = table_horizon(GeoImageTable.load(predicted), max_images=200)
    adjust_dataset(data_dir / "source-city", target, work / "adjusted")
    build_retrain2(work / "retrain1", work / "adjusted", work / "retrain2")
    for name in ("retrain1", "retrain2"):
        trained(
            f"{name[:-1]}ed{name[-1]}",
            lambda name=name: student(name, work / name, work, args.student_epochs, None),
        )
    labeller = ckpts[teacher]
    source = predicted
    for round_ in (1, 2):
        selected = work / f"cbst{round_}"
        select_class_balanced(source, selected, keep_fraction=args.keep)
        name = f"cbst_round{round_}"
        labeller = trained(
            name,
            lambda name=name, selected=selected, init=labeller: student(
                name, selected, work, args.student_epochs, init
            ),
        )
        source = work / f"predicted-round{round_}"
        if round_ == 1:
            predict_masks(labeller, data, source, image_size=SIZE)
    daylight = work / "cbst-daylight"
    select_class_balanced(predicted, daylight, keep_fraction=args.keep, traversals=DAYLIGHT)
    trained(
        "cbst_daylight",
        lambda: student("cbst_daylight", daylight, work, args.student_epochs, ckpts[teacher]),
    )
    relabelled = work / "predicted-daylight"  # the daylight student re-labels every traversal
    predict_masks(ckpts["cbst_daylight"], data, relabelled, image_size=SIZE)
    select_class_balanced(relabelled, work / "cbst-daylight2", keep_fraction=args.keep)
    trained(
        "cbst_daylight_round2",
        lambda: student(
            "cbst_daylight_round2",
            work / "cbst-daylight2",
            work,
            args.student_epochs,
            ckpts["cbst_daylight"],
        ),
    )
    oracle = oracle_table(data, work / "oracle-set", seed=0)
    trained("oracle", lambda: student("oracle", oracle, work, args.student_epochs, None))
    return write_scores(args, ckpts, evaluation, started)


def existing_checkpoints(work: Path) -> dict[str, Path]:
    """The best checkpoint of every model an earlier run of this script finished."""
    folders = {
        "teacher_colour": "teacher_colour/synthtown_source",
        "teacher_conditions": "teacher_conditions/synthtown_source",
        "retrained1": "retrain1/synthtown_retrain1",
        "retrained2": "retrain2/synthtown_retrain1",
        "cbst_round1": "cbst_round1/synthtown_retrain1",
        "cbst_round2": "cbst_round2/synthtown_retrain1",
        "cbst_daylight": "cbst_daylight/synthtown_retrain1",
        "cbst_daylight_round2": "cbst_daylight_round2/synthtown_retrain1",
        "oracle": "oracle/synthtown_retrain1",
    }
    found = {}
    for name, folder in folders.items():
        ckpts = sorted((work / folder / "version_0" / "checkpoints").glob("best-*.ckpt"))
        # a model counts only once its run finished (its last epoch's checkpoint written)
        if ckpts and (work / folder / "version_0" / "checkpoints" / "last.ckpt").is_file():
            found[name] = ckpts[-1]
    return found


def write_scores(
    args: argparse.Namespace, ckpts: dict[str, Path], evaluation: GeoImageTable, started: float
) -> int:
    """Score every model per condition and merge the result into the benchmark JSON."""
    scores = {
        name: per_condition_miou(load(c), evaluation, SIZE, args.per_condition)
        for name, c in ckpts.items()
    }
    teacher = LABELLER
    means = {name: round(float(np.mean(list(s.values()))), 4) for name, s in scores.items()}
    for name, s in scores.items():
        print(
            f"{name}: mean {means[name]:.3f} | " + ", ".join(f"{c} {v:.3f}" for c, v in s.items())
        )
    out = Path(args.out)
    payload = json.loads(out.read_text()) if out.is_file() else {"benchmark": "segmentation"}
    if "synthtown_weak" in payload and "self_training" not in payload:
        payload["synthtown_weak_previous"] = payload["synthtown_weak"]  # other held-out set
    weak = {name: {c: round(v, 4) for c, v in s.items()} for name, s in scores.items()}
    payload["synthtown_weak"] = {"teacher": weak[teacher], **weak}
    payload["self_training"] = {
        "cpu": cpu_record(),
        "command": " ".join(["python", "scripts/bench_self_training.py", *sys.argv[1:]]),
        "preset": args.preset,
        "teacher_used": teacher,
        "epochs": {"teacher": args.teacher_epochs, "student": args.student_epochs},
        "keep_fraction": args.keep,
        "mean_miou": means,
        "gap_closed": {
            name: round((means[name] - means[teacher]) / (means["oracle"] - means[teacher]), 3)
            for name in means
            if "oracle" in means and means["oracle"] != means[teacher] and name != "oracle"
        },
        "evaluation": f"test-split images, <= {args.per_condition} per condition",
        "wall_s": round(time.perf_counter() - started, 1),
        "notes": NOTES,
    }  # fmt: skip
    write_json_atomic(out, payload)
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
