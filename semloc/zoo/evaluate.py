"""Recall of a loaded zoo model on a split of a dataset, with the split it was trained with.

What a model card reports (``metrics``) is measured here on the exported bundle itself
(after PCA and half-precision storage), not copied from training: the images and the
geographic split are rebuilt from the bundle's ``training.yaml`` data settings through
:class:`~semloc.data.datamodule.GeoDataModule`, as in training and validation.
"""

from __future__ import annotations

import inspect
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from semloc.data.datamodule import GeoDataModule
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.evaluation import TableDescriber
from semloc.retrieval.metrics import DEFAULT_RADIUS_M, evaluate
from semloc.retrieval.search import exact_search
from semloc.zoo.model import ZooModel, load
from semloc.zoo.preprocess import image_chunks
from semloc.zoo.semantic import BATCH_SIZE, describe_semantic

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


def zoo_describers(
    names: Sequence[str], segmenter: str | os.PathLike | None = None
) -> dict[str, TableDescriber]:
    """A :data:`~semloc.retrieval.evaluation.TableDescriber` per zoo card or bundle folder
    of ``names``, for ``semloc evaluate``: an RGB model (LD-VL, or a segmentation bundle's
    Eq. 3.1 descriptor) describes the table's photographs; an SD model describes the
    colour-coded masks that a segmenter predicts for them: the one a name
    ``SEGMENTER+SD`` gives, else ``segmenter`` (a card or bundle, required then;
    :func:`~semloc.zoo.semantic.describe_semantic`). Images are read
    :data:`~semloc.zoo.semantic.BATCH_SIZE` at a time, with each model's own preprocessing.
    """
    labeller = None if segmenter is None else load(segmenter)
    describers: dict[str, TableDescriber] = {}
    for name in names:
        own_labeller, model_name = _segmenter_and_model(name)
        model = load(model_name)
        if model.modality == "segmentation":
            masks_by = own_labeller or labeller
            if masks_by is None:
                raise SemlocInputError(
                    f"{name}: an SD model describes segmentations: give --segmenter CARD|BUNDLE "
                    f"or the method SEGMENTER+{name}"
                )
            describers[name] = _semantic_describer(masks_by, model)
        elif own_labeller is not None:
            raise SemlocInputError(f"{name}: {model_name} is not an SD model (input.modality)")
        elif model.modality == "rgb":
            describers[name] = _rgb_describer(model)
        else:
            raise SemlocInputError(
                f"{name}: input.modality: expected rgb or segmentation, got {model.modality}"
            )
    return describers


def _segmenter_and_model(name: str) -> tuple[ZooModel | None, str]:
    """``SEGMENTER+SD`` -> (the loaded segmenter, ``SD``); any other name -> (None, name).
    A bundle folder whose path holds a ``+`` is taken as a folder."""
    if "+" not in name or Path(name).is_dir():
        return None, name
    segmenter, model = name.split("+", 1)
    return load(segmenter), model


def checkpoint_describers(
    checkpoints: Sequence[str | os.PathLike], segmenter: str | os.PathLike | None = None
) -> dict[str, TableDescriber]:
    """A :data:`~semloc.retrieval.evaluation.TableDescriber` per PlaceRecognitionModule
    checkpoint, for ``semloc evaluate``. Without ``segmenter`` each describes its images as
    in training (:func:`~semloc.tasks.extract.checkpoint_describer`; an SD checkpoint reads
    the rows' label maps). With one, an SD checkpoint describes the colour-coded masks the
    segmenter predicts for the photographs, as a zoo SD model does: the checkpoint is
    exported to a temporary bundle (:func:`~semloc.zoo.export.export_checkpoint`) and read
    back, so both paths share one implementation."""
    from semloc.tasks.extract import checkpoint_describer, datamodule_settings
    from semloc.zoo.export import export_checkpoint

    labeller = None if segmenter is None else load(segmenter)
    describers: dict[str, TableDescriber] = {}
    for checkpoint in checkpoints:
        modality = datamodule_settings(Path(checkpoint), None).get("modality", "rgb")
        if labeller is None or modality != "segmentation":
            describers[str(checkpoint)] = checkpoint_describer(Path(checkpoint))
            continue
        with tempfile.TemporaryDirectory() as tmp:
            model = load(export_checkpoint(checkpoint, Path(tmp) / "bundle"))
        describers[str(checkpoint)] = _semantic_describer(labeller, model)
    return describers


def _paths(table: GeoImageTable) -> list:
    return [table.resolve(p) for p in table.paths()]


def _rgb_describer(model: ZooModel) -> TableDescriber:
    def describe(table: GeoImageTable) -> np.ndarray:
        chunks = image_chunks(_paths(table), BATCH_SIZE)
        return np.concatenate([model.describe(chunk).numpy() for chunk in chunks])

    return describe


def _semantic_describer(segmenter: ZooModel, sd_model: ZooModel) -> TableDescriber:
    return lambda table: describe_semantic(segmenter, sd_model, _paths(table))
