"""The thesis's two experiments as the thesis ran them (Sections 3.2, 4.2-4.4): pseudo
labels from other traversals than the evaluated queries, a reused segmenter, the
checkpoint radius of the fits, and the thesis's query counts beside semloc's.

Stage functions run directly on a RobotCar Seasons fixture (every condition, tiny
images) with a fake teacher; nothing is trained."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import lightning
import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from PIL import Image

from semloc.cli import main
from semloc.data.palette import N_CLASSES
from semloc.data.readers.robotcar_seasons import CONDITIONS, REFERENCE
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.pipeline import run_pipeline, runner
from semloc.pipeline.config import load_config, validate
from semloc.pipeline.fit_stages import dotted_arguments
from semloc.pipeline.stages import STAGE_NAMES, Context, Outputs, stages_for
from semloc.tasks.segmentation import SegmentationModule
from semloc.weak import predict

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
PIPELINE_FOLDER = CONFIGS / "pipeline"
ROBOTCAR = PIPELINE_FOLDER / "robotcar_seasons.yaml"
MALAGA = PIPELINE_FOLDER / "malaga_streetview.yaml"
DAYTIME = {"dawn", "dusk", "overcast-summer", "overcast-winter", "rain", "snow", "sun"}
NIGHT = {"night", "night-rain"}
FRAMES = 24  # images per condition, 10 m apart: a 230 m route
SMALL_SEGMENTER = {"encoder": "mobilenet_v2", "encoder_weights": None, "encoder_depth": 4}


# ------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def robotcar(tmp_path_factory) -> Path:
    """A RobotCar Seasons release of every condition (the reference and 9 query
    conditions) along one straight route, posed by ``robotcar_v2_train.txt``
    (camera-to-world ``[I c; 0 1]``); each image a plain colour of its own."""
    root = tmp_path_factory.mktemp("data") / "RobotCar-Seasons"
    poses = []
    for k, condition in enumerate(CONDITIONS):
        for i in range(FRAMES):
            stamp = 1_400_000_000_000_000 + k * 10**9 + i * 10**6
            path = root / "images" / condition / "rear" / f"{stamp}.jpg"
            path.parent.mkdir(parents=True, exist_ok=True)
            grey = 30 + (37 * k + 11 * i) % 200
            Image.new("RGB", (16, 12), (grey, grey, grey)).save(path)
            matrix = np.eye(4)
            matrix[:3, 3] = (10.0 * i, 0.5 * k, 0.0)  # conditions a little apart sideways
            values = " ".join(f"{v:g}" for v in matrix.ravel())
            poses.append(f"{condition}/rear/{stamp}.jpg {values}")
    (root / "robotcar_v2_train.txt").write_text("\n".join(poses) + "\n")
    return root


def _fake_teacher(images: torch.Tensor) -> torch.Tensor:
    """Softmax probabilities of all 11 classes in vertical stripes, surer the brighter the
    image: every image covers every class, and the confidence ranks the images."""
    batch, _, height, width = images.shape
    stripes = torch.arange(width) * N_CLASSES // width
    logits = torch.nn.functional.one_hot(stripes, N_CLASSES).T.float()
    logits = logits[None, :, None, :].expand(batch, -1, height, -1)
    scale = 1.0 + 8.0 * images.mean(dim=(1, 2, 3))
    return torch.softmax(logits * scale[:, None, None, None], dim=1)


@pytest.fixture
def fake_teacher(monkeypatch) -> None:
    """The teacher's checkpoint, whatever its path, loads as :func:`_fake_teacher`."""
    monkeypatch.setattr(predict, "load_segmentation_model", lambda checkpoint: _fake_teacher)


def _variant(folder: Path, base: Path, data: dict, segmentation: dict) -> Path:
    """``folder/variant.yaml``: the pipeline config ``base`` with ``data`` and
    ``segmentation`` merged over its sections."""
    variant = folder / "variant.yaml"
    variant.parent.mkdir(parents=True, exist_ok=True)
    content = {"base": str(base), "data": data, "segmentation": segmentation}
    variant.write_text(yaml.safe_dump(content))
    return variant


def _config(tmp_path: Path, robotcar: Path, **segmentation) -> dict:
    """configs/pipeline/robotcar_seasons.yaml on the fixture, with CI-sized selection and
    no source set (Retrained-1, the localization images at their own horizon), merged with
    ``segmentation``."""
    ci = {
        "horizon_adjusted_source": False,
        "adjust_localization_horizon": False,
        "per_traversal": 3,
        "image_size": None,
    }
    return load_config(_variant(tmp_path, ROBOTCAR, {"path": str(robotcar)}, ci | segmentation))


def _run(cfg: dict, out: Path, names: list[str], outputs: dict[str, Outputs]) -> dict:
    """The stages ``names`` of ``cfg`` run in ``out/<stage>`` as the runner runs them
    (without its cache), reading and extending ``outputs``."""
    stages = {stage.name: stage for stage in stages_for(cfg)}
    for name in names:
        inputs = {n: outputs[n] for n in stages[name].inputs}
        (out / name).mkdir(parents=True, exist_ok=True)
        outputs[name] = stages[name].run(Context(cfg, out, out / name, inputs, progress=False))
    return outputs


def _queries(table: GeoImageTable, traversal: str) -> set[str]:
    """The paths of the query rows of ``traversal``."""
    rows = (table.column("role") == "query") & (table.column("traversal") == traversal)
    return set(np.asarray(table.paths())[rows])


def _segmenter_checkpoint(path: Path) -> Path:
    """A tiny untrained SegmentationModule saved as Lightning lays out a checkpoint."""
    module = SegmentationModule(**SMALL_SEGMENTER, decoder_channels=32)
    checkpoint = {
        "state_dict": module.state_dict(),
        "hyper_parameters": dict(module.hparams),
        "pytorch-lightning_version": lightning.__version__,
    }
    torch.save(checkpoint, path)
    return path


def _reuse_variant(
    folder: Path, base: Path, reuse: str | Path, data: dict | None = None, **segmentation
) -> Path:
    """``base`` with its segmentation section replaced as the commented example of
    malaga_streetview.yaml says (each field of the base null), by ``reuse`` and an input
    size, plus ``segmentation``."""
    nulls = {key: None for key in yaml.safe_load(base.read_text())["segmentation"]}
    seg = {**nulls, "reuse": str(reuse), "image_size": [32, 32], **segmentation}
    return _variant(folder, base, data or {}, seg)


def _callbacks(section: dict) -> list | None:
    """The callbacks list a training section's overrides pass to its fit, if any."""
    return section["overrides"].get("trainer", {}).get("callbacks")


# ------------------------------------------ 1. pseudo labels from other traversals
def test_pseudo_labels_come_from_the_daytime_traversals_and_queries_lose_only_their_picks(
    tmp_path, robotcar, fake_teacher
):
    cfg = _config(tmp_path, robotcar)
    assert set(cfg["segmentation"]["query_traversals"]) == DAYTIME  # the shipped config
    assert cfg["data"]["query_traversals"] == ["overcast-winter"]
    out = tmp_path / "run"
    outputs = _run(
        cfg,
        out,
        ["data", "split", "pseudo_labels"],
        {"teacher": {"ckpt": str(tmp_path / "teacher.ckpt")}},
    )
    split = GeoImageTable.load(outputs["split"]["table"])
    assert set(split.traversals) == set(CONDITIONS)  # the split keeps every traversal

    picks = pd.read_csv(out / "pseudo_labels" / "selected" / "selected.csv")
    assert set(picks["traversal"]) == DAYTIME  # every daytime traversal labelled, no night one
    assert picks.groupby("traversal").size().max() <= 3
    predicted = GeoImageTable.load(out / "pseudo_labels" / "predicted")
    labelled = set(predicted.column("traversal")[predicted.column("label_path") != ""])
    assert labelled == DAYTIME

    ctx = Context(cfg, out, out / "masks", {"pseudo_labels": outputs["pseudo_labels"]})
    assert ctx.localization() == str(out / "pseudo_labels" / "localization")
    localization = GeoImageTable.load(ctx.localization())
    assert localization.query_traversals() == ["overcast-winter"]
    winter_picks = set(picks.loc[picks["traversal"] == "overcast-winter", "path"])
    assert winter_picks
    assert _queries(localization, "overcast-winter") == (
        _queries(split, "overcast-winter") - winter_picks
    )
    database = set(np.asarray(split.paths())[split.is_database()])
    assert set(np.asarray(localization.paths())[localization.is_database()]) == database


@pytest.mark.parametrize(
    ("data", "segmentation", "needle"),
    [
        (
            {},
            {"query_traversals": [REFERENCE]},
            "segmentation.query_traversals: overcast-reference not among the query traversals",
        ),
        ({"query_traversals": ["fog"]}, {}, "data.query_traversals: fog not among"),
        (
            {},
            {"selection": "class_balanced", "rounds": 2, "relabel_traversals": ["fog"]},
            "segmentation.relabel_traversals: fog not among the query traversals",
        ),
    ],
)
def test_traversals_that_are_no_queries_fail_in_the_split_stage(
    tmp_path, robotcar, data, segmentation, needle
):
    cfg = _config(tmp_path, robotcar, **segmentation)
    cfg["data"].update(data)
    with pytest.raises(SemlocInputError, match="^" + needle):
        _run(cfg, tmp_path / "run", ["data", "split"], {})


def test_a_second_round_relabels_its_traversals_with_the_first_student_and_the_source(
    tmp_path, robotcar, fake_teacher, synthtown_tiny, monkeypatch
):
    """Two class-balanced rounds with the source (issue 10 §3): the teacher labels the
    daytime traversals for round 0; round 0's student labels the night ones
    (``relabel_traversals``), and round 1 trains from it on those pixels plus the
    horizon-adjusted source. The fits are recorded, not run (their training is tested
    in test_segmentation)."""
    cfg = _config(
        tmp_path,
        robotcar,
        selection="class_balanced",
        rounds=2,
        relabel_traversals=sorted(NIGHT),
        init_from_teacher=True,
        horizon_adjusted_source=True,
        source_path=str(synthtown_tiny / "source-city"),
    )
    fits = []

    def record(self, section, overrides, folder=None):
        fits.append({"section": section, "overrides": overrides, "folder": folder})
        return str(folder / "best.ckpt")

    monkeypatch.setattr(Context, "fit", record)
    out, teacher = tmp_path / "run", str(tmp_path / "teacher.ckpt")
    outputs = _run(
        cfg, out, ["data", "split", "pseudo_labels", "retrain"], {"teacher": {"ckpt": teacher}}
    )
    rounds = [out / "retrain" / f"round-{r}" for r in (0, 1)]
    assert [fit["folder"] for fit in fits] == rounds
    assert outputs["retrain"]["ckpt"] == str(rounds[1] / "best.ckpt")
    starts = [fit["overrides"]["model"]["init_args"]["init_checkpoint"] for fit in fits]
    assert starts == [teacher, str(rounds[0] / "best.ckpt")]
    echo = json.loads((rounds[1] / "predicted" / "predict.json").read_text())
    assert echo["checkpoint"] == str(rounds[0] / "best.ckpt")  # the student labels
    sets = [GeoImageTable.load(fit["overrides"]["data"]["root"]) for fit in fits]
    assert fits[0]["overrides"]["data"]["root"] == outputs["pseudo_labels"]["training"]
    assert fits[1]["overrides"]["data"]["root"] == str(rounds[1] / "retrain2")
    for training, traversals in zip(sets, (DAYTIME, NIGHT), strict=True):
        origin = training.df["origin"]
        assert set(training.df.loc[origin == "pseudo", "traversal"]) == traversals
        assert (origin == "source").sum() == (sets[0].df["origin"] == "source").sum() > 0
        assert not set(training.column("split")) - {"train", "val"}


# --------------------------------------------------------- 2. a reused segmenter
def test_a_reused_segmenter_validates_and_runs_no_segmentation_training(tmp_path):
    checkpoint = _segmenter_checkpoint(tmp_path / "retrained2.ckpt")
    variant = _reuse_variant(tmp_path / "configs", MALAGA, "../retrained2.ckpt")
    cfg = load_config(variant)  # the path starts at the config that names it
    assert cfg["segmentation"]["reuse"] == str(checkpoint)
    names = [stage.name for stage in stages_for(cfg)]
    assert names == [n for n in STAGE_NAMES if n not in ("teacher", "retrain")]
    teacher = {"config": str(CONFIGS / "segmentation" / "camvid.yaml")}
    variant = _reuse_variant(tmp_path, MALAGA, checkpoint, teacher=teacher)
    with pytest.raises(SemlocInputError, match="segmentation.teacher: not used with segmentation"):
        load_config(variant)


def test_a_missing_reused_checkpoint_fails_before_the_first_stage(tmp_path):
    variant = _reuse_variant(tmp_path, MALAGA, "missing.ckpt")
    out = tmp_path / "out"
    with pytest.raises(SemlocInputError, match=r"segmentation.reuse: \S*missing.ckpt not found"):
        run_pipeline(variant, out, progress=False)
    assert not out.exists()


def test_the_pipeline_prints_the_stages_it_runs(tmp_path, monkeypatch, capsys):
    variant = _reuse_variant(tmp_path, MALAGA, _segmenter_checkpoint(tmp_path / "seg.ckpt"))
    ran = []

    def record(self, stage, root, report_dir, seed, records):
        ran.append(stage.name)
        return {"outputs": {"report": "report.md"}, "skipped": True}

    monkeypatch.setattr(runner._StageRunner, "run", record)
    monkeypatch.setattr(runner, "check_k_against_the_map", lambda cfg, split: None)  # no split
    assert main(["pipeline", "--config", str(variant), "--out", str(tmp_path / "out")]) == 0
    expected = [n for n in STAGE_NAMES if n not in ("teacher", "retrain")]
    assert ran == expected
    assert f"stages: {', '.join(expected)}" in capsys.readouterr().err


def test_the_reused_segmenter_masks_every_row_and_nothing_is_picked(tmp_path, robotcar):
    checkpoint = _segmenter_checkpoint(tmp_path / "seg.ckpt")
    cfg = load_config(_reuse_variant(tmp_path, ROBOTCAR, checkpoint, {"path": str(robotcar)}))
    out = tmp_path / "run"
    outputs = _run(cfg, out, ["data", "split", "pseudo_labels", "masks"], {})
    split = GeoImageTable.load(outputs["split"]["table"])
    localization = GeoImageTable.load(outputs["pseudo_labels"]["localization"])
    assert localization.query_traversals() == ["overcast-winter"]
    assert _queries(localization, "overcast-winter") == _queries(split, "overcast-winter")
    assert len(localization) == int(split.is_database().sum()) + FRAMES
    echo = json.loads((out / "masks" / "predicted" / "predict.json").read_text())
    assert echo["checkpoint"] == str(checkpoint)
    masks = GeoImageTable.load(outputs["masks"]["table"])
    assert len(masks) == len(localization) and (masks.column("label_path") != "").all()


# ------------------------------------------- 3. the checkpoint radius of the fits
def _resolved_callbacks(args: list[str], capsys, monkeypatch) -> list[dict]:
    """The callbacks LightningCLI resolves for ``semloc fit ARGS`` (its ``--print_config``)."""
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", *args, "--print_config"])
    assert exit_info.value.code in (0, None)
    return yaml.safe_load(capsys.readouterr().out)["trainer"]["callbacks"]


def _radius(callbacks: list[dict]) -> float:
    (validation,) = [c for c in callbacks if c["class_path"].endswith("RetrievalValidation")]
    return validation["init_args"]["radius_m"]


@pytest.mark.parametrize("modality", ["rgb", "seg"])
def test_the_malaga_fits_pick_their_best_epoch_within_70_m(modality, capsys, monkeypatch):
    config = CONFIGS / "netvlad" / f"malaga_streetview_{modality}.yaml"
    assert _radius(_resolved_callbacks(["--config", str(config)], capsys, monkeypatch)) == 70.0
    cfg = load_config(MALAGA)  # evaluation.radius_m: 25
    part = {"rgb": "ld", "seg": "sd"}[modality]
    assert _callbacks(cfg["netvlad"][part]) is None  # the fit config sets its own radius


def test_the_pipeline_passes_its_evaluation_radius_to_the_fits(capsys, monkeypatch):
    raw = yaml.safe_load((PIPELINE_FOLDER / "synthtown.yaml").read_text())
    raw.pop("quick")
    raw["evaluation"]["radius_m"] = 10.0
    own = [{"class_path": "semloc.callbacks.RetrievalValidation", "init_args": {"radius_m": 5.0}}]
    raw["fusion"]["overrides"]["trainer"]["callbacks"] = own
    cfg = validate(raw, PIPELINE_FOLDER)
    section = cfg["netvlad"]["ld"]
    base = _resolved_callbacks(["--config", section["config"]], capsys, monkeypatch)
    args = ["--config", section["config"], *dotted_arguments(section["overrides"])]
    resolved = _resolved_callbacks(args, capsys, monkeypatch)
    assert _radius(base) == 25.0 and _radius(resolved) == 10.0
    assert [c["class_path"] for c in resolved] == [c["class_path"] for c in base]
    assert _callbacks(cfg["fusion"]) == own  # the section's own radius
    assert _callbacks(cfg["segmentation"]["teacher"]) is None  # no RetrievalValidation
    assert _radius(_callbacks(cfg["segmentation"]["retrain"])) == 10.0


# ------------------------------------------------ 4. the thesis's query counts
def test_the_split_writes_and_prints_the_thesis_query_counts_beside_semlocs(
    tmp_path, robotcar, capsys
):
    cfg = _config(tmp_path, robotcar)
    assert cfg["data"]["thesis_counts"] == "robotcar-seasons"  # from data.format
    capsys.readouterr()
    outputs = _run(cfg, tmp_path / "run", ["data", "split"], {})
    summary = json.loads((tmp_path / "run" / "split" / "split_summary.json").read_text())
    split = GeoImageTable.load(outputs["split"]["table"])
    winter = (split.column("traversal") == "overcast-winter") & (split.column("role") == "query")
    splits = split.column("split")
    semloc = {name: int((winter & (splits == name)).sum()) for name in ("train", "val", "test")}
    assert summary["thesis_queries"] == {
        "dataset": "robotcar-seasons",
        "traversal": "overcast-winter",
        "thesis": {"train": 145, "val": 113, "test": 130},
        "semloc": semloc,
    }
    assert sum(semloc.values()) > 0 and summary["train"]["query"] > semloc["train"]
    err = capsys.readouterr().err
    assert "split_summary.json" in err and "overcast-winter queries" in err
    assert all(str(n) in err for n in (145, 113, 130, *semloc.values()))


def test_thesis_counts_are_chosen_by_name_or_format(tmp_path, robotcar):
    raw = yaml.safe_load(MALAGA.read_text())
    assert validate(raw, PIPELINE_FOLDER)["data"]["thesis_counts"] == "malaga-streetview"
    cfg = _config(tmp_path, robotcar)
    cfg["data"]["thesis_counts"] = "malaga-streetview"
    _run(cfg, tmp_path / "run", ["data", "split"], {})
    summary = json.loads((tmp_path / "run" / "split" / "split_summary.json").read_text())
    assert summary["thesis_queries"]["thesis"] == {"train": 249, "val": 78, "test": 111}
    assert summary["thesis_queries"]["semloc"] == {"train": 0, "val": 0, "test": 0}
    raw["data"]["thesis_counts"] = "synthtown"
    with pytest.raises(SemlocInputError, match="^data.thesis_counts: one of robotcar-seasons, "):
        validate(raw, PIPELINE_FOLDER)
    raw["data"] = {"synthtown": "tiny"}
    assert validate(raw, PIPELINE_FOLDER)["data"]["thesis_counts"] is None
