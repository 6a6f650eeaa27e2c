"""Weak supervision (thesis Section 3.2, Fig. 4.4): pseudo labels, selection, horizon, sets."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pandas as pd
import pytest
import torch
from scipy import ndimage

from semloc.data.images import load_label, load_rgb
from semloc.data.palette import (
    BUILDING,
    CAMVID_PALETTE,
    N_CLASSES,
    PAVEMENT,
    POLE,
    ROAD,
    SKY,
    VOID,
)
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import pairwise_haversine
from semloc.weak import (
    adjust_dataset,
    adjust_horizon,
    build_retrain2,
    estimate_horizon,
    horizon_from_pitch,
    predict_masks,
    read_confidence,
    select_pseudo_labels,
    table_horizon,
)


def _key(image: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(image, dtype=np.float32).tobytes()).hexdigest()


class GroundTruthModel:
    """Fake segmentation model: noisy one-hot ground truth, its sharpness varying per image."""

    def __init__(self, table: GeoImageTable) -> None:
        self.labels = {}
        for path, label_path in zip(table.df["path"], table.df["label_path"], strict=True):
            image = load_rgb(table.resolve(path)).transpose(2, 0, 1).astype(np.float32) / 255.0
            self.labels[_key(image)] = load_label(table.resolve(label_path))
        self.calls = 0
        self.images = 0

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        self.images += len(images)
        out = []
        for image in images.numpy():
            key = _key(image)
            rng = np.random.default_rng(int(key[:8], 16))
            onehot = np.eye(N_CLASSES, dtype=np.float32)[self.labels[key]].transpose(2, 0, 1)
            logits = rng.uniform(3, 6) * onehot + rng.normal(0, 0.5, onehot.shape)
            out.append(torch.softmax(torch.from_numpy(logits).float(), dim=0))
        return torch.stack(out)


@pytest.fixture(scope="module")
def synthtown(synthtown_tiny) -> GeoImageTable:
    return GeoImageTable.load(synthtown_tiny)


@pytest.fixture(scope="module")
def predicted(synthtown, tmp_path_factory):
    out = tmp_path_factory.mktemp("predict")
    model = GroundTruthModel(synthtown)
    predict_masks(None, synthtown.root, out, batch_size=4, model=model, progress=False)
    return out, model


# ------------------------------------------------------------------------------- horizon
def _street_label(height: int = 60, width: int = 80, horizon_row: int = 21) -> np.ndarray:
    """Sky, then facades with poles above ``horizon_row``; road between pavements below."""
    label = np.full((height, width), SKY, dtype=np.uint8)
    label[10:horizon_row] = BUILDING
    label[5:horizon_row, 20:23] = POLE
    label[horizon_row:] = ROAD
    label[horizon_row:, :15] = PAVEMENT
    label[horizon_row:, 65:] = PAVEMENT
    return label


def test_estimate_horizon_of_a_known_row():
    label = _street_label()
    assert estimate_horizon(label) == pytest.approx(21 / 60)
    noisy = label.copy()
    noisy[3, 40] = ROAD  # one stray ground pixel high in the sky
    assert estimate_horizon(noisy) == pytest.approx(21 / 60)
    stack = [_street_label(horizon_row=r) for r in (19, 21, 30)]
    assert estimate_horizon(iter(stack)) == pytest.approx(21 / 60)
    with pytest.raises(SemlocInputError, match="horizon"):
        estimate_horizon(np.full((60, 80), SKY, dtype=np.uint8))


def test_horizon_of_synthtown_main_and_source_city(synthtown):
    source = GeoImageTable.load(synthtown.root / "source-city" / "manifest.csv")
    assert table_horizon(synthtown) == pytest.approx(0.5, abs=0.03)
    assert table_horizon(source) == pytest.approx(0.35, abs=0.03)


def test_horizon_from_pitch():
    assert horizon_from_pitch(0.0, 50.0) == pytest.approx(0.5)
    down = -math.degrees(math.atan(0.3 * math.tan(math.radians(25.0))))
    assert horizon_from_pitch(down, 50.0) == pytest.approx(0.35)
    with pytest.raises(SemlocInputError, match="outside"):
        horizon_from_pitch(60.0, 50.0)


@pytest.mark.parametrize("mode", ["pad", "crop"])
def test_adjusted_labels_stay_aligned_with_the_image(mode):
    label = _street_label()
    image = CAMVID_PALETTE[label]  # the colour encodes the class
    new_image, new_label = adjust_horizon(image, label, 21 / 60, 0.5, mode=mode)
    assert new_image.shape == image.shape and new_label.shape == label.shape
    assert abs(estimate_horizon(new_label) * 60 - 30) <= 1
    uniform = ndimage.maximum_filter(new_label, 5) == ndimage.minimum_filter(new_label, 5)
    interior = uniform & (new_label != VOID)
    assert interior.mean() > 0.5
    np.testing.assert_array_equal(new_image[interior], CAMVID_PALETTE[new_label[interior]])
    if mode == "pad":  # moved down by 9 rows: the top rows are padding
        assert (new_label[:9] == VOID).all() and (new_label[9:] != VOID).all()
    else:
        assert (new_label != VOID).all()


def test_adjust_dataset_moves_the_source_city_horizon(synthtown, tmp_path):
    source = GeoImageTable.load(synthtown.root / "source-city" / "manifest.csv")
    out = tmp_path / "adjusted"
    adjusted = adjust_dataset(source, 0.5, out, progress=False)
    reloaded = GeoImageTable.load(out)
    assert len(reloaded) == len(source)
    height = load_label(reloaded.resolve(reloaded.df["label_path"][0])).shape[0]
    assert abs(table_horizon(reloaded) - 0.5) * height <= 1
    first = out / adjusted.df["path"][0]
    mtime = first.stat().st_mtime_ns
    adjust_dataset(source, 0.5, out, progress=False)  # same parameters: nothing rewritten
    assert first.stat().st_mtime_ns == mtime
    with pytest.raises(SemlocInputError, match="not empty"):
        adjust_dataset(source, 0.5, synthtown.root / "overcast", progress=False)


def test_adjust_dataset_moves_images_without_labels_by_the_given_levels(synthtown, tmp_path):
    # the localization images (thesis Fig. 4.4): no label maps, the levels given
    photos = synthtown.subset(synthtown.column("traversal") == "overcast")
    photos = photos.rebased(synthtown.root, photos.absolute(), label_path=[""] * len(photos))
    with pytest.raises(SemlocInputError, match="label_path"):
        adjust_dataset(photos, 0.35, tmp_path / "unlevelled", progress=False)
    out = tmp_path / "adjusted"
    adjusted = adjust_dataset(photos, 0.35, out, source_horizon=0.5, progress=False)
    assert len(adjusted) == len(photos) and (adjusted.column("label_path") == "").all()
    assert not (out / "labels").exists()
    first = load_rgb(photos.resolve(photos.paths()[0]))
    expected, _ = adjust_horizon(first, None, 0.5, 0.35)
    np.testing.assert_array_equal(load_rgb(out / adjusted.paths()[0]), expected)
    assert not np.array_equal(expected, first)


# ------------------------------------------------------------------------------- predict
def test_predict_masks_outputs_load_and_resume(synthtown, predicted):
    out, model = predicted
    assert model.images == len(synthtown)
    table = GeoImageTable.load(out)  # checks every image and label file
    assert len(table) == len(synthtown) and (table.df["label_path"] != "").all()
    agree = [
        (load_label(table.resolve(p)) == load_label(g)).mean()
        for p, g in zip(table.df["label_path"][:10], table.df["gt_label_path"][:10], strict=True)
    ]
    assert min(agree) > 0.95
    assert load_rgb(out / "colour" / "overcast" / "rgb" / "000000.png").shape[2] == 3
    confidence = read_confidence(out / "confidence.csv")
    assert confidence["path"].tolist() == table.df["path"].tolist()
    assert confidence["mean_max_prob"].between(0, 1).all()
    assert confidence["coverage"].between(1, N_CLASSES).all()

    calls = model.calls
    predict_masks(None, synthtown.root, out, model=model, progress=False)
    assert model.calls == calls  # everything done: no work

    (out / "colour" / "sunny" / "rgb" / "000003.png").unlink()  # an interrupted image
    with (out / "confidence.csv").open("a") as f:
        f.write(f"{table.df['path'][5]},sunny,que")  # a half-written row
    predict_masks(None, synthtown.root, out, model=model, progress=False)
    assert model.images == len(synthtown) + 1
    assert read_confidence(out / "confidence.csv").equals(confidence)


def _overcast_at_48x64(synthtown, out, model, **options) -> GeoImageTable:
    """``predict_masks`` of the overcast traversal by ``model`` at a 48x64 input."""
    return predict_masks(
        None,
        synthtown.root,
        out,
        traversals=["overcast"],
        image_size=(48, 64),
        model=model,
        progress=False,
        **options,
    )


def test_predict_masks_resizes_probabilities_back(synthtown, tmp_path):
    def uniform_model(images: torch.Tensor) -> torch.Tensor:
        probs = torch.full((len(images), N_CLASSES, 24, 32), 0.5 / (N_CLASSES - 1))
        probs[:, ROAD] = 0.5
        return probs

    table = _overcast_at_48x64(synthtown, tmp_path / "p", uniform_model)
    done = table.df["label_path"] != ""
    assert set(table.df.loc[done, "traversal"]) == {"overcast"}
    label = load_label(table.resolve(table.df.loc[done, "label_path"].iloc[0]))
    assert label.shape == (72, 96) and (label == ROAD).all()


def test_predict_masks_averages_the_scales(synthtown, tmp_path):
    """Scales 1 and 2 of a model that calls road at one input size and sky at the other:
    the averaged probabilities are 1/2 each, so the confidence map reads 128 (of 255)."""
    seen = []

    def size_model(images: torch.Tensor) -> torch.Tensor:
        seen.append(tuple(images.shape[-2:]))
        probs = torch.zeros(len(images), N_CLASSES, *images.shape[-2:])
        probs[:, ROAD if images.shape[-2] == 48 else SKY] = 1.0
        return probs

    table = _overcast_at_48x64(synthtown, tmp_path / "p", size_model, scales=(1.0, 2.0))
    assert set(seen) == {(48, 64), (96, 128)}
    row = table.df.index[table.df["label_path"] != ""][0]
    label = load_label(table.resolve(table.df.at[row, "label_path"]))
    maxprob = load_label(
        tmp_path / "p" / table.df.at[row, "label_path"].replace("labels", "maxprob", 1)
    )
    assert np.isin(label, [ROAD, SKY]).all() and (maxprob == 128).all()
    with pytest.raises(SemlocInputError, match="scales: expected positive factors"):
        predict_masks(None, synthtown.root, tmp_path / "q", model=size_model, scales=(1.0, 0.0))


def test_predict_masks_errors(synthtown, tmp_path):
    with pytest.raises(SemlocInputError, match="exactly one"):
        predict_masks(None, synthtown.root, tmp_path / "a", progress=False)
    with pytest.raises(SemlocInputError, match="unknown traversal"):
        predict_masks(None, synthtown.root, tmp_path / "b", traversals=["mars"], model=abs)
    assert not (tmp_path / "b").exists()  # refused before anything is written
    with pytest.raises(SemlocInputError, match="probabilities"):
        predict_masks(None, synthtown.root, tmp_path / "c", model=lambda x: x, progress=False)


# ----------------------------------------------------------------------------- selection
def test_selection_leaves_every_query_split_and_never_takes_database(predicted, tmp_path):
    out = tmp_path / "retrain1"
    training, localization = select_pseudo_labels(predicted[0], out, per_traversal=3)
    source = GeoImageTable.load(predicted[0])
    picks = set(training.df["path"])
    assert (training.df["role"] == "query").all()
    assert len(picks) == 3 * len(set(source.df.loc[source.df["role"] == "query", "traversal"]))
    assert set(localization.df["path"]) == set(source.df["path"]) - picks
    for split in ("train", "val", "test"):
        assert not picks & set(localization.select(role="query", split=split).df["path"])
    database = source.df.loc[source.df["role"] == "database", "path"]
    assert set(database) <= set(localization.df["path"])
    # the localization table carries the dataset's own labels, the training set pseudo labels
    assert localization.df["label_path"].tolist() == (
        source.df.loc[~source.df["path"].isin(picks), "gt_label_path"].tolist()
    )
    assert training.df["label_path"].str.contains("/labels/").all()
    # 75 / 25 split, recorded beside the set; everything loads back from disk
    assert (training.df["split"] == "train").sum() == round(0.75 * len(training))
    record = pd.read_csv(out / "selected.csv")
    assert set(record["path"]) == picks
    assert GeoImageTable.load(out).df["path"].tolist() == training.df["path"].tolist()
    assert len(read_dataset(out / "localization")) == len(localization)


def test_selection_is_spread_along_the_route(predicted, tmp_path):
    training, _ = select_pseudo_labels(
        predicted[0], tmp_path / "s", per_traversal=2, min_separation=40.0, traversals=["sunny"]
    )
    assert set(training.df["traversal"]) == {"sunny"} and len(training) == 2
    dist = pairwise_haversine(training.latlon(), training.latlon())
    assert dist[0, 1] >= 40.0

    training, _ = select_pseudo_labels(predicted[0], tmp_path / "d", per_traversal=3)
    for _, rows in training.df.groupby("traversal"):
        latlon = rows[["lat", "lon"]].to_numpy()
        dist = pairwise_haversine(latlon, latlon)[np.triu_indices(len(rows), 1)]
        assert dist.min() > 5.0  # not neighbouring frames (12 m apart in the tiny preset)


def test_selection_errors(predicted, tmp_path):
    with pytest.raises(SemlocInputError, match="covers"):
        select_pseudo_labels(predicted[0], tmp_path / "a", min_coverage=N_CLASSES + 1)
    with pytest.raises(SemlocInputError, match="not query traversal"):
        select_pseudo_labels(predicted[0], tmp_path / "b", traversals=["overcast-reference"])
    with pytest.raises(SemlocInputError, match="differ"):
        select_pseudo_labels(predicted[0], predicted[0])


# ---------------------------------------------------------------------------- retrain-2
def test_build_retrain2_unites_pseudo_and_adjusted_source(synthtown, predicted, tmp_path):
    retrain1 = tmp_path / "retrain1"
    training, _ = select_pseudo_labels(predicted[0], retrain1, per_traversal=2)
    source = GeoImageTable.load(synthtown.root / "source-city" / "manifest.csv")
    adjust_dataset(source, 0.5, tmp_path / "adjusted", progress=False)
    union = build_retrain2(retrain1, tmp_path / "adjusted", tmp_path / "retrain2")
    assert len(union) == len(training) + len(source)
    assert union.df["origin"].value_counts().to_dict() == {
        "pseudo": len(training),
        "source": len(source),
    }
    assert (union.df["role"] == "query").all()  # no cross-city retrieval validation
    src = union.df[union.df["origin"] == "source"]
    assert (src["split"] == "train").sum() == round(0.75 * len(source))
    reloaded = GeoImageTable.load(tmp_path / "retrain2")
    assert (reloaded.df["label_path"] != "").all() and set(reloaded.df["split"]) == {"train", "val"}


def test_mask_path_mirrors_the_predicted_layout_for_absolute_paths(tmp_path):
    from semloc.data.datasets import mask_path
    from semloc.data.images import mirrored_key

    root = tmp_path / "data"
    masks = tmp_path / "masks"
    assert mask_path(masks, "a/b.jpg") == masks / "a" / "b.png"
    assert mask_path(masks, str(root / "a" / "b.jpg"), root) == masks / "a" / "b.png"
    outside = tmp_path / "elsewhere" / "c.jpg"  # absolute, not under the table's folder
    expected = masks / outside.relative_to(outside.anchor).with_suffix(".png")
    assert mask_path(masks, str(outside), root) == expected
    assert str(mirrored_key(outside, root)).startswith(str(outside.relative_to("/").parts[0]))
