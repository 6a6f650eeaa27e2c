"""Pseudo-labelling a dataset with a pretrained segmentation model (thesis Section 3.2, step 1).

The thesis segmented every image of the RobotCar Seasons traversals with the
CamVid-pretrained DeepLabV3+ and then picked the best-segmented ones as training
labels. :func:`predict_masks` does the first part for any dataset: per image it
writes the predicted class ids, their colour-coded rendering (the input of the SD
network), the per-pixel confidence that :mod:`semloc.weak.self_training` thresholds
per class, and the per-image statistics that :mod:`semloc.weak.select` ranks by.

Layout of ``out``::

    predict.json                  what decides the outputs (data, checkpoint, input size)
    labels/<path>.png             uint8 class ids at the image's own resolution (<path>: the
                                  row's image path, suffix .png; see ``output_key``)
    colour/<path>.png             CamVid colours of the same labels
    maxprob/<path>.png            uint8 round(255 x max softmax probability) per pixel, at the
                                  labels' resolution (the confidence of each label)
    confidence.csv                one row of statistics per image (CONFIDENCE_COLUMNS)
    manifest.csv                  the dataset's table: ``path`` absolute, ``label_path`` the
                                  predicted labels (relative, "" where not predicted),
                                  ``gt_label_path`` the dataset's own labels (absolute or "")

Images are processed batch by batch (bounded memory). Each image's files are written
atomically and then its statistics row appended, so an interrupted run resumes with
the images that have all three files and a row.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from torch import Tensor

from semloc.data.images import load_rgb
from semloc.data.palette import CAMVID_CLASSES, N_CLASSES, colorize
from semloc.data.readers import read_dataset
from semloc.data.table import GeoImageTable
from semloc.errors import FINITE_POSITIVE, SemlocInputError, list_of, require_file
from semloc.io import write_text_atomic
from semloc.models.inference import inference_runner
from semloc.weak._common import (
    output_keys,
    prepare_output,
    refuse_same_folder,
    save_png,
    table_id,
)

SegmentationFn = Callable[[Tensor], Tensor | np.ndarray]
"""(B, 3, H, W) float images in [0, 1] -> (B, C, h, w) softmax probabilities."""

COVERAGE_MIN_FRACTION = 0.01  # a class "covers" an image from 1 % of its pixels
CLASS_COLUMNS = tuple(f"frac_{name.lower()}" for name in CAMVID_CLASSES)
STAT_COLUMNS = ("mean_max_prob", "mean_entropy", "coverage", *CLASS_COLUMNS)
CONFIDENCE_COLUMNS = ("path", "traversal", "role", "frame", *STAT_COLUMNS)
CONFIDENCE_FILE = "confidence.csv"
ECHO = "predict.json"
LABELS_DIR = "labels"
MAXPROB_DIR = "maxprob"
IMAGE_DIRS = (LABELS_DIR, "colour", MAXPROB_DIR)  # one PNG per image in each
POSITIVE_FACTORS = list_of(FINITE_POSITIVE)  # the input scales of multi-scale labels


def load_segmentation_model(checkpoint: str | Path) -> SegmentationFn:
    """The class probabilities of a trained SegmentationModule checkpoint (its
    ``predict_probs``, through an inference copy of the network), on CUDA when available."""
    # Imported on use: Lightning and the task module are needed only with a checkpoint.
    from semloc.tasks.segmentation import SegmentationModule

    require_file(checkpoint, "checkpoint")
    module = SegmentationModule.load_from_checkpoint(checkpoint, map_location="cpu")
    module.to(torch.device("cuda" if torch.cuda.is_available() else "cpu"))
    # the inference path chosen for this machine: predict_probs' numbers up to float
    # rounding; DeepLabV3+ (MobileNetV2, 120x160) gained 1.2-1.5x from the folded copy on
    # the CPUs of benchmarks/results/extract.json
    run = inference_runner(module.net)
    return lambda images: run(images.float()).softmax(dim=1)


def confidence_stats(probs: Tensor) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Argmax labels, max-probability map and statistics of one (C, H, W) probability map.

    The labels are (H, W) uint8 class ids, the map (H, W) uint8 round(255 x max
    probability): 256 levels are enough to rank pixels by confidence, and a PNG stores
    them without loss.

    Statistics: mean max-probability, mean entropy (nats), coverage (number of classes
    on at least 1 % of the pixels) and the pixel fraction of each class.
    """
    max_prob, labels = probs.max(dim=0)
    entropy = -(probs * probs.clamp_min(1e-12).log()).sum(dim=0)
    fractions = torch.bincount(labels.flatten(), minlength=N_CLASSES).double() / labels.numel()
    stats = {
        "mean_max_prob": float(max_prob.mean()),
        "mean_entropy": float(entropy.mean()),
        "coverage": int((fractions >= COVERAGE_MIN_FRACTION).sum()),
        **{col: float(f) for col, f in zip(CLASS_COLUMNS, fractions, strict=True)},
    }
    levels = (max_prob * 255).round().clamp(0, 255).to(torch.uint8)
    return labels.to(torch.uint8).numpy(), levels.numpy(), stats


def read_confidence(path: str | Path) -> pd.DataFrame:
    """The statistics rows of a ``confidence.csv`` (last row per image; incomplete rows dropped)."""
    path = Path(path)
    require_file(path, "confidence file")
    try:
        df = pd.read_csv(path, on_bad_lines="skip", dtype={"path": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise SemlocInputError(f"{path}: not a readable confidence CSV ({exc})") from None
    missing = [c for c in CONFIDENCE_COLUMNS if c not in df.columns]
    if missing:
        raise SemlocInputError(f"{path}: missing column(s) {', '.join(missing)}")
    df = df.dropna(subset=list(CONFIDENCE_COLUMNS))
    return df.drop_duplicates("path", keep="last").reset_index(drop=True)


def _drop_partial_line(path: Path) -> None:
    """Cut a last line left without its newline by an interrupted append."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        with path.open("r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


def _image_tensor(path: Path, image_size: tuple[int, int] | None) -> tuple[Tensor, tuple[int, int]]:
    """(3, h, w) float image in [0, 1] resized (bilinear, antialiased) to ``image_size``, and
    the image's own (H, W)."""
    image = torch.from_numpy(load_rgb(path).copy()).permute(2, 0, 1).float() / 255.0
    size = (image.shape[1], image.shape[2])
    if image_size is not None:
        image = F.interpolate(
            image[None],
            size=tuple(image_size),
            mode="bilinear",
            align_corners=False,
            antialias=True,
        )[0]
    return image, size


def _batches(
    items: Iterable[tuple[int, Path]], image_size: tuple[int, int] | None, batch_size: int
) -> Iterator[tuple[list[int], list[tuple[int, int]], Tensor]]:
    """Row indices, original (H, W) sizes and stacked inputs; a batch holds one input size."""
    rows: list[int] = []
    sizes: list[tuple[int, int]] = []
    inputs: list[Tensor] = []
    for row, path in items:
        image, size = _image_tensor(path, image_size)
        if inputs and (len(inputs) == batch_size or image.shape != inputs[0].shape):
            yield rows, sizes, torch.stack(inputs)
            rows, sizes, inputs = [], [], []
        rows.append(row)
        sizes.append(size)
        inputs.append(image)
    if inputs:
        yield rows, sizes, torch.stack(inputs)


def _probabilities(model: SegmentationFn, inputs: Tensor, scales: Sequence[float]) -> Tensor:
    """The class probabilities of a batch, averaged over ``scales``: each scale runs the
    model on the batch resized by that factor and brings its probabilities back to the
    batch's size: multi-scale testing, as DeepLabV3+ is evaluated, for pseudo labels (on
    SynthTown `default` scales 1 and 1.5 did not give a better student; docs/training.md)."""
    per_scale = [_checked(model, _resized(inputs, scale)) for scale in scales]
    if len(per_scale) == 1:
        return per_scale[0]
    size = (inputs.shape[-2], inputs.shape[-1])
    return torch.stack([_at_size(probs, size) for probs in per_scale]).mean(dim=0)


def _resized(inputs: Tensor, scale: float) -> Tensor:
    """(B, 3, H, W) images resized bilinearly by ``scale`` (each side at least one pixel)."""
    if scale == 1.0:
        return inputs
    size = [max(1, round(side * scale)) for side in inputs.shape[-2:]]
    return F.interpolate(inputs, size=size, mode="bilinear", align_corners=False)


def _checked(model: SegmentationFn, inputs: Tensor) -> Tensor:
    """Run the model on a batch and check that it returned class probabilities."""
    with torch.no_grad():
        probs = torch.as_tensor(model(inputs)).float().cpu()
    batch = inputs.shape[0]
    if probs.ndim != 4 or probs.shape[:2] != (batch, N_CLASSES):
        raise SemlocInputError(
            f"segmentation model must return ({batch}, {N_CLASSES}, H, W) probabilities, "
            f"got shape {tuple(probs.shape)}"
        )
    if (probs.sum(dim=1) - 1).abs().max() > 1e-3:
        raise SemlocInputError("segmentation model output is not softmax probabilities")
    return probs


class _ConfidenceLog:
    """Appends statistics rows to ``confidence.csv`` (header written once), flushed per row."""

    def __init__(self, path: Path, restart: bool) -> None:
        if restart and path.exists():
            path.unlink()
        _drop_partial_line(path)
        new = not path.is_file() or path.stat().st_size == 0
        self._file = path.open("a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=CONFIDENCE_COLUMNS)
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        os.fsync(self._file.fileno())
        self._file.close()


def _predicted_rows(out: Path, table: GeoImageTable, keys: list[str]) -> set[str]:
    """Absolute image paths whose label, colour and max-probability files and statistics row
    all exist."""
    log = out / CONFIDENCE_FILE
    logged = set(read_confidence(log)["path"]) if log.is_file() else set()
    return {
        path
        for path, key in zip(table.paths(), keys, strict=True)
        if path in logged and all((out / folder / key).is_file() for folder in IMAGE_DIRS)
    }


def predict_masks(
    checkpoint: str | Path | None,
    data: str | Path | GeoImageTable,
    out: str | Path,
    traversals: Iterable[str] | None = None,
    batch_size: int = 8,
    image_size: tuple[int, int] | None = None,
    model: SegmentationFn | None = None,
    progress: bool = True,
    scales: Sequence[float] = (1.0,),
) -> GeoImageTable:
    """Segment every image of ``data`` and write labels, colour images and confidences.

    Thesis Section 3.2: all images of the traversals are segmented with the
    pretrained model before the best-labelled ones are selected
    (:func:`semloc.weak.select.select_pseudo_labels`).

    Args:
        checkpoint: a SegmentationModule checkpoint; None when ``model`` is given.
        data: a dataset folder or manifest (any :func:`read_dataset` format), or a table.
        out: output folder (layout in the module docstring).
        traversals: segment only these traversals (default: all); the manifest still
            lists every row, with ``label_path`` empty where nothing was predicted.
        batch_size: images per forward pass.
        image_size: network input (height, width); each image's own size when None.
            Probabilities are resized back bilinearly before the argmax.
        model: any callable mapping (B, 3, H, W) images in [0, 1] to (B, 11, h, w)
            softmax probabilities, used instead of ``checkpoint``.
        progress: show a progress bar on stderr.
        scales: input scales (factors of ``image_size``) whose probabilities are averaged
            (multi-scale pseudo labels); one pass at the input size by default.

    Returns the manifest table (also written to ``<out>/manifest.csv``). Rerunning
    with the same data, checkpoint and input size skips the images already done.
    """
    out = Path(out)
    if (checkpoint is None) == (model is None):
        raise SemlocInputError("predict_masks needs exactly one of checkpoint or model")
    if batch_size < 1:
        raise SemlocInputError(f"batch_size must be at least 1, got {batch_size}")
    if not POSITIVE_FACTORS[0](list(scales)):
        raise SemlocInputError(f"scales: expected positive factors, got {list(scales)}")
    if not isinstance(data, GeoImageTable):
        refuse_same_folder(out, Path(data))
        data = read_dataset(data)
    wanted = _wanted_rows(data, traversals)
    table = data.rebased(out, data.absolute("path"), gt_label_path=data.absolute("label_path"))
    keys = output_keys(data)
    echo = {
        "data": table_id(data),
        "checkpoint": None if checkpoint is None else str(Path(checkpoint).resolve()),
        "image_size": None if image_size is None else list(image_size),
        "scales": [float(s) for s in scales],
    }
    log = _ConfidenceLog(out / CONFIDENCE_FILE, restart=not prepare_output(out, ECHO, echo))
    try:
        done = _predicted_rows(out, table, keys)
        todo = np.flatnonzero(wanted & ~np.isin(table.paths(), list(done))).tolist()
        if todo and model is None:
            assert checkpoint is not None  # exactly one of checkpoint and model, checked above
            model = load_segmentation_model(checkpoint)
        columns = (TextColumn("segment"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        with Progress(*columns, console=Console(stderr=True), disable=not progress) as bar:
            task = bar.add_task("segment", total=len(todo))
            items = ((i, Path(table.df.at[i, "path"])) for i in todo)
            for rows, sizes, inputs in _batches(items, image_size, batch_size):
                assert model is not None  # loaded above whenever there is a row to do
                probs = _probabilities(model, inputs, scales)
                for j, (row, size) in enumerate(zip(rows, sizes, strict=True)):
                    probs_j = _at_size(probs[j : j + 1], size)[0]
                    labels, max_prob, stats = confidence_stats(probs_j)
                    save_png(out / LABELS_DIR / keys[row], labels)
                    save_png(out / "colour" / keys[row], colorize(labels))
                    save_png(out / MAXPROB_DIR / keys[row], max_prob)
                    record = table.df.loc[row, ["path", "traversal", "role", "frame"]].to_dict()
                    log.write({**record, **stats})
                bar.advance(task, len(rows))
    finally:
        log.close()
    return _finish(out, table, keys)


def _wanted_rows(table: GeoImageTable, traversals: Iterable[str] | None) -> np.ndarray:
    """Mask of the rows of the chosen traversals (all rows when None)."""
    if traversals is None:
        return np.ones(len(table), dtype=bool)
    traversals = list(traversals)
    unknown = sorted(set(traversals) - set(table.traversals))
    if unknown:
        raise SemlocInputError(f"{table.source}: unknown traversal(s) {', '.join(unknown)}")
    return np.isin(table.column("traversal"), traversals)


def _at_size(probs: Tensor, size: tuple[int, int]) -> Tensor:
    """(B, C, h, w) probabilities resized bilinearly to ``size`` (H, W), still summing to 1."""
    if probs.shape[-2:] == size:
        return probs
    return F.interpolate(probs, size=size, mode="bilinear", align_corners=False)


def _finish(out: Path, table: GeoImageTable, keys: list[str]) -> GeoImageTable:
    """Rewrite ``confidence.csv`` in table order and write the manifest."""
    done = _predicted_rows(out, table, keys)
    confidence = read_confidence(out / CONFIDENCE_FILE).set_index("path")
    order = [p for p in table.paths() if p in done]
    write_text_atomic(
        out / CONFIDENCE_FILE, confidence.loc[order].reset_index().to_csv(index=False)
    )
    predicted = np.isin(table.paths(), list(done))
    table = table.rebased(
        out, table.paths(), label_path=np.where(predicted, [f"{LABELS_DIR}/{k}" for k in keys], "")
    )
    table.save(out / "manifest.csv")
    return table
