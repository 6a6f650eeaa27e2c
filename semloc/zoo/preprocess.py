"""Turning what a user hands a zoo model into its input batch, exactly as in training.

Accepted images: a file path, a ``PIL.Image``, a ``uint8`` array ``(H, W, 3)`` (RGB or a
colour-coded mask), ``(H, W)`` (a label map of class ids, colour-coded for a model on
segmentations; grey for an RGB model) or ``(B, H, W, 3)``, a float tensor ``(3, H, W)`` /
``(B, 3, H, W)`` in ``[0, 1]``, or a list of any of these. Arrays, images and files go
through the training transform (:func:`semloc.data.datasets.build_transform`, as
:func:`semloc.data.resize.input_tensor` does it without albumentations: resize,
bilinear for photographs and nearest for masks, then scale to ``[0, 1]``); tensors are
resized with ``torch.nn.functional.interpolate`` (same modes), which can differ from the
training resize by a little interpolation rounding. The networks normalise their input
themselves, so nothing else is applied.

Files are opened by :mod:`semloc.data.images`, whose one image-size policy refuses an image
above its pixel cap from the header, before any pixel is decoded. :func:`image_chunks`
splits many images into bounded batches before any of them is read, so that describing N
images holds at most one batch of them in memory.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import cast

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor

from semloc.data.images import open_image
from semloc.data.palette import colorize
from semloc.data.resize import Modality, input_tensor
from semloc.errors import SemlocInputError

ImageInput = str | os.PathLike | Image.Image | np.ndarray | Tensor | Sequence


LABEL_MODES = ("L", "P", "I", "I;16")  # single-channel PIL modes: a map of class ids


def image_arrays(images: ImageInput, modality: str) -> list[np.ndarray]:
    """``images`` (anything but a tensor) as a list of ``(H, W, 3)`` uint8 arrays."""
    if isinstance(images, str | os.PathLike):  # opened under the pixel cap, then as an image
        return image_arrays(open_image(Path(images)), modality)
    if isinstance(images, Image.Image):
        if modality == "segmentation" and images.mode in LABEL_MODES:
            return [colorize(np.asarray(images).astype(np.uint8))]
        return [np.asarray(images.convert("RGB"))]
    if isinstance(images, np.ndarray):
        if images.ndim == 4:
            return [a for image in images for a in image_arrays(image, modality)]
        if images.dtype != np.uint8:
            raise SemlocInputError(
                f"image arrays must be uint8, got {images.dtype}: pass floats in [0, 1] as a "
                "(B, 3, H, W) torch tensor"
            )
        if images.ndim == 2:
            grey = np.repeat(images[:, :, None], 3, axis=2)
            return [colorize(images) if modality == "segmentation" else grey]
        if images.ndim == 3 and images.shape[2] == 3:
            return [images]
        raise SemlocInputError(f"expected an (H, W, 3) or (H, W) image array, got {images.shape}")
    if isinstance(images, Sequence) and images:
        return [a for image in images for a in image_arrays(image, modality)]
    raise SemlocInputError(
        f"cannot read images from a {type(images).__name__}: expected a path, a PIL image, "
        "a uint8 array, a float tensor or a non-empty list of them"
    )


def image_chunks(images: ImageInput | Iterable[ImageInput], size: int) -> Iterator[ImageInput]:
    """``images`` as consecutive batches of at most ``size`` images, none of them read yet.

    A ``(B, ...)`` tensor or array is sliced; a list, tuple or any other iterable of images
    (a generator of paths) is taken ``size`` items at a time; a single image is one batch.
    At least one batch is yielded, so that an empty input reaches :func:`image_arrays`,
    which names the problem.
    """
    if size < 1:
        raise SemlocInputError(f"batch_size: expected an integer >= 1, got {size!r}")
    if isinstance(images, Tensor | np.ndarray) and images.ndim == 4:
        for start in range(0, max(len(images), 1), size):
            yield images[start : start + size]
    elif isinstance(images, Iterable) and not isinstance(images, str | Tensor | np.ndarray):
        items = iter(images)  # paths and PIL images are not iterable: single images
        yield list(itertools.islice(items, size))
        while chunk := list(itertools.islice(items, size)):
            yield chunk
    else:
        yield images


def image_batch(images: ImageInput, image_size: Sequence[int], modality: str) -> Tensor:
    """A ``(B, 3, H, W)`` float batch in ``[0, 1]`` at ``image_size`` (H, W) for ``modality``."""
    size = (int(image_size[0]), int(image_size[1]))
    if isinstance(images, Tensor):
        batch = images[None] if images.ndim == 3 else images
        if batch.ndim != 4 or batch.shape[1] != 3:
            raise SemlocInputError(f"expected (B, 3, H, W) images, got {tuple(images.shape)}")
        batch = batch.float()
        if tuple(batch.shape[-2:]) == size:
            return batch
        if modality == "segmentation":
            return F.interpolate(batch, size=size, mode="nearest")
        return F.interpolate(batch, size=size, mode="bilinear", align_corners=False)
    arrays = image_arrays(images, modality)
    return torch.stack([input_tensor(a, size, cast(Modality, modality)) for a in arrays])


def vector_batch(vectors: np.ndarray | Tensor, dim: int) -> Tensor:
    """A ``(B, dim)`` float batch of descriptor vectors (the input of a fusion network)."""
    batch = torch.as_tensor(np.asarray(vectors) if not isinstance(vectors, Tensor) else vectors)
    batch = batch[None] if batch.ndim == 1 else batch
    if batch.ndim != 2 or batch.shape[1] != dim:
        raise SemlocInputError(f"expected (B, {dim}) descriptors, got {tuple(batch.shape)}")
    return batch.float()
