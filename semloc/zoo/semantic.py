"""RGB images -> semantic descriptors (SD-VL) with zoo models: segment, colour-code, describe.

The SD branch of the online path (thesis Fig. 3.1) as one call: a segmentation bundle
labels each photograph (:meth:`~semloc.zoo.model.SegmentationModel.segment`, label maps at
the photograph's own size), the label maps are colour-coded with the CamVid palette
(:func:`~semloc.data.palette.colorize`), which is what an SD network is trained on
(``data.modality: segmentation``), and the SD bundle describes the colour-coded masks.
The :class:`~semloc.zoo.localizer.Localizer` describes its queries and its map with
these same functions, so the SD descriptors of a query are the same here and there.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from semloc.data.palette import colorize
from semloc.errors import SemlocInputError
from semloc.zoo.model import SegmentationModel, ZooModel
from semloc.zoo.preprocess import ImageInput, image_chunks

BATCH_SIZE = 32
"""Images read, segmented and described at a time."""


def describe_semantic_batch(
    segmenter: ZooModel, sd_model: ZooModel, images: ImageInput
) -> np.ndarray:
    """``(B, D)`` float32 SD descriptors of one batch of RGB images, read all at once (see
    :func:`describe_semantic`, which cuts many images into such batches)."""
    if sd_model.modality != "segmentation":
        raise SemlocInputError(
            f"{sd_model.path}: input.modality: expected segmentation (an SD model), "
            f"got {sd_model.modality}"
        )
    return sd_model.describe(colour_coded_masks(segmenter, images)).numpy()


def colour_coded_masks(segmenter: ZooModel, images: ImageInput) -> list[np.ndarray]:
    """One ``(H, W, 3)`` uint8 CamVid-coloured mask per RGB image, each at its image's size
    (a list, not a ``(B, H, W)`` stack, which an SD model's preprocessing would refuse):
    what an SD model sees of a batch of photographs."""
    if not isinstance(segmenter, SegmentationModel):
        raise SemlocInputError(f"{segmenter.path}: not a segmentation bundle")
    return [colorize(labels) for labels in segmenter.segment(images)]


def describe_semantic(
    segmenter: ZooModel,
    sd_model: ZooModel,
    images: ImageInput | Iterable[ImageInput],
    batch_size: int = BATCH_SIZE,
) -> np.ndarray:
    """``(N, D)`` float32 SD descriptors of RGB images, one row per image, in order.

    ``segmenter`` is a segmentation bundle and ``sd_model`` a NetVLAD bundle trained on
    colour-coded segmentations (e.g. the cards ``deeplab-synthtown-small`` and
    ``netvlad-sd-synthtown-small``, loaded with :func:`semloc.zoo.load`). ``images``: a
    path, a PIL image, an ``(H, W, 3)`` uint8 array, a ``(B, H, W, 3)`` array, a ``[0, 1]``
    float tensor ``(3, H, W)`` / ``(B, 3, H, W)``, or a list (any iterable, a generator of
    paths too) of them; images of different sizes may be mixed. They are read and
    described ``batch_size`` at a time, so memory does not grow with their number.
    """
    chunks = image_chunks(images, batch_size)
    return np.concatenate([describe_semantic_batch(segmenter, sd_model, c) for c in chunks])
