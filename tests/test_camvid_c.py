"""CamVid-C (semloc.data.camvid_c): a fixed, reproducible adverse-conditions test set, and
the IoU it is scored with (semloc.zoo.card_metrics.segmentation_iou)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import one_line_error
from PIL import Image

from semloc.data.camvid_c import CONDITIONS, build_camvid_c
from semloc.data.palette import VOID
from semloc.data.readers import read_dataset
from semloc.zoo.card_metrics import segmentation_iou

SIZE = (48, 64)


@pytest.fixture(scope="module")
def camvid(tmp_path_factory):
    """A CamVid-layout folder with two textured test images and their label maps."""
    root = tmp_path_factory.mktemp("camvid")
    rng = np.random.default_rng(0)
    for split in ("test", "testannot"):
        (root / split).mkdir()
    for i in range(2):
        image = rng.integers(60, 200, (*SIZE, 3), dtype=np.uint8)
        Image.fromarray(image).save(root / "test" / f"0001TP_00{i}.png")
        label = rng.integers(0, 12, SIZE, dtype=np.uint8)
        Image.fromarray(label).save(root / "testannot" / f"0001TP_00{i}.png")
    return root


def _files(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*.png"))}


def test_camvid_c_is_byte_identical_wherever_built_and_keeps_the_labels(camvid, tmp_path):
    first = build_camvid_c(camvid, tmp_path / "a")
    second = build_camvid_c(camvid, tmp_path / "b")
    assert _files(first) == _files(second) and len(_files(first)) == 2 * 2 * len(CONDITIONS)
    clean = np.asarray(Image.open(camvid / "test" / "0001TP_000.png"), dtype=float)
    for condition in CONDITIONS:
        table = read_dataset(first / condition, format="camvid")
        assert len(table) == 2 and set(table.column("split")) == {"test"}
        label = first / condition / "testannot" / "0001TP_000.png"
        assert label.read_bytes() == (camvid / "testannot" / "0001TP_000.png").read_bytes()
        changed = np.asarray(Image.open(first / condition / "test" / "0001TP_000.png"), float)
        assert changed.shape == clean.shape and np.abs(changed - clean).mean() > 5, condition
    night = np.asarray(Image.open(first / "night" / "test" / "0001TP_000.png"), dtype=float)
    assert night.mean() < 0.6 * clean.mean()
    other_seed = build_camvid_c(camvid, tmp_path / "c", seed=1, conditions=("rain",))
    assert _files(other_seed) != {k: v for k, v in _files(first).items() if "rain" in str(k)}


def test_camvid_c_refuses_a_wrong_condition_and_a_users_folder(camvid, tmp_path, capsys):
    argv = ["data", "camvid-c", "--camvid", str(camvid), "--out", str(tmp_path / "c")]
    one_line_error(capsys, [*argv, "--conditions", "hail"], "one of night, dusk, fog")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    argv[-1] = str(mine)
    one_line_error(capsys, argv, str(mine))
    assert (mine / "notes.txt").read_text() == "keep"


class FixedPredictor:
    """Stands in for a segmenter: answers the given label maps, whatever the images."""

    def __init__(self, predictions):
        self.predictions = list(predictions)

    def segment(self, images):
        return [self.predictions.pop(0) for _ in images]


def test_segmentation_iou_is_the_hand_computed_mean_over_present_classes(camvid, tmp_path):
    truth = np.array([[0, 0, VOID], [1, 1, 1]], dtype=np.uint8)
    predicted = np.array([[0, 1, 2], [1, 1, 3]], dtype=np.uint8)
    folder = tmp_path / "set"
    (folder / "test").mkdir(parents=True)
    (folder / "testannot").mkdir()
    Image.fromarray(np.zeros((2, 3, 3), np.uint8)).save(folder / "test" / "0001TP_0.png")
    Image.fromarray(truth).save(folder / "testannot" / "0001TP_0.png")
    table = read_dataset(folder, format="camvid")
    scores = segmentation_iou(FixedPredictor([predicted]), table)
    # void ignored; Sky (0): 1 / 2; Building (1): 2 / 4 (truth 3, predicted 3, shared 2);
    # Road (3): 0 / 1 (predicted once, never true); Pole (2) only on void: absent
    assert scores["per_class_iou"] == {"Sky": 0.5, "Building": 0.5, "Road": 0.0}
    assert scores["miou"] == pytest.approx((0.5 + 0.5 + 0.0) / 3, abs=1e-4)
