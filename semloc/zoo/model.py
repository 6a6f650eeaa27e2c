"""Loading a model bundle: checksums first, then ``model.yaml``, the network, its weights.

:func:`load` returns a :class:`ZooModel` in eval mode whose :meth:`ZooModel.describe`
takes images (paths, PIL images, arrays, tensors; see :mod:`semloc.zoo.preprocess`) and
returns descriptors, with the preprocessing the network was trained with. A
segmentation bundle gives a :class:`SegmentationModel`, which also segments. No
Lightning, no pickle: the network class comes from the allow-list of
:mod:`semloc.zoo.architectures`, the weights from safetensors.

Every value of ``model.yaml`` that sizes or shapes something is checked by type and range
(:func:`spec_checks`) before the network is built, and the declared descriptor dimension
against what the loaded network outputs, so that a garbled or hostile description is
refused in one line instead of allocating without bound or describing wrongly.
"""

from __future__ import annotations

import copy
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.descriptors.handcrafted import ALLOWED_GRIDS, class_ratio_pyramid_soft
from semloc.errors import (
    BOOLEAN,
    IMAGE_SIDES,
    IMAGE_SIZE,
    TEXT,
    Check,
    SemlocInputError,
    check_fields,
    either,
    integer,
    list_of,
    number,
    one_of,
    optional,
)
from semloc.models.inference import inference_runner
from semloc.models.netvlad import MAX_CLUSTERS
from semloc.models.segmentation import OUTPUT_STRIDES
from semloc.zoo.architectures import ARCHITECTURES, build_network
from semloc.zoo.bundle import SHA256, read_yaml, verify_bundle
from semloc.zoo.cards import resolve_bundle
from semloc.zoo.preprocess import ImageInput, image_arrays, image_batch, vector_batch

MODEL_FORMAT = "semloc-zoo-model/1"
MODEL_FILE, WEIGHTS_FILE = "model.yaml", "weights.safetensors"
METRICS_FILE, TRAINING_FILE, ONNX_FILE = "metrics.json", "training.yaml", "model.onnx"
SPEC_KEYS = ("format", "name", "task", "class", "architecture", "input", "descriptor", "weights")

MAX_CLASSES = 256
"""Most segmentation classes: label maps are uint8."""
MAX_WIDTH = 4096
"""Most channels of a convolution or decoder, and the largest kernel or pool size."""
MAX_DIM = 1 << 20
SIZED_NAME = re.compile(r"(?P<name>.+)@(?P<height>\d+)x(?P<width>\d+)")
"""A model name with an input size, ``NAME@HxW`` (:func:`split_image_size`)."""
"""Longest vector a network argument may size: fusion input and output, hidden layer, PCA."""

_PAIR = list_of(integer(1, MAX_WIDTH), 2)
ARCHITECTURE_CHECKS: dict[str, dict[str, Check]] = {
    "PlaceRecognitionNet": {
        "backbone": TEXT,
        "num_clusters": integer(1, MAX_CLUSTERS),
        "normalize_input": BOOLEAN,
        "pca_dim": optional(integer(1, MAX_DIM)),
        "pca_whiten": BOOLEAN,
    },
    "SegmentationNet": {
        "encoder": TEXT,
        "num_classes": integer(1, MAX_CLASSES),
        "encoder_depth": one_of(3, 4, 5),
        "decoder_channels": integer(1, MAX_WIDTH),
        # absent in bundles made before the options: smp's output stride 16, rates 12/24/36
        "output_stride": optional(one_of(*OUTPUT_STRIDES)),
        "atrous_rates": optional(either(one_of("auto"), list_of(integer(1, MAX_WIDTH), 3))),
    },
    "FusionNet": {
        "in_dim": integer(1, MAX_DIM),
        "conv1": _PAIR,
        "pool": _PAIR,
        "conv2": _PAIR,
        "dropout": number(0, 1),
        "fc_hidden": integer(1, MAX_DIM),
        "out_dim": integer(1, MAX_DIM),
    },
    "WeightedFusionNet": {"in_dim": integer(1, MAX_DIM)},
}
"""The arguments of each allow-listed network, as :mod:`semloc.zoo.architectures` reads
them back from a built one (``architecture.<argument>`` in ``model.yaml``)."""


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
        self.bundle_image_size = spec["input"].get("image_size")
        self._inference: tuple[tuple, Callable[[Tensor], Tensor]] | None = None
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

    @property
    def resized(self) -> bool:
        """Whether the model runs at another input size than its bundle's ``model.yaml``."""
        return self.spec["input"].get("image_size") != self.bundle_image_size

    def at_size(self, size: tuple[int, int]) -> ZooModel:
        """The same network (shared weights) fed images of ``size`` = ``(H, W)``: NetVLAD,
        GeM-like and segmentation networks are fully convolutional, so a larger input
        gives more local features (often higher recall on real photographs) for the same
        descriptor. A fusion network's input is a vector: refused."""
        if self.image_size is None:
            raise SemlocInputError(f"{self.path}: a {self.modality} model has no image size")
        resized = copy.copy(self)
        resized.spec = copy.deepcopy(self.spec)
        resized.spec["input"]["image_size"] = [int(size[0]), int(size[1])]
        return resized

    def forward(self, batch: Tensor) -> Tensor:
        return self.net(batch)

    def preprocess(self, inputs: ImageInput) -> Tensor:
        """The network's input batch for ``inputs``, built as in training."""
        if self.modality == "descriptors":  # vectors: an array, tensor or nested sequence
            return vector_batch(cast("np.ndarray | Tensor", inputs), int(self.spec["input"]["dim"]))
        if self.image_size is None:
            raise SemlocInputError(f"{self.path}: model.yaml gives no input.image_size")
        return image_batch(inputs, self.image_size, self.modality)

    def run(self, batch: Tensor) -> Tensor:
        """The network's float32 CPU outputs for a prepared batch, through the inference
        path chosen for this machine (:func:`~semloc.models.inference.inference_runner`:
        the same numbers up to float rounding, never slower than the plain network).
        The copy is built on first use and again whenever a weight is changed in
        place or replaced (its storage and version counter are the key), so it never
        answers with stale weights."""
        key = tuple((p.data_ptr(), p._version) for p in self.net.parameters())
        if self._inference is None or self._inference[0] != key:
            self._inference = key, inference_runner(self.net)
        return self._inference[1](batch)

    def describe(self, inputs: ImageInput) -> Tensor:
        """``(B, descriptor_dim)`` float32 descriptors of ``inputs`` (on the CPU)."""
        return self.run(self.preprocess(inputs))


class SegmentationModel(ZooModel):
    """A segmentation bundle: class probabilities, label maps, and the Eq. 3.1 descriptor."""

    def probabilities(self, images: ImageInput) -> Tensor:
        """Softmax class probabilities ``(B, C, H, W)`` at the network's input size."""
        return self.run(self.preprocess(images)).softmax(dim=1)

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


def spec_checks(spec: dict[str, Any]) -> dict[str, Check]:
    """The field checks of a ``model.yaml`` of this task and class (dotted name -> check).

    Image sides are in :data:`~semloc.errors.IMAGE_SIDES`, the network arguments as in
    :data:`ARCHITECTURE_CHECKS`; ``descriptor.dim`` is only typed here, its value is what
    the network outputs (:func:`check_descriptor_dim`).
    """
    checks: dict[str, Check] = {
        "name": TEXT,
        "descriptor.dim": integer(1),
        "weights.sha256": SHA256,
    }
    for argument, check in ARCHITECTURE_CHECKS.get(spec["class"], {}).items():
        checks[f"architecture.{argument}"] = check
    if spec["task"] == "fusion":
        checks |= {"input.modality": one_of("descriptors"), "input.dim": integer(1, MAX_DIM)}
    else:
        checks |= {"input.modality": one_of("rgb", "segmentation"), "input.image_size": IMAGE_SIZE}
    if spec["task"] == "segmentation":
        checks["descriptor.grids"] = list_of(one_of(*ALLOWED_GRIDS))
    return checks


def read_spec(folder: Path) -> dict[str, Any]:
    """A bundle's ``model.yaml``, checked for the keys, format and value ranges this version
    reads (:func:`spec_checks`), before anything is built from it."""
    where = folder / MODEL_FILE
    spec = read_yaml(where, "model description", SPEC_KEYS)
    if spec["format"] != MODEL_FORMAT:
        raise SemlocInputError(f"{where}: format {spec['format']!r}, expected {MODEL_FORMAT!r}")
    check_fields(spec, {"class": TEXT, "task": TEXT}, where)
    if spec["class"] in ARCHITECTURES and ARCHITECTURES[spec["class"]].task != spec["task"]:
        raise SemlocInputError(f"{where}: class {spec['class']} is not a {spec['task']} network")
    check_fields(spec, spec_checks(spec), where)
    return spec


def input_shape(spec: dict[str, Any]) -> tuple[int, ...]:
    """The shape of one prepared network input: ``(3, H, W)``, or ``(dim,)`` for fusion."""
    if spec["input"]["modality"] == "descriptors":
        return (int(spec["input"]["dim"]),)
    return (3, *(int(side) for side in spec["input"]["image_size"]))


def _one_line(exc: Exception) -> str:
    """An exception's message on one line, cut to 300 characters."""
    return " ".join(str(exc).split())[:300]


def load_weights(net: nn.Module, path: Path) -> None:
    """Load safetensors ``path`` into ``net``; every tensor name and shape must match."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        state = load_file(path, device="cpu")
    except (SafetensorError, OSError) as exc:
        raise SemlocInputError(f"{path}: unreadable safetensors weights ({exc})") from None
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        reason = _one_line(exc)
        raise SemlocInputError(f"{path}: weights do not fit model.yaml ({reason})") from None


def check_descriptor_dim(model: ZooModel) -> None:
    """Refuse a ``model.yaml`` whose ``descriptor.dim`` is not what the network outputs.

    The dimension is measured, by describing one blank input of the declared input shape
    with the loaded weights, so that stores, indexes and fusion networks sized from
    ``descriptor.dim`` always fit the descriptors; a network that cannot run on its
    declared input is refused here too, not at the first query.
    """
    where = model.path / MODEL_FILE
    shape = input_shape(model.spec)
    try:
        got = model.describe(torch.zeros(1, *shape)).shape[1]
    except (SemlocInputError, RuntimeError) as exc:
        raise SemlocInputError(
            f"{where}: the network does not run on its declared input {shape} ({_one_line(exc)})"
        ) from None
    if got != model.descriptor_dim:
        raise SemlocInputError(
            f"{where}: descriptor.dim: expected {got} (the network's output), "
            f"got {model.descriptor_dim}"
        )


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
    model = model_type(net, spec, folder, training)
    check_descriptor_dim(model)
    return model


def split_image_size(name: str | os.PathLike) -> tuple[str | os.PathLike, tuple[int, int] | None]:
    """``NAME@HxW`` -> (``NAME``, ``(H, W)``); any other name (or an existing folder whose
    name only looks so) -> (itself, None). A side outside
    :data:`~semloc.errors.IMAGE_SIDES` is one line."""
    found = SIZED_NAME.fullmatch(str(name))
    if found is None or Path(name).is_dir():
        return name, None
    size = int(found["height"]), int(found["width"])
    low, high = IMAGE_SIDES
    if not all(low <= side <= high for side in size):
        raise SemlocInputError(f"{name}: image sides must be in [{low}, {high}], got {size}")
    return found["name"], size


def load(name_or_path: str | os.PathLike, zoo: str | os.PathLike | None = None) -> ZooModel:
    """A zoo model, ready for inference: a bundle folder, or the name of a card in ``zoo``
    (default: the packaged cards; its bundle found as :mod:`semloc.zoo.cards` says).
    ``NAME@HxW`` runs the model at input size ``H x W`` instead of its card's
    (:meth:`ZooModel.at_size`; e.g. ``netvlad-ld-imagenet@240x320``).

    Checksums are verified before anything is read; a changed or truncated file is
    refused with a :class:`~semloc.errors.SemlocInputError` naming it.
    """
    name, size = split_image_size(name_or_path)
    model = load_model_bundle(resolve_bundle(name, zoo))
    return model if size is None else model.at_size(size)
