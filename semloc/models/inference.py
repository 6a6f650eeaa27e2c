"""Helpers shared by the code that runs a model over a data loader without training it."""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, nullcontext
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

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


Precision = Literal["fp32", "bf16"]
PRECISIONS: tuple[Precision, ...] = ("fp32", "bf16")
# Images per CPU forward pass, as pixels: oneDNN's depthwise and 1x1 convolutions run
# faster on cache-sized batches (MobileNetV2 + NetVLAD at 120x160: 16 images per pass
# gave 1.27x the images/s of 64, benchmarks/results/extract.json).
CPU_PIXELS_PER_PASS = 16 * 120 * 160


def fold_batch_norms(module: nn.Module) -> nn.Module:
    """``module`` (in eval mode) with every BatchNorm that directly follows a convolution
    inside an ``nn.Sequential`` folded into that convolution (in place; the BatchNorm
    becomes an identity): the same numbers up to float rounding."""
    for parent in module.modules():
        if not isinstance(parent, nn.Sequential):
            continue
        names = list(parent._modules)
        for conv_name, norm_name in zip(names, names[1:], strict=False):
            conv, norm = parent._modules[conv_name], parent._modules[norm_name]
            if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d):
                parent._modules[conv_name] = fuse_conv_bn_eval(conv, norm)
                parent._modules[norm_name] = nn.Identity()
    return module


def inference_network(module: nn.Module) -> nn.Module:
    """A frozen, eval-mode copy of ``module`` laid out for fast inference: BatchNorm folded
    (:func:`fold_batch_norms`) and 4-D weights channels-last (oneDNN's native layout).
    ``module`` itself is untouched, so a network being trained never sees this."""
    network = fold_batch_norms(copy.deepcopy(module).eval())
    network.requires_grad_(False)
    return network.to(memory_format=torch.channels_last)


def batch_runner(
    network: nn.Module, precision: Precision = "fp32", optimised: bool = True
) -> Callable[[Tensor], Tensor]:
    """``run(batch) -> float32 CPU outputs`` of ``network`` (already in eval mode), without
    gradients. ``optimised`` feeds 4-D batches channels-last and, on the CPU, in passes of
    :data:`CPU_PIXELS_PER_PASS`; ``precision="bf16"`` runs under bf16 autocast (faster,
    but it moves descriptors: an option, never the default)."""
    if precision not in PRECISIONS:
        expected = "|".join(PRECISIONS)
        raise SemlocInputError(f"precision must be one of {expected}, got {precision!r}")
    device = module_device(network)

    def passes(images: Tensor) -> list[Tensor]:
        if not optimised or images.ndim != 4:
            return [images]
        images = images.contiguous(memory_format=torch.channels_last)
        if device.type != "cpu":
            return [images]
        per_pass = max(1, CPU_PIXELS_PER_PASS // (images.shape[-2] * images.shape[-1]))
        return list(images.split(per_pass))

    def run(batch: Tensor) -> Tensor:
        autocast = (
            torch.autocast(device.type, dtype=torch.bfloat16)
            if precision == "bf16"
            else nullcontext()
        )
        with torch.no_grad(), autocast:
            outputs = [network(images).float().cpu() for images in passes(batch.to(device))]
        return outputs[0] if len(outputs) == 1 else torch.cat(outputs)

    return run


@contextmanager
def inference_mode(
    module: nn.Module, precision: Precision = "fp32", optimised: bool = True
) -> Iterator[Callable[[Tensor], Tensor]]:
    """Yields :func:`batch_runner`'s ``run(batch) -> float32 CPU`` for ``module``.

    ``optimised`` (the default) runs an :func:`inference_network` copy of ``module``:
    the same fp32 numbers up to float rounding, 3.7x the forward passes per second of
    the plain module on this CPU (``benchmarks/results/extract.json``).
    ``optimised=False`` runs ``module`` itself in :func:`evaluation_mode`, as a whole
    batch: the reference path.
    """
    if not optimised:
        with evaluation_mode(module):
            yield batch_runner(module, precision, optimised=False)
        return
    yield batch_runner(inference_network(module), precision)
