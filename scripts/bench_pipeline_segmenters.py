"""How good the segmenters of a finished pipeline run are: teacher and student (the
``retrain`` stage, Retrained-1 or the class-balanced student; with several rounds each
earlier round's student too, ``round_<r>``) per condition, and with ``--oracle`` the
ceiling the student is measured against.

    python scripts/bench_pipeline_segmenters.py --run runs/pipeline/synthtown_default \
        [--per-condition 60] [--name synthtown_default_pipeline] [--oracle]

``--oracle`` trains, in ``<run>/oracle/``, the run's own retrain section (its config,
overrides, epochs and augmentation; from the teacher when the run's student started
there) on the ground-truth labels of the train/val query images of every traversal,
with the student's budget: as many steps per epoch as the student had (a random
share of the batches each epoch, ``limit_train_batches``), so true target labels
replace pseudo labels at the same cost; with ``segmentation.rounds`` > 1 it trains as
many epochs and steps as the students together (each round starts from the last, and a
later round's set can be larger: the oracle takes their mean share). The fit
resumes from its ``last.ckpt`` (a finished one trains no further). ``gap_closed`` is
then (student - teacher) / (oracle - teacher) of the means.

mIoU per condition on the run's test-split query images (never pseudo-labelled: the
class-balanced selection takes train/val images only, the thesis selection removes its
picks from the queries), against the dataset's ground-truth labels (SynthTown has them;
used only to measure), at most ``--per-condition`` images per condition spread along
each traversal. The same images for both models. Merges ``{name: {"teacher": {condition:
miou}, "student": {...}, ...}}`` into benchmarks/results/segmentation.json (the other
keys are kept), with the command and the mean over the conditions.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml
from bench_segmentation import REPO, load, per_condition_miou
from bench_self_training import oracle_table

from semloc.data.table import GeoImageTable
from semloc.hardware import cpu_record
from semloc.io import write_json_atomic
from semloc.pipeline.fit_stages import best_checkpoint, fit
from semloc.pipeline.stages import table_overrides

SIZE = (120, 160)


def stage_outputs(run: Path, stage: str) -> dict:
    """The outputs of ``stage`` in the finished pipeline run ``run``."""
    return json.loads((run / stage / "stage.json").read_text())["outputs"]


def test_queries(run: Path) -> GeoImageTable:
    """The run's test queries, with their ground-truth labels as ``label_path``."""
    table = GeoImageTable.load(stage_outputs(run, "split")["table"])
    _, queries = table.database_and_queries("test")
    if queries.df["label_path"].isna().all():
        raise SystemExit(f"{run}: the test queries have no ground-truth labels to score")
    return queries


def train_rows(table: GeoImageTable) -> int:
    """How many images a segmentation training set trains on (split train)."""
    return int((table.column("split") == "train").sum())


def student_epochs(section: dict) -> int:
    """``trainer.max_epochs`` of a pipeline training section: its override, else its
    config file's."""
    epochs = section.get("overrides", {}).get("trainer", {}).get("max_epochs")
    if epochs is None:
        epochs = yaml.safe_load(Path(section["config"]).read_text())["trainer"]["max_epochs"]
    return int(epochs)


def student_sets(run: Path, seg: dict) -> list[Path]:
    """The training set of each round's student: the pseudo_labels stage's, then each
    later round's own (``retrain/round-<r>/``: ``retrain2`` with the source, else
    ``selected``)."""
    first = Path(stage_outputs(run, "pseudo_labels")["training"])
    later = "retrain2" if seg["horizon_adjusted_source"] else "selected"
    return [first] + [run / "retrain" / f"round-{r}" / later for r in range(1, seg["rounds"])]


def train_oracle(run: Path) -> str:
    """The run's retrain section fitted on the target's ground-truth labels (see above)."""
    folder = run / "oracle"
    cfg = json.loads((run / "pipeline_config.json").read_text())
    seg = cfg["segmentation"]
    split = GeoImageTable.load(stage_outputs(run, "split")["table"])
    training = oracle_table(split, folder / "set", seed=cfg["data"]["seed"])
    rows = [train_rows(GeoImageTable.load(folder)) for folder in student_sets(run, seg)]
    share = float(np.mean(rows)) / train_rows(GeoImageTable.load(training))
    trainer: dict = {"limit_train_batches": min(1.0, share)}
    if seg["rounds"] > 1:
        trainer["max_epochs"] = seg["rounds"] * student_epochs(seg["retrain"])
    overrides: dict = {
        "data": table_overrides(str(training)),
        "seed_everything": cfg["data"]["seed"],
        "trainer": trainer,
    }
    if seg["init_from_teacher"]:
        teacher = stage_outputs(run, "teacher")["ckpt"]
        overrides["model"] = {"init_args": {"init_checkpoint": teacher}}
    return str(fit(seg["retrain"], folder, overrides))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--per-condition", type=int, default=60)
    parser.add_argument("--name", default="synthtown_default_pipeline")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/segmentation.json")
    parser.add_argument("--oracle", action="store_true", help="train and score the oracle too")
    args = parser.parse_args()
    queries = test_queries(args.run)
    seg = json.loads((args.run / "pipeline_config.json").read_text())["segmentation"]
    models = {"teacher": stage_outputs(args.run, "teacher")["ckpt"]}
    for r in range(seg["rounds"] - 1):  # the earlier rounds' students: round_0, ...
        models[f"round_{r}"] = str(best_checkpoint(args.run / "retrain" / f"round-{r}"))
    models["student"] = stage_outputs(args.run, "retrain")["ckpt"]
    if args.oracle:
        models["oracle"] = train_oracle(args.run)
    scores = {}
    for name, ckpt in models.items():
        miou = per_condition_miou(load(Path(ckpt)), queries, SIZE, args.per_condition)
        scores[name] = {condition: round(value, 4) for condition, value in miou.items()}
    means = {name: round(float(np.mean(list(s.values()))), 4) for name, s in scores.items()}
    for name, s in scores.items():
        per = ", ".join(f"{c} {v:.3f}" for c, v in s.items())
        print(f"{name}: mean {means[name]:.3f} | {per}")
    payload = json.loads(args.out.read_text())
    gap = {}
    if "oracle" in means and means["oracle"] != means["teacher"]:
        gain = means["student"] - means["teacher"]
        gap = {"gap_closed": round(gain / (means["oracle"] - means["teacher"]), 3)}
    payload[args.name] = {
        "cpu": cpu_record(),
        **scores,
        "mean_miou": means,
        **gap,
        "run": str(args.run),
        "images_per_condition": args.per_condition,
        "command": " ".join(["python", "scripts/bench_pipeline_segmenters.py", *sys.argv[1:]]),
    }
    write_json_atomic(args.out, payload)
    print(f"-> {args.out} [{args.name}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
