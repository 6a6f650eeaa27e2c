"""Helpers shared by the code that runs a model over a data loader without training it."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager

import torch
from torch import Tensor, nn

from semloc.errors import SemlocInputError


def module_device(module: nn.Module) -> torch.device:
    """The device of a module's first parameter (or buffer); CPU for a module with neither."""
    for tensor in (*module.parameters(), *module.buffers()):
        return tensor.device
    return torch.device("cpu")


def batch_images(batch: object) -> Tensor:
    """The image tensor of a loader batch: the batch itself, ``batch["image"]`` or ``batch[0]``."""
    if isinstance(batch, Tensor):
        return batch
    if isinstance(batch, Mapping) and "image" in batch:
        return batch["image"]
    if isinstance(batch, list | tuple) and batch and isinstance(batch[0], Tensor):
        return batch[0]
    raise SemlocInputError(
        f"cannot find the images in a batch of type {type(batch).__name__}: expected a tensor, "
        "a mapping with an 'image' key, or a tuple/list whose first item is the image tensor"
    )


@contextmanager
def evaluation_mode(module: nn.Module) -> Iterator[torch.device]:
    """Eval mode and no autograd inside the block; yields the module's device.

    The train/eval flag of every submodule is restored afterwards, so that a model
    whose frozen layers are kept in eval mode comes back exactly as it was.
    """
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    try:
        with torch.no_grad():
            yield module_device(module)
    finally:
        for m, training in modes:
            m.training = training
