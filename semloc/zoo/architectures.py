"""The allow-list of networks a zoo bundle may contain, and how each is rebuilt.

``model.yaml`` names its network by one of the keys of :data:`ARCHITECTURES` and
gives the keyword arguments that rebuild it; the weights are then loaded from the
bundle's safetensors file. A bundle can name nothing else: no import path is ever
taken from a file, so loading a bundle cannot run code that came with it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from semloc.errors import SemlocInputError
from semloc.models.aggregators import build_place_recognition_net
from semloc.models.fusion import FusionNet
from semloc.models.netvlad import PlaceRecognitionNet
from semloc.models.segmentation import SegmentationNet, build_deeplabv3plus
from semloc.models.weighted_fusion import WeightedFusionNet


@dataclass(frozen=True)
class Architecture:
    """One allow-listed network class.

    ``build(**arguments)`` constructs it (no pretrained weights: the bundle holds them);
    ``arguments(net)`` reads those keyword arguments back from a built network.
    """

    name: str
    task: str
    type: type[nn.Module]
    build: Callable[..., nn.Module]
    arguments: Callable[[Any], dict[str, Any]]


def _place_recognition_arguments(net: PlaceRecognitionNet) -> dict[str, Any]:
    """NetVLAD's fields as every bundle has them; another aggregator by name and arguments."""
    projection = net.projection
    pooling: dict[str, Any]
    if net.aggregator_name == "netvlad":
        pooling = {
            "num_clusters": net.netvlad.num_clusters,
            "normalize_input": net.netvlad.normalize_input,
        }
    else:
        pooling = {"aggregator": net.aggregator_name, "aggregator_args": net.aggregator.arguments}
    return {
        "backbone": net.backbone.name,
        **pooling,
        "pca_dim": None if projection is None else projection.d_out,
        "pca_whiten": True if projection is None else projection.whiten,
    }


def _segmentation_arguments(net: SegmentationNet) -> dict[str, Any]:
    return {
        "encoder": net.encoder_name,
        "num_classes": net.num_classes,
        "encoder_depth": net.encoder_depth,
        "decoder_channels": net.decoder_channels,
        "output_stride": net.output_stride,
        "atrous_rates": net.atrous_rates if net.atrous_rates == "auto" else list(net.atrous_rates),
    }


def _build_segmentation(**arguments: Any) -> SegmentationNet:
    """The bundle's segmenter; in plain torch where it can be (the same logits, and a
    cold start without smp and torchvision: semloc.models.deeplabv3plus)."""
    return build_deeplabv3plus(encoder_weights=None, implementation="auto", **arguments)


def _fusion_arguments(net: FusionNet) -> dict[str, Any]:
    conv1, conv2 = (cast(nn.Conv1d, net.features[i]) for i in (0, 3))
    pool, dropout = cast(nn.MaxPool1d, net.features[2]), cast(nn.Dropout, net.features[5])
    return {
        "in_dim": net.in_dim,
        "conv1": [conv1.out_channels, conv1.kernel_size[0]],
        "pool": [pool.kernel_size, pool.stride],
        "conv2": [conv2.out_channels, conv2.kernel_size[0]],
        "dropout": dropout.p,
        "fc_hidden": cast(nn.Linear, net.head[0]).out_features,
        "out_dim": net.out_dim,
    }


def _build_fusion(conv1: list[int], pool: list[int], conv2: list[int], **rest: Any) -> FusionNet:
    c1, p, c2 = (cast(tuple[int, int], tuple(v)) for v in (conv1, pool, conv2))  # pairs
    return FusionNet(conv1=c1, pool=p, conv2=c2, **rest)


ARCHITECTURES: dict[str, Architecture] = {
    a.name: a
    for a in (
        Architecture(
            "PlaceRecognitionNet",
            "place_recognition",
            PlaceRecognitionNet,
            build_place_recognition_net,
            _place_recognition_arguments,
        ),
        Architecture(
            "SegmentationNet",
            "segmentation",
            SegmentationNet,
            _build_segmentation,
            _segmentation_arguments,
        ),
        Architecture("FusionNet", "fusion", FusionNet, _build_fusion, _fusion_arguments),
        Architecture(
            "WeightedFusionNet",
            "fusion",
            WeightedFusionNet,
            WeightedFusionNet,
            lambda net: {"in_dim": net.in_dim},
        ),
    )
}


def architecture_of(net: nn.Module) -> Architecture:
    """The allow-listed architecture of a built network, or a one-line error."""
    for architecture in ARCHITECTURES.values():
        if isinstance(net, architecture.type):
            return architecture
    raise SemlocInputError(
        f"cannot export a {type(net).__name__}: zoo bundles hold one of {', '.join(ARCHITECTURES)}"
    )


@contextmanager
def _initialisers_skipped() -> Iterator[None]:
    """Within: the in-place initialisers of ``torch.nn.init`` return their tensor as it is.

    A bundle's network is built only to receive the bundle's weights (``load_weights``
    loads every parameter and buffer, strictly), so its random initialisation is work
    thrown away: about 80 % of building a MobileNetV2 + NetVLAD on this CPU, ~0.14 s of
    the three networks of a ``semloc localize`` cold start. Constants that modules
    compute (input normalisation, non-persistent buffers) are not initialisers and are
    kept.
    """
    names = [n for n in dir(nn.init) if n.endswith("_") and not n.startswith("_")]
    saved = {name: getattr(nn.init, name) for name in names}
    for name in names:
        setattr(nn.init, name, _keep)
    try:
        yield
    finally:
        for name, initialiser in saved.items():
            setattr(nn.init, name, initialiser)


def _keep(tensor: torch.Tensor, *args: Any, **kwargs: Any) -> torch.Tensor:
    return tensor


def build_network(name: str, arguments: dict[str, Any], where: Path) -> nn.Module:
    """Rebuild allow-listed network ``name`` from ``arguments`` (both read from ``where``),
    uninitialised: its weights are the bundle's, loaded next (``load_weights``)."""
    if name not in ARCHITECTURES:
        raise SemlocInputError(
            f"{where}: class {name!r} is not a zoo network (allowed: {', '.join(ARCHITECTURES)}); "
            "a bundle cannot name other code"
        )
    if not isinstance(arguments, dict):
        raise SemlocInputError(f"{where}: 'architecture' must be a mapping of arguments")
    try:
        with _initialisers_skipped():
            return ARCHITECTURES[name].build(**arguments)
    except TypeError as exc:
        raise SemlocInputError(f"{where}: bad architecture arguments for {name} ({exc})") from None
    except SemlocInputError as exc:
        raise SemlocInputError(f"{where}: {exc}") from None
