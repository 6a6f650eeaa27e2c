"""Class-balanced pseudo labels for retraining the segmenter (thesis Section 3.2, with CBST).

The thesis's selection (:mod:`semloc.weak.select`) ranks whole images by their mean
max-probability and trusts every pixel of the best ones; retraining on them gives no
mIoU gain over the teacher: the confident images are confident mostly about sky and
road, and their wrong pixels are trusted as much as their right ones. Class-balanced
self-training (CBST, Zou et al., ECCV 2018) selects pixels instead, per class: of the
pixels predicted as a class, the ``keep_fraction`` most confident are kept and the rest
become void (ignored by the loss). Each class keeps its own top p %, so rare classes
(poles, signs, pedestrians) are not drowned by the confident sky and road, as they
would be under one global threshold.

:func:`select_class_balanced` does this with the outputs of
:func:`semloc.weak.predict.predict_masks`:

* images: every predicted query image of the chosen traversals whose geographic split
  is train or val. Never test: the segmenter must not train on the queries that
  localization is tested on, so, unlike the thesis mode, no row has to leave the
  localization table;
* thresholds: :func:`class_thresholds`, from per-class 256-bin histograms of the
  images' ``maxprob/`` maps (one image at a time: bounded memory);
* labels: the predicted labels with every pixel below its class's threshold set to void;
* a seeded random 75 % / 25 % train / val split of the images (thesis Section 3.2).

Layout of ``out``::

    self_training.json           the parameters and the thresholds
    labels/<path>.png            the masked labels (<path> as under the predicted folder)
    thresholds.json              per class name: ``threshold`` on the maxprob scale (a pixel is
                                 kept when round(255 x max probability) >= threshold; 256:
                                 class never predicted, nothing kept), ``pixels`` predicted
                                 as the class and the ``kept_fraction`` of them
    manifest.csv                 training set: absolute paths, ``label_path`` = masked labels,
                                 ``split`` = train | val, ``origin`` = pseudo,
                                 ``source_split`` = the image's split in the dataset
    localization/manifest.csv    the predicted table, every row (``label_path``: the
                                 dataset's own labels), readable by ``read_dataset``

A rerun with the same parameters that finds the same thresholds keeps the masked labels
already written (each is written atomically), so an interrupted run resumes.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from semloc.data.images import load_label
from semloc.data.palette import CAMVID_CLASSES, N_CLASSES, VOID
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic
from semloc.weak._common import (
    LOCALIZATION_DIR,
    load_predicted,
    localization_table,
    prepare_output,
    pseudo_training_set,
    query_rows,
    random_split,
    refuse_same_folder,
    require_labels,
    save_png,
    table_id,
)
from semloc.weak.predict import LABELS_DIR, MAXPROB_DIR

ECHO = "self_training.json"
THRESHOLDS_FILE = "thresholds.json"
LEVELS = 256  # maxprob levels 0..255; the threshold LEVELS keeps nothing
TRAINING_SPLITS = ("train", "val")

MapFiles = tuple[str, Path, Path]
"""An image's key under the predicted folder, its label file and its maxprob file."""


def class_thresholds(
    predicted_dir: str | Path,
    rows: np.ndarray | GeoImageTable,
    keep_fraction: float,
) -> np.ndarray:
    """Per-class max-probability thresholds keeping each class's most confident pixels (CBST).

    Args:
        predicted_dir: the output folder of :func:`~semloc.weak.predict.predict_masks`.
        rows: the images to count: a boolean mask over the rows of its manifest, or a
            table of some of those rows (e.g. a ``subset`` of it).
        keep_fraction: fraction in (0, 1] of the pixels predicted as each class to keep.

    Returns an (N_CLASSES,) int array on the maxprob scale: for class c, a pixel
    predicted as c is kept when its ``maxprob`` level (round(255 x max probability)) is
    at least ``thresholds[c]``, which keeps the round(``keep_fraction`` x n_c) most
    confident of the n_c pixels predicted as c, and more only where the pixel at that
    rank ties with less confident ones (256 levels). A class never predicted gets 256:
    nothing kept.
    """
    _require_keep_fraction(keep_fraction)
    predicted_dir = Path(predicted_dir)
    if not isinstance(rows, GeoImageTable):
        rows = _rows_of_mask(load_predicted(predicted_dir), rows)
    return _thresholds(_histograms(_map_files(predicted_dir, rows)), keep_fraction)


def select_class_balanced(
    predicted: GeoImageTable | str | Path,
    out: str | Path,
    keep_fraction: float = 0.5,
    splits: Iterable[str] = TRAINING_SPLITS,
    traversals: Iterable[str] | None = None,
    train_fraction: float = 0.75,
    seed: int = 0,
) -> tuple[GeoImageTable, GeoImageTable]:
    """Class-balanced pseudo labels of the train/val query images (thesis Section 3.2, CBST).

    Args:
        predicted: the output folder (or manifest, or table) of ``predict_masks``.
        out: output folder (layout in the module docstring), e.g.
            ``runs/weak/synthtown/cbst``.
        keep_fraction: fraction of each class's predicted pixels kept (CBST's p).
        splits: the geographic splits whose query images are used, of train and val
            (test is refused: the segmenter must not train on the test queries).
        traversals: query traversals to use (default: all).
        train_fraction: fraction of the images in the training split, the rest val.
        seed: seed of the train/val split.

    Returns ``(training_set, localization_table)``; the localization table holds every
    row of the predicted table, with the dataset's own labels.
    """
    out = Path(out)
    table = load_predicted(predicted)
    if table.root is None:
        raise SemlocInputError(f"{table.source}: table has no folder (the predicted maps' root)")
    refuse_same_folder(out, table.root)
    _require_keep_fraction(keep_fraction)
    splits = _training_splits(splits)
    traversals = None if traversals is None else list(traversals)
    chosen = query_rows(table, traversals) & np.isin(table.column("split"), splits)
    chosen &= table.column("label_path") != ""
    if not chosen.any():
        raise SemlocInputError(
            f"{table.source}: no query image with predicted labels in split(s) {', '.join(splits)}"
        )
    images = table.subset(chosen)
    files = _map_files(table.root, images)
    histograms = _histograms(files)
    thresholds = _thresholds(histograms, keep_fraction)
    image_splits = random_split(len(images), train_fraction, seed)
    echo = {
        "predicted": table_id(table),
        "keep_fraction": keep_fraction,
        "splits": splits,
        "traversals": traversals,
        "train_fraction": train_fraction,
        "seed": seed,
        "thresholds": thresholds.tolist(),
    }
    resume = prepare_output(out, ECHO, echo)
    masked = [out / LABELS_DIR / key for key, _, _ in files]
    for target, (_, label_file, maxprob_file) in zip(masked, files, strict=True):
        if not (resume and target.is_file()):
            save_png(target, _masked_labels(label_file, maxprob_file, thresholds))
    write_json_atomic(out / THRESHOLDS_FILE, _threshold_record(histograms, thresholds))
    labels = [str(path.resolve()) for path in masked]
    training = pseudo_training_set(images, labels, image_splits, out)
    localization = localization_table(table, [], out / LOCALIZATION_DIR)
    training.save(out / "manifest.csv")
    localization.save(out / LOCALIZATION_DIR / "manifest.csv")
    return training, localization


def _require_keep_fraction(keep_fraction: float) -> None:
    if not 0.0 < keep_fraction <= 1.0:
        raise SemlocInputError(f"keep_fraction must be in (0, 1], got {keep_fraction}")


def _training_splits(splits: Iterable[str]) -> list[str]:
    """The chosen splits, which must be some of train and val."""
    splits = list(splits)
    bad = sorted(set(splits) - set(TRAINING_SPLITS))
    if not splits or bad:
        raise SemlocInputError(
            f"splits must be some of {', '.join(TRAINING_SPLITS)}, got {', '.join(splits) or '[]'}"
            " (the segmenter never trains on the test queries)"
        )
    return splits


def _rows_of_mask(table: GeoImageTable, mask: np.ndarray) -> GeoImageTable:
    """The rows of a boolean ``mask`` over ``table``."""
    mask = np.asarray(mask)
    if mask.dtype != bool or mask.shape != (len(table),):
        raise SemlocInputError(
            f"{table.source}: rows must be a boolean mask of its {len(table)} rows, "
            f"got {mask.dtype} of shape {mask.shape}"
        )
    return table.subset(mask)


def _map_files(predicted_dir: Path, table: GeoImageTable) -> list[MapFiles]:
    """Each row's key, predicted label file and maxprob file under ``predicted_dir``."""
    require_labels(table, "class-balanced self-training")
    labels_dir = predicted_dir.resolve() / LABELS_DIR
    files = []
    for label in map(Path, table.absolute("label_path")):
        if not label.is_relative_to(labels_dir):
            raise SemlocInputError(f"{table.source}: label {label} is not under {labels_dir}")
        key = label.relative_to(labels_dir)
        maxprob = predicted_dir / MAXPROB_DIR / key
        if not maxprob.is_file():
            raise SemlocInputError(
                f"{maxprob}: max-probability map not found; run predict_masks on "
                f"{predicted_dir} again (it resumes, adding the missing maps)"
            )
        files.append((key.as_posix(), label, maxprob))
    return files


def _read_maps(label_file: Path, maxprob_file: Path) -> tuple[np.ndarray, np.ndarray]:
    """An image's (H, W) predicted labels and maxprob levels, checked to be the same size."""
    labels, levels = load_label(label_file), load_label(maxprob_file)
    if labels.shape != levels.shape:
        raise SemlocInputError(
            f"{maxprob_file}: size {levels.shape} differs from its labels' {labels.shape}"
        )
    return labels, levels


def _histograms(files: list[MapFiles]) -> np.ndarray:
    """(N_CLASSES, 256) pixel counts per predicted class and maxprob level, image by image."""
    counts = np.zeros(N_CLASSES * LEVELS, dtype=np.int64)
    for _, label_file, maxprob_file in files:
        labels, levels = _read_maps(label_file, maxprob_file)
        valid = labels < N_CLASSES
        bins = labels[valid].astype(np.int64) * LEVELS + levels[valid]
        counts += np.bincount(bins, minlength=N_CLASSES * LEVELS)
    return counts.reshape(N_CLASSES, LEVELS)


def _thresholds(histograms: np.ndarray, keep_fraction: float) -> np.ndarray:
    """Per class, the highest level at or above which round(p x n_c) pixels (at least 1) lie."""
    at_least = histograms[:, ::-1].cumsum(axis=1)[:, ::-1]  # [c, v]: pixels of c at level >= v
    pixels = at_least[:, 0]
    keep = np.maximum(1, np.floor(keep_fraction * pixels + 0.5)).astype(np.int64)
    thresholds = (at_least >= keep[:, None]).sum(axis=1) - 1
    thresholds[pixels == 0] = LEVELS
    return thresholds


def _masked_labels(label_file: Path, maxprob_file: Path, thresholds: np.ndarray) -> np.ndarray:
    """The predicted labels with every pixel below its class's threshold set to void."""
    labels, levels = _read_maps(label_file, maxprob_file)
    lookup = np.full(256, LEVELS, dtype=np.int64)  # ids outside the classes become void
    lookup[:N_CLASSES] = thresholds
    return np.where(levels >= lookup[labels], labels, VOID).astype(np.uint8)


def _threshold_record(histograms: np.ndarray, thresholds: np.ndarray) -> dict[str, Any]:
    """``thresholds.json``: per class name, threshold, predicted pixels and kept fraction."""
    record = {}
    for name, counts, threshold in zip(CAMVID_CLASSES, histograms, thresholds, strict=True):
        pixels = int(counts.sum())
        kept = int(counts[threshold:].sum())
        record[name] = {
            "threshold": int(threshold),
            "pixels": pixels,
            "kept_fraction": kept / pixels if pixels else 0.0,
        }
    return record
