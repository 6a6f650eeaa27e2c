"""Helpers shared by the code that runs a model over a data loader without training it."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Literal

import torch
from torch import Tensor, nn

from semloc.errors import SemlocInputError
from semloc.hardware import require_native_bf16
from semloc.models.inference_plan import CUDA_PLAN, InferencePlan, chosen_plan, precision_context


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


def check_precision(precision: str, device: torch.device) -> None:
    """A known precision, and bf16 on the CPU only where it has native bf16
    (:func:`semloc.hardware.require_native_bf16`: emulated, it is far slower than fp32)."""
    if precision not in PRECISIONS:
        expected = "|".join(PRECISIONS)
        raise SemlocInputError(f"precision must be one of {expected}, got {precision!r}")
    if precision == "bf16" and device.type == "cpu":
        require_native_bf16()


def inference_runner(
    module: nn.Module, precision: Precision = "fp32", plan: InferencePlan | None = None
) -> Callable[[Tensor], Tensor]:
    """``run(batch) -> float32 CPU outputs`` of ``module`` without gradients, through a
    frozen eval-mode copy laid out by ``plan``, by default the plan chosen for this
    machine: on the CPU the fastest of the candidates on the first batch's input shape,
    never one slower than the plain network (:func:`~semloc.models.inference_plan.chosen_plan`,
    measured once per machine and model, then cached); on CUDA the BatchNorm-folded
    channels-last copy. The outputs are the plain network's up to float rounding
    (``precision="bf16"``, bf16 autocast, moves them: an option, never the default).
    The copy is made at the first batch; ``module`` itself is left untouched."""
    device = module_device(module)
    check_precision(precision, device)
    state: dict[str, tuple[InferencePlan, nn.Module]] = {}

    def run(batch: Tensor) -> Tensor:
        batch = batch.to(device)
        if not state:
            chosen = plan or (
                chosen_plan(module, batch, precision) if device.type == "cpu" else CUDA_PLAN
            )
            state["plan"] = chosen, chosen.network(module)
        chosen, network = state["plan"]
        with torch.no_grad(), precision_context(device.type, precision):
            outputs = [network(images).float().cpu() for images in chosen.passes(batch)]
        return outputs[0] if len(outputs) == 1 else torch.cat(outputs)

    return run


@contextmanager
def inference_mode(
    module: nn.Module, precision: Precision = "fp32", optimised: bool = True
) -> Iterator[Callable[[Tensor], Tensor]]:
    """Yields a ``run(batch) -> float32 CPU`` of ``module``.

    ``optimised`` (the default) is :func:`inference_runner`: the path chosen for this
    machine, the same fp32 numbers as the plain module up to float rounding.
    ``optimised=False`` runs ``module`` itself in :func:`evaluation_mode`, as a whole
    batch: the reference path.
    """
    if optimised:
        yield inference_runner(module, precision)
        return
    with evaluation_mode(module) as device:
        check_precision(precision, device)

        def run(batch: Tensor) -> Tensor:
            with precision_context(device.type, precision):
                return module(batch.to(device)).float().cpu()

        yield run
