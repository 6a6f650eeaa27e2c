"""Class-balanced self-training (CBST, beside thesis Section 3.2's image-level selection):
max-probability maps, per-class thresholds, masked labels, and a student that starts from
its teacher."""

from __future__ import annotations

import json
from pathlib import Path

import lightning
import numpy as np
import pytest
import torch
from PIL import Image

from semloc.data.images import load_label, load_rgb
from semloc.data.palette import (
    BUILDING,
    CAMVID_CLASSES,
    CAMVID_PALETTE,
    CAR,
    N_CLASSES,
    POLE,
    ROAD,
    SKY,
    VOID,
)
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.tasks.segmentation import SegmentationModule
from semloc.weak import class_thresholds, predict_masks, select_class_balanced

# ------------------------------------------------------------- a hand-made predicted folder
# Image "a" (query, train): six Sky pixels. Image "b" (query, val): four more Sky pixels
# and some of Road, Pole, Car (three tied levels) and Building.
A_LABELS = np.full((2, 3), SKY)
A_LEVELS = np.array([[200, 190, 180], [170, 160, 150]])
B_LABELS = np.array(
    [
        [SKY, SKY, SKY, SKY, ROAD],
        [ROAD, ROAD, ROAD, POLE, POLE],
        [CAR, CAR, CAR, CAR, BUILDING],
    ]
)
B_LEVELS = np.array(
    [
        [140, 130, 120, 110, 250],
        [240, 100, 90, 60, 50],
        [100, 100, 100, 50, 200],
    ]
)
# keep_fraction 0.3, by hand: Sky keeps round(0.3 x 10) = 3 of its 10 pixels (200, 190,
# 180); Road 1 of 4 (250); Pole 1 of 2 (60); Car 1 of 4, level 100, which two more pixels
# share; Building its only pixel; the other classes are never predicted.
EXPECTED = np.full(N_CLASSES, 256)
EXPECTED[[SKY, ROAD, POLE, CAR, BUILDING]] = [180, 250, 60, 100, 200]
KEPT = {"Sky": 0.3, "Road": 0.25, "Pole": 0.5, "Car": 0.75, "Building": 1.0}


def _png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(array, dtype=np.uint8)).save(path)


def _predicted_folder(root: Path) -> Path:
    """A folder laid out like predict_masks's: manifest, labels/, maxprob/ (and the images).

    Besides "a" and "b", a database image and a test-split query image whose maps would
    change every threshold if they were counted (all Sky, all at level 255).
    """
    out = root / "predicted"
    rows = []
    maps = {
        "db": ("database", "train", np.full((2, 3), SKY), np.full((2, 3), 255)),
        "a": ("query", "train", A_LABELS, A_LEVELS),
        "b": ("query", "val", B_LABELS, B_LEVELS),
        "c": ("query", "test", np.full((2, 3), SKY), np.full((2, 3), 255)),
    }
    for frame, (name, (role, split, labels, levels)) in enumerate(maps.items()):
        image = root / "data" / f"{name}.png"
        _png(image, np.zeros((*labels.shape, 3)))
        _png(root / "data" / "gt" / f"{name}.png", np.full(labels.shape, ROAD))
        _png(out / "labels" / f"{name}.png", labels)
        _png(out / "maxprob" / f"{name}.png", levels)
        rows.append(
            {
                "path": str(image),
                "traversal": "ref" if role == "database" else "dusk",
                "role": role,
                "lat": 36.72 + 1e-4 * frame,
                "lon": -4.42,
                "frame": frame,
                "split": split,
                "label_path": f"labels/{name}.png",
                "gt_label_path": str(root / "data" / "gt" / f"{name}.png"),
            }
        )
    GeoImageTable.from_records(rows, root=out).save(out / "manifest.csv")
    return out


def test_class_thresholds_keep_each_class_top_fraction(tmp_path):
    predicted = _predicted_folder(tmp_path)
    table = GeoImageTable.load(predicted)
    a_and_b = np.array([False, True, True, False])  # rows: db, a, b, c
    np.testing.assert_array_equal(class_thresholds(predicted, a_and_b, 0.3), EXPECTED)
    np.testing.assert_array_equal(class_thresholds(predicted, table.subset(a_and_b), 0.3), EXPECTED)
    only_a = table.subset([1])  # Sky: round(0.3 x 6) = 2 pixels kept (200, 190)
    assert class_thresholds(predicted, only_a, 0.3)[SKY] == 190
    assert class_thresholds(predicted, only_a, 1.0)[SKY] == 150  # everything kept
    assert (class_thresholds(predicted, only_a, 1.0)[SKY + 1 :] == 256).all()
    with pytest.raises(SemlocInputError, match="keep_fraction"):
        class_thresholds(predicted, a_and_b, 0.0)
    with pytest.raises(SemlocInputError, match="boolean mask"):
        class_thresholds(predicted, np.array([1, 2]), 0.3)


def test_select_class_balanced_voids_pixels_below_their_class_threshold(tmp_path):
    predicted = _predicted_folder(tmp_path)
    out = tmp_path / "cbst"
    training, localization = select_class_balanced(predicted, out, keep_fraction=0.3)
    # only the train/val query images: never the database image, never the test query
    assert [Path(p).name for p in training.paths()] == ["a.png", "b.png"]
    assert sorted(p.name for p in (out / "labels").iterdir()) == ["a.png", "b.png"]
    record = json.loads((out / "thresholds.json").read_text())
    assert [record[name]["threshold"] for name in CAMVID_CLASSES] == EXPECTED.tolist()
    for name in CAMVID_CLASSES:
        assert record[name]["kept_fraction"] == pytest.approx(KEPT.get(name, 0.0))
    assert record["Sky"]["pixels"] == 10 and record["Pedestrian"]["pixels"] == 0

    a = load_label(out / "labels" / "a.png")
    np.testing.assert_array_equal(a, [[SKY, SKY, SKY], [VOID, VOID, VOID]])
    b = load_label(out / "labels" / "b.png")
    expected_b = np.array(
        [
            [VOID, VOID, VOID, VOID, ROAD],
            [VOID, VOID, VOID, POLE, VOID],
            [CAR, CAR, CAR, VOID, BUILDING],
        ]
    )
    np.testing.assert_array_equal(b, expected_b)

    # the training table: absolute paths to the masked labels, origin pseudo
    reloaded = GeoImageTable.load(out)
    assert reloaded.column("label_path").tolist() == [
        str((out / "labels" / n).resolve()) for n in ("a.png", "b.png")
    ]
    assert set(reloaded.column("origin")) == {"pseudo"}
    assert reloaded.column("source_split").tolist() == ["train", "val"]
    # the localization table: every row, with the dataset's own labels
    source = GeoImageTable.load(predicted)
    assert localization.paths() == source.paths()
    assert localization.column("label_path").tolist() == source.column("gt_label_path").tolist()
    assert len(read_dataset(out / "localization")) == len(source)

    with pytest.raises(SemlocInputError, match="never trains on the test"):
        select_class_balanced(predicted, tmp_path / "t", splits=("train", "test"))
    with pytest.raises(SemlocInputError, match="not query traversal"):
        select_class_balanced(predicted, tmp_path / "r", traversals=["ref"])
    with pytest.raises(SemlocInputError, match="differ"):
        select_class_balanced(predicted, predicted)
    with pytest.raises(SemlocInputError, match="not empty"):
        select_class_balanced(predicted, tmp_path / "data")
    (predicted / "maxprob" / "b.png").unlink()  # a folder of an older predict_masks
    with pytest.raises(SemlocInputError, match="b.png: max-probability map not found"):
        select_class_balanced(predicted, tmp_path / "old")
    assert not (tmp_path / "t").exists() and not (tmp_path / "old").exists()


# ------------------------------------------------------------- on SynthTown predictions
def colour_model(images: torch.Tensor) -> torch.Tensor:
    """Per pixel, softmax of -30 x squared distance to each class's CamVid colour: several
    classes predicted, with confidences spread from about 0.3 to 1."""
    centres = torch.from_numpy(CAMVID_PALETTE / 255.0).float()[:, :, None, None]
    distance = ((images[:, None] - centres[None]) ** 2).sum(dim=2)
    return (-30.0 * distance).softmax(dim=1)


class Counting:
    def __init__(self) -> None:
        self.images = 0

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        self.images += len(images)
        return colour_model(images)


@pytest.fixture(scope="module")
def predicted(synthtown_tiny, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("predict")
    predict_masks(None, synthtown_tiny, out, batch_size=8, model=colour_model, progress=False)
    return out


def _maps(predicted: Path, table: GeoImageTable, row: int) -> tuple[np.ndarray, np.ndarray]:
    """A predicted row's labels and maxprob levels."""
    key = Path(table.paths("label_path")[row]).relative_to("labels")
    return load_label(predicted / "labels" / key), load_label(predicted / "maxprob" / key)


def test_predict_masks_writes_max_probability_maps(synthtown_tiny, predicted):
    table = GeoImageTable.load(predicted)
    for row in (0, len(table) // 2):
        image = torch.from_numpy(load_rgb(table.paths()[row]).copy()).permute(2, 0, 1)
        probs = colour_model(image[None].float() / 255.0)[0]
        labels, levels = _maps(predicted, table, row)
        assert levels.shape == labels.shape == probs.shape[1:]
        expected = (probs.max(dim=0).values * 255).round().numpy()
        assert np.abs(levels - expected).max() <= 1  # float rounding at .5 only
        assert (levels == expected).mean() > 0.99

    # resuming requires the maxprob map too: an image interrupted before it is redone
    key = Path(table.paths("label_path")[3]).relative_to("labels")
    before = load_label(predicted / "maxprob" / key)
    (predicted / "maxprob" / key).unlink()
    model = Counting()
    predict_masks(None, synthtown_tiny, predicted, model=model, progress=False)
    assert model.images == 1
    np.testing.assert_array_equal(load_label(predicted / "maxprob" / key), before)


def test_class_balanced_selection_on_synthtown(predicted, tmp_path):
    training, localization = select_class_balanced(predicted, tmp_path / "s0", keep_fraction=0.4)
    source = GeoImageTable.load(predicted)
    wanted = (source.column("role") == "query") & np.isin(source.column("split"), ["train", "val"])
    assert training.paths() == source.subset(wanted).paths()  # every train/val query image
    assert not set(training.paths()) & set(source.select(split="test").paths())
    assert (training.column("split") == "train").sum() == round(0.75 * len(training))
    assert len(localization) == len(source)

    # the split is seeded: the same seed gives the same split, another seed another one
    again, _ = select_class_balanced(predicted, tmp_path / "s0b", keep_fraction=0.4)
    other, _ = select_class_balanced(predicted, tmp_path / "s1", keep_fraction=0.4, seed=1)
    assert again.column("split").tolist() == training.column("split").tolist()
    assert other.column("split").tolist() != training.column("split").tolist()

    # thresholds against a sort of every pixel of the chosen images
    maps = [_maps(predicted, source, row) for row in np.flatnonzero(wanted)]
    labels = np.concatenate([m[0].ravel() for m in maps])
    levels = np.concatenate([m[1].ravel() for m in maps])
    record = json.loads((tmp_path / "s0" / "thresholds.json").read_text())
    assert sum(v["pixels"] > 0 for v in record.values()) >= 6
    for c, name in enumerate(CAMVID_CLASSES):
        ranked = np.sort(levels[labels == c])[::-1]
        keep = max(1, int(np.floor(0.4 * len(ranked) + 0.5)))
        assert record[name]["threshold"] == (ranked[keep - 1] if len(ranked) else 256)
    thresholds = np.array([record[name]["threshold"] for name in CAMVID_CLASSES])
    first = Path(training.paths("label_path")[0])
    masked = load_label(first)
    labels, levels = _maps(predicted, source, int(np.flatnonzero(wanted)[0]))
    np.testing.assert_array_equal(masked == VOID, levels < thresholds[labels])
    np.testing.assert_array_equal(masked[masked != VOID], labels[masked != VOID])

    # a rerun with the same parameters keeps the masked labels already written
    mtime = first.stat().st_mtime_ns
    select_class_balanced(predicted, tmp_path / "s0", keep_fraction=0.4)
    assert first.stat().st_mtime_ns == mtime


# ------------------------------------------------------------------- student from teacher
SMALL = {"encoder": "mobilenet_v2", "encoder_weights": None, "encoder_depth": 4}


def _save(module: SegmentationModule, path: Path) -> Path:
    """A checkpoint laid out as Lightning saves one."""
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
            "pytorch-lightning_version": lightning.__version__,
        },
        path,
    )
    return path


def test_init_checkpoint_copies_the_teacher_weights(tmp_path):
    torch.manual_seed(0)
    teacher = SegmentationModule(**SMALL, decoder_channels=64)
    ckpt = _save(teacher, tmp_path / "teacher.ckpt")
    torch.manual_seed(1)
    student = SegmentationModule(**SMALL, decoder_channels=64, init_checkpoint=str(ckpt))
    fresh = SegmentationModule(**SMALL, decoder_channels=64).net.state_dict()
    taught = student.net.state_dict()
    for name, tensor in teacher.net.state_dict().items():
        torch.testing.assert_close(taught[name], tensor, rtol=0, atol=0)
    matrices = {k: v for k, v in teacher.net.state_dict().items() if v.ndim > 1}
    assert all(not torch.equal(fresh[k], v) for k, v in matrices.items())  # not a seed effect

    # the student's own checkpoint holds every weight: loading it never reads the teacher
    student_ckpt = _save(student, tmp_path / "student.ckpt")
    saved = torch.load(student_ckpt, weights_only=True)
    assert saved["hyper_parameters"]["init_checkpoint"] == str(ckpt)  # provenance kept
    ckpt.unlink()
    loaded = SegmentationModule.load_from_checkpoint(student_ckpt, map_location="cpu")
    for name, tensor in student.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor, rtol=0, atol=0)


def test_init_checkpoint_errors_name_the_file(tmp_path):
    missing = tmp_path / "missing.ckpt"
    with pytest.raises(SemlocInputError, match="missing.ckpt: init_checkpoint not found") as err:
        SegmentationModule(**SMALL, decoder_channels=64, init_checkpoint=str(missing))
    assert "\n" not in str(err.value)
    ckpt = _save(SegmentationModule(**SMALL, decoder_channels=64), tmp_path / "teacher.ckpt")
    with pytest.raises(SemlocInputError, match="teacher.ckpt: init_checkpoint does not fit") as err:
        SegmentationModule(**SMALL, decoder_channels=32, init_checkpoint=str(ckpt))
    assert "of another shape" in str(err.value) and "\n" not in str(err.value)
