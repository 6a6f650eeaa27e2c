"""What ``semloc evaluate`` describes its methods with: a zoo card or bundle, a
``SEGMENTER+SD`` pair, or a PlaceRecognitionModule checkpoint, each as a
:data:`~semloc.retrieval.scoring.TableDescriber` (a table of images -> one descriptor
per row). Everything is loaded (and so checked) here, before any output is written."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.retrieval.scoring import TableDescriber
from semloc.zoo.model import ZooModel, load
from semloc.zoo.preprocess import image_chunks
from semloc.zoo.semantic import BATCH_SIZE, describe_semantic


def zoo_describers(
    names: Sequence[str], segmenter: str | os.PathLike | None = None
) -> dict[str, TableDescriber]:
    """A :data:`~semloc.retrieval.scoring.TableDescriber` per zoo card or bundle folder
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
    """A :data:`~semloc.retrieval.scoring.TableDescriber` per PlaceRecognitionModule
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
