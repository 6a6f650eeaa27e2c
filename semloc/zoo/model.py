"""Loading a model bundle: checksums first, then ``model.yaml``, the network, its weights.

:func:`load` returns a :class:`ZooModel` in eval mode whose :meth:`ZooModel.describe`
takes images (paths, PIL images, arrays, tensors; see :mod:`semloc.zoo.preprocess`) and
returns descriptors, with the preprocessing the network was trained with. A
segmentation bundle gives a :class:`SegmentationModel`, which also segments. No
Lightning, no pickle: the network class comes from the allow-list of
:mod:`semloc.zoo.architectures`, the weights from safetensors.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.descriptors.handcrafted import class_ratio_pyramid_soft
from semloc.errors import SemlocInputError
from semloc.models.inference import evaluation_mode
from semloc.zoo.architectures import ARCHITECTURES, build_network
from semloc.zoo.bundle import read_yaml, verify_bundle
from semloc.zoo.cards import resolve_bundle
from semloc.zoo.preprocess import ImageInput, image_arrays, image_batch, vector_batch

MODEL_FORMAT = "semloc-zoo-model/1"
MODEL_FILE, WEIGHTS_FILE = "model.yaml", "weights.safetensors"
METRICS_FILE, TRAINING_FILE, ONNX_FILE = "metrics.json", "training.yaml", "model.onnx"
SPEC_KEYS = ("format", "name", "task", "class", "architecture", "input", "descriptor", "weights")


class ZooModel(nn.Module):
    """A network loaded from a bundle, in eval mode, with its preprocessing attached.

    ``spec`` is the bundle's ``model.yaml``, ``training_config`` its ``training.yaml`` (the
    training config echo: ``model`` and ``data`` hyper-parameters), ``path`` its folder.
    ``describe`` embeds
    images (or, for a fusion network, descriptor vectors) into ``(B, descriptor_dim)``
    float32 CPU tensors; ``forward`` is the bare network on an already-prepared batch.
    """

    def __init__(
        self, net: nn.Module, spec: dict[str, Any], path: Path, training: dict[str, Any]
    ) -> None:
        super().__init__()
        self.net = net
        self.spec = spec
        self.training_config = training
        self.path = path
        self.eval()

    @property
    def name(self) -> str:
        return str(self.spec["name"])

    @property
    def task(self) -> str:
        return str(self.spec["task"])

    @property
    def modality(self) -> str:
        """``rgb``, ``segmentation`` (colour-coded masks) or ``descriptors``."""
        return str(self.spec["input"]["modality"])

    @property
    def image_size(self) -> tuple[int, int] | None:
        """Network input (height, width); None for a fusion network."""
        size = self.spec["input"].get("image_size")
        return None if size is None else (int(size[0]), int(size[1]))

    @property
    def descriptor_dim(self) -> int:
        return int(self.spec["descriptor"]["dim"])

    @property
    def weights_sha256(self) -> str:
        """sha256 of the weights file: the model hash recorded by stores and indexes."""
        return str(self.spec["weights"]["sha256"])

    def forward(self, batch: Tensor) -> Tensor:
        return self.net(batch)

    def preprocess(self, inputs: ImageInput) -> Tensor:
        """The network's input batch for ``inputs``, built as in training."""
        if self.modality == "descriptors":  # vectors: an array, tensor or nested sequence
            return vector_batch(cast("np.ndarray | Tensor", inputs), int(self.spec["input"]["dim"]))
        if self.image_size is None:
            raise SemlocInputError(f"{self.path}: model.yaml gives no input.image_size")
        return image_batch(inputs, self.image_size, self.modality)

    def describe(self, inputs: ImageInput) -> Tensor:
        """``(B, descriptor_dim)`` float32 descriptors of ``inputs`` (on the CPU)."""
        batch = self.preprocess(inputs)
        with evaluation_mode(self) as device:
            return self.net(batch.to(device)).float().cpu()


class SegmentationModel(ZooModel):
    """A segmentation bundle: class probabilities, label maps, and the Eq. 3.1 descriptor."""

    def probabilities(self, images: ImageInput) -> Tensor:
        """Softmax class probabilities ``(B, C, H, W)`` at the network's input size."""
        batch = self.preprocess(images)
        with evaluation_mode(self) as device:
            return self.net(batch.to(device)).softmax(dim=1).float().cpu()

    def describe(self, images: ImageInput) -> Tensor:
        """The class-ratio pyramid (thesis Eq. 3.1) of the soft segmentation, as in training."""
        grids = tuple(self.spec["descriptor"]["grids"])
        return class_ratio_pyramid_soft(self.probabilities(images), grids=grids)

    def segment(self, images: ImageInput) -> list[np.ndarray]:
        """One ``(H, W)`` uint8 label map per image, at the image's own size.

        The probabilities are resized back bilinearly before the argmax, as
        ``semloc segment predict`` does.
        """
        batch: Tensor | list[np.ndarray]
        if isinstance(images, Tensor):
            batch = images[None] if images.ndim == 3 else images
            sizes = [tuple(batch.shape[-2:])] * len(batch)
        else:
            batch = image_arrays(images, "rgb")
            sizes = [a.shape[:2] for a in batch]
        probs = self.probabilities(batch)
        return [
            F.interpolate(p[None], size=size, mode="bilinear", align_corners=False)[0]
            .argmax(dim=0)
            .to(torch.uint8)
            .numpy()
            for p, size in zip(probs, sizes, strict=True)
        ]


def read_spec(folder: Path) -> dict[str, Any]:
    """A bundle's ``model.yaml``, checked for the keys and format this version reads."""
    where = folder / MODEL_FILE
    spec = read_yaml(where, "model description", SPEC_KEYS)
    if spec["format"] != MODEL_FORMAT:
        raise SemlocInputError(f"{where}: format {spec['format']!r}, expected {MODEL_FORMAT!r}")
    if spec["class"] in ARCHITECTURES and ARCHITECTURES[spec["class"]].task != spec["task"]:
        raise SemlocInputError(f"{where}: class {spec['class']} is not a {spec['task']} network")
    return spec


def load_weights(net: nn.Module, path: Path) -> None:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        state = load_file(path, device="cpu")
    except (SafetensorError, OSError) as exc:
        raise SemlocInputError(f"{path}: unreadable safetensors weights ({exc})") from None
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        reason = " ".join(str(exc).split())[:300]
        raise SemlocInputError(f"{path}: weights do not fit model.yaml ({reason})") from None


def load_model_bundle(folder: str | os.PathLike, verify: bool = True) -> ZooModel:
    """Load the model bundle in ``folder`` (checksums verified first unless ``verify=False``,
    for a caller that has just verified an enclosing bundle)."""
    folder = Path(folder)
    if verify:
        verify_bundle(folder, required=(MODEL_FILE, WEIGHTS_FILE, TRAINING_FILE))
    spec = read_spec(folder)
    net = build_network(spec["class"], spec["architecture"], folder / MODEL_FILE)
    load_weights(net, folder / WEIGHTS_FILE)
    training = read_yaml(folder / TRAINING_FILE, "training config echo")
    model_type = SegmentationModel if spec["task"] == "segmentation" else ZooModel
    return model_type(net, spec, folder, training)


def load(name_or_path: str | os.PathLike, zoo: str | os.PathLike | None = None) -> ZooModel:
    """A zoo model, ready for inference: a bundle folder, or the name of a card in ``zoo``
    (default: the repository's ``zoo/``, see :mod:`semloc.zoo.cards`).

    Checksums are verified before anything is read; a changed or truncated file is
    refused with a :class:`~semloc.errors.SemlocInputError` naming it.
    """
    return load_model_bundle(resolve_bundle(name_or_path, zoo))
