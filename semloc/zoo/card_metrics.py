"""What a model card reports, measured on the loaded bundle: the recall of a place-recognition
model on a split of a dataset (with the split it was trained with), and a segmenter's IoU.

What a model card reports (``metrics``) is measured here on the exported bundle itself
(after PCA and half-precision storage), not copied from training: the images and the
geographic split are rebuilt from the bundle's ``training.yaml`` data settings through
:class:`~semloc.data.datamodule.GeoDataModule`, as in training and validation.
"""

from __future__ import annotations

import inspect
import os
from typing import Any

import numpy as np

from semloc.data.datamodule import GeoDataModule
from semloc.data.images import load_label, load_rgb
from semloc.data.palette import CAMVID_CLASSES, N_CLASSES, VOID
from semloc.data.table import GeoImageTable
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, evaluate
from semloc.retrieval.search import exact_search
from semloc.zoo.model import SegmentationModel, ZooModel

_IGNORED = {"root", "generate", "generate_seed", "query_traversals", "descriptor_stores"}
RECALL_NS = (1, 5, 10)


def datamodule_for(model: ZooModel, data: str | os.PathLike, **overrides: Any) -> GeoDataModule:
    """A datamodule over ``data`` with the image and split settings ``model`` was trained with."""
    saved = dict(model.training_config.get("data") or {})
    accepted = set(inspect.signature(GeoDataModule).parameters) - _IGNORED
    settings = {k: v for k, v in saved.items() if k in accepted} | overrides
    return GeoDataModule(root=str(data), **settings)


def embed_table(model: ZooModel, datamodule: GeoDataModule, table: GeoImageTable) -> np.ndarray:
    """``(n, D)`` descriptors of a table's rows, images built by ``datamodule`` as in training."""
    return np.concatenate([model.describe(b["image"]).numpy() for b in datamodule.loader(table)])


def evaluate_model(
    model: ZooModel, data: str | os.PathLike, split: str = "test", **overrides: Any
) -> dict[str, float]:
    """``{split}/recall@1|5|10`` and ``{split}/top1_recall@25m`` of ``model`` on ``data``."""
    datamodule = datamodule_for(model, data, **overrides)
    datamodule.setup()
    database, queries = datamodule.split(split)
    ns = [n for n in RECALL_NS if n <= len(database)]
    found = exact_search(
        embed_table(model, datamodule, queries), embed_table(model, datamodule, database), max(ns)
    )
    radius = DEFAULT_RADIUS_M
    result = evaluate(found.indices, queries, database, radius_m=radius, ns=ns, ds=(radius,))
    scores = {f"{split}/recall@{n}": result["recall@N"][n] for n in ns}
    scores[f"{split}/top1_recall@{radius:g}m"] = result["top1_recall@D"][radius]
    return {key: round(float(value), 6) for key, value in scores.items()}


def segmentation_iou(model: SegmentationModel, table: GeoImageTable, batch: int = 8) -> dict:
    """Per-class IoU and their mean of a segmenter on ``table``'s labelled images, at the
    labels' resolution (:meth:`SegmentationModel.segment`), void pixels ignored: how the
    CamVid cards and CamVid-C (:mod:`semloc.data.camvid_c`) are scored. A class absent
    from both truth and prediction has IoU 0/0 and is left out of the mean."""
    conf = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
    paths, labels = list(table.absolute("path")), list(table.absolute("label_path"))
    for start in range(0, len(paths), batch):
        images = [load_rgb(p) for p in paths[start : start + batch]]
        for predicted, label in zip(
            model.segment(images), labels[start : start + batch], strict=True
        ):
            truth = load_label(label)
            keep = truth != VOID
            pairs = truth[keep].astype(np.int64) * N_CLASSES + predicted[keep]
            conf += np.bincount(pairs, minlength=N_CLASSES**2).reshape(N_CLASSES, N_CLASSES)
    inter = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - inter
    per_class = {
        name: round(float(inter[c] / union[c]), 4)
        for c, name in enumerate(CAMVID_CLASSES)
        if union[c] > 0
    }
    return {
        "miou": round(float(np.mean(list(per_class.values()))), 4),
        "per_class_iou": per_class,
        "images": len(paths),
    }
